"""Row lines by least squares and the central guidance line (paper 2.3, last step).

Rows are fitted as x = a*y + b (least squares of x on y): the paper writes y = kx + b,
which cannot represent a vertical row, the most common row of all for a camera looking
along them.
"""

from __future__ import annotations

import bisect
import itertools
import math
import statistics
from dataclasses import dataclass

import numpy as np

from paddypilot.vision.clustering import RowCluster


@dataclass(frozen=True)
class RowLine:
    """A detected row: x = slope * y + x_top, pixels.

    ``x_top`` / ``x_bottom`` are the x of the line at the top (y = 0) and bottom
    (y = H - 1) image borders; ``points`` the number of supporting (merged) feature
    points; ``residual_px`` their RMS horizontal distance from the line; ``y_min_px`` /
    ``y_max_px`` the vertical extent of the support."""

    x_top: float
    x_bottom: float
    height_px: int
    points: int
    residual_px: float
    y_min_px: float
    y_max_px: float
    inferred: bool = False

    @property
    def slope(self) -> float:
        """dx/dy."""
        return (self.x_bottom - self.x_top) / max(self.height_px - 1, 1)

    def x_at(self, y: float | np.ndarray) -> float | np.ndarray:
        return self.x_top + self.slope * np.asarray(y, float)

    def as_dict(self) -> dict[str, float | int]:
        return {"x_top": round(self.x_top, 2), "x_bottom": round(self.x_bottom, 2),
                "points": self.points}

    def scaled(self, sx: float, sy: float, height_px: int) -> RowLine:
        """The same line in an image scaled by (sx, sy) to ``height_px`` rows
        (:func:`scaled_px`)."""
        x_top, x_bottom = _scaled_ends(self.x_top, self.slope, sx, sy, height_px)
        return RowLine(x_top, x_bottom, height_px, self.points, self.residual_px * sx,
                       scaled_px(self.y_min_px, sy), scaled_px(self.y_max_px, sy),
                       self.inferred)


@dataclass(frozen=True)
class CentreLine:
    """The central guidance line: the midline of the two rows enclosing the bottom-centre
    pixel, and the indices of those rows in the sorted row list."""

    x_top: float
    x_bottom: float
    height_px: int
    left: int
    right: int

    def x_at(self, y: float | np.ndarray) -> float | np.ndarray:
        return self.x_top + (self.x_bottom - self.x_top) / max(self.height_px - 1, 1) * \
            np.asarray(y, float)

    def as_dict(self) -> dict[str, float]:
        return {"x_top": round(self.x_top, 2), "x_bottom": round(self.x_bottom, 2)}

    def scaled(self, sx: float, sy: float, height_px: int) -> CentreLine:
        """The same line in an image scaled by (sx, sy) (see :meth:`RowLine.scaled`)."""
        slope = (self.x_bottom - self.x_top) / max(self.height_px - 1, 1)
        x_top, x_bottom = _scaled_ends(self.x_top, slope, sx, sy, height_px)
        return CentreLine(x_top, x_bottom, height_px, self.left, self.right)


def scaled_px(u, s):  # type: ignore[no-untyped-def]
    """Pixel coordinate(s) ``u`` of an image, in that image scaled by ``s``: pixel
    centres map to pixel centres, ``(u + 0.5) s - 0.5``. Floats or arrays."""
    return (u + 0.5) * s - 0.5


def _scaled_ends(x_top: float, slope: float, sx: float, sy: float, height_px: int
                 ) -> tuple[float, float]:
    """x at the top and bottom rows of a scaled image of the line x = x_top + slope y."""
    def x_at_scaled_row(v: float) -> float:
        y = (v + 0.5) / sy - 0.5  # the source row the scaled row v shows
        return scaled_px(x_top + slope * y, sx)

    return x_at_scaled_row(0.0), x_at_scaled_row(height_px - 1.0)


def fit_row(cluster: RowCluster, height_px: int, outlier_px: float | None = None) -> RowLine:
    """Least-squares line x = a*y + b through a cluster's points.

    With ``outlier_px``, the line is fitted once more without the points farther than
    that from the first fit (a weed beside the row pulls a least-squares line less
    than it pulls the mean), keeping at least half of the points."""
    y, x = cluster.y, cluster.x
    a, b = cluster.line
    if outlier_px is not None and len(x) > 3:
        inl = np.abs(x - (a * y + b)) <= outlier_px
        if 2 * inl.sum() >= len(x) and not inl.all():
            y, x = y[inl], x[inl]
            a, b = RowCluster(x, y).line
    resid = x - (a * y + b)
    return RowLine(x_top=float(b), x_bottom=float(a * (height_px - 1) + b),
                   height_px=height_px, points=len(x),
                   residual_px=float(np.sqrt(np.mean(resid**2))),
                   y_min_px=float(y.min()), y_max_px=float(y.max()))


def central_line(x_top: np.ndarray, x_bottom: np.ndarray, width_px: int, height_px: int,
                 max_gap_ratio: float = 1.6) -> CentreLine | None:
    """The midline of the two adjacent rows that enclose the bottom-centre pixel.

    Parameters
    ----------
    x_top, x_bottom : (N,) array_like
        Rows as their x at y = 0 and y = H - 1, sorted by ``x_bottom``.
    max_gap_ratio : float
        With three or more rows, a pair whose gap at the bottom exceeds this multiple
        of the median gap of the others is taken as a missed row between them: no line.

    Returns
    -------
    CentreLine or None
        None when no pair of rows encloses x = (W - 1) / 2 at y = H - 1.

    Notes
    -----
    The midpoint (not the angle bisector) of the two lines at every image row: for a
    camera without roll an image row sees the water at one depth, so midpoints in the
    image are midpoints on the water and the midline is the image of the lane centre.
    """
    # Python floats: a handful of rows, where NumPy's calls cost more than the sums.
    xt, xb = np.asarray(x_top, float).tolist(), np.asarray(x_bottom, float).tolist()
    if len(xb) < 2:
        return None
    centre = (width_px - 1) / 2.0
    right = bisect.bisect_left(xb, centre)
    if right == 0 or right == len(xb):
        return None
    left = right - 1
    gaps = _diff(xb)
    if len(gaps) >= 2:
        if gaps[left] > max_gap_ratio * statistics.median(gaps[:left] + gaps[left + 1:]):
            return None
    return CentreLine((xt[left] + xt[right]) / 2, (xb[left] + xb[right]) / 2, height_px,
                        left, right)


def infer_missing_rows(rows: list[RowLine], ratio_tolerance: float = 0.4,
                       max_missed: int = 2, lattice_px: float | None = None) -> list[RowLine]:
    """Rows sorted by ``x_bottom``, with rows inferred where they were missed.

    Crop rows are equally spaced, and for a camera without roll so are their images
    along every image row. With three or more rows, a gap between neighbours that is
    ``k`` times the median of the other gaps (within ``ratio_tolerance``), at the bottom
    and at the top of the image alike, is ``k - 1`` rows the detector missed (a gap in
    the planting, a shadow over them), for ``k`` up to ``max_missed + 1``: they are
    inferred evenly across the gap, marked ``inferred``, with the weaker neighbour's
    support and residual. Only the lane finding uses inferred rows; they are not
    detections.

    Two rows have no other gap to compare with: ``lattice_px``, the spacing of the
    crop's lattice at the bottom of the image (``s(H - 1)``, from the crop mass, see
    ``vision.pencil.pencil_clusters``), stands in for it there, and at the top too
    (near the VP the lattice is the spacing model's floor).
    """
    if len(rows) < 2 or (len(rows) == 2 and lattice_px is None):
        return list(rows)
    gaps_bottom = _diff([r.x_bottom for r in rows])
    gaps_top = _diff([r.x_top for r in rows])
    if len(rows) == 2:
        assert lattice_px is not None
        rb = rt = [gaps_bottom[0] / lattice_px]
    else:
        rb = _gap_ratios(gaps_bottom)
        rt = _gap_ratios(gaps_top, fallback=rb)

    def rows_missed(ratio_bottom: float, ratio_top: float) -> int:
        if not math.isfinite(ratio_bottom):
            return 0
        k = round(ratio_bottom)
        fits = abs(ratio_bottom - k) <= ratio_tolerance and abs(ratio_top - k) <= ratio_tolerance
        return k - 1 if fits and 2 <= k <= max_missed + 1 else 0

    missed = [rows_missed(b, t) for b, t in zip(rb, rt, strict=True)]
    out = [rows[0]]
    for i in range(len(rows) - 1):
        a, b = rows[i], rows[i + 1]
        for j in range(1, missed[i] + 1):
            f = j / (missed[i] + 1)
            out.append(_inferred_row(a, b, a.x_top + f * (b.x_top - a.x_top),
                                     a.x_bottom + f * (b.x_bottom - a.x_bottom)))
        out.append(b)
    return out


def _inferred_row(a: RowLine, b: RowLine, x_top: float, x_bottom: float) -> RowLine:
    """A row inferred from its detected neighbours ``a`` and ``b``: the weaker one's
    support and residual, over the image rows both were seen in."""
    weaker = a if a.points <= b.points else b
    return RowLine(x_top, x_bottom, a.height_px, weaker.points, weaker.residual_px,
                   max(a.y_min_px, b.y_min_px), min(a.y_max_px, b.y_max_px), inferred=True)


def infer_outer_row(rows: list[RowLine], width_px: int,
                    lattice_px: tuple[float, float] | None = None) -> list[RowLine]:
    """Rows sorted by ``x_bottom``, with one row inferred beyond the outermost where the
    bottom-centre pixel lies in the lane just outside them.

    Sparse young plants leave a lane row undetected: the camera sits in a lane whose
    near row is missing and every detected row lies to one side. Rows are equally
    spaced (see :func:`infer_missing_rows`), so the missed row is the outermost row
    moved by the gap to its neighbour, at the bottom and at the top alike; it is
    inferred when the bottom centre falls within that gap. Marked ``inferred``, for the
    lane finding only (guidance checks the lane's spacing on the water).

    A lone row has no neighbour to take the gap from: ``lattice_px``, the crop
    lattice's spacing at the top and the bottom of the image (``s(0)``, ``s(H - 1)``),
    stands in for it, on the side of the bottom centre."""
    centre = (width_px - 1) / 2.0
    if len(rows) == 1 and lattice_px is not None:
        (row,), (top_px, bottom_px) = rows, lattice_px
        side = 1.0 if centre >= row.x_bottom else -1.0
        if abs(centre - row.x_bottom) >= bottom_px:
            return list(rows)
        inferred = _inferred_row(row, row, row.x_top + side * top_px,
                                 row.x_bottom + side * bottom_px)
        return [row, inferred] if side > 0 else [inferred, row]
    if len(rows) < 2:
        return list(rows)
    out = list(rows)
    for outer, inner, side in ((rows[0], rows[1], -1), (rows[-1], rows[-2], 1)):
        gap_bottom = outer.x_bottom - inner.x_bottom  # signed, away from the others
        beyond = (centre - outer.x_bottom) * side
        if 0.0 < beyond < abs(gap_bottom):
            row = _inferred_row(outer, inner, 2 * outer.x_top - inner.x_top,
                                outer.x_bottom + gap_bottom)
            out = [row, *out] if side < 0 else [*out, row]
    return out


def _diff(values: list[float]) -> list[float]:
    return [b - a for a, b in itertools.pairwise(values)]


def _gap_ratios(gaps: list[float], fallback: list[float] | None = None) -> list[float]:
    """Each gap over the median of the other gaps; ``fallback`` where that median is 0
    (rows meeting at the top border), else infinite."""
    out = []
    for i, gap in enumerate(gaps):
        median = statistics.median(gaps[:i] + gaps[i + 1:])
        if abs(median) > 1e-9:
            out.append(gap / median)
        else:
            out.append(fallback[i] if fallback is not None else math.inf)
    return out
