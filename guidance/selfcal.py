"""The camera's mounting from the rows it sees (``calibrate --from-footage``).

Crop rows are straight, parallel and equally spaced on flat ground. Their images meet
at a vanishing point (VP) on the horizon, and the camera's pitch and roll are what put
the horizon there; the rows' spacing in the image then gives the spacing on the ground
for a known camera height (or the height for a known spacing). Per frame:

1. **Pitch for a roll.** The VP is the image of the rows' direction, which is
   horizontal: for a trial roll ``rho`` the pitch ``theta`` is the one that makes the
   VP's ray level (``r_v(theta, rho)`` has no downward part), found by bisection.
   That is one equation in two unknowns: every (theta, rho) on that curve projects the
   rows to parallel lines on the ground.
2. **Roll.** With a wrong roll the projected rows are parallel but unevenly spaced
   (one side squeezed, as a tilted plane seen in perspective is): the roll is the one
   whose projected gaps are most nearly whole multiples of one spacing (a missed row
   leaves a gap of two).
3. **Scale.** Projected from a camera one unit above the plane of the rows, the
   spacing ``s_1`` is in units of that height: ``spacing = s_1 * (H - h_f)`` for the
   camera height ``H`` and the rows' feature height ``h_f``, and the other way round.

A recording gives one estimate per frame with enough rows; the hull pitches and rolls
in waves, so the mount is the median over frames and its uncertainty their spread.
Heading does not enter: a boat turned from the rows moves the VP along the horizon.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from paddypilot.guidance.camera import CameraModel
from paddypilot.guidance.track_figures import median_and_spread

#: Rolls tried per frame (deg): the mount's roll plus a hull's heel.
ROLL_RANGE_DEG = 8.0
ROLL_STEP_DEG = 0.1
#: Pitches between which a level VP ray is searched (deg below the horizontal).
PITCH_RANGE_DEG = (0.5, 89.5)


class ImageRow(Protocol):
    """A detected row: x = x_top + slope * y (``vision.RowLine`` is one)."""

    x_top: float
    x_bottom: float
    height_px: int
    y_min_px: float
    y_max_px: float


@dataclass(frozen=True)
class MountEstimate:
    """One frame's pitch and roll (deg) and row spacing per unit of camera height above
    the rows' plane; ``gap_error`` is the RMS relative error of the gaps at that roll."""

    pitch_deg: float
    roll_deg: float
    spacing_per_height: float
    gap_error: float
    rows: int


def level_pitch_deg(camera: CameraModel, vp: np.ndarray, roll_deg: float) -> float | None:
    """The pitch (deg) at which the homogeneous image point ``vp``'s ray is horizontal
    on a camera rolled ``roll_deg``; None when no pitch in ``PITCH_RANGE_DEG`` makes it so
    (a VP below the image's horizon band, or behind the camera)."""
    k_inv = np.linalg.inv(camera.camera_matrix)
    ray_c = k_inv @ np.asarray(vp, float)

    def down(pitch: float) -> float:
        cam = replace(camera, pitch_deg=pitch, roll_deg=roll_deg)
        r = cam.rotation_vehicle_from_camera @ ray_c
        return float(r[2]) if r[0] >= 0 else float(-r[2])  # the forward half of the line

    lo, hi = PITCH_RANGE_DEG
    f_lo, f_hi = down(lo), down(hi)
    if f_lo * f_hi > 0:
        return None
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        f_mid = down(mid)
        if f_mid * f_lo <= 0:
            hi = mid
        else:
            lo, f_lo = mid, f_mid
    return 0.5 * (lo + hi)


def _ground_offsets(camera: CameraModel, rows: Sequence[ImageRow], plane_height_m: float
                    ) -> np.ndarray | None:
    """Lateral offsets (sorted) of the rows projected onto the plane, across their mean
    direction; None when a row does not reach the plane."""
    pts, dirs = [], []
    for r in rows:
        h = r.height_px
        y0 = max(r.y_min_px, camera.horizon_row_px() + 0.05 * h)
        y1 = min(r.y_max_px, h - 1.0)
        if y1 - y0 < 0.1 * h:
            return None
        slope = (r.x_bottom - r.x_top) / max(h - 1, 1)
        uv = np.array([[r.x_top + slope * y0, y0], [r.x_top + slope * y1, y1]])
        xy, ok = camera.pixels_to_ground(uv, plane_height_m)
        if not ok.all():
            return None
        d = xy[0] - xy[1]
        n = float(np.hypot(*d))
        if n < 1e-9:
            return None
        pts.append(xy[1])
        dirs.append(d / n)
    mean = np.mean(dirs, axis=0)
    mean /= np.linalg.norm(mean)
    normal = np.array([-mean[1], mean[0]])
    return np.sort(np.array([p @ normal for p in pts]))


def gap_error(offsets: np.ndarray) -> tuple[float, float]:
    """(spacing, RMS relative error) of sorted offsets taken as a lattice: each gap is a
    whole number of spacings (the smallest gap's multiple), the spacing their
    least-squares fit."""
    gaps = np.diff(offsets)
    if len(gaps) == 0 or np.any(gaps <= 0):
        return math.nan, math.inf
    base = float(np.min(gaps))
    k = np.maximum(np.round(gaps / base), 1.0)
    spacing = float(gaps @ k / (k @ k))
    return spacing, float(np.sqrt(np.mean((gaps / k / spacing - 1.0) ** 2)))


def mount_from_rows(camera: CameraModel, rows: Sequence[ImageRow], vp: np.ndarray,
                    plane_height_m: float = 0.0, min_rows: int = 3) -> MountEstimate | None:
    """Pitch, roll and spacing per unit height from one frame's rows and their VP.

    ``camera`` gives the intrinsics (its mounting is replaced); ``vp`` is the rows'
    homogeneous VP. None with fewer than ``min_rows`` rows (roll needs two gaps) or when
    no roll in +-``ROLL_RANGE_DEG`` levels the VP."""
    if len(rows) < min_rows:
        return None
    unit = replace(camera, height_m=1.0 + plane_height_m, hull_roll_deg=0.0,
                   hull_pitch_deg=0.0, yaw_deg=0.0)
    best: MountEstimate | None = None

    def trial(roll: float) -> None:
        nonlocal best
        pitch = level_pitch_deg(unit, vp, roll)
        if pitch is None:
            return
        offsets = _ground_offsets(replace(unit, pitch_deg=pitch, roll_deg=roll), rows,
                                  plane_height_m)
        if offsets is None:
            return
        spacing, err = gap_error(offsets)
        if best is None or err < best.gap_error:
            best = MountEstimate(pitch, roll, spacing, err, len(rows))

    # Coarse to fine: whole degrees over the range, then tenths about the best.
    for roll in np.arange(-ROLL_RANGE_DEG, ROLL_RANGE_DEG + 1e-9, 1.0):
        trial(float(roll))
    if best is not None:
        centre = best.roll_deg
        for roll in np.arange(centre - 1.0, centre + 1.0 + 1e-9, ROLL_STEP_DEG):
            trial(float(roll))
    return best


@dataclass(frozen=True)
class FootageMount:
    """The mount over a recording: medians and robust spreads
    (``track_figures.median_and_spread``) of the frames' estimates, and the scale that
    follows from the one length given."""

    pitch_deg: float
    pitch_sd_deg: float
    roll_deg: float
    roll_sd_deg: float
    height_m: float
    row_spacing_m: float
    spacing_sd_frac: float
    frames: int


def combine(estimates: Sequence[MountEstimate], *, height_m: float | None = None,
            row_spacing_m: float | None = None, plane_height_m: float = 0.0) -> FootageMount:
    """The mount from per-frame estimates, given the camera's height above the water or
    the rows' spacing (exactly one)."""
    if (height_m is None) == (row_spacing_m is None):
        raise ValueError("give exactly one of the camera height and the row spacing")
    if not estimates:
        raise ValueError("no frame showed three rows or more to estimate the mount from")

    pitch, pitch_sd = median_and_spread([e.pitch_deg for e in estimates])
    roll, roll_sd = median_and_spread([e.roll_deg for e in estimates])
    s1, s1_sd = median_and_spread([e.spacing_per_height for e in estimates])
    if height_m is not None:
        spacing, height = s1 * (height_m - plane_height_m), height_m
    else:
        assert row_spacing_m is not None
        spacing, height = row_spacing_m, plane_height_m + row_spacing_m / s1
    return FootageMount(pitch, pitch_sd, roll, roll_sd, height, spacing, s1_sd / s1,
                        len(estimates))
