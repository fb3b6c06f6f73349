"""``paddypilot calibrate --from-footage``: the camera's pitch and roll, and the row spacing
(or the camera height), from a recording of the rows (``guidance.selfcal``).

Drive (or carry) the camera down a lane for a few seconds, as it will be mounted, and
give the one length you know: the lens height above the water (``--height``) or the
rows' spacing (``--row-spacing``). The intrinsics come from ``--config``'s ``[camera]``
(a chessboard calibration, or ``hfov_deg``) or ``--hfov``.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from paddypilot.companion.desk.replay import recorded_frames
from paddypilot.guidance.camera import CameraModel
from paddypilot.guidance.config import GuidanceConfig
from paddypilot.guidance.follower import ROLL_SEARCH_STEP_DEG, Guidance
from paddypilot.guidance.measurement import SPACING_TOLERANCE_SPREADS, spacing_tolerance_for
from paddypilot.guidance.selfcal import FootageMount, MountEstimate, combine, mount_from_rows
from paddypilot.guidance.track_figures import median_and_spread
from paddypilot.vision import CropRowDetector, Detection, DetectorConfig

#: Frames taken from a recording at most (evenly spread over it).
MAX_FRAMES = 120
#: With the height given, a lane the loop measures this much wider or narrower than
#: the spacing written is said in the section (the spacing check's tolerance is 0.2).
LOOP_DISAGREES_FRAC = 0.05


@dataclass
class FootageCalibration:
    """What a recording gave: the mount, and how many frames it was read from."""

    recording: Path
    intrinsics: CameraModel
    mount: FootageMount | None = None
    frames_read: int = 0
    frames_used: int = 0
    #: With the height given: the lane width the loop measures on these frames at the
    #: mount written (m; None when it measured none).
    loop_width_m: float | None = None

    def loop_disagreement(self) -> float | None:
        """How much wider (positive) the loop measures the lane than the spacing
        written, as a fraction, when that is more than ``LOOP_DISAGREES_FRAC``."""
        if self.mount is None or self.loop_width_m is None:
            return None
        frac = self.loop_width_m / self.mount.row_spacing_m - 1.0
        return frac if abs(frac) > LOOP_DISAGREES_FRAC else None

    def spacing_tolerance(self) -> float | None:
        """The spacing check's tolerance for this camera when the spread of the spacing
        measured frame to frame over the footage asks for more than the default
        (``guidance.measurement.spacing_tolerance_for``), else None."""
        if self.mount is None:
            return None
        wanted = spacing_tolerance_for(self.mount.spacing_sd_frac)
        return wanted if wanted > GuidanceConfig().row_spacing_tolerance else None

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
        tol = self.spacing_tolerance()
        tolerance = "" if tol is None else (
            f"\n# The spacing measured frame to frame spreads {100 * m.spacing_sd_frac:.1f} %: "
            f"the spacing check\n# allows {SPACING_TOLERANCE_SPREADS:g} times that.\n"
            f"row_spacing_tolerance = {tol:.3f}")
        roll = "" if m.roll_sd_deg < ROLL_SEARCH_STEP_DEG else (
            f"\n# The roll spreads {m.roll_sd_deg:.1f} deg over these frames: a frame replayed "
            "without the\n# hull's attitude is measured at the roll within that which fits "
            f"its rows best.\nunknown_roll_deg = {m.roll_sd_deg:.1f}")
        off = self.loop_disagreement()
        warning = "" if off is None else (
            f"# The loop measures the lane {100 * abs(off):.0f} % "
            f"{'wider' if off > 0 else 'narrower'} on these frames "
            f"({self.loop_width_m:.3f} m): its spacing\n"
            "# check will doubt them. Plants well above the water do that: give\n"
            "# --feature-height, or measure the rows' spacing once and give --row-spacing.\n")
        return f"""# Written by 'paddypilot calibrate --from-footage' from {m.frames} frames of
# {self.recording} (median over the frames; +- their spread, the hull's motion in it):
#   pitch {m.pitch_deg:.2f} +- {m.pitch_sd_deg:.2f} deg,
#   roll {m.roll_deg:.2f} +- {m.roll_sd_deg:.2f} deg,
#   row spacing {m.row_spacing_m:.3f} m +- {100 * m.spacing_sd_frac:.1f} %,
#   camera height {m.height_m:.3f} m.
# Check the pitch against an inclinometer once: a field that is not flat, or rows
# that curve, bias it.
{warning}[camera]
{intrinsics}
height_m = {m.height_m:.3f}
pitch_deg = {m.pitch_deg:.2f}
roll_deg = {m.roll_deg:.2f}

[guidance]
row_spacing_m = {m.row_spacing_m:.3f}{feature}{tolerance}{roll}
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
    frames, _, total, _ = recorded_frames(recording, None)
    stride = max(1, total // max_frames) if total > 0 else 1
    # Offline, the rows are found at the footage's own resolution (work_width_px 0),
    # where their spacing and vanishing point are measured most finely.
    det = CropRowDetector(detector or DetectorConfig(work_width_px=0))
    estimates: list[MountEstimate] = []
    used: list[Detection] = []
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
        elif (w, h) != (camera.width_px, camera.height_px):
            raise ValueError(f"{frame.name}: {w}x{h}, where the footage began at "
                             f"{camera.width_px}x{camera.height_px}: give frames of one "
                             "camera at one size")
        d = det.detect(frame.image, previous)
        previous = d
        if d.vanishing_point is not None:
            e = mount_from_rows(camera, d.rows, d.vanishing_point, plane_height_m)
            if e is not None:
                estimates.append(e)
                used.append(d)
        yield k + 1, total
    if result.frames_read == 0:
        raise ValueError(f"{recording}: no frames could be read")
    result.frames_used = len(estimates)
    mount = combine(estimates, height_m=height_m, row_spacing_m=row_spacing_m,
                    plane_height_m=plane_height_m)
    assert camera is not None  # (combine refuses a recording without estimates)
    # A known spacing is kept and the height follows what the loop measures; a known
    # height keeps the lattice's spacing, the nearer the field's (the loop's includes
    # the canopy's height above the water unless --feature-height says it).
    if row_spacing_m is None:
        result.mount = mount
        widths = loop_lane_widths_m(mount, camera, used, plane_height_m)
        result.loop_width_m = float(np.median(widths)) if len(widths) else None
    else:
        result.mount = height_for_the_loop(mount, camera, used, plane_height_m)


def loop_lane_widths_m(mount: FootageMount, camera: CameraModel,
                       detections: Sequence[Detection], plane_height_m: float) -> np.ndarray:
    """The lane width the loop measures (``guidance.measurement.measure``, between the
    lane's own two rows near the boat) on each of these frames at ``mount``, m."""
    cam = replace(camera, height_m=mount.height_m, pitch_deg=mount.pitch_deg,
                  roll_deg=mount.roll_deg)
    g = Guidance(cam, GuidanceConfig(row_spacing_m=mount.row_spacing_m,
                                     feature_height_m=plane_height_m))
    return np.array([m.row_spacing_m for d in detections
                     if (m := g.measure_rows(d.lane_rows, d.lane, d.width_px, d.height_px))
                     is not None and m.factors.get("span", 1.0) == 1.0])


def height_for_the_loop(mount: FootageMount, camera: CameraModel,
                        detections: Sequence[Detection], plane_height_m: float
                        ) -> FootageMount:
    """``mount`` with the height at which the loop, on these frames, measures the row
    spacing it gives.

    The mount's scale comes from the lattice of all the rows of a frame; the loop
    measures one lane's width (:func:`loop_lane_widths_m`), and the two differ by
    several percent (the far rows' angles, the canopy's height above the water): on a
    hand-carried maize clip the loop measured 13 % more than the lattice, and its
    spacing check then doubted half the frames of the footage the camera was
    calibrated on. The lane's measured width is proportional to the height above the
    rows' plane."""
    widths = loop_lane_widths_m(mount, camera, detections, plane_height_m)
    if len(widths) == 0:
        return mount
    median, spread = median_and_spread(widths)
    above = (mount.height_m - plane_height_m) * mount.row_spacing_m / median
    return replace(mount, height_m=plane_height_m + above, spacing_sd_frac=spread / median)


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
