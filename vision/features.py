"""Feature points from horizontal strips (paper 2.2, Eq. 21-23).

The binary image is cut into N strips of height h. In strip k (k = 1 at the top) the
column sums S_k(i) (Eq. 21) are compared with T(k) = mu * h * e^(k/100) (Eq. 22); each
run of columns with S_k(i) >= T(k) (its start and end found by the judge function J_k,
Eq. 23) gives one feature point at the run's midpoint, on the strip's middle row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FeaturePoints:
    """Feature points, ordered by strip (top first) then x.

    ``x``, ``y``: pixel coordinates (N,); ``strip``: strip index (N,), 0 at the top;
    ``strip_y``: middle row of every strip (n_strips,); ``width``: run widths (N,)."""

    x: np.ndarray
    y: np.ndarray
    strip: np.ndarray
    width: np.ndarray
    strip_y: np.ndarray
    strip_height_px: int

    def __len__(self) -> int:
        return len(self.x)


def strip_thresholds(n_strips: int, strip_height_px: int, mu: float) -> np.ndarray:
    """T(k) = mu * h * e^(k/100) for k = 1..N (Eq. 22), shape (N,)."""
    k = np.arange(1, n_strips + 1, dtype=np.float64)
    return mu * strip_height_px * np.exp(k / 100.0)


def extract_feature_points(mask: np.ndarray, strip_height_px: int, mu: float = 0.3
                           ) -> FeaturePoints:
    """Feature points of a binary mask (H, W) of {0, 1}.

    Strips are laid from the bottom of the image up, so that the near field, where rows
    are widest and matter most for guidance, is never cut off; the top ``H mod h`` rows
    are left out. Strip numbering k = 1..N still runs from the top, as in the paper.
    """
    h_img, w_img = mask.shape
    h = max(1, min(strip_height_px, h_img))
    n = h_img // h
    top = h_img - n * h
    sums = mask[top:].reshape(n, h, w_img).sum(axis=1, dtype=np.int32)  # S_k(i), Eq. 21
    above = sums >= strip_thresholds(n, h, mu)[:, None]
    # J_k (Eq. 23): +1 where a run starts, -1 one past where it ends.
    padded = np.zeros((n, w_img + 2), dtype=np.int8)
    padded[:, 1:-1] = above
    jumps = np.diff(padded, axis=1)
    ks, starts = np.nonzero(jumps == 1)
    _, ends = np.nonzero(jumps == -1)  # same row-major order as the starts
    # A run cut by the image's side is a plant partly out of view: its midpoint is not
    # the row's centre but pulled inward, so it gives no feature point.
    inside = (starts > 0) & (ends < w_img)
    ks, starts, ends = ks[inside], starts[inside], ends[inside]
    strip_y = top + np.arange(n) * h + (h - 1) / 2.0
    x = (starts + ends - 1) / 2.0
    return FeaturePoints(x=x, y=strip_y[ks], strip=ks, width=(ends - starts).astype(float),
                         strip_y=strip_y, strip_height_px=h)
