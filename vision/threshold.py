"""Typical (two-class) Otsu and treble-classification (three-class) Otsu, paper 2.1.2.

Both work on the 256-bin histogram with vectorised cumulative sums (Eq. 3-19); the
three-class search evaluates Eq. 19 over every 0 <= k1 < k2 < L - 1 at once. Classes
are C0 = [0, k1], C1 = (k1, k2], C2 = (k2, L - 1]; crop is C2, pixels ``> k2``.

Ties (several (k1, k2) reaching the maximum, which happens when histogram bins are
empty) are averaged, as step 5 of the paper says; any averaged threshold gives the same
partition of the pixels as the first maximum that scikit-image returns.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from paddypilot.vision.indices import EXG_FULL_SCALE

if TYPE_CHECKING:
    from paddypilot.vision.config import DetectorConfig

LEVELS = 256


@dataclass(frozen=True)
class OtsuResult:
    """Thresholds and the separability of the classes they make.

    ``thresholds`` are the upper bounds of every class but the last (one value for two
    classes, two for three); ``eta`` is the discriminant criterion sigma_B^2 / sigma_G^2
    (Eq. 16) in [0, 1]; ``class_prob`` and ``class_mean`` are P_c and m_c (Eq. 4-9)."""

    thresholds: tuple[int, ...]
    eta: float
    class_prob: tuple[float, ...]
    class_mean: tuple[float, ...]

    @property
    def crop_threshold(self) -> int:
        """Pixels above this grey level are the top (crop) class."""
        return self.thresholds[-1]


def histogram(grey: np.ndarray) -> np.ndarray:
    """256-bin histogram of a uint8 image, float64 counts."""
    if grey.dtype != np.uint8:
        raise ValueError(f"expected a uint8 grey image, got {grey.dtype}")
    return cv2.calcHist([grey], [0], None, [LEVELS], [0, LEVELS]).ravel().astype(np.float64)


def _moments(hist: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    p = hist / hist.sum()
    levels = np.arange(len(p), dtype=np.float64)
    cum_p = np.cumsum(p)  # P0(k) of Eq. 4
    cum_mu = np.cumsum(levels * p)  # mu0(k) of Eq. 10
    m_g = cum_mu[-1]  # Eq. 15
    var_g = float(np.dot((levels - m_g) ** 2, p))  # Eq. 17
    return cum_p, cum_mu, float(m_g), var_g


def _mean_sq(mu: np.ndarray, prob: np.ndarray) -> np.ndarray:
    """mu^2 / P with 0 where the class is empty (it contributes nothing)."""
    out = np.zeros(np.broadcast(mu, prob).shape)
    np.divide(mu * mu, prob, out=out, where=prob > _EMPTY_CLASS_PROB)
    return out


def _result(hist: np.ndarray, thresholds: tuple[int, ...], sigma_b: float,
            var_g: float) -> OtsuResult:
    p = hist / hist.sum()
    levels = np.arange(len(p))
    edges = (-1, *thresholds, len(p) - 1)
    probs, means = [], []
    for lo, hi in itertools.pairwise(edges):
        pc = p[lo + 1 : hi + 1].sum()
        probs.append(float(pc))
        means.append(float(np.dot(levels[lo + 1 : hi + 1], p[lo + 1 : hi + 1]) / pc)
                     if pc > 0 else float("nan"))
    eta = sigma_b / var_g if var_g > 0 else 0.0
    return OtsuResult(thresholds, float(eta), tuple(probs), tuple(means))


#: Floor for a class probability in a division; below any real class (1 px in 1e15).
_EMPTY_CLASS_PROB = 1e-15


def _below_diagonal_mask(levels: int = LEVELS) -> np.ndarray:
    """0 above the diagonal, -inf on and below it, (levels, levels); its top-left
    (n, n) block is the mask of any n <= levels (read-only)."""
    m = np.where(np.arange(levels)[None, :] > np.arange(levels)[:, None], 0.0, -np.inf)
    m.setflags(write=False)
    return m


#: Built once: a per-size cache missed on most frames (the occupied range changes) and
#: rebuilding the mask cost a fifth of the search.
_BELOW_DIAGONAL = _below_diagonal_mask()


def _tie_mean(idx: np.ndarray) -> int:
    return int(np.floor(idx.mean() + 0.5))


def otsu2(hist: np.ndarray) -> OtsuResult:
    """Typical Otsu: the k maximising sigma_B^2(k) = mu0^2/P0 + mu1^2/P1 - m_G^2."""
    cum_p, cum_mu, m_g, var_g = _moments(hist)
    if var_g == 0:
        k = int(np.flatnonzero(hist)[0])
        return _result(hist, (k,), 0.0, 0.0)
    sigma = _mean_sq(cum_mu[:-1], cum_p[:-1]) + _mean_sq(m_g - cum_mu[:-1], 1 - cum_p[:-1])
    best = sigma.max()
    k = _tie_mean(np.flatnonzero(sigma == best))
    return _result(hist, (k,), float(best - m_g * m_g), var_g)


def otsu3(hist: np.ndarray) -> OtsuResult:
    """Treble-classification Otsu (Eq. 19-20), searched over the occupied range.

    Parameters
    ----------
    hist : (L,) ndarray
        Grey-level histogram (counts or probabilities).

    Returns
    -------
    OtsuResult
        ``thresholds = (k1, k2)``, ``k1 < k2``.

    Notes
    -----
    Following step 1 of the paper the search runs from the lowest occupied level
    k_min to the highest k_max only, an (n x n) evaluation with n = k_max - k_min + 1
    instead of L x L. Vectorised: sigma_B^2(k1, k2) = A(k1) + M(k1, k2) + C(k2) - m_G^2
    with A = mu0^2/P0, C = mu2^2/P2 and M the middle class term (Eq. 19).
    """
    cum_p, cum_mu, m_g, var_g = _moments(hist)
    occupied = np.flatnonzero(hist)
    k_min, k_max = int(occupied[0]), int(occupied[-1])
    if len(occupied) < 3:
        # Fewer grey values than classes: the classes are the values themselves.
        ks = list(occupied[:-1]) + [k_max] * (3 - len(occupied))
        k1, k2 = int(ks[0]), int(ks[1]) if len(ks) > 1 else k_max
        return _result(hist, (k1, max(k2, k1)), 0.0, var_g)
    ks = np.arange(k_min, k_max)  # candidate k (a class must keep level k_max above it)
    p_k, mu_k = cum_p[ks], cum_mu[ks]
    n = len(ks)
    # sigma(k1, k2) + m_G^2 = A(k1) + M(k1, k2) + C(k2), built in place in one n x n buffer.
    d_p = p_k[None, :] - p_k[:, None]  # P1 of Eq. 5 for k1 (row) < k2 (column)
    sigma = mu_k[None, :] - mu_k[:, None]  # mu1 of Eq. 11
    np.maximum(d_p, _EMPTY_CLASS_PROB, out=d_p)  # an empty middle class has mu1 = 0 too
    np.multiply(sigma, sigma, out=sigma)
    np.divide(sigma, d_p, out=sigma)
    sigma += _mean_sq(mu_k, p_k)[:, None]  # class 0 = [0, k1]
    sigma += _mean_sq(m_g - mu_k, 1.0 - p_k)[None, :]  # class 2 = (k2, L-1]
    # only k1 < k2
    sigma += _BELOW_DIAGONAL[:n, :n] if n <= LEVELS else _below_diagonal_mask(n)
    flat = int(np.argmax(sigma))
    best = sigma.flat[flat]
    ties = np.flatnonzero(sigma.ravel() == best) if n > 1 else np.array([flat])
    i1, i2 = np.divmod(ties, n)
    return _result(hist, (int(ks[_tie_mean(i1)]), int(ks[_tie_mean(i2)])),
                   float(best - m_g * m_g), var_g)


# -- the crop threshold of a frame -------------------------------------------------------
def level_of_exg(exg_value: float) -> float:
    """Grey level of an ExG value under the fixed ExG mapping of ``vision.indices``."""
    return 255.0 * exg_value / EXG_FULL_SCALE


def crop_threshold(hist: np.ndarray, cfg: DetectorConfig) -> tuple[str, OtsuResult, int]:
    """(method, Otsu result, crop threshold level) of a frame's histogram: pixels above
    the level are crop. The ExG floor ``crop_min_exg`` applies, and a frame without a
    separable crop class (``min_eta``) has none."""
    method, otsu = choose_classes(hist, cfg)
    k = otsu.crop_threshold
    if cfg.index == "exg":
        k = max(k, int(np.ceil(level_of_exg(cfg.crop_min_exg))) - 1)
    if otsu.eta < cfg.min_eta:
        k = 255  # no separable crop class: nothing is crop
    return method, otsu, k


def choose_classes(hist: np.ndarray, cfg: DetectorConfig) -> tuple[str, OtsuResult]:
    """Pick the threshold for one frame and apply the floors.

    ``otsu3`` and ``otsu2`` are used as configured. ``auto`` runs the three-class
    search and keeps it only when its middle class looks like a green distractor layer
    (duckweed, eutrophic water, light weeds): a real share of the pixels, green on
    average, with a clearly greener top class above it. Otherwise, on soil or clear
    water, the middle class is made of the crop's own paler pixels (leaf edges,
    shade), and splitting it off only thins the rows: two classes are used.
    """
    if cfg.method == "otsu2":
        return "otsu2", otsu2(hist)
    r3 = otsu3(hist)
    if cfg.method == "otsu3":
        return "otsu3", r3
    p_mid, m_mid, m_top = r3.class_prob[1], r3.class_mean[1], r3.class_mean[2]
    distractor = (p_mid >= cfg.auto_min_middle_prob
                  and m_mid >= level_of_exg(cfg.auto_min_middle_exg)
                  and m_top >= level_of_exg(cfg.auto_min_top_exg))
    return ("otsu3", r3) if distractor else ("otsu2", otsu2(hist))
