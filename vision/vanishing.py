"""Vanishing-point consistency of detected rows (beyond the paper).

Crop rows on a flat field are parallel lines on the ground, so their images meet in one
vanishing point (at infinity when the camera looks straight down). A "row" made of
points that drifted from one row to the next through weeds or misplaced seedlings is
a line through no such point. :func:`consistent_rows` finds the vanishing point most
rows agree on (RANSAC over pairs of rows, weighted by their support) and drops the
rows that miss it by more than ``tolerance_deg``.
"""

from __future__ import annotations

import numpy as np


def _row_geometry(x_top: np.ndarray, x_bottom: np.ndarray, y_mid: np.ndarray,
                  height_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Homogeneous lines (N, 3), unit directions (N, 2) and support midpoints (N, 2)."""
    dy = height_px - 1.0
    p0 = np.column_stack((x_top, np.zeros_like(x_top), np.ones_like(x_top)))
    p1 = np.column_stack((x_bottom, np.full_like(x_bottom, dy), np.ones_like(x_top)))
    lines = np.cross(p0, p1)
    d = np.column_stack((x_bottom - x_top, np.full_like(x_top, dy)))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    mid = np.column_stack((x_top + (x_bottom - x_top) * y_mid / dy, y_mid))
    return lines, d, mid


def angle_to_point_deg(direction: np.ndarray, midpoint: np.ndarray, vp: np.ndarray
                       ) -> np.ndarray:
    """Angle between each row (N) and the ray from its midpoint to each homogeneous point
    ``vp`` ((3,) or (M, 3)), degrees in [0, 90]; shape (N,) or (M, N)."""
    v = np.atleast_2d(vp)[:, None, :]  # (M, 1, 3)
    to_vp = v[..., :2] - v[..., 2:] * midpoint[None]  # (M, N, 2)
    cross = direction[None, :, 0] * to_vp[..., 1] - direction[None, :, 1] * to_vp[..., 0]
    dot = np.abs(direction[None, :, 0] * to_vp[..., 0] + direction[None, :, 1] * to_vp[..., 1])
    ang = np.degrees(np.arctan2(np.abs(cross), dot))
    ang = np.where(np.hypot(to_vp[..., 0], to_vp[..., 1]) > 1e-9, ang, 0.0)
    return ang[0] if np.ndim(vp) == 1 else ang


def consistent_rows(x_top: np.ndarray, x_bottom: np.ndarray, y_mid: np.ndarray,
                    weight: np.ndarray, height_px: int, tolerance_deg: float = 3.0
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """Mask of the rows that share a vanishing point, and that point.

    Parameters
    ----------
    x_top, x_bottom : (N,) ndarray
        Rows as their x at y = 0 and y = H - 1.
    y_mid : (N,) ndarray
        Middle row of each line's support (where its direction is best known).
    weight : (N,) ndarray
        Support of each row (its point count).
    tolerance_deg : float
        Largest angle between a row and the ray from its midpoint to the point.

    Returns
    -------
    keep : (N,) bool ndarray
        All True with fewer than three rows (two lines always meet).
    vp : (3,) ndarray or None
        Homogeneous vanishing point (third coordinate 0 for parallel rows).
    """
    n = len(x_top)
    keep = np.ones(n, bool)
    if n < 2:
        return keep, None
    lines, direction, mid = _row_geometry(np.asarray(x_top, float),
                                          np.asarray(x_bottom, float),
                                          np.asarray(y_mid, float), height_px)
    if n == 2:
        vp = np.cross(lines[0], lines[1])
        return keep, vp / (np.linalg.norm(vp) + 1e-300)
    i, j = np.triu_indices(n, 1)
    vps = np.cross(lines[i], lines[j])
    vps /= np.linalg.norm(vps, axis=1, keepdims=True) + 1e-300
    inliers = angle_to_point_deg(direction, mid, vps) < tolerance_deg  # (pairs, rows)
    best = vps[int(np.argmax(inliers @ np.asarray(weight, float)))]  # first best on ties
    keep = angle_to_point_deg(direction, mid, best) < tolerance_deg
    return keep, best
