"""Accuracy of detected rows against true rows (paper section 4, Eq. 26-31), plus matching.

Lines are given by their x at the top (y = 0) and bottom (y = H - 1) image borders, the
points T and B of the paper's Figure 11.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def line_angle_deg(xt1: float, xb1: float, xt2: float, xb2: float, height_px: int) -> float:
    """theta of Eq. 28, the angle between two lines, degrees in [0, 90].

    Computed from direction vectors: Eq. 28 in slope form breaks for vertical lines."""
    dy = height_px - 1.0
    a1 = np.arctan2(xb1 - xt1, dy)
    a2 = np.arctan2(xb2 - xt2, dy)
    d = abs(np.degrees(a1 - a2)) % 180.0
    return float(min(d, 180.0 - d))


def point_line_distance(px: float, py: float, xt: float, xb: float, height_px: int) -> float:
    """Perpendicular distance of (px, py) from the line through (xt, 0), (xb, H-1)."""
    dy = height_px - 1.0
    dx = xb - xt
    return float(abs(dy * (px - xt) - dx * py) / np.hypot(dx, dy))


def d_bar(xt_det: float, xb_det: float, xt_true: float, xb_true: float,
          height_px: int, top_px: float = 0.0) -> float:
    """d-bar of Eq. 29-31: mean distance of the detected line's T1 and B1 from the true
    line, pixels. ``top_px``: the image row of T1 (the paper's is the top border; for a
    camera that sees the horizon, the top of the ground, above which a row's line is
    an extrapolation into the sky)."""
    d1 = point_line_distance(xt_det + (xb_det - xt_det) * top_px / (height_px - 1.0),
                             top_px, xt_true, xb_true, height_px)
    d2 = point_line_distance(xb_det, height_px - 1.0, xt_true, xb_true, height_px)
    return (d1 + d2) / 2.0


def row_spacing_px(x_top: np.ndarray, x_bottom: np.ndarray, height_px: int) -> float:
    """Typical gap between adjacent true rows over the lower half of the image, px."""
    xt, xb = np.asarray(x_top, float), np.asarray(x_bottom, float)
    if len(xb) < 2:
        return float("nan")
    ys = np.linspace(height_px / 2.0, height_px - 1.0, 5)
    xs = xt[:, None] + (xb - xt)[:, None] * ys[None, :] / (height_px - 1.0)
    xs.sort(axis=0)
    return float(np.median(np.diff(xs, axis=0)))


#: A detection matches a true row when its d-bar is under this share of the frame's row
#: spacing (:func:`row_spacing_px`).
MATCH_TOLERANCE_FRAC = 0.3


@dataclass(frozen=True)
class FrameMatch:
    """Matching of one frame's detections to its true rows."""

    pairs: list[tuple[int, int]]  # (detected index, true index)
    theta_deg: list[float]
    d_bar_px: list[float]
    n_true: int
    tolerance_px: float
    #: The frame's row spacing the tolerance is a share of (px).
    spacing_px: float
    #: The detections counted as false positives (indices into the detections given).
    false_positive_ids: tuple[int, ...]

    @property
    def n_false_positive(self) -> int:
        return len(self.false_positive_ids)


def match_rows(det_xt: np.ndarray, det_xb: np.ndarray, true_xt: np.ndarray,
               true_xb: np.ndarray, height_px: int, width_px: int,
               partial_xt: np.ndarray | None = None, partial_xb: np.ndarray | None = None,
               tolerance_frac: float = MATCH_TOLERANCE_FRAC) -> FrameMatch:
    """Greedy one-to-one matching by d-bar, within ``tolerance_frac`` of the row spacing.

    A detection matching no true row counts as a false positive unless it matches a
    partial row (seen over less than half the image height), which it may find.
    The tolerance is ``tolerance_frac`` times the frame's true row spacing (or of W/5
    with fewer than two true rows)."""
    spacing = row_spacing_px(true_xt, true_xb, height_px)
    spacing = spacing if np.isfinite(spacing) else width_px / 5.0
    tol = tolerance_frac * spacing
    cost = np.array([[d_bar(dt, db, tt, tb, height_px) for tt, tb in zip(true_xt, true_xb,
                                                                          strict=True)]
                     for dt, db in zip(det_xt, det_xb, strict=True)]).reshape(len(det_xt),
                                                                             len(true_xt))
    pairs: list[tuple[int, int]] = []
    used_d, used_t = set(), set()
    for flat in np.argsort(cost, axis=None):
        i, j = divmod(int(flat), len(true_xt))
        if cost[i, j] >= tol:
            break
        if i in used_d or j in used_t:
            continue
        used_d.add(i)
        used_t.add(j)
        pairs.append((i, j))
    fp = []
    for i in range(len(det_xt)):
        if i in used_d:
            continue
        on_partial = partial_xt is not None and any(
            d_bar(det_xt[i], det_xb[i], pt, pb, height_px) < tol
            for pt, pb in zip(partial_xt, partial_xb, strict=True))
        if not on_partial:
            fp.append(i)
    thetas = [line_angle_deg(det_xt[i], det_xb[i], true_xt[j], true_xb[j], height_px)
              for i, j in pairs]
    dbars = [float(cost[i, j]) for i, j in pairs]
    return FrameMatch(pairs, thetas, dbars, len(true_xt), tol, spacing, tuple(fp))
