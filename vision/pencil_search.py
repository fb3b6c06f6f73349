"""The pencil's vanishing point, searched on the feature points (step 1 of ``vision.pencil``).

Every point is projected along the ray from a candidate VP onto one reference image row,
and the candidate scores how tightly the projections bunch (sum of squares of their
histogram, less what the large-scale density of the points predicts). At the true VP
the points of each row land on one spot; anywhere else they smear. The search runs over
``(d, t)``, where ``d = 1 / (y_ref - y_vp)`` is the inverse distance of the VP above the
reference row (``d = 0``: parallel rows, a camera looking straight down) and
``t = (x_vp - x_ref) * d`` the tangent of its direction: in full on a coarse grid, or
about a VP tracked from the last frame, or about a prior from the green's orientation
(``vision.orientation``), each refined on grids of half the step.
"""

from __future__ import annotations

import functools

import numpy as np

from paddypilot.vision.pencil import Pencil, max_vp_tan, search_axis

_CHUNK_ELEMENTS = 1 << 14  # projections scored at once (see _grid_scores)
#: The window about a prior VP, in coarse-grid steps either side (see find_vanishing_point).
PRIOR_WINDOW = 1.5


@functools.lru_cache(maxsize=8)
def _block_matrix(n_bins: int, block_bins: int) -> np.ndarray:
    """(n_bins, n_bins // block_bins) float32 matrix that sums whole blocks of bins,
    scaled by ``1 / sqrt(block_bins)`` so that the squared block sums come out divided
    by the block size (the background term of :func:`_bunching`). Read-only: one per
    image width, kept."""
    n_blocks = n_bins // block_bins
    m = np.zeros((n_bins, n_blocks), np.float32)
    m[np.arange(n_blocks * block_bins), np.repeat(np.arange(n_blocks), block_bins)] = \
        1.0 / np.sqrt(block_bins)
    m.setflags(write=False)
    return m


def _bunching(bins: np.ndarray, n_bins: int, blocks: np.ndarray) -> np.ndarray:
    """Excess bunching of each candidate's projections, given as bin indices (M, N).

    ``sum(h**2) - sum(H**2) / background_bins``, where h is the [1, 2, 1]-smoothed
    histogram and H the same counts in blocks of ``background_bins`` bins (``blocks``
    is the :func:`_block_matrix` that sums and scales them): the coincidences beyond those the
    frame's large-scale point density predicts. A uniform scatter scores about 0 at
    any VP, so a VP that merely squeezes the points together (a far VP does it to the
    points below the reference row, a near one to those above it) gains nothing; only
    lining points up does. Bin indices run over ``0 .. n_bins + 1``: 0 and
    ``n_bins + 1`` are dump bins for projections outside the histogram, not counted."""
    m = bins.shape[0]
    width = n_bins + 2
    flat = bins + (np.arange(m, dtype=np.intp) * width)[:, None]
    # intp indices: bincount casts anything else first, which costs more than the count.
    hist = np.bincount(flat.ravel(), minlength=m * width).reshape(m, width).astype(np.float32)
    hist[:, 0] = hist[:, -1] = 0.0
    smooth = hist[:, 1:-1] * np.float32(2.0)
    smooth += hist[:, :-2]
    smooth += hist[:, 2:]
    big = smooth @ blocks  # a matrix product sums the blocks faster than a reshape
    return np.einsum("ij,ij->i", smooth, smooth) - np.einsum("ij,ij->i", big, big)


def _grid_scores(x: np.ndarray, dy: np.ndarray, x_ref: float, d_axis: np.ndarray,
                 t_axis: np.ndarray, bin_px: float, lo: float, n_bins: int,
                 blocks: np.ndarray, max_magnification: float) -> np.ndarray:
    """:func:`_bunching` of every VP candidate of the grid ``d_axis`` x ``t_axis``.

    The projection (:func:`project`) in histogram-bin units is
    ``a(d) + t * b(d)`` with ``a = (x_ref - lo) / bin + (x - x_ref) * g``,
    ``b = dy * g`` and ``g = 1 / (bin * (1 + d * dy))``: one multiply-add per
    candidate and point once ``a`` and ``b`` are known per ``d``.

    Returns
    -------
    (len(d_axis), len(t_axis)) ndarray
    """
    nd, nt = len(d_axis), len(t_axis)
    den = np.float32(1.0) + d_axis[:, None] * dy[None, :]
    # Points above a candidate VP, or so close below it that the rows merge there
    # (magnified more than max_magnification), see no row: they go to the dump bin.
    seen = den >= np.float32(1.0 / max_magnification)
    g = np.float32(1.0 / bin_px) / np.where(seen, den, np.float32(1.0))
    a = (x - np.float32(x_ref))[None, :] * g + np.float32((x_ref - lo) / bin_px + 1.0)
    b = dy[None, :] * g
    if not seen.all():  # (about a VP above every point, all of them see it)
        unseen = ~seen
        a[unseen] = -1.0
        b[unseen] = 0.0
    # Chunks of a few d values: the temporaries of one big batch are fresh pages every
    # call, and page faults then cost more than the arithmetic.
    per_chunk = max(1, _CHUNK_ELEMENTS // max(nt * len(x), 1))
    scores = np.empty((nd, nt), np.float32)
    for i in range(0, nd, per_chunk):
        u = a[i:i + per_chunk, None, :] + t_axis[None, :, None] * b[i:i + per_chunk, None, :]
        np.clip(u, 0.0, n_bins + 1, out=u)  # outside the histogram: the dump bins
        scores[i:i + per_chunk] = _bunching(u.astype(np.intp).reshape(-1, len(x)), n_bins,
                                            blocks).reshape(-1, nt)
    return scores


def find_vanishing_point(x: np.ndarray, y: np.ndarray, width_px: int,
                         bin_frac: float = 1 / 64, background_frac: float = 1 / 4,
                         max_tan: float = 1.0,
                         grid: tuple[int, int] = (16, 33), refinements: int = 3,
                         near: np.ndarray | None = None,
                         prior: np.ndarray | None = None,
                         search_full: bool = True, lowest_vp_y_px: float | None = None,
                         max_magnification: float = 4.0) -> Pencil | None:
    """The VP that bunches the points' projections most (step 1 of the module doc).

    Parameters
    ----------
    x, y : (N,) ndarray
        Feature points, pixels (one per plant and strip: horizontal clusters).
    width_px : int
        Image width; the histogram bin is ``bin_frac * width_px``.
    background_frac : float
        Scale of the point density the bunching is measured against, fraction of the
        width (see ``_bunching``); well above a row's width, about a row spacing or two.
    max_tan : float
        Largest |t| searched (1 = VP direction up to 45 deg from vertical).
    grid : (int, int)
        Candidates in d and t of the coarse search.
    refinements : int
        Times the grid is shrunk to 7 x 7 candidates at half the step around the best.
    near : (3,) ndarray, optional
        A homogeneous VP to search near (the last frame's, :attr:`Pencil.homogeneous`):
        the first refinement's 7 x 7 grid, centred on it, replaces the coarse grid, a
        quarter of the work. If the best candidate of that grid lies on its edge the VP
        has moved further than the grid reaches and the full search runs instead, so a
        tracked VP never holds on to a local peak the points have left.
    prior : (3,) ndarray, optional
        A homogeneous VP from another cue (``vision.orientation``), used when there is
        no ``near`` or its search was not kept: a grid 1.5 times the first
        refinement's, about the prior, replaces the coarse search, and its best is
        kept wherever it lies.
    lowest_vp_y_px : float, optional
        The lowest image row a VP may lie on (a horizon, or what a forward camera can
        see): points above a candidate VP, or within its ``max_magnification`` band,
        do not vote for it, so the sky, trees and the far headland above the rows
        count for nothing. By default the VP lies above every point (below ``near`` or
        ``prior`` when one is given), as on a camera that sees no horizon.
    max_magnification : float
        Points whose projection magnifies their offset more than this (the band below
        the VP where rows merge) do not vote (see ``pencil_clusters``).
    search_full : bool
        False: return None instead of searching in full (or about ``prior``) when the
        search near ``near`` was not kept, so that a caller can find a prior first.

    Returns
    -------
    Pencil or None
        None with fewer than 4 points or no vertical extent (or see ``search_full``).
        ``tracked`` says whether the search near ``near`` was kept.
    """
    # float32: the search is a few hundred thousand projections, and pixel accuracy is
    # all it needs.
    x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
    if len(x) < 4 or np.ptp(y) == 0:
        return None
    search = _Search(x, y, width_px, near if near is not None else prior, bin_frac,
                     background_frac, max_tan, grid, lowest_vp_y_px, max_magnification)
    if near is not None and refinements > 0:
        found = search.tracked(near, refinements)
        if found is not None:
            return found
    if not search_full:
        return None
    if prior is not None:
        found = search.about(prior, refinements + 1)
        if found is not None:
            return found
    return search.full(refinements + 1)


class _Search:
    """One frame's VP search: the points (those below ``anchor``, a tracked or prior VP,
    when it is given: the tree line just above a horizon would bunch under a VP a little
    higher), the reference point, the domain and the grids of
    :func:`find_vanishing_point`."""

    def __init__(self, x: np.ndarray, y: np.ndarray, width_px: int, anchor: np.ndarray | None,
                 bin_frac: float, background_frac: float, max_tan: float,
                 grid: tuple[int, int], lowest_vp_y_px: float | None,
                 max_magnification: float) -> None:
        below = _below(y, anchor)
        if len(below) < len(y):
            keep = y > anchor[1] / anchor[2]  # type: ignore[index]
            x, y = x[keep], y[keep]
        self.x, self.width_px, self.max_tan = x, width_px, max_tan
        self.max_magnification = max_magnification
        self.x_ref, self.y_ref = width_px / 2.0, float(np.median(below))
        self.dy = y - np.float32(self.y_ref)
        # The coarse grid spans VPs above every point (1 + d (y - y_ref) > 0 for the
        # topmost y), or every point below a tracked or prior VP; its steps size the
        # windows about such a VP. With a lowest VP, the windows may reach down to it.
        d_top = 0.9 / max(self.y_ref - float(below.min()), 1.0)
        self.d_max = d_top if lowest_vp_y_px is None else \
            max(1.0 / max(self.y_ref - lowest_vp_y_px, 1.0), d_top)
        self.coarse_d = search_axis(0.0, d_top, grid[0], np.float32)
        self.coarse_t = search_axis(-max_tan, max_tan, grid[1], np.float32)
        self.bin_px = bin_frac * width_px
        # Rows that reach the reference row do so within the image or a width beside it.
        self.lo, self.n_bins = -1.0 * width_px, int(3.0 / bin_frac)
        self.blocks = _block_matrix(self.n_bins, max(1, round(background_frac / bin_frac)))

    def tracked(self, near: np.ndarray, rounds: int) -> Pencil | None:
        """The first refinement's grid about the last VP stands in for the coarse search;
        None when the VP is not about it (a best on the grid's edge)."""
        start = _at_reference(near, self.x_ref, self.y_ref)
        if start is None or not 0.0 <= start[0] <= self.d_max or \
                abs(start[1]) > self._t_bound(start[0]):
            return None
        found = self.refine(*_around(*start, _step(self.coarse_d), _step(self.coarse_t),
                                     self.d_max), rounds, inside=True)
        return None if found is None else Pencil(self.x_ref, self.y_ref, *found, tracked=True)

    def about(self, prior: np.ndarray, rounds: int) -> Pencil | None:
        """A grid ``PRIOR_WINDOW`` times the first refinement's about ``prior``, its best
        kept wherever it lies; None for a prior not above the reference row."""
        start = _at_reference(prior, self.x_ref, self.y_ref)
        if start is None:
            return None
        d0 = min(max(start[0], 0.0), self.d_max)
        t0 = float(np.clip(start[1], -self._t_bound(d0), self._t_bound(d0)))
        w = PRIOR_WINDOW
        found = self.refine(*_around(d0, t0, w * _step(self.coarse_d),
                                     w * _step(self.coarse_t), self.d_max), rounds)
        assert found is not None
        return Pencil(self.x_ref, self.y_ref, *found)

    def full(self, rounds: int) -> Pencil:
        found = self.refine(self.coarse_d, self.coarse_t, rounds)
        assert found is not None  # (only a search that must stay inside its grid gives None)
        return Pencil(self.x_ref, self.y_ref, *found)

    def refine(self, d_axis: np.ndarray, t_axis: np.ndarray, rounds: int,
               inside: bool = False) -> tuple[float, float] | None:
        """The best of ``rounds`` grids, each 7 x 7 at half the step about the last best;
        ``inside``: None if the first grid's best lies on an edge of it that is not the
        search domain's (the peak may lie beyond the grid)."""
        for r in range(rounds):
            i, j = self._best_of(d_axis, t_axis)
            if inside and r == 0 and (j in (0, len(t_axis) - 1) or (
                    i in (0, len(d_axis) - 1) and 0.0 < float(d_axis[i]) < self.d_max)):
                return None
            best_d, best_t = float(d_axis[i]), float(t_axis[j])
            if r < rounds - 1:
                d_axis, t_axis = _around(best_d, best_t, _step(d_axis), _step(t_axis),
                                         self.d_max)
        return best_d, best_t

    def _best_of(self, d_axis: np.ndarray, t_axis: np.ndarray) -> tuple[int, int]:
        score = _grid_scores(self.x, self.dy, self.x_ref, d_axis, t_axis, self.bin_px,
                             self.lo, self.n_bins, self.blocks, self.max_magnification)
        seen = np.abs(t_axis)[None, :] <= \
            max_vp_tan(d_axis, self.width_px, self.max_tan)[:, None]
        score[~seen] = -np.inf  # (the t = 0 column is always seen)
        i, j = np.unravel_index(int(np.argmax(score)), score.shape)
        return int(i), int(j)

    def _t_bound(self, d: float) -> float:
        return float(max_vp_tan(np.float64(d), self.width_px, self.max_tan))


def _below(y: np.ndarray, vp: np.ndarray | None) -> np.ndarray:
    """The rows ``y`` of the points below ``vp`` (all of them without one, or when fewer
    than four lie below it): where the pencil's reference row and its grid come from."""
    if vp is not None and vp[2] > 0:
        below = y[y > vp[1] / vp[2]]
        if len(below) >= 4:
            return below
    return y


def _step(axis: np.ndarray) -> float:
    return float(axis[1] - axis[0]) if len(axis) > 1 else 0.0


def _around(d: float, t: float, step_d: float, step_t: float, d_max: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """The 7 x 7 grid at half the step, +-1.5 steps about (d, t), d kept in [0, d_max]."""
    return (search_axis(max(d - 1.5 * step_d, 0.0), min(d + 1.5 * step_d, d_max), 7,
                        np.float32),
            search_axis(t - 1.5 * step_t, t + 1.5 * step_t, 7, np.float32))


def _at_reference(vp: np.ndarray, x_ref: float, y_ref: float) -> tuple[float, float] | None:
    """(d, t) of the homogeneous VP ``vp`` seen from the reference point (x_ref, y_ref);
    None for a VP not above the reference row."""
    hx, hy, hw = (float(v) for v in vp)
    below = y_ref * hw - hy  # (y_ref - y_vp) * hw
    if below <= 0.0:
        return None
    return hw / below, (hx - x_ref * hw) / below
