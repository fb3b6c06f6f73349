"""``paddypilot replay``: detection and guidance offline on recorded video or frames.

No MAVLink: every frame of the recording is processed in order (none dropped), on the
recording's own clock (frame index / fps), and the run is written as a telemetry log of
the same format as ``paddypilot run`` writes, plus an annotated video. This is how a
user tunes the detector and the guidance on their own field footage.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2

from paddypilot.companion.frame_path import process_frame
from paddypilot.companion.record import annotate
from paddypilot.companion.sinks import frame_record
from paddypilot.companion.sources import Frame, ImageFolderSource, VideoFileSource
from paddypilot.companion.telemetry_log import TelemetryLog
from paddypilot.guidance import CameraModel, Guidance, GuidanceConfig
from paddypilot.sim.clock import SimClock
from paddypilot.vision import CropRowDetector, DetectorConfig


def recorded_frames(path: Path, fps: float | None) -> tuple[Iterator[Frame], float, int]:
    """(frames, fps, count) of a video file or an image folder/glob, on a clock that
    advances one frame interval per frame."""
    clock = SimClock()
    if path.is_dir() or any(ch in str(path) for ch in "*?["):
        src = ImageFolderSource(path, fps=0, clock=clock)
        rate, total = fps or 10.0, len(src.paths)
    else:
        if not path.exists():
            raise ValueError(f"{path}: no such file")
        src = VideoFileSource(path, fps=0, clock=clock)
        rate = fps or src.fps or 30.0
        cap = cv2.VideoCapture(str(path))
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()

    def frames() -> Iterator[Frame]:
        while not src.exhausted:
            f = src.read()
            if f is not None:
                yield f
            clock.advance(1.0 / rate)
        src.close()

    return frames(), rate, total


def replay(path: Path, camera: CameraModel, log_path: Path, overlay: Path | None = None,
           detector: DetectorConfig | None = None, guidance: GuidanceConfig | None = None,
           fps: float | None = None) -> Iterator[int]:
    """Process the recording; yields the frame count as it goes (for a progress bar)."""
    detector = detector or DetectorConfig()
    guidance = guidance or GuidanceConfig()
    frames, rate, _ = recorded_frames(path, fps)
    det = CropRowDetector(detector)
    gd = Guidance(camera, guidance)
    log = TelemetryLog(log_path, {"mode": "replay", "recording": str(path), "fps": rate,
                                  "camera": camera.to_dict(), "detector": asdict(detector),
                                  "guidance": asdict(guidance)})
    writer = None
    n = 0
    d = None
    try:
        for frame in frames:
            t0 = time.perf_counter()
            result = process_frame(det, gd, frame.image, frame.t_capture_s, previous=d)
            d, out = result.detection, result.output
            h, w = frame.image.shape[:2]
            record = frame_record(frame, d, out, (time.perf_counter() - t0) * 1e3,
                                  frame.t_capture_s)
            if result.error:
                record["error"] = result.error
            log.write(record)
            if overlay is not None and d is not None:
                if writer is None:
                    writer = cv2.VideoWriter(str(overlay), cv2.VideoWriter_fourcc(*"mp4v"),
                                             rate, (w, h))
                writer.write(annotate(frame.image, d, out, "replay"))
            n += 1
            yield n
    finally:
        log.write({"type": "end", "frames": n, "lane_shifts": gd.lane_shifts})
        log.close()
        if writer is not None:
            writer.release()


@dataclass(frozen=True)
class ReplayFile:
    """The work of one recording of a batch replay: its log beside it
    (``NAME.replay.jsonl``); returns the frames replayed."""

    camera: CameraModel
    detector: DetectorConfig
    guidance: GuidanceConfig
    fps: float | None = None

    def __call__(self, path: Path) -> int:
        counts = replay(path, self.camera, replay_log_path(path), None, self.detector,
                        self.guidance, self.fps)
        return max(counts, default=0)  # the running count: its last is its largest


def replay_log_path(recording: Path) -> Path:
    """Where the log of a replayed recording goes by default: beside it."""
    return recording.with_suffix(".replay.jsonl")
