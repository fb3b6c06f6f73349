"""Double-dimensional adaptive clustering of feature points (paper 2.3, Eq. 24-25, Alg. 1).

Horizontal clustering merges the feature points of one strip that belong to one row;
vertical clustering then chains the merged points from the bottom strip up into rows.

Where the paper is silent or ambiguous
--------------------------------------
* Second horizontal pass: the paper splits a cluster again when ``d_avg * (n - 1)``,
  its width, is at least ``H/10``; a width is horizontal, so ``W/10`` is meant and used
  (``split_width_frac``).
* "Distance to the last point" is taken after moving the last point along the
  cluster's own slope to the current strip: a row at 45 deg near the image side moves
  one strip height sideways per strip, which would otherwise read as a jump.
* T_p and T_l, the vertical thresholds, are not given. Both are fractions of the
  *local row spacing* in the image, ``s(y)``, estimated from the horizontal clusters of
  the frame itself (:func:`row_spacing_model`): a row may move by well under half a
  spacing from one strip to the next, while a distractor between rows sits about half a
  spacing away. Default T_p = 0.35 s(y) (no gap, distance to the cluster's last point)
  and T_l = 0.25 s(y) (after a gap, distance to the cluster's fitted line; a line is a
  better predictor than a point, so its bound is tighter). Distances are horizontal:
  points of adjacent strips are always one strip height apart vertically.
* Algorithm 1 pushes a point into the first cluster that accepts it, so a point may
  join a neighbouring row only because that row was created first. Here each point goes
  to the *nearest* accepting cluster, and a cluster takes at most one point per strip.
* Rows cut in two by a long gap that neither criterion bridged are merged afterwards
  when their lines agree within T_l (``merge_duplicate_rows``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from paddypilot.vision.features import FeaturePoints


@dataclass(frozen=True)
class StripClusters:
    """Result of horizontal clustering: one merged point per cluster, ordered by strip
    (top first) then x. ``members`` is the number of feature points merged."""

    x: np.ndarray
    y: np.ndarray
    strip: np.ndarray
    members: np.ndarray


def _cuts(x: np.ndarray, group: np.ndarray, alpha: float) -> np.ndarray:
    """Boolean (N,): True where a new cluster starts in points sorted by (group, x).

    Within each group (a strip, or a cluster being split again) a cut falls at every gap
    of at least ``alpha`` times the group's mean gap (Eq. 24-25)."""
    new_group = np.r_[True, group[1:] != group[:-1]]
    gaps = np.r_[0.0, np.diff(x)]
    gaps[new_group] = 0.0
    n_gaps = np.bincount(group, weights=~new_group, minlength=group.max() + 1)
    mean_gap = np.bincount(group, weights=gaps, minlength=group.max() + 1) / np.maximum(
        n_gaps, 1)
    return new_group | (gaps >= alpha * mean_gap[group])


def horizontal_clusters(points: FeaturePoints, image_width_px: int, alpha: float = 0.8,
                        split_width_frac: float = 0.1) -> StripClusters:
    """Horizontal clustering (paper steps 1-9) of every strip at once.

    First pass: split a strip's points at gaps >= alpha * d_avg (Eq. 24). Second pass:
    a cluster of three or more points at least ``split_width_frac * W`` wide is split
    again at gaps >= alpha * its own mean gap (Eq. 25). Each cluster becomes one point
    at its mean x.
    """
    if len(points) == 0:
        empty = np.zeros(0)
        return StripClusters(empty, empty, np.zeros(0, int), np.zeros(0, int))
    x, strip = points.x, points.strip  # already ordered by strip, then x
    label = np.cumsum(_cuts(x, strip, alpha)) - 1
    size = np.bincount(label)
    first = np.r_[0, np.cumsum(size)[:-1]]
    width = x[first + size - 1] - x[first]
    wide = (size > 2) & (width >= split_width_frac * image_width_px)
    if wide.any():
        again = wide[label]
        cuts2 = np.zeros(len(x), bool)
        cuts2[again] = _cuts(x[again], np.unique(label[again], return_inverse=True)[1], alpha)
        label = np.cumsum(np.r_[True, label[1:] != label[:-1]] | cuts2) - 1
        size = np.bincount(label)
        first = np.r_[0, np.cumsum(size)[:-1]]
    cx = np.bincount(label, weights=x) / size
    return StripClusters(cx, points.y[first], strip[first], size)


@dataclass(frozen=True)
class SpacingModel:
    """Local row spacing in the image, s(y) = c0 + c1 * y pixels, clamped to a floor."""

    c0: float
    c1: float
    floor_px: float

    def at(self, y: float | np.ndarray) -> float | np.ndarray:
        return np.maximum(self.c0 + self.c1 * np.asarray(y, float), self.floor_px)


def _strip_median_gaps(clusters: StripClusters) -> tuple[np.ndarray, np.ndarray]:
    """(y, median gap between neighbouring clusters) of every strip with two or more."""
    strip = clusters.strip
    same = strip[1:] == strip[:-1]
    gaps, gap_strip = np.diff(clusters.x)[same], strip[1:][same]
    if len(gaps) == 0:
        return np.zeros(0), np.zeros(0)
    order = np.lexsort((gaps, gap_strip))
    gaps, gap_strip = gaps[order], gap_strip[order]
    ks, first, count = np.unique(gap_strip, return_index=True, return_counts=True)
    medians = (gaps[first + (count - 1) // 2] + gaps[first + count // 2]) / 2.0
    return clusters.y[np.searchsorted(strip, ks)], medians


def row_spacing_model(clusters: StripClusters, image_width_px: int,
                      default_frac: float = 0.15,
                      vanishing_point: np.ndarray | None = None) -> SpacingModel:
    """Fit s(y), the local row spacing, from the gaps between neighbouring clusters.

    On a flat field seen without roll, the spacing of parallel rows along an image row
    is proportional to the row's distance below the vanishing point: s(y) = c (y - y_vp).
    With a known ``vanishing_point`` (homogeneous, 3) only c is fitted, as the median of
    gap / (y - y_vp) over the strips. Without one, s(y) = c0 + c1 y is fitted to each
    strip's median gap, twice, dropping strips more than 1.5x off the first fit (gaps
    from distractors are too small, from missed rows too large). With too little
    evidence s(y) is the constant ``default_frac * W``.
    """
    floor = 0.03 * image_width_px
    ys, gaps = _strip_median_gaps(clusters)
    if len(gaps) == 0:
        return SpacingModel(default_frac * image_width_px, 0.0, floor)
    if vanishing_point is not None and abs(vanishing_point[2]) > 1e-12:
        y_vp = vanishing_point[1] / vanishing_point[2]
        below = ys > y_vp + 1.0
        if below.sum() >= 2:
            c = float(np.median(gaps[below] / (ys[below] - y_vp)))
            return SpacingModel(-c * y_vp, c, floor)
    if vanishing_point is not None:  # parallel rows: constant spacing
        return SpacingModel(float(np.median(gaps)), 0.0, floor)
    keep = np.ones(len(gaps), bool)
    model = SpacingModel(float(np.median(gaps)), 0.0, floor)
    for _ in range(2):
        if keep.sum() < 4 or np.ptp(ys[keep]) == 0:
            break
        c1, c0 = np.polyfit(ys[keep], gaps[keep], 1)
        if c1 < 0:  # narrower toward the bottom contradicts perspective
            break
        model = SpacingModel(float(c0), float(c1), floor)
        ratio = gaps / np.maximum(model.at(ys), 1e-6)
        keep = (ratio > 1 / 1.5) & (ratio < 1.5)
    return model


def fit_line(y: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """Least squares x = a*y + b (closed form); a = 0, b = mean x when y is constant."""
    ym, xm = y.mean(), x.mean()
    dy = y - ym
    var = float(np.dot(dy, dy))
    a = float(np.dot(dy, x - xm)) / var if var > 1e-12 else 0.0
    return a, float(xm - a * ym)


@dataclass(frozen=True)
class RowCluster:
    """Points of one crop row and their least-squares line x = a*y + b."""

    x: np.ndarray
    y: np.ndarray

    @property
    def line(self) -> tuple[float, float]:
        return fit_line(self.y, self.x)


class _Chains:
    """Growing vertical clusters, with running least-squares sums for x = a*y + b so that
    each cluster's line costs O(1) to update and to evaluate. Arrays are allocated once
    for the most clusters there can be (one per point)."""

    def __init__(self, capacity: int) -> None:
        self.count = 0
        self.members: list[list[int]] = []
        z = np.zeros(capacity)
        self.n, self.sy, self.syy, self.sx, self.sxy = z.copy(), z.copy(), z.copy(), z.copy(), z
        self.last_x, self.last_y = np.zeros(capacity), np.zeros(capacity)
        self.last_strip = np.zeros(capacity, int)

    def __len__(self) -> int:
        return self.count

    def add(self, chain: np.ndarray, point: np.ndarray, x: np.ndarray, y: float,
            strip: int) -> None:
        self.n[chain] += 1
        self.sy[chain] += y
        self.syy[chain] += y * y
        self.sx[chain] += x
        self.sxy[chain] += x * y
        self.last_x[chain] = x
        self.last_y[chain] = y
        self.last_strip[chain] = strip
        for c, p in zip(chain.tolist(), point.tolist(), strict=True):
            self.members[c].append(p)

    def start(self, points: np.ndarray, x: np.ndarray, y: float, strip: int) -> None:
        a, b = self.count, self.count + len(points)
        self.members += [[p] for p in points.tolist()]
        self.n[a:b], self.sy[a:b], self.syy[a:b] = 1.0, y, y * y
        self.sx[a:b], self.sxy[a:b] = x, x * y
        self.last_x[a:b], self.last_y[a:b], self.last_strip[a:b] = x, y, strip
        self.count = b

    def predict(self, y: float, min_line_points: int, vanishing_point: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each cluster at row ``y``: x of its fitted line, x continued from its last
        point along the line's slope, and where a line exists.

        Clusters of fewer than ``min_line_points`` have no line of their own (two points
        give too noisy a slope): they are continued toward the vanishing point when one
        is known, which then also serves as their line, else straight up."""
        k = self.count
        n, sy, sx = self.n[:k], self.sy[:k], self.sx[:k]
        last_x, last_y = self.last_x[:k], self.last_y[:k]
        var = n * self.syy[:k] - sy * sy
        ok = (var > 1e-9) & (n >= min_line_points)
        a = np.where(ok, (n * self.sxy[:k] - sy * sx) / np.where(ok, var, 1.0), 0.0)
        on_line = a * y + (sx - a * sy) / n
        if vanishing_point is not None:
            vx, vy, vw = vanishing_point
            dx, dy = vx - vw * last_x, vy - vw * last_y
            usable = ~ok & (np.abs(dy) > 1e-9 * (np.abs(dx) + 1))
            a_vp = np.where(usable, dx / np.where(usable, dy, 1.0), 0.0)
            a = np.where(usable, a_vp, a)
            on_line = np.where(usable, last_x + a_vp * (y - last_y), on_line)
            ok = ok | usable
        return on_line, last_x + a * (y - last_y), ok


def vertical_clusters(clusters: StripClusters, spacing: SpacingModel,
                      tp_frac: float = 0.35, tl_frac: float = 0.25, min_points: int = 6,
                      min_line_points: int = 3, vanishing_point: np.ndarray | None = None
                      ) -> list[RowCluster]:
    """Vertical clustering (Algorithm 1), strips from the bottom up.

    A point joins the nearest existing cluster that accepts it: with no gap (the
    cluster's last point is in the strip just below) when it is within T_p = tp_frac *
    s(y) of that point; after a gap, within T_l = tl_frac * s(y) of the cluster's
    fitted line (of the last point while the cluster has fewer than
    ``min_line_points``). A cluster takes at most one point per strip. Clusters with
    fewer than ``min_points`` points are dropped. With a homogeneous ``vanishing_point``
    (3,), young clusters are continued along the line through it (see ``_Chains``).
    """
    chains = _Chains(len(clusters.x))
    ks, first, count = np.unique(clusters.strip, return_index=True, return_counts=True)
    for k, i0, cnt in zip(ks[::-1].tolist(), first[::-1].tolist(), count[::-1].tolist(),
                          strict=True):  # bottom strip first; points are sorted by strip
        idx = np.arange(i0, i0 + cnt)
        xs = clusters.x[i0 : i0 + cnt]
        y = float(clusters.y[i0])
        unmatched = np.ones(cnt, bool)
        if chains.count:
            s = float(spacing.at(y))
            on_line, from_last, has_line = chains.predict(y, min_line_points, vanishing_point)
            by_line = (chains.last_strip[: chains.count] - k > 1) & has_line
            ref = np.where(by_line, on_line, from_last)
            limit = np.where(by_line, tl_frac * s, tp_frac * s)
            dist = np.abs(xs[:, None] - ref[None, :])
            pi, ci = np.nonzero(dist < limit[None, :])
            if len(pi):
                order = np.argsort(dist[pi, ci], kind="stable")
                taken: set[int] = set()
                take_p, take_c = [], []
                for p, c in zip(pi[order].tolist(), ci[order].tolist(), strict=True):
                    if unmatched[p] and c not in taken:
                        unmatched[p] = False
                        taken.add(c)
                        take_p.append(p)
                        take_c.append(c)
                tp = np.asarray(take_p)
                chains.add(np.asarray(take_c), idx[tp], xs[tp], y, k)
        if unmatched.any():
            chains.start(idx[unmatched], xs[unmatched], y, k)
    return [RowCluster(clusters.x[m], clusters.y[m]) for m in chains.members
            if len(m) >= min_points]


def merge_duplicate_rows(rows: list[RowCluster], spacing: SpacingModel,
                         tl_frac: float = 0.25) -> list[RowCluster]:
    """Merge clusters whose fitted lines agree within T_l over both clusters' points.

    Catches a row split in two along its length (a long gap) and a row traced twice
    because horizontal clustering cut its points of some strips in two."""
    rows = sorted(rows, key=lambda r: -len(r.x))
    merged: list[RowCluster] = []
    lines = np.zeros((0, 2))
    for r in rows:
        limit = tl_frac * float(spacing.at(float(r.y.mean())))
        if len(lines):
            resid = np.abs(r.x[None, :] - (lines[:, :1] * r.y[None, :] + lines[:, 1:]))
            # "median residual below the limit": most of r's points lie on the line.
            agree = np.flatnonzero(2 * np.count_nonzero(resid < limit, axis=1) > len(r.x))
            if len(agree):
                i = int(agree[0])
                m = merged[i]
                merged[i] = RowCluster(np.concatenate((m.x, r.x)), np.concatenate((m.y, r.y)))
                lines[i] = merged[i].line
                continue
        merged.append(r)
        lines = np.vstack((lines, r.line))
    return merged
