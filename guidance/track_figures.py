"""Figures of a stretch of track: how far off the lane centre the vehicle ran.

One place for the cross-track RMS, the largest error and the share of time within the
lane, which the demo's summary, the report of a run's log, the benchmarks and the tests
all quote (each under the keys it has always written), the percentile of a possibly
empty sample, and a sample's median and robust spread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


def percentile(values: ArrayLike, q: float) -> float | None:
    """The ``q``-th percentile of ``values``, None when there are none."""
    a = np.asarray(values, float)
    return float(np.percentile(a, q)) if a.size else None


#: The median absolute deviation times this is a normal sample's standard deviation.
MAD_TO_SD = 1.4826


def median_and_spread(values: ArrayLike) -> tuple[float, float]:
    """The median of ``values`` and their robust spread (``MAD_TO_SD`` times the median
    absolute deviation): a few wild values (a phantom lane, a frame's stray VP) move
    neither. ValueError when there are none."""
    a = np.asarray(values, float)
    if not a.size:
        raise ValueError("no values to take the median and spread of")
    med = float(np.median(a))
    return med, float(MAD_TO_SD * np.median(np.abs(a - med)))


@dataclass(frozen=True)
class TrackFigures:
    """Cross-track figures (m) of ``samples`` errors: RMS, largest magnitude, and the
    share within half a lane of the centre (None without a lane width or samples)."""

    samples: int
    rms_m: float | None
    max_m: float | None
    in_lane_fraction: float | None


def track_figures(xte_m: ArrayLike, lane_width_m: float | None = None) -> TrackFigures:
    """The figures of cross-track errors ``xte_m`` (signed, m) in a lane this wide."""
    e = np.asarray(xte_m, float)
    if not e.size:
        return TrackFigures(0, None, None, None)
    inside = float(np.mean(np.abs(e) < lane_width_m / 2.0)) if lane_width_m else None
    return TrackFigures(int(e.size), float(np.sqrt(np.mean(e ** 2))),
                        float(np.abs(e).max()), inside)
