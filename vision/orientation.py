"""The rows' vanishing point from the local orientation of the green (beyond the paper).

The pencil search (``vision.pencil``) scores a vanishing point (VP) by how tightly the
feature points' projections bunch. On real fields that objective has false maxima: the
far field, where rows crowd together, bunches under a VP far above the image just as
well as under the true one, and large plants scatter their points across half a row
spacing. The rows' *direction*, though, is visible everywhere at a coarse scale: a row of
plants, sparse or closed, is a green stripe, and the soil between rows a dark one.

So the grey-level index (ExG) is averaged over cells of about ``W / 64``; its structure
tensor ``J = G_sigma * (grad g)(grad g)^T`` gives every cell an orientation. A VP ``v``
agrees with a cell ``p`` when the line from ``p`` to ``v`` runs along the stripes, i.e.
when the gradient energy across that line, ``n^T J n`` with ``n`` the line's normal, is
large. With the anisotropic part of ``J`` written ``A = (J_xx - J_yy) / 2``, ``B = J_xy``
and ``phi`` the angle of ``v - p``, ::

    n^T J n = trace(J) / 2 - (A cos 2 phi + B sin 2 phi)

and the isotropic part is the same for every VP. Each cell's ``(A, B)`` is scaled to
unit length, so a cell votes with its orientation, not its contrast (stones, shadows and
a few strong leaf edges would outvote a field of faint rows otherwise). The score of a
VP is ``-sum(A cos 2 phi + B sin 2 phi)`` over the cells below it; cells above a
candidate VP (sky, trees, the far headland) do not vote for it.

The objective is smooth, so a coarse grid and a few refinements find its maximum; the
pencil search then refines that VP on the feature points (``find_vanishing_point``'s
``prior``), where the bunching objective is precise.

References: the texture-orientation vanishing point of roads (C. Rasmussen, "Grouping
dominant orientations for ill-structured road following", CVPR 2004; H. Kong,
J.-Y. Audibert, J. Ponce, "Vanishing point detection for road detection", CVPR 2009).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from paddypilot.vision.pencil import max_vp_tan, search_axis
from paddypilot.vision.rows import scaled_px

#: Parameters of the search grid (coarse d x t, then 7 x 7 refinements at half the step).
COARSE_GRID = (6, 13)
REFINEMENTS = 3


@dataclass(frozen=True)
class OrientationField:
    """Cell centres (N,) in image pixels and the unit anisotropic parts (A, B) (N,) of
    their structure tensors (0 where a cell has no orientation at all)."""

    x: np.ndarray
    y: np.ndarray
    a: np.ndarray
    b: np.ndarray

    def below(self, line_px: tuple[float, float], width_px: int, margin_px: float
              ) -> OrientationField:
        """The cells more than ``margin_px`` below the image line through (0, y_left)
        and (W - 1, y_right)."""
        y_l, y_r = line_px
        keep = self.y > y_l + (y_r - y_l) * self.x / max(width_px - 1, 1) + margin_px
        return OrientationField(self.x[keep], self.y[keep], self.a[keep], self.b[keep])


def orientation_field(grey: np.ndarray, cell_px: int, smooth_cells: float = 1.5,
                      pre_blur_cells: float = 1.0, sample_stride_cells: int = 3
                      ) -> OrientationField:
    """Structure-tensor orientation of a grey-level image on a grid of cells.

    Parameters
    ----------
    grey : (H, W) uint8 or float ndarray
        The vegetation index (ExG grey levels).
    cell_px : int
        Cell size, pixels: the image is averaged down by this factor first.
    smooth_cells, pre_blur_cells : float
        Gaussian sigma of the tensor's averaging and of the blur before the gradient,
        in cells.
    sample_stride_cells : int
        The field is returned at every this many cells across and down: the averaged
        tensors of neighbouring cells are nearly the same, and the search's cost grows
        with the cells (3 takes a fourteenth of the time of 1, at the same accuracy on
        the real sets and the synthetic ones).
    """
    cell = max(1, int(cell_px))
    # Whole cells only (the last partial row or column of cells left out): an area
    # resize by a whole factor is OpenCV's fast path, 5x the speed of a fractional one.
    h, w = (n // cell * cell or n for n in grey.shape)
    small = cv2.resize(grey[:h, :w], (max(1, w // cell), max(1, h // cell)),
                       interpolation=cv2.INTER_AREA).astype(np.float32)
    if pre_blur_cells > 0:
        small = cv2.GaussianBlur(small, (0, 0), pre_blur_cells)
    gx = cv2.Sobel(small, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(small, cv2.CV_32F, 0, 1, ksize=3)
    jxx = cv2.GaussianBlur(gx * gx, (0, 0), smooth_cells)
    jxy = cv2.GaussianBlur(gx * gy, (0, 0), smooth_cells)
    jyy = cv2.GaussianBlur(gy * gy, (0, 0), smooth_cells)
    a, b = 0.5 * (jxx - jyy), jxy
    norm = np.sqrt(a * a + b * b)
    scale = np.where(norm > 1e-6, 1.0 / np.maximum(norm, 1e-6), 0.0).astype(np.float32)
    rows, cols = np.mgrid[0:small.shape[0], 0:small.shape[1]].astype(np.float32)
    sx, sy = w / small.shape[1], h / small.shape[0]
    k = max(1, int(sample_stride_cells))
    a, b = a * scale, b * scale
    return OrientationField(scaled_px(cols[::k, ::k], sx).ravel(),
                            scaled_px(rows[::k, ::k], sy).ravel(),
                            a[::k, ::k].ravel(), b[::k, ::k].ravel())


def orientation_scores(field: OrientationField, vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
    """Agreement of the cells with each candidate VP (vx, vy) (K,): ``-sum(A cos 2 phi + B
    sin 2 phi)`` over the cells below the VP (see the module doc)."""
    rx = vx[:, None] - field.x[None, :]
    ry = vy[:, None] - field.y[None, :]
    # In place on the (K, N) temporaries: half the passes of the expression
    # (a (rx^2 - ry^2) + 2 b rx ry) / r^2 written out, with the same roundings.
    num = rx * rx
    ryy = ry * ry
    r2 = num + ryy
    num -= ryy
    num *= field.a
    rx *= ry
    rx *= 2.0 * field.b
    num += rx
    np.maximum(r2, 1e-6, out=r2)
    num /= r2
    num[ry >= 0.0] = 0.0  # only cells below the VP vote (image y grows downward)
    return -num.sum(axis=1)


def vanishing_point_from_orientation(field: OrientationField, width_px: int, height_px: int,
                                     lowest_vp_frac: float = 0.4, max_tan: float = 1.0,
                                     grid: tuple[int, int] = COARSE_GRID,
                                     refinements: int = REFINEMENTS) -> np.ndarray | None:
    """The VP the cells' orientations agree with most, homogeneous (3,).

    Searched in the pencil's coordinates (``vision.pencil``): ``d = 1 / (y_ref - y_vp)``
    from 0 (a VP at infinity) to a VP ``lowest_vp_frac * H`` from the top, and
    ``t = (x_vp - x_ref) d`` within what a forward camera sees (``vision.pencil.max_vp_tan``,
    at most +-``max_tan``), with the reference point at 0.6 of the
    height, in the middle. None when no cell has an orientation.
    """
    if not np.any(field.a) and not np.any(field.b):
        return None
    lowest_vp_frac = min(lowest_vp_frac, 0.55)  # the reference row lies at 0.6 H
    x_ref, y_ref = width_px / 2.0, 0.6 * height_px
    d_max = 1.0 / max(y_ref - lowest_vp_frac * height_px, 1.0)
    d_axis = search_axis(0.0, d_max, grid[0])
    t_axis = search_axis(-max_tan, max_tan, grid[1])
    best_d = best_t = 0.0
    for r in range(refinements + 1):
        dd, tt = np.meshgrid(d_axis, t_axis, indexing="ij")
        dd, tt = dd.ravel(), tt.ravel()
        # A VP at infinity (d = 0) is stood in for by one a thousand heights away.
        d_safe = np.maximum(dd, 1e-3 / height_px)
        seen = np.abs(tt) <= max_vp_tan(dd, width_px, max_tan)  # (t = 0 always is)
        scores = np.full(len(dd), -np.inf)
        scores[seen] = orientation_scores(
            field, (x_ref + tt[seen] / d_safe[seen]).astype(np.float32),
            (y_ref - 1.0 / d_safe[seen]).astype(np.float32))
        k = int(np.argmax(scores))
        best_d, best_t = float(dd[k]), float(tt[k])
        if r < refinements:
            step_d, step_t = d_axis[1] - d_axis[0], t_axis[1] - t_axis[0]
            d_axis = search_axis(max(best_d - 1.5 * step_d, 0.0),
                                 min(best_d + 1.5 * step_d, d_max), 7)
            t_axis = search_axis(best_t - 1.5 * step_t, best_t + 1.5 * step_t, 7)
    # (x_vp, y_vp, 1) * d = (x_ref d + t, y_ref d - 1, d), as Pencil.homogeneous
    return np.array([x_ref * best_d + best_t, y_ref * best_d - 1.0, best_d])
