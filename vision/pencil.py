"""Rows as a pencil of lines through one vanishing point (beyond the paper).

Crop rows on a flat field are parallel on the ground, so their images are a *pencil*:
lines through one vanishing point (VP). The paper's vertical clustering (section 2.3)
chains feature points strip by strip, which needs a point in nearly every strip. Sparse
rows (young plants a metre apart, missing hills) and the far field, where rows crowd
together toward the VP, break those chains. Here the whole frame's points vote at once:

1. ``vision.pencil_search.find_vanishing_point`` finds the VP the points bunch under
   (about the prior the green's orientation gives, ``vision.orientation``), in the
   coordinates ``(d, t)`` of :class:`Pencil`: ``d = 1 / (y_ref - y_vp)`` the inverse
   distance of the VP above the reference row, ``t = (x_vp - x_ref) * d`` the tangent of
   its direction.
2. :func:`pencil_clusters` histograms the projections at the found VP; rows are its
   peaks. The row spacing along the reference row, ``S``, is the histogram's
   autocorrelation peak; peaks closer than ``min_separation_frac * S`` to a stronger
   one are the same row; a point belongs to a row within ``window_frac * S`` of it; a
   row needs points from ``min_points`` strips.

The row lines are then fitted by least squares to their member points, as in the
paper (``vision.rows.fit_row``), not forced through the VP, so a VP a little off does
not tilt every row.

On a flat field the local row spacing is proportional to the distance below the VP,
``s(y) = S * (y - y_vp) / (y_ref - y_vp)``: the projection onto the reference row
maps every row's plants, near and far, onto the same width, which is what lets one
histogram bin size serve the whole frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from paddypilot.vision.clustering import RowCluster, SpacingModel, StripClusters
from paddypilot.vision.rows import RowLine


@dataclass(frozen=True)
class Pencil:
    """A vanishing point found from feature points, in the search's coordinates.

    ``y_ref`` / ``x_ref``: the reference point (the median point row, image centre);
    ``d``: inverse distance of the VP above ``y_ref``, 1/px (0 = at infinity);
    ``t``: tangent of the VP direction from the reference point (dx per px up);
    ``tracked``: found near a given VP, not by the full search."""

    x_ref: float
    y_ref: float
    d: float
    t: float
    tracked: bool = False

    @property
    def homogeneous(self) -> np.ndarray:
        """The VP as a homogeneous image point (3,), third coordinate 0 at infinity."""
        # (x_vp, y_vp, 1) * d = (x_ref * d + t, y_ref * d - 1, d)
        return np.array([self.x_ref * self.d + self.t, self.y_ref * self.d - 1.0, self.d])

    def magnification(self, y: np.ndarray) -> np.ndarray:
        """Factor from a horizontal distance at row ``y`` to its projection on y_ref."""
        return 1.0 / (1.0 + self.d * (np.asarray(y, float) - self.y_ref))

    def project(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """x where the ray from the VP through (x, y) crosses the reference row."""
        return project(x, y, self.x_ref, self.y_ref, self.d, self.t)

    def forward_visible(self, width_px: int) -> bool:
        """Whether a forward camera can see this VP (:func:`max_vp_tan`).

        Not capped at the search grid's +-1: the fit may leave the grid for
        a VP close above the reference row, where a low camera (pitch 5 deg, the
        horizon in view) sees its rows fan out well past 45 deg, their VP in the image
        (a real 1280x720 rover recording: |t| = 1.3 for a VP 50 px above it, the rows
        of 13 % of its frames refused)."""
        return abs(self.t) <= float(max_vp_tan(np.float64(self.d), width_px, math.inf))

    def spacing_model(self, spacing_ref_px: float, floor_px: float) -> SpacingModel:
        """s(y) for a row spacing ``spacing_ref_px`` on the reference row."""
        return SpacingModel(spacing_ref_px * (1.0 - self.d * self.y_ref),
                            spacing_ref_px * self.d, floor_px)


def project(x: np.ndarray, y: np.ndarray, x_ref: float, y_ref: float, d: np.ndarray,
            t: np.ndarray) -> np.ndarray:
    """Projection of points (x, y) along rays from VP candidates (d, t) to row y_ref.

    ``x_proj = x_ref + (x - x_ref + t * (y - y_ref)) / (1 + d * (y - y_ref))``; ``d``
    and ``t`` broadcast against ``x`` and ``y`` (e.g. (M, 1) against (N,))."""
    dy = y - y_ref
    return x_ref + (x - x_ref + t * dy) / (1.0 + d * dy)


#: The most a forward camera's axis is taken to turn from the rows it follows, deg, and
#: its longest focal length, in image widths (a 37 deg lens); see :func:`max_vp_tan`.
MAX_VIEW_HEADING_DEG = 35.0
MAX_FOCAL_WIDTHS = 1.5


def max_vp_tan(d: np.ndarray, width_px: int, max_tan: float = 1.0) -> np.ndarray:
    """Largest ``|t|`` of a VP at inverse distance ``d`` that a forward camera sees.

    A camera at pitch theta, turned psi from the rows, sees their VP on the horizon at
    ``y_vp = c_y - f tan(theta)``, ``x_vp - c_x = f tan(psi) / cos(theta)``; with the
    reference row near the image centre, ``1 / d = f tan(theta)`` and so
    ``|t| = tan(psi) sqrt(1 + (f d)^2)``. Bounded by ``MAX_VIEW_HEADING_DEG`` and, for
    the focal length, by ``MAX_FOCAL_WIDTHS``: rows that are parallel in the image
    (``d = 0``, a camera looking straight down) lie within 35 deg of its vertical, and
    can never come out as parallel lines at 45 deg through a tree line."""
    f = MAX_FOCAL_WIDTHS * width_px
    bound = math.tan(math.radians(MAX_VIEW_HEADING_DEG)) * np.sqrt(1.0 + (f * d) ** 2)
    return np.minimum(bound, max_tan)


def search_axis(start: float, stop: float, num: int, dtype: type = np.float64) -> np.ndarray:
    """``np.linspace(start, stop, num, dtype=dtype)``, the same values, for the VP searches'
    small grids: linspace's own checks cost more than the grid (a tenth of a search)."""
    if num < 2:
        return np.full(num, start, dtype)
    y = np.arange(num, dtype=np.float64)
    y *= (stop - start) / (num - 1)
    y += start
    y[-1] = stop
    return y.astype(dtype, copy=False)


def lattice_spacing(hist: np.ndarray, bin_px: float, min_px: float, max_px: float,
                    harmonic_frac: float = 0.6) -> float:
    """Row spacing along the reference row, pixels: the lag of the histogram's highest
    autocorrelation peak between ``min_px`` and ``max_px``, or of a peak at a half or a
    third of that lag holding ``harmonic_frac`` of its height.

    A lattice of rows correlates at every multiple of its spacing, and a slightly
    smeared histogram can correlate more at twice the spacing than at once; the
    fundamental is the smallest lag that still correlates strongly. Without any peak
    (an aperiodic scatter, whose autocorrelation only falls) the plain maximum."""
    h = hist - hist.mean()
    n_fft = 1 << int(2 * len(h) - 1).bit_length()
    f = np.fft.rfft(h, n_fft)
    ac = np.fft.irfft(f * np.conj(f), n_fft)[: len(h)]  # Wiener-Khinchin, no wrap-around
    lo = max(1, int(min_px / bin_px))
    hi = min(len(ac) - 1, max(lo + 1, int(max_px / bin_px)))
    lags = np.arange(lo, hi)
    peaks = lags[(ac[lags] > ac[lags - 1]) & (ac[lags] >= ac[lags + 1])]
    if len(peaks) == 0:
        return (lo + int(np.argmax(ac[lo:hi]))) * bin_px
    best = int(peaks[np.argmax(ac[peaks])])
    for k in (3, 2):
        near = peaks[np.abs(peaks - best / k) <= max(1.0, 0.05 * best / k)]
        if len(near) and ac[near].max() >= harmonic_frac * ac[best]:
            return float(near[np.argmax(ac[near])]) * bin_px
    return float(best) * bin_px


def pencil_clusters(clusters: StripClusters, pencil: Pencil, width_px: int,
                    min_points: int = 5, window_frac: float = 0.2,
                    min_separation_frac: float = 0.6, max_magnification: float = 4.0,
                    bin_frac: float = 1 / 256, spacing_range_frac: tuple[float, float]
                    = (1 / 24, 2 / 3), mass: CropMass | None = None,
                    finer_than_px: float | None = None) -> tuple[list[RowCluster], float]:
    """Rows of a pencil: peaks of the projections' histogram (step 2 of the module doc).

    Parameters
    ----------
    clusters : StripClusters
        Horizontal clusters (one point per plant and strip).
    pencil : Pencil
        From :func:`find_vanishing_point`.
    min_points : int
        A row needs points in at least this many strips (the paper asks 6 points of a
        vertical chain; see ``DetectorConfig.pencil_min_strips``).
    window_frac, min_separation_frac : float
        Membership window and least peak separation, fractions of the spacing S.
    max_magnification : float
        Points closer to the VP than this magnification are left out: there the rows
        crowd together and a pixel of error is many pixels on the reference row.
    bin_frac : float
        Histogram bin, fraction of the width.
    spacing_range_frac : (float, float)
        Range of S searched, fractions of the width (from 1/24: a forward camera that
        sees the horizon has ten rows and more across the image).
    mass : CropMass, optional
        The crop mask's pixels. When given, the histogram is of them, projected alike
        (:func:`mass_projection`), and the points only join the rows it shows: a large
        plant's leaves give feature points on both sides of its row, whose histogram
        has two peaks a row apart and a lattice of half the spacing, while its green
        mass has one broad peak on the row (the lattice spacing on the real sets comes
        out within 15 % of the truth in 90 % of the frames against 66 % from the
        points).

    finer_than_px : float, optional
        Only a lattice finer than this is wanted: with a spacing above it, no rows are
        grouped (an empty list and the spacing).

    Returns
    -------
    rows : list of RowCluster
        Member points of each row, strongest peak first.
    spacing_ref_px : float
        S, the row spacing along the reference row.
    """
    x, y, strip = clusters.x, clusters.y, clusters.strip
    near = (1.0 + pencil.d * (y - pencil.y_ref)) > 1.0 / max_magnification
    x, y, strip = x[near], y[near], strip[near]
    xp = pencil.project(x, y)
    bin_px = bin_frac * width_px
    lo = -1.0 * width_px
    n_bins = int(3.0 / bin_frac)
    if mass is not None:
        hist = mass_projection(mass, pencil, lo, bin_px, n_bins, max_magnification)
    else:
        b = np.clip(np.floor((xp - lo) / bin_px).astype(np.int64), 0, n_bins - 1)
        hist = np.bincount(b, minlength=n_bins).astype(float)
    spacing = lattice_spacing(hist, bin_px, spacing_range_frac[0] * width_px,
                              spacing_range_frac[1] * width_px)
    if finer_than_px is not None and spacing > finer_than_px:
        return [], spacing
    sigma_bins = max(window_frac * spacing / bin_px / 2.0, 1.0)
    half = int(3 * sigma_bins)
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_bins) ** 2)
    density = np.convolve(hist, kernel, mode="same")
    peaks = np.flatnonzero((density[1:-1] > density[:-2]) & (density[1:-1] >= density[2:])) + 1
    peaks = peaks[np.argsort(-density[peaks], kind="stable")]
    rows: list[RowCluster] = []
    centres: list[float] = []
    for c in (lo + (peaks + 0.5) * bin_px).tolist():
        if any(abs(c - o) < min_separation_frac * spacing for o in centres):
            continue
        member = np.abs(xp - c) < window_frac * spacing
        if len(np.unique(strip[member])) < min_points:
            continue
        centres.append(c)
        rows.append(RowCluster(x[member], y[member]))
    return rows, spacing


@dataclass(frozen=True)
class CropMass:
    """The crop mask as sampled pixels (every ``step``-th across and down: plants are
    many pixels wide), for :func:`mass_projection`; ``x``, ``y`` (N,) float32 pixels."""

    x: np.ndarray
    y: np.ndarray

    @classmethod
    def of(cls, mask: np.ndarray, step: int) -> CropMass:
        # OpenCV's scan of a contiguous copy: a quarter of np.nonzero's time on the
        # strided view, the same pixels in the same (row-major) order.
        found = cv2.findNonZero(np.ascontiguousarray(mask[::step, ::step]))
        if found is None:
            return cls(np.zeros(0, np.float32), np.zeros(0, np.float32))
        xy = found.reshape(-1, 2).astype(np.float32) * np.float32(step)
        return cls(np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]))


def mass_projection(mass: CropMass, pencil: Pencil, lo: float, bin_px: float, n_bins: int,
                    max_magnification: float) -> np.ndarray:
    """Histogram (n_bins,) of the crop's pixels projected through the pencil's VP onto
    its reference row, from ``lo`` in bins of ``bin_px``: the paper's vertical
    projection of the strips, taken along the pencil's rays. Pixels above the VP or
    within its ``max_magnification`` band are left out, as the points are."""
    den = 1.0 + pencil.d * (mass.y - pencil.y_ref)
    ok = den > 1.0 / max_magnification
    c = pencil.project(mass.x[ok], mass.y[ok])
    b = np.clip(((c - lo) / bin_px).astype(np.int64), 0, n_bins - 1)
    return np.bincount(b, minlength=n_bins).astype(float)


#: The least image scale (relative to the reference row's) a point's weight in
#: :func:`fit_pencil` is computed at. The rows' points come from :func:`pencil_clusters`,
#: which leaves out those magnified more than 4x (scale below 0.25); this only keeps
#: the weight finite for a point at or above the VP.
MIN_WEIGHT_SCALE = 0.05


def _line_params(x: np.ndarray, dy: np.ndarray, row: np.ndarray, n: int, x_ref: float,
                 d: float, scale: float | np.ndarray = 1.0
                 ) -> tuple[float, np.ndarray, float] | None:
    """Best ``t`` and ``c_r`` for a fixed ``d``, and the sum of squared residuals: the
    model is linear in them.

    ``x = c_r * g - dy * (d * x_ref + t)`` with ``g = scale + d * dy``; eliminating each
    ``c_r`` (its own normal equation) leaves one equation in ``t``. None when the
    points fix no direction (all on the reference row). ``scale`` is each point's
    ``sqrt(weight)``, by which its ``x`` and ``dy`` were multiplied (1: unweighted)."""
    g = scale + d * dy
    w = np.maximum(np.bincount(row, g * g, n), 1e-12)  # sum of g^2 per row
    # c_r = (sum g (x + dy (d x_ref + t))) / w: write it as c0 + t c1
    c0 = np.bincount(row, g * (x + dy * d * x_ref), n) / w
    c1 = np.bincount(row, g * dy, n) / w
    # residual x - c_r g + dy (d x_ref + t) = e0 + t e1
    e0 = x - c0[row] * g + dy * d * x_ref
    e1 = dy - c1[row] * g
    den = float(e1 @ e1)
    if den <= 1e-12 * max(float(dy @ dy), 1e-12):
        return None
    t = -float(e0 @ e1) / den
    e0 += t * e1
    return t, c0 + t * c1, float(e0 @ e0)


def _solve_pencil(x: np.ndarray, dy: np.ndarray, row: np.ndarray, n: int, x_ref: float,
                  d: float, t: float, iterations: int, scale: float | np.ndarray = 1.0
                  ) -> tuple[float, float, np.ndarray]:
    """The least squares of :func:`fit_pencil` on flat point arrays, by Gauss-Newton;
    points weighted by ``scale**2`` come with their ``x`` and ``dy`` multiplied by
    ``scale`` (:func:`_line_params`).

    Unknowns ``c_1..c_R, d, t``; the residual of point i of row r is
    ``x_i - c_r g_i + dy_i (d x_ref + t)``. Its Jacobian is ``g_i`` in ``c_r``,
    ``dy_i (c_r - x_ref)`` in ``d`` and ``dy_i`` in ``t``; the normal equations
    are diagonal in the ``c_r``, so they are eliminated (Schur complement) and each
    step in ``d`` is a scalar division. The ``c_r`` and ``t`` are then re-solved
    exactly for the new ``d`` (:func:`_line_params`). ``d`` stays >= 0 (the VP above
    the reference row). With one row only ``c_r`` and ``t`` are determined and
    ``d`` keeps its starting value."""
    best = _line_params(x, dy, row, n, x_ref, d, scale)
    if best is None:
        s = np.broadcast_to(scale, x.shape)  # the rows' (weighted) mean x
        return float(d), float(t), np.bincount(row, x * s, n) / np.maximum(
            np.bincount(row, s * s, n), 1e-12)
    t, c, current = best
    if n == 1:
        return float(d), float(t), c
    for _ in range(iterations):
        g = scale + d * dy
        r = x - c[row] * g + dy * (d * x_ref + t)
        jd = dy * (c[row] - x_ref)  # derivative of the model in d (in t it is -dy)
        # The c_r and t are optimal for this d, so r is orthogonal to their directions
        # and the step is jd.r over the part of jd outside them: the Schur complement
        # of the normal equations, whose c-block is diagonal (w).
        w = np.maximum(np.bincount(row, g * g, n), 1e-12)
        bd, bt = np.bincount(row, g * jd, n), np.bincount(row, g * dy, n)
        s_dd = float(jd @ jd) - float(bd @ (bd / w))
        s_dt = float(jd @ dy) - float(bd @ (bt / w))
        s_tt = float(dy @ dy) - float(bt @ (bt / w))
        det = s_dd * s_tt - s_dt * s_dt
        if det <= 1e-12 * max(s_dd * s_tt, 1e-300):
            break  # the rows are one line: the VP is not determined
        step_d = float(jd @ r) * s_tt / det
        for _halving in range(8):  # a step that does not lower the cost is halved
            d_new = max(d + step_d, 0.0)
            fit = _line_params(x, dy, row, n, x_ref, d_new, scale)
            if fit is not None and fit[2] <= current:
                break
            step_d *= 0.5
        else:
            break
        d_old, d = d, d_new
        t, c, current = fit
        if abs(d - d_old) * float(np.abs(dy).max()) * float(np.abs(c - x_ref).max()) < 1e-3:
            break  # converged: the change moves no point by a thousandth of a pixel
    return float(d), float(t), c


def fit_pencil(rows: list[RowCluster], pencil: Pencil, spacing_ref_px: float | None = None,
               outlier_frac: float = 0.15, iterations: int = 8, weight_power: float = 0.0
               ) -> tuple[Pencil, np.ndarray, list[RowCluster]]:
    """Least-squares pencil: one VP and one line through it per row, fitted jointly.

    Row r is ``x = c_r + (y - y_ref) * (d * (c_r - x_ref) - t)``, the line through the
    VP ``(d, t)`` that crosses the reference row at ``c_r``. The horizontal residuals
    of all rows' points are minimised (the paper's least squares of x on y, for all
    rows at once) by Gauss-Newton steps in the VP's ``d``, with ``t`` and the
    ``c_r``, in which the model is linear, solved exactly at each ``d``
    (``_solve_pencil``); ``iterations`` bounds the steps, 3 or 4 are typical. Sparse
    rows borrow their direction from the whole pencil instead of from their own few
    points. With a single row only ``c_r`` and ``t`` are determined; ``d`` keeps its
    starting value.

    With ``weight_power`` p > 0 each point's squared residual is weighted by
    ``g^-p``, ``g = 1 + d (y - y_ref)`` the image's scale at its row relative to the
    reference row's (at the starting VP): a plant spans more pixels nearer the camera,
    so its points scatter further about its row's line there (p = 2 is the inverse
    variance of a scatter proportional to g; the strips' quantisation adds a part that
    does not grow with it). 0 is the paper's unweighted least squares.

    With ``spacing_ref_px`` (the row spacing on the reference row), the pencil is
    fitted once more without the points farther from their line than
    ``outlier_frac`` of the local row spacing (a weed inside the membership window
    pulls a least-squares line), keeping at least half of each row's points.

    Returns
    -------
    pencil : Pencil
        The refined vanishing point.
    crossings : (R,) ndarray
        ``c_r`` of each row, in the order given.
    rows : list of RowCluster
        The points each row's final fit used.
    """
    x_ref, y_ref = pencil.x_ref, pencil.y_ref
    sizes = np.array([len(r.x) for r in rows])
    x = np.concatenate([r.x for r in rows])
    y = np.concatenate([r.y for r in rows])
    row = np.repeat(np.arange(len(rows)), sizes)
    n = len(rows)
    dy = y - y_ref
    # Weights g^-p as a rescaling of each point's equation by sqrt(weight): the
    # unweighted fit is the scale 1.
    scale: float | np.ndarray = 1.0 if weight_power == 0 else \
        np.maximum(1.0 + pencil.d * dy, MIN_WEIGHT_SCALE) ** (-0.5 * weight_power)
    d, t, c = _solve_pencil(x * scale, dy * scale, row, n, x_ref, pencil.d, pencil.t,
                            iterations, scale)
    if spacing_ref_px is not None:
        resid = np.abs(x - c[row] - dy * (d * (c[row] - x_ref) - t))
        keep = resid <= outlier_frac * spacing_ref_px * (1.0 + d * dy)
        keep |= (2 * np.bincount(row, keep, n) < sizes)[row]  # too few left: keep all
        if not keep.all():
            x, y, row, dy = x[keep], y[keep], row[keep], dy[keep]
            if not isinstance(scale, float):
                scale = scale[keep]
            d, t, c = _solve_pencil(x * scale, dy * scale, row, n, x_ref, d, t, iterations,
                                    scale)
    split = np.cumsum(np.bincount(row, minlength=n))[:-1]
    kept = [RowCluster(xs, ys) for xs, ys in zip(np.split(x, split), np.split(y, split),
                                                  strict=True)]
    return Pencil(x_ref, y_ref, d, t), c, kept


def pencil_row_lines(pencil: Pencil, crossings: np.ndarray, rows: list[RowCluster],
                     height_px: int) -> list[RowLine]:
    """RowLines (in the given order) of a fitted pencil, with each row's support."""
    out = []
    for c, cl in zip(crossings.tolist(), rows, strict=True):
        slope = pencil.d * (c - pencil.x_ref) - pencil.t  # dx/dy of the row
        x_top = c - pencil.y_ref * slope
        y, x = cl.y, cl.x
        resid = x - (x_top + slope * y)
        out.append(RowLine(x_top=x_top, x_bottom=x_top + slope * (height_px - 1),
                           height_px=height_px, points=len(x),
                           residual_px=float(np.sqrt(np.mean(resid**2))),
                           y_min_px=float(y.min()), y_max_px=float(y.max())))
    return out
