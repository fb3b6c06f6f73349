"""Temporal filtering of the guidance measurements, with outlier rejection and loss.

Each of heading error and cross-track error is tracked by a constant-velocity Kalman
filter (state: value and rate), driven by the capture timestamps of the frames:

    predict:  x <- F x,  P <- F P F' + Q,   F = [[1, dt], [0, 1]],
              Q = q [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]   (random acceleration q = a^2)
    update:   innovation y = z - x0, S = P00 + R,  R = (sigma / confidence)^2

A measurement whose normalised innovation |y| / sqrt(S) exceeds ``gate_sigma`` in
either channel is rejected as an outlier; ``reset_after_outliers`` rejections in a row
mean the filter, not the measurement, is wrong, and it restarts on the measurement.
Without accepted measurements the filter coasts on its prediction, with the rates
decaying (time constant ``COAST_RATE_DECAY_S``) so that a last bad rate is not
extrapolated into a turn; after ``lost_after_s`` it declares the rows lost and forgets
its state.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from guidance.config import GuidanceConfig
from guidance.errors import Measurement

#: While coasting, the rates decay with this time constant (s).
COAST_RATE_DECAY_S = 0.3


class RowState(enum.Enum):
    SEARCHING = "searching"  # never had rows, or lost them and not yet re-acquired
    TRACKING = "tracking"  # the latest measurement was accepted
    COASTING = "coasting"  # no usable measurement lately, still within lost_after_s
    LOST = "lost"  # coasted for lost_after_s: rows lost


@dataclass(frozen=True)
class Estimate:
    """The filtered errors at time ``t_s``; values are None in SEARCHING and LOST."""

    t_s: float
    state: RowState
    heading_err_deg: float | None
    xte_m: float | None
    heading_rate_deg_s: float | None
    xte_rate_m_s: float | None
    confidence: float
    accepted: bool
    outlier: bool

    @property
    def valid(self) -> bool:
        return self.state in (RowState.TRACKING, RowState.COASTING)


class _CV1D:
    """Constant-velocity Kalman filter of one quantity."""

    def __init__(self, value: float, var: float, rate_var: float) -> None:
        self.x = np.array([value, 0.0])
        self.p = np.diag([var, rate_var])

    def predict(self, dt: float, accel: float, rate_decay_s: float | None = None) -> None:
        if rate_decay_s is not None:  # coasting: do not extrapolate a rate for long
            self.x[1] *= math.exp(-dt / rate_decay_s)
        f = np.array([[1.0, dt], [0.0, 1.0]])
        q = accel**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        self.x = f @ self.x
        self.p = f @ self.p @ f.T + q

    def innovation(self, z: float, r: float) -> tuple[float, float]:
        return z - self.x[0], self.p[0, 0] + r

    def update(self, z: float, r: float) -> None:
        y, s = self.innovation(z, r)
        k = self.p[:, 0] / s
        self.x = self.x + k * y
        self.p = self.p - np.outer(k, self.p[0, :])


class GuidanceFilter:
    """Feed it one measurement (or None) per frame, in capture-time order."""

    def __init__(self, config: GuidanceConfig | None = None) -> None:
        self.config = config or GuidanceConfig()
        self._xte: _CV1D | None = None
        self._hdg: _CV1D | None = None
        self._t: float | None = None
        self._last_accept: float | None = None
        self._outliers = 0
        self._ever = False
        self.rejected_outliers = 0
        self.out_of_order = 0

    def current_xte_m(self) -> float | None:
        """The tracked cross-track error, None while nothing is tracked."""
        return None if self._xte is None else float(self._xte.x[0])

    def reset(self) -> None:
        self._xte = self._hdg = None
        self._last_accept = None
        self._outliers = 0

    def _start(self, m: Measurement, t: float) -> None:
        c = self.config
        self._xte = _CV1D(m.xte_m, c.xte_noise_m**2, 0.1**2)
        self._hdg = _CV1D(m.heading_err_deg, c.heading_noise_deg**2, 5.0**2)
        self._last_accept = t
        self._outliers = 0
        self._ever = True

    def step(self, t_s: float, m: Measurement | None) -> Estimate:
        """Advance to capture time ``t_s`` with this frame's measurement (None: no rows).

        A timestamp older than the previous one is counted and treated as "now": time
        never runs backwards inside the filter."""
        c = self.config
        if self._t is not None and t_s < self._t:
            self.out_of_order += 1
            t_s = self._t
        dt = 0.0 if self._t is None else t_s - self._t
        self._t = t_s
        usable = m is not None and m.confidence >= c.min_confidence and all(
            math.isfinite(v) for v in (m.xte_m, m.heading_err_deg))
        if self._xte is None or self._hdg is None:
            if usable:
                assert m is not None
                self._start(m, t_s)
                return self._estimate(t_s, RowState.TRACKING, m.confidence, True, False)
            state = RowState.LOST if self._ever else RowState.SEARCHING
            return self._estimate(t_s, state, 0.0, False, False)
        if dt > 0:
            coasting = self._last_accept is not None and t_s - self._last_accept > dt + 1e-9
            decay = COAST_RATE_DECAY_S if coasting else None
            self._xte.predict(dt, c.xte_accel_m_s2, decay)
            self._hdg.predict(dt, c.heading_accel_deg_s2, decay)
        accepted = outlier = False
        conf = 0.0
        if usable:
            assert m is not None
            conf = m.confidence
            r_x = (c.xte_noise_m / conf) ** 2
            r_h = (c.heading_noise_deg / conf) ** 2
            yx, sx = self._xte.innovation(m.xte_m, r_x)
            yh, sh = self._hdg.innovation(m.heading_err_deg, r_h)
            if abs(yx) / math.sqrt(sx) > c.gate_sigma or abs(yh) / math.sqrt(sh) > c.gate_sigma:
                outlier = True
                self.rejected_outliers += 1
                self._outliers += 1
                if self._outliers >= c.reset_after_outliers:
                    self._start(m, t_s)
                    return self._estimate(t_s, RowState.TRACKING, conf, True, False)
            else:
                self._xte.update(m.xte_m, r_x)
                self._hdg.update(m.heading_err_deg, r_h)
                self._last_accept = t_s
                self._outliers = 0
                accepted = True
        assert self._last_accept is not None
        if accepted:
            return self._estimate(t_s, RowState.TRACKING, conf, True, False)
        if t_s - self._last_accept >= c.lost_after_s - 1e-9:  # float sums of frame steps
            self.reset()
            return self._estimate(t_s, RowState.LOST, 0.0, False, outlier)
        return self._estimate(t_s, RowState.COASTING, conf, False, outlier)

    def _estimate(self, t: float, state: RowState, conf: float, accepted: bool,
                  outlier: bool) -> Estimate:
        if self._xte is None or self._hdg is None or state in (RowState.LOST,
                                                                 RowState.SEARCHING):
            return Estimate(t, state, None, None, None, None, conf, accepted, outlier)
        return Estimate(t, state, float(self._hdg.x[0]), float(self._xte.x[0]),
                        float(self._hdg.x[1]), float(self._xte.x[1]), conf, accepted,
                        outlier)
