"""Appearance of a synthetic paddy and the paper's three interference levels.

Each level is a documented recipe of :class:`Appearance` knobs (colours are BGR, 0-255):

``weak``
    Clear, muddy water with sky reflection and mild glare; a few small duckweed patches
    (3 % cover); sparse weeds between rows; mild sensor noise, high JPEG quality.
``moderate``
    Duckweed patches over ~15 % of the water, a faint eutrophic tint, weeds between and
    inside the rows, stronger glare, some blur.
``strong``
    Eutrophic green water (the paper's Figure 7), duckweed over ~35 % of the water, many
    weeds inside the rows, a strong sun glint, dimmer and colour-cast light, more noise,
    blur and JPEG loss.

Green distractors are lighter (more red) than rice, so that their ExG lies between the
water's and the crop's: the three-class structure the treble-classification Otsu is for.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

LEVELS = ("weak", "moderate", "strong")


@dataclass(frozen=True)
class Appearance:
    """Every knob of the look of a field and of its camera."""

    water_bgr: tuple[int, int, int] = (78, 98, 112)
    water_variation: float = 0.12
    ripple_amplitude: float = 0.03
    sky_bgr: tuple[int, int, int] = (225, 215, 205)
    sky_reflection: float = 0.25
    glare_strength: float = 0.3
    glare_radius_frac: float = 0.15
    eutrophic_strength: float = 0.0
    eutrophic_bgr: tuple[int, int, int] = (70, 125, 105)
    duckweed_cover: float = 0.03
    duckweed_patch_m: float = 0.25
    duckweed_bgr: tuple[int, int, int] = (80, 180, 150)
    rice_bgr: tuple[int, int, int] = (45, 125, 60)
    rice_tip_bgr: tuple[int, int, int] = (60, 160, 95)
    rice_colour_spread: float = 0.08
    weeds_per_m2: float = 0.5
    weed_in_row_fraction: float = 0.2
    weed_bgr: tuple[int, int, int] = (70, 160, 125)
    brightness: tuple[float, float] = (0.9, 1.1)
    white_balance_spread: float = 0.04
    noise_sigma: float = 2.0
    blur_sigma_px: float = 0.0
    jpeg_quality: int = 95

    def __post_init__(self) -> None:
        for name in ("duckweed_cover", "eutrophic_strength", "weed_in_row_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in [1, 100], got {self.jpeg_quality}")


_WEAK = Appearance()
_RECIPES: dict[str, Appearance] = {
    "weak": _WEAK,
    "moderate": replace(
        _WEAK,
        duckweed_cover=0.15,
        eutrophic_strength=0.15,
        weeds_per_m2=2.0,
        weed_in_row_fraction=0.35,
        glare_strength=0.45,
        noise_sigma=3.0,
        blur_sigma_px=0.6,
        jpeg_quality=88,
    ),
    "strong": replace(
        _WEAK,
        duckweed_cover=0.35,
        eutrophic_strength=0.6,
        weeds_per_m2=4.0,
        weed_in_row_fraction=0.5,
        glare_strength=0.6,
        sky_reflection=0.3,
        brightness=(0.7, 1.2),
        white_balance_spread=0.08,
        noise_sigma=4.5,
        blur_sigma_px=1.0,
        jpeg_quality=75,
    ),
}


def appearance_for(level: str, **overrides: object) -> Appearance:
    """The recipe of ``level`` (weak, moderate, strong), with any knob overridden."""
    try:
        base = _RECIPES[level]
    except KeyError:
        raise ValueError(f"unknown interference level {level!r}; choose one of {LEVELS}") from None
    return replace(base, **overrides) if overrides else base
