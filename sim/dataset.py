"""Labelled synthetic datasets: ``paddypilot synth OUTDIR --n 100 --level strong``.

Every frame is a fresh field (row and hill spacing, plant height and layout drawn from
the ranges below) seen from a random pose near a lane centre, so that a set covers the
geometry a detector meets, not one field. Deterministic for a seed.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from paddypilot.guidance.camera import CameraModel
from paddypilot.sim.field import FieldLayout, generate_field
from paddypilot.sim.labels import ImageLine, Label, write_label
from paddypilot.sim.levels import appearance_for
from paddypilot.sim.render import FieldPose, FrameTruth, frame_truth, render_frame

TRUTH_ROW_BGR = (0, 0, 255)
TRUTH_PARTIAL_BGR = (0, 200, 255)
TRUTH_GUIDANCE_BGR = (255, 64, 0)


@dataclass(frozen=True)
class SynthCamera:
    """The synthetic camera: the paper's mounting (1.5 m, 60 deg below horizontal)."""

    hfov_deg: float = 60.0
    height_m: float = 1.5
    pitch_deg: float = 60.0

    def model(self, width_px: int, height_px: int) -> CameraModel:
        return CameraModel.from_hfov(width_px, height_px, self.hfov_deg,
                                     height_m=self.height_m, pitch_deg=self.pitch_deg)


@dataclass(frozen=True)
class PoseRanges:
    """Per-frame randomisation of the set."""

    row_spacing_m: tuple[float, float] = (0.25, 0.33)
    hill_spacing_m: tuple[float, float] = (0.12, 0.20)
    plant_height_m: tuple[float, float] = (0.12, 0.24)
    lateral_offset_frac: float = 0.3  # of the row spacing, either side of a lane centre
    yaw_deg: float = 8.0  # either side of the row direction


def draw_truth(img: np.ndarray, label: Label) -> np.ndarray:
    """A copy of ``img`` with the label's rows (red), partial rows (orange) and guidance
    line (blue) drawn over it."""
    out = img.copy()
    h = img.shape[0]

    def line(ln: ImageLine, colour: tuple[int, int, int], thick: int) -> None:
        y0 = ln.y_top
        p0 = (round(float(ln.x_at(y0)) * 16), round(y0 * 16))
        p1 = (round(float(ln.x_at(h - 1)) * 16), (h - 1) * 16)
        cv2.line(out, p0, p1, colour, thick, cv2.LINE_AA, 4)

    for r in label.rows_partial:
        line(r, TRUTH_PARTIAL_BGR, 1)
    for r in label.rows:
        line(r, TRUTH_ROW_BGR, 2)
    if label.guidance:
        line(label.guidance, TRUTH_GUIDANCE_BGR, 2)
    return out


@dataclass(frozen=True)
class RenderFrame:
    """The work of one frame of a set: ``(index, seed) -> (image, label)``, a pure
    function of its arguments, so that frames can be rendered anywhere, in any order."""

    level: str
    width_px: int
    height_px: int
    camera: SynthCamera
    ranges: PoseRanges

    def __call__(self, job: tuple[int, int]) -> tuple[np.ndarray, Label]:
        i, frame_seed = job
        appearance = appearance_for(self.level)
        cam = self.camera.model(self.width_px, self.height_px)
        rng = np.random.default_rng(frame_seed)
        layout = FieldLayout(
            row_spacing_m=rng.uniform(*self.ranges.row_spacing_m),
            hill_spacing_m=rng.uniform(*self.ranges.hill_spacing_m),
            plant_height_m=rng.uniform(*self.ranges.plant_height_m),
            n_rows=13, row_length_m=6.0, headland_m=1.0, side_margin_m=1.0,
        )
        fld = generate_field(layout, appearance, int(rng.integers(2**31)))
        lane = int(rng.integers(4, layout.n_rows - 5))
        pose = FieldPose(
            x_m=rng.uniform(0.3, 2.5),
            y_m=layout.lane_centre_y_m(lane)
            + rng.uniform(-1, 1) * self.ranges.lateral_offset_frac * layout.row_spacing_m,
            yaw_deg=rng.uniform(-1, 1) * self.ranges.yaw_deg,
        )
        img = render_frame(fld, cam, pose, rng)
        truth = frame_truth(fld, cam, pose)
        label = Label(
            image=f"{i:04d}.jpg", width=self.width_px, height=self.height_px,
            condition=self.level, rows=truth.rows, rows_partial=truth.rows_partial,
            guidance=truth.guidance,
            truth={"heading_err_deg": round(truth.heading_err_deg, 4),
                   "xte_m": None if truth.xte_m is None else round(truth.xte_m, 5),
                   "row_spacing_m": round(layout.row_spacing_m, 4),
                   "hill_spacing_m": round(layout.hill_spacing_m, 4)},
            camera=cam.to_dict(),
        )
        return img, label


def drive_frames(level: str, n: int, seed: int, width_px: int = 640, height_px: int = 480,
                 turn_at: int | None = None, turn_deg: float = 0.0,
                 camera: SynthCamera | None = None, speed_m_s: float = 0.8,
                 fps: float = 10.0, sway_m: float = 0.03, sway_deg: float = 3.0
                 ) -> Iterator[tuple[np.ndarray, FrameTruth]]:
    """``n`` consecutive frames of a camera driven down the middle lane of one field at
    ``speed_m_s`` and ``fps``, swaying +-``sway_m`` and +-``sway_deg``, that turns
    ``turn_deg`` at once at frame ``turn_at``: a sequence, for what depends on the frame
    before (the tracked vanishing point), with each frame's truth."""
    step_m = speed_m_s / fps
    rows_beyond_m = 10.0  # past the last frame's pose: farther than the camera sees
    layout = FieldLayout(row_spacing_m=0.3, hill_spacing_m=0.15, plant_height_m=0.18,
                         n_rows=13, row_length_m=rows_beyond_m + step_m * n, headland_m=1.0,
                         side_margin_m=1.0)
    fld = generate_field(layout, appearance_for(level), seed)
    cam = (camera or SynthCamera()).model(width_px, height_px)
    rng = np.random.default_rng(seed)
    lane = layout.n_rows // 2
    for i in range(n):
        turned = turn_at is not None and i >= turn_at
        pose = FieldPose(x_m=0.5 + step_m * i,
                         y_m=layout.lane_centre_y_m(lane) + sway_m * np.sin(i / 5),
                         yaw_deg=sway_deg * np.sin(i / 6) + (turn_deg if turned else 0.0))
        yield render_frame(fld, cam, pose, rng), frame_truth(fld, cam, pose)


def frame_seeds(n: int, seed: int) -> list[tuple[int, int]]:
    """``(index, seed)`` of each frame of a set of ``n`` for ``seed``."""
    master = np.random.default_rng(seed)
    return [(i, int(master.integers(2**63))) for i in range(n)]


#: ``mapper(fn, jobs)``: ``fn`` of every job, in order (``map``, or a parallel one).
Mapper = Callable[[Callable[[tuple[int, int]], tuple[np.ndarray, Label]],
                   list[tuple[int, int]]], Iterable[tuple[np.ndarray, Label]]]


def synth_frames(n: int, level: str, seed: int, width_px: int = 640, height_px: int = 480,
                 camera: SynthCamera | None = None, ranges: PoseRanges | None = None,
                 mapper: Mapper = map) -> Iterator[tuple[np.ndarray, Label]]:
    """Yield ``n`` rendered frames (BGR, before JPEG) with their labels; ``mapper``
    renders them (in parallel, say) and must keep their order."""
    task = RenderFrame(level, width_px, height_px, camera or SynthCamera(),
                       ranges or PoseRanges())
    yield from mapper(task, frame_seeds(n, seed))


def write_dataset(outdir: str | Path, frames: Iterator[tuple[np.ndarray, Label]],
                  jpeg_quality: int, overlay: str | Path | None = None,
                  meta: dict[str, object] | None = None) -> Iterator[Path]:
    """Write frames as JPEG + label JSON (and, into the folder ``overlay``, each with its
    truth drawn), then ``index.json``.

    Yields each image path as it is written, so a caller can show progress."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    overlay_dir = Path(overlay) if overlay is not None else None
    if overlay_dir is not None:
        overlay_dir.mkdir(parents=True, exist_ok=True)
    names = []
    for img, label in frames:
        path = out / label.image
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise OSError(f"JPEG encoding failed for {path}")
        path.write_bytes(buf.tobytes())
        write_label(path.with_suffix(".json"), label)
        if overlay_dir is not None:
            decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            cv2.imwrite(str(overlay_dir / (path.stem + ".png")), draw_truth(decoded, label))
        names.append(label.image)
        yield path
    index = {"format": "paddypilot-labels-v1", "images": names, **(meta or {})}
    (out / "index.json").write_text(json.dumps(index, indent=1, default=str))


def synth_dataset(outdir: str | Path, n: int, level: str, seed: int, width_px: int = 640,
                  height_px: int = 480, overlay: str | Path | None = None,
                  camera: SynthCamera | None = None, mapper: Mapper = map) -> Iterator[Path]:
    """Render and write a labelled set; yields each image path as it is written."""
    camera = camera or SynthCamera()
    meta = {"level": level, "seed": seed, "n": n, "size": [width_px, height_px],
            "camera": asdict(camera), "generator": "paddypilot synth"}
    frames = synth_frames(n, level, seed, width_px, height_px, camera, mapper=mapper)
    yield from write_dataset(outdir, frames, appearance_for(level).jpeg_quality, overlay, meta)
