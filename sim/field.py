"""A rice paddy laid out in its own ground frame, generated once and viewable from any pose.

Field frame: x along the rows (metres), y to their right, z down; the water is z = 0. Row
``i`` runs along ``y = row_y_m[i]`` from ``x = 0`` to ``x = row_length_m``. Everything that
lies on the water (mud, ripples, eutrophic tint, duckweed) is a top-down texture; everything
that stands up out of it (rice hills, weeds) is a set of 3-D leaf blades. A camera anywhere
sees the texture through the ground-plane homography and the blades through the full
perspective projection (``sim.render``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from paddypilot.sim.levels import Appearance

#: Sample points along one leaf blade (base to tip).
BLADE_POINTS = 5


@dataclass(frozen=True)
class FieldLayout:
    """Geometry of the planting. Defaults are a machine-transplanted paddy."""

    row_spacing_m: float = 0.30
    hill_spacing_m: float = 0.15
    n_rows: int = 13
    row_length_m: float = 6.0
    headland_m: float = 2.0
    side_margin_m: float = 2.0
    plant_height_m: float = 0.18
    blades_per_hill: int = 10
    blade_width_m: float = 0.006
    hill_radius_m: float = 0.025
    position_jitter_m: float = 0.015
    gap_rate_per_m: float = 0.15
    gap_length_hills: tuple[int, int] = (2, 5)
    missing_hill_prob: float = 0.04
    misplaced_per_row_m: float = 0.03
    texture_m_per_px: float = 0.005

    def __post_init__(self) -> None:
        for name in ("row_spacing_m", "hill_spacing_m", "row_length_m", "plant_height_m",
                     "texture_m_per_px"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.n_rows < 1:
            raise ValueError(f"n_rows must be >= 1, got {self.n_rows}")

    @property
    def row_y_m(self) -> np.ndarray:
        """Lateral position of each row, centred on y = 0, shape (n_rows,)."""
        return (np.arange(self.n_rows) - (self.n_rows - 1) / 2.0) * self.row_spacing_m

    def lane_centre_y_m(self, lane: int) -> float:
        """Centre line of lane ``lane``, between rows ``lane`` and ``lane + 1``."""
        return float(self.row_y_m[0] + (lane + 0.5) * self.row_spacing_m)


@dataclass
class Blades:
    """Leaf blades of the field, grouped by plant (``start[i]:start[i+1]``)."""

    points_m: np.ndarray  # (B, BLADE_POINTS, 3) field frame
    base_m: np.ndarray  # (P, 2) plant base
    start: np.ndarray  # (P + 1,) blade index of each plant's first blade
    color_bgr: np.ndarray  # (P, 3) uint8, lower half of the plant
    tip_color_bgr: np.ndarray  # (P, 3) uint8
    width_m: np.ndarray  # (P,) blade width


@dataclass
class PaddyField:
    """A generated field: its layout, plants, distractors and floating texture."""

    layout: FieldLayout
    appearance: Appearance
    seed: int
    plants: Blades
    texture_bgr: np.ndarray  # top-down image of the water surface
    texture_origin_m: tuple[float, float]  # field (x, y) of texture pixel (0, 0)
    hill_rows: np.ndarray = field(repr=False)  # (P,) row index, -1 misplaced, -2 weed

    @property
    def texture_m_per_px(self) -> float:
        return self.layout.texture_m_per_px


# ---------------------------------------------------------------------------------------
def _hill_positions(layout: FieldLayout, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Rice hill bases (N, 2) and their row index; gaps and missing hills removed."""
    xs = np.arange(layout.hill_spacing_m / 2, layout.row_length_m, layout.hill_spacing_m)
    bases, rows = [], []
    for i, y in enumerate(layout.row_y_m):
        keep = rng.random(len(xs)) >= layout.missing_hill_prob
        n_gaps = rng.poisson(layout.gap_rate_per_m * layout.row_length_m)
        for _ in range(n_gaps):
            start = rng.integers(0, len(xs))
            keep[start : start + rng.integers(*layout.gap_length_hills, endpoint=True)] = False
        n = int(keep.sum())
        jitter = rng.normal(0.0, layout.position_jitter_m, size=(n, 2))
        bases.append(np.column_stack((xs[keep], np.full(n, y))) + jitter)
        rows.append(np.full(n, i))
    # Seedlings dropped between rows by the transplanter.
    area = layout.row_length_m * layout.n_rows
    n_mis = rng.poisson(layout.misplaced_per_row_m * area)
    if n_mis:
        lane = rng.integers(0, max(layout.n_rows - 1, 1), n_mis)
        y = layout.row_y_m[0] + (lane + rng.uniform(0.3, 0.7, n_mis)) * layout.row_spacing_m
        x = rng.uniform(0, layout.row_length_m, n_mis)
        bases.append(np.column_stack((x, y)))
        rows.append(np.full(n_mis, -1))
    return np.concatenate(bases), np.concatenate(rows)


def _make_blades(
    bases: np.ndarray,
    n_blades: int,
    height_m: np.ndarray,
    spread_m: float,
    elevation_deg: tuple[float, float],
    rng: np.random.Generator,
) -> np.ndarray:
    """Curved leaf blades rising from each base, shape (P * n_blades, BLADE_POINTS, 3).

    Each blade leaves the water at a random azimuth and elevation and droops toward its
    tip (the elevation falls by up to 40 deg along the blade), which is what makes a
    seedling look like a tuft rather than a disc."""
    p = len(bases)
    az = rng.uniform(0, 2 * math.pi, (p, n_blades))
    el0 = np.radians(rng.uniform(*elevation_deg, (p, n_blades)))
    droop = np.radians(rng.uniform(5, 40, (p, n_blades)))
    length = height_m[:, None] * rng.uniform(0.7, 1.15, (p, n_blades)) / np.sin(el0)
    off = rng.uniform(0, spread_m, (p, n_blades))
    s = np.linspace(0.0, 1.0, BLADE_POINTS)
    el = el0[..., None] - droop[..., None] * s**2  # (p, b, s)
    # Integrate the direction along the blade (simple Euler over the samples).
    ds = length[..., None] / (BLADE_POINTS - 1)
    horiz = np.cumsum(np.concatenate([np.zeros((p, n_blades, 1)), (np.cos(el) * ds)[..., :-1]],
                                     axis=-1), axis=-1)
    up = np.cumsum(np.concatenate([np.zeros((p, n_blades, 1)), (np.sin(el) * ds)[..., :-1]],
                                  axis=-1), axis=-1)
    r = off[..., None] + horiz
    x = bases[:, 0, None, None] + r * np.cos(az)[..., None]
    y = bases[:, 1, None, None] + r * np.sin(az)[..., None]
    z = -up  # z down: blades rise to negative z
    return np.stack((x, y, z), axis=-1).reshape(p * n_blades, BLADE_POINTS, 3)


def _vary_colour(base_bgr: tuple[int, int, int], n: int, spread: float,
                 rng: np.random.Generator) -> np.ndarray:
    gain = rng.normal(1.0, spread, (n, 1))
    tint = rng.normal(1.0, spread / 2, (n, 3))
    return np.clip(np.asarray(base_bgr, float)[None] * gain * tint, 0, 255).astype(np.uint8)


def _smooth_noise(shape: tuple[int, int], scale_px: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-std noise with features of about ``scale_px`` pixels."""
    small = (max(2, int(shape[0] / scale_px) + 2), max(2, int(shape[1] / scale_px) + 2))
    n = rng.standard_normal(small).astype(np.float32)
    big = cv2.resize(n, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    return (big - big.mean()) / (big.std() + 1e-6)


def _water_texture(layout: FieldLayout, app: Appearance,
                   rng: np.random.Generator) -> tuple[np.ndarray, tuple[float, float]]:
    """Top-down texture of the water surface: mud, ripples, eutrophic tint, duckweed."""
    res = layout.texture_m_per_px
    margin, side = layout.headland_m, layout.side_margin_m
    x0, y0 = -margin, float(layout.row_y_m[0]) - side
    w_m = layout.row_length_m + 2 * margin
    h_m = (layout.n_rows - 1) * layout.row_spacing_m + 2 * side
    h_px, w_px = math.ceil(h_m / res), math.ceil(w_m / res)  # rows = field y
    low = _smooth_noise((h_px, w_px), 0.6 / res, rng)
    mid = _smooth_noise((h_px, w_px), 0.08 / res, rng)
    shade = 1.0 + app.water_variation * (0.7 * low + 0.3 * mid)
    # Each channel is mud x gain + tint x tint_weight: one-channel maps, merged at the
    # end (numpy's passes over a trailing axis of three are several times slower).
    gain = shade.copy()
    # Ripples: two wave trains of a few centimetres' wavelength.
    xs, ys = np.arange(w_px, dtype=np.float32), np.arange(h_px, dtype=np.float32)
    for _ in range(2):
        k = 2 * math.pi / (rng.uniform(0.03, 0.09) / res)
        a = rng.uniform(0, math.pi)
        phase = (k * math.cos(a) * xs)[None, :] + (k * math.sin(a) * ys)[:, None]
        gain *= 1.0 + app.ripple_amplitude * np.sin(phase + 0.5 * mid)
    channels = [gain * np.float32(c) for c in app.water_bgr]  # mud
    # Eutrophic water: a green tint in blotches.
    if app.eutrophic_strength > 0:
        blotch = np.clip(0.5 + 0.6 * _smooth_noise((h_px, w_px), 0.5 / res, rng), 0, 1)
        tint = app.eutrophic_strength * blotch
        tint_weight = tint * shade
        keep = 1 - tint
        channels = [ch * keep + tint_weight * c
                    for ch, c in zip(channels, app.eutrophic_bgr, strict=True)]
    # Duckweed: fronds of a few millimetres in drifting patches.
    if app.duckweed_cover > 0:
        patch = _smooth_noise((h_px, w_px), app.duckweed_patch_m / res, rng)
        thresh = np.quantile(patch[:: 8, :: 8], 1.0 - app.duckweed_cover)
        density = np.clip((patch - thresh) * 2.0, 0, 1) * 0.35
        seeds = (rng.random((h_px, w_px), dtype=np.float32) < density).astype(np.uint8)
        fronds = cv2.dilate(seeds, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2, 2)))
        colour = _vary_colour(app.duckweed_bgr, 1, 0.0, rng)[0].astype(np.float32)
        m = fronds.astype(bool)
        variation = 1.0 + 0.12 * mid[m]
        for ch, c in zip(channels, colour, strict=True):
            ch[m] = c * variation
    tex = cv2.merge([np.clip(ch, 0, 255).astype(np.uint8) for ch in channels])
    return tex, (x0, y0)


def generate_field(layout: FieldLayout, appearance: Appearance, seed: int) -> PaddyField:
    """Lay out the rice hills, weeds and water of a field, deterministically for a seed."""
    rng = np.random.default_rng(seed)
    bases, rows = _hill_positions(layout, rng)
    heights = layout.plant_height_m * rng.uniform(0.8, 1.2, len(bases))
    rice = _make_blades(bases, layout.blades_per_hill, heights, layout.hill_radius_m,
                        (55, 85), rng)
    rice_col = _vary_colour(appearance.rice_bgr, len(bases), appearance.rice_colour_spread, rng)
    rice_tip = _vary_colour(appearance.rice_tip_bgr, len(bases), appearance.rice_colour_spread,
                            rng)
    # Weeds: lower, broader, lighter tufts, between rows and inside them.
    area = layout.row_length_m * layout.n_rows * layout.row_spacing_m
    n_weed = rng.poisson(appearance.weeds_per_m2 * area)
    wx = rng.uniform(0, layout.row_length_m, n_weed)
    in_row = rng.random(n_weed) < appearance.weed_in_row_fraction
    lane = rng.integers(0, layout.n_rows, n_weed)
    wy = layout.row_y_m[0] + lane * layout.row_spacing_m + np.where(
        in_row, rng.normal(0, 0.03, n_weed),
        rng.uniform(0.25, 0.75, n_weed) * layout.row_spacing_m)
    wbase = np.column_stack((wx, wy))
    wh = layout.plant_height_m * rng.uniform(0.25, 0.6, n_weed)
    weeds = _make_blades(wbase, layout.blades_per_hill, wh, 0.02, (25, 60), rng)
    weed_col = _vary_colour(appearance.weed_bgr, n_weed, 0.12, rng)
    weed_tip = _vary_colour(appearance.weed_bgr, n_weed, 0.12, rng)

    n_rice = len(bases)
    nb = layout.blades_per_hill
    plants = Blades(
        points_m=np.concatenate((rice, weeds)) if n_weed else rice,
        base_m=np.concatenate((bases, wbase)),
        start=np.arange(n_rice + n_weed + 1) * nb,
        color_bgr=np.concatenate((rice_col, weed_col)),
        tip_color_bgr=np.concatenate((rice_tip, weed_tip)),
        width_m=np.concatenate((np.full(n_rice, layout.blade_width_m),
                                np.full(n_weed, layout.blade_width_m * 1.6))),
    )
    texture, origin = _water_texture(layout, appearance, rng)
    return PaddyField(layout, appearance, seed, plants, texture, origin,
                      hill_rows=np.concatenate((rows, np.full(n_weed, -2))))
