"""``--record``: keep the run's raw frames and an annotated copy beside the log.

``RUN.raw.mp4`` holds the frames exactly as processed (to replay the run), and
``RUN.annotated.mp4`` the same frames with rows, guidance line, errors and state drawn.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from paddypilot.guidance import GuidanceOutput
from paddypilot.vision import Detection
from paddypilot.vision.overlay import draw_detection, draw_text_panel


def annotate(img: np.ndarray, det: Detection, out: GuidanceOutput, link_state: str,
             lane: str | None = None) -> np.ndarray:
    """The detection overlay, with the guidance status below it: the link's state, the
    rows' state, the field pass's lane and phase (``lane``: "2/4"), and the errors and
    command, each labelled, each on a line of its own."""
    pic = draw_detection(img, det)
    est = out.estimate
    status = f"link {link_state or '-'}   rows {est.state.value}"
    if lane is not None:
        status += f"   lane {lane} {out.phase}"
    if est.xte_m is not None and est.heading_err_deg is not None:
        figures = (f"xte {est.xte_m * 100:+.1f} cm   hdg {est.heading_err_deg:+.1f} deg   "
                   f"conf {est.confidence:.2f}   v {out.command.speed_m_s:.2f} m/s")
    else:
        figures = f"no lane   v {out.command.speed_m_s:.2f} m/s" + \
            (f"   stopped: {out.halted}" if out.halted else "")
    draw_text_panel(pic, [status, figures], "bottom")
    return pic


#: What ``--record`` adds to the log's name for the raw frames (``RUN.jsonl`` ->
#: ``RUN.raw.mp4``).
RAW_SUFFIX = ".raw.mp4"


def log_of_recording(raw: Path) -> Path | None:
    """The log a run wrote beside its raw recording (None: not a run's recording)."""
    if not raw.name.endswith(RAW_SUFFIX):
        return None
    return raw.with_name(raw.name.removesuffix(RAW_SUFFIX) + ".jsonl")


class VideoRecorder:
    """Raw and annotated MP4 writers, opened on the first frame (its size and ``fps``)."""

    def __init__(self, base: str | Path, fps: float = 10.0) -> None:
        base = Path(base)
        self.raw_path = base.with_suffix(RAW_SUFFIX)
        self.annotated_path = base.with_suffix(".annotated.mp4")
        self.fps = fps
        self._raw: cv2.VideoWriter | None = None
        self._ann: cv2.VideoWriter | None = None
        self.frames = 0

    def _open(self, w: int, h: int) -> None:
        fourcc = cv2.VideoWriter_fourcc(*"mp4v")
        self._raw = cv2.VideoWriter(str(self.raw_path), fourcc, self.fps, (w, h))
        self._ann = cv2.VideoWriter(str(self.annotated_path), fourcc, self.fps, (w, h))
        if not (self._raw.isOpened() and self._ann.isOpened()):
            raise OSError(f"cannot write video to {self.raw_path.parent}")

    def write(self, img: np.ndarray, det: Detection, out: GuidanceOutput, state: str,
              lane: str | None = None) -> None:
        if self._raw is None:
            self._open(img.shape[1], img.shape[0])
        assert self._raw is not None and self._ann is not None
        self._raw.write(img)
        self._ann.write(annotate(img, det, out, state, lane))
        self.frames += 1

    def close(self) -> None:
        for w in (self._raw, self._ann):
            if w is not None:
                w.release()
