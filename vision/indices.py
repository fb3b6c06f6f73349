"""Colour vegetation indices mapped to L = 256 grey levels (paper section 2.1.1).

All indices are computed in float32 from the chromatic coordinates r = R/(R+G+B),
g = G/(R+G+B), b = B/(R+G+B), so a saturated green never wraps around to "not green"
(the uint8 cast of 2G - R - B that peers shipped).

Mapping to grey levels
----------------------
ExG = 2g - r - b lies in [-1, 2]; vegetation is ExG > 0. The paper does not say how it
maps ExG to 256 levels. Here the mapping is **fixed**, not per-frame:
``grey = 255 * clip(ExG, 0, exg_full_scale) / exg_full_scale`` with ``exg_full_scale = 1``.
A fixed scale keeps a grey level meaning the same greenness in every frame, so that a
floor on the crop threshold (``DetectorConfig.crop_min_exg``) is physical, and a frame
with no plants is not stretched until its noise looks like crops. Water sits near 0,
green distractors (duckweed, eutrophic water, light weeds) near 0.2-0.4 and rice near
0.4-0.8, so the three classes stay separable. Non-green pixels (ExG <= 0) all map to 0.

Very dark pixels have meaningless chromaticity; ``dark_floor`` (on the 0-765 scale of
R+G+B) is added to the denominator so that they fade toward 0 instead of flickering.
"""

from __future__ import annotations

import cv2
import numpy as np

INDICES = ("exg", "ndi", "cive", "veg")

EXG_FULL_SCALE = 1.0
DARK_FLOOR = 24.0


#: Every this many pixels across and down are looked at by :func:`has_colour`.
COLOUR_SAMPLE_STRIDE_PX = 8


def has_colour(bgr: np.ndarray) -> bool:
    """False for a frame whose channels are all equal (a monochrome or IR camera, or a
    grey file read as BGR): no colour index sees a plant in it, so it has no rows."""
    if bgr.ndim != 3 or bgr.shape[2] != 3:
        return False
    s = bgr[::COLOUR_SAMPLE_STRIDE_PX, ::COLOUR_SAMPLE_STRIDE_PX]
    return bool(np.any(s[..., 0] != s[..., 1]) or np.any(s[..., 1] != s[..., 2]))


def _check_bgr(bgr: np.ndarray) -> np.ndarray:
    if bgr.ndim != 3 or bgr.shape[2] != 3:
        raise ValueError(f"expected a BGR image of shape (H, W, 3), got {bgr.shape}")
    return bgr if bgr.dtype == np.float32 else bgr.astype(np.float32)


def _to_levels(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Linear map of [lo, hi] to [0, 255], clipped, as uint8."""
    scaled = (x - lo) * (255.0 / (hi - lo))
    return cv2.convertScaleAbs(cv2.max(scaled, 0.0))  # saturates at 255, never wraps


def exg_float(bgr: np.ndarray, dark_floor: float = DARK_FLOOR) -> np.ndarray:
    """Excess green ExG = 2g - r - b, float32 (H, W), in [-1, 2]."""
    f = _check_bgr(bgr)
    num = cv2.transform(f, np.array([[-1.0, 2.0, -1.0]], np.float32))
    den = cv2.transform(f, np.array([[1.0, 1.0, 1.0]], np.float32))
    return num / (den + dark_floor)


def exg(bgr: np.ndarray, full_scale: float = EXG_FULL_SCALE,
        dark_floor: float = DARK_FLOOR) -> np.ndarray:
    """ExG as uint8 grey levels (H, W): ``255 * clip(ExG, 0, full_scale) / full_scale``.

    Integer arithmetic in int16 (2G - R - B and R + G + B cannot overflow it), then one
    saturating division straight to uint8: negatives become 0, never wrap to bright."""
    if bgr.ndim != 3 or bgr.shape[2] != 3:
        raise ValueError(f"expected a BGR image of shape (H, W, 3), got {bgr.shape}")
    if bgr.dtype != np.uint8:
        return _to_levels(exg_float(bgr, dark_floor), 0.0, full_scale)
    b, g, r = cv2.split(bgr)
    g2 = cv2.add(g, g, dtype=cv2.CV_16S)
    rb = cv2.add(r, b, dtype=cv2.CV_16S)
    num = cv2.subtract(g2, rb)
    # Operands of one type: OpenCV's int16 + uint8 takes a slow path, 7x the time.
    den = cv2.add(rb, cv2.add(g, round(dark_floor), dtype=cv2.CV_16S))
    return cv2.divide(num, den, scale=255.0 / full_scale, dtype=cv2.CV_8U)


def ndi(bgr: np.ndarray) -> np.ndarray:
    """Normalised difference index (G - R) / (G + R) in [-1, 1], mapped to [0, 255]."""
    f = _check_bgr(bgr)
    g, r = f[..., 1], f[..., 2]
    return _to_levels((g - r) / (g + r + DARK_FLOOR), -1.0, 1.0)


def cive(bgr: np.ndarray) -> np.ndarray:
    """Colour index of vegetation extraction (Kataoka et al. 2003), negated so that
    vegetation is bright: ``-(0.441 R - 0.811 G + 0.385 B + 18.787)`` over [-60, 60]."""
    f = _check_bgr(bgr)
    c = cv2.transform(f, np.array([[0.385, -0.811, 0.441]], np.float32)) + 18.78745
    return _to_levels(-c, -60.0, 60.0)


def veg(bgr: np.ndarray, a: float = 0.667) -> np.ndarray:
    """Vegetative index (Hague et al. 2006) ``g / (r^a b^(1-a))``, log-mapped: 0 at
    VEG = 1 (grey), 255 at VEG = e^1.5."""
    f = _check_bgr(bgr) + 1.0
    v = f[..., 1] / (np.power(f[..., 2], a) * np.power(f[..., 0], 1.0 - a))
    return _to_levels(np.log(v), 0.0, 1.5)


def grey_index(bgr: np.ndarray, index: str = "exg") -> np.ndarray:
    """The named index as uint8 grey levels."""
    try:
        fn = {"exg": exg, "ndi": ndi, "cive": cive, "veg": veg}[index]
    except KeyError:
        raise ValueError(f"unknown index {index!r}; choose one of {INDICES}") from None
    return fn(bgr)
