"""``paddypilot calibrate --from-footage``: the camera's pitch and roll, and the row spacing
(or the camera height), from a recording of the rows (``guidance.selfcal``).

Drive (or carry) the camera down a lane for a few seconds, as it will be mounted, and
give the one length you know: the lens height above the water (``--height``) or the
rows' spacing (``--row-spacing``). The intrinsics come from ``--config``'s ``[camera]``
(a chessboard calibration, or ``hfov_deg``) or ``--hfov``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from paddypilot.companion.desk.replay import recorded_frames
from paddypilot.guidance.camera import CameraModel
from paddypilot.guidance.selfcal import FootageMount, MountEstimate, combine, mount_from_rows
from paddypilot.vision import CropRowDetector, DetectorConfig

#: Frames taken from a recording at most (evenly spread over it).
MAX_FRAMES = 120


@dataclass
class FootageCalibration:
    """What a recording gave: the mount, and how many frames it was read from."""

    recording: Path
    intrinsics: CameraModel
    mount: FootageMount | None = None
    frames_read: int = 0
    frames_used: int = 0

    def section(self, plane_height_m: float = 0.0) -> str:
        """The ``[camera]`` and ``[guidance]`` TOML text ``run`` and ``replay`` read."""
        m, c = self.mount, self.intrinsics
        assert m is not None
        if c.hfov_deg is not None:
            intrinsics = f"hfov_deg = {c.hfov_deg:.3f}"
        else:
            dist = ", ".join(f"{v:.6g}" for v in c.dist_coeffs)
            intrinsics = (f"width_px = {c.width_px}\nheight_px = {c.height_px}\n"
                          f"fx_px = {c.fx_px:.3f}\nfy_px = {c.fy_px:.3f}\n"
                          f"cx_px = {c.cx_px:.3f}\ncy_px = {c.cy_px:.3f}\n"
                          f"dist_coeffs = [{dist}]")
        feature = f"\nfeature_height_m = {plane_height_m:.3f}" if plane_height_m else ""
        return f"""# Written by 'paddypilot calibrate --from-footage' from {m.frames} frames of
# {self.recording} (median over the frames; +- their spread, the hull's motion in it):
#   pitch {m.pitch_deg:.2f} +- {m.pitch_sd_deg:.2f} deg,
#   roll {m.roll_deg:.2f} +- {m.roll_sd_deg:.2f} deg,
#   row spacing {m.row_spacing_m:.3f} m +- {100 * m.spacing_sd_frac:.1f} %,
#   camera height {m.height_m:.3f} m.
# Check the pitch against an inclinometer once: a field that is not flat, or rows
# that curve, bias it.
[camera]
{intrinsics}
height_m = {m.height_m:.3f}
pitch_deg = {m.pitch_deg:.2f}
roll_deg = {m.roll_deg:.2f}

[guidance]
row_spacing_m = {m.row_spacing_m:.3f}{feature}
"""


def calibrate_from_footage(recording: Path, intrinsics: CameraModel, *,
                           height_m: float | None = None, row_spacing_m: float | None = None,
                           plane_height_m: float = 0.0, detector: DetectorConfig | None = None,
                           max_frames: int = MAX_FRAMES, result: FootageCalibration | None = None
                           ) -> Iterator[tuple[int, int]]:
    """Estimate the mount from ``recording``; yields (frames read, frames in it) as it
    goes, and fills ``result`` (``result.mount``) at the end. ``detector`` defaults to
    the paper's settings at the footage's own resolution.

    Raises ValueError for a recording that cannot be read, frames whose aspect the
    intrinsics do not fit (``CameraModel.with_size`` says what to set), or no frame
    with three rows or more."""
    if (height_m is None) == (row_spacing_m is None):
        raise ValueError("give the camera height (--height) or the row spacing "
                         "(--row-spacing), one of them")
    result = result if result is not None else FootageCalibration(recording, intrinsics)
    frames, _, total = recorded_frames(recording, None)
    stride = max(1, total // max_frames) if total > 0 else 1
    # Offline, the rows are found at the footage's own resolution (work_width_px 0),
    # where their spacing and vanishing point are measured most finely.
    det = CropRowDetector(detector or DetectorConfig(work_width_px=0))
    estimates: list[MountEstimate] = []
    camera: CameraModel | None = None
    previous = None
    for k, frame in enumerate(frames):
        result.frames_read = k + 1
        if k % stride:
            continue
        h, w = frame.image.shape[:2]
        if camera is None:
            camera = intrinsics.with_size(w, h)
            result.intrinsics = camera if intrinsics.hfov_deg is not None else intrinsics
        d = det.detect(frame.image, previous)
        previous = d
        if d.vanishing_point is not None:
            e = mount_from_rows(camera, d.rows, d.vanishing_point, plane_height_m)
            if e is not None:
                estimates.append(e)
        yield k + 1, total
    if result.frames_read == 0:
        raise ValueError(f"{recording}: no frames could be read")
    result.frames_used = len(estimates)
    result.mount = combine(estimates, height_m=height_m, row_spacing_m=row_spacing_m,
                           plane_height_m=plane_height_m)


def intrinsics_from_hfov(hfov_deg: float) -> CameraModel:
    """A square-pixel camera of this field of view, for any frame size (the mounting is
    a placeholder: the calibration replaces it)."""
    return CameraModel.from_hfov(640, 480, hfov_deg, height_m=1.0, pitch_deg=45.0)


def intrinsics_from_toml(path: Path) -> CameraModel:
    """The intrinsics of a ``[camera]`` section (``hfov_deg``, or the ``fx_px``... that
    'paddypilot calibrate' writes from a chessboard), whatever its mounting says."""
    import tomllib

    try:
        table = tomllib.loads(Path(path).read_text()).get("camera")
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{path}: {e}") from None
    if not isinstance(table, dict):
        raise ValueError(f"{path}: no [camera] section")
    if "fx_px" in table:
        try:
            w, h = int(table.get("width_px", 640)), int(table.get("height_px", 480))
            fx = float(table["fx_px"])
            return CameraModel(w, h, fx, float(table.get("fy_px", fx)),
                               float(table.get("cx_px", (w - 1) / 2)),
                               float(table.get("cy_px", (h - 1) / 2)), height_m=1.0,
                               pitch_deg=45.0,
                               dist_coeffs=tuple(table.get("dist_coeffs", (0.0,) * 5)))
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path}: [camera] intrinsics: {e}") from None
    if "hfov_deg" in table:
        return intrinsics_from_hfov(float(table["hfov_deg"]))
    raise ValueError(f"{path}: [camera] has neither fx_px (from 'paddypilot calibrate') "
                     "nor hfov_deg")
