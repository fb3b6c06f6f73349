"""``paddypilot calibrate``: camera intrinsics from chessboard photos, as a [camera] section.

Take 10-20 photos of a printed chessboard with the camera that will steer (same
resolution, same focus), the board flat, seen from different angles and filling
different parts of the frame. The intrinsics and distortion come from OpenCV's
``calibrateCamera``; the mounting cannot come from photos and must be measured on the
vehicle with a tape measure and an inclinometer (phone apps do):

* ``height_m``: optical centre (the lens) above the water line with the vehicle
  loaded as it works;
* ``pitch_deg``: tilt of the camera below the horizontal (the paper uses 60 deg);
* ``forward_offset_m`` / ``lateral_offset_m``: lens position ahead of / right of the
  point the autopilot steers (the boat's centre, or its GPS antenna);
* ``roll_deg`` / ``yaw_deg``: any twist of the mount (ideally 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


@dataclass(frozen=True)
class Calibration:
    width_px: int
    height_px: int
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    rms_px: float
    images_used: int
    images_rejected: list[str]


def board_points(cols: int, rows: int, square_m: float) -> np.ndarray:
    """Inner-corner coordinates of the board in its own plane, (cols*rows, 3)."""
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32)
    return np.column_stack((g * square_m, np.zeros(len(g), np.float32)))


def calibrate(paths: Sequence[Path], cols: int, rows: int, square_m: float) -> Calibration:
    """Find the board in every image and calibrate. Raises ValueError when fewer than
    three images show it, or the images differ in size."""
    obj = board_points(cols, rows, square_m)
    obj_pts, img_pts, rejected = [], [], []
    size: tuple[int, int] | None = None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    for p in paths:
        grey = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            rejected.append(f"{p}: unreadable")
            continue
        if size is None:
            size = (grey.shape[1], grey.shape[0])
        elif size != (grey.shape[1], grey.shape[0]):
            raise ValueError(f"{p}: size {grey.shape[1]}x{grey.shape[0]} differs from the "
                             f"first image's {size[0]}x{size[1]}; calibrate one resolution")
        found, corners = cv2.findChessboardCorners(grey, (cols, rows))
        if not found:
            rejected.append(f"{p}: no {cols}x{rows} board found")
            continue
        corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), criteria)
        obj_pts.append(obj)
        img_pts.append(corners)
    if len(obj_pts) < 3 or size is None:
        raise ValueError(f"the board was found in {len(obj_pts)} image(s); at least 3 are "
                         f"needed ({'; '.join(rejected) or 'no images'})")
    rms, k, d, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    return Calibration(size[0], size[1], k, d.ravel()[:5], float(rms), len(obj_pts), rejected)


def camera_section(c: Calibration) -> str:
    """The [camera] TOML text: intrinsics filled in, mounting left for the user."""
    k, d = c.camera_matrix, c.dist_coeffs
    dist = ", ".join(f"{v:.6g}" for v in d)
    return f"""# Written by 'paddypilot calibrate' from {c.images_used} images
# (RMS reprojection error {c.rms_px:.3f} px; above ~1 px, retake the photos).
[camera]
width_px = {c.width_px}
height_px = {c.height_px}
fx_px = {k[0, 0]:.3f}
fy_px = {k[1, 1]:.3f}
cx_px = {k[0, 2]:.3f}
cy_px = {k[1, 2]:.3f}
dist_coeffs = [{dist}]
# Measure these on the vehicle and uncomment them: they are required.
# height_m = 1.5         # lens above the water line, metres
# pitch_deg = 60.0       # camera tilt below the horizontal, degrees
# forward_offset_m = 0.0 # lens ahead of the steering point, metres
# lateral_offset_m = 0.0 # lens right of the steering point, metres
# roll_deg = 0.0
# yaw_deg = 0.0
"""
