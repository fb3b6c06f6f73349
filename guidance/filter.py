"""Temporal filtering of the guidance measurements, with outlier rejection and loss.

Two models behind one state machine:

* with the vehicle's pose at each frame (the autopilot's local position and attitude),
  the lane's centre line is tracked in the local frame (:mod:`guidance.tracker`): the
  errors at any moment come from that line and the pose then, so the vehicle's own
  motion reaches the steering without the camera's latency or any filter lag;
* without a pose (a recording, a vehicle without a position estimate), each of heading
  error and cross-track error is tracked by a constant-velocity Kalman filter (state:
  value and rate), driven by the capture timestamps:

      predict:  x <- F x,  P <- F P F' + Q,   F = [[1, dt], [0, 1]],
                Q = q [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]   (random acceleration q = a^2)
      update:   innovation y = z - x0, S = P00 + R

Measurement noise is R = (sigma / confidence)^2 per channel. A measurement whose
normalised innovation |y| / sqrt(S) exceeds ``gate_sigma`` in either channel is rejected
as an outlier; ``reset_after_outliers`` rejections in a row mean the filter, not the
measurement, is wrong, and it restarts on the measurement. Without accepted
measurements the estimate coasts (the line stays where it was seen; the error filters
coast on their prediction with their rates decaying, time constant
``COAST_RATE_DECAY_S``); after ``lost_after_s`` the rows are declared lost, or after
``coast_limit_s`` when the caller allows a tracked line to coast longer (the rows seen
earlier still go on ahead of the vehicle).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from paddypilot.guidance.config import GuidanceConfig
from paddypilot.guidance.measurement import Measurement
from paddypilot.guidance.tracker import LaneLineFilter
from paddypilot.guidance.types import VehiclePose

#: While coasting, the rates of the error filters decay with this time constant (s).
COAST_RATE_DECAY_S = 0.3


class RowState(enum.Enum):
    SEARCHING = "searching"  # never had rows, or lost them and not yet re-acquired
    TRACKING = "tracking"  # the latest measurement was accepted
    COASTING = "coasting"  # no usable measurement lately, still within lost_after_s
    LOST = "lost"  # coasted for lost_after_s: rows lost


@dataclass(frozen=True)
class Estimate:
    """The filtered errors at time ``t_s``; values are None in SEARCHING and LOST.

    ``line`` is True when they come from the lane line tracked in the local frame."""

    t_s: float
    state: RowState
    heading_err_deg: float | None
    xte_m: float | None
    confidence: float
    accepted: bool
    outlier: bool
    line: bool = False

    @property
    def valid(self) -> bool:
        return self.state in (RowState.TRACKING, RowState.COASTING)


class _CV1D:
    """Constant-velocity Kalman filter of one quantity."""

    def __init__(self, value: float, var: float, rate_var: float) -> None:
        self.x = np.array([value, 0.0])
        self.p = np.diag([var, rate_var])

    def predicted(self, dt: float, rate_decay_s: float | None = None) -> float:
        rate = self.x[1] * (math.exp(-dt / rate_decay_s) if rate_decay_s else 1.0)
        return float(self.x[0] + rate * dt)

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


class _ErrorFilters:
    """The pose-less model: heading and cross-track error, each a CV filter."""

    line = False

    def __init__(self, c: GuidanceConfig, t_s: float, m: Measurement) -> None:
        self.c = c
        self.t = t_s
        self.xte = _CV1D(m.xte_m, c.xte_noise_at_spacing_m**2, 0.1**2)
        self.hdg = _CV1D(m.heading_err_deg, c.heading_noise_deg**2, 5.0**2)

    def predict(self, t_s: float, coasting: bool) -> None:
        dt = t_s - self.t
        if dt > 0:
            decay = COAST_RATE_DECAY_S if coasting else None
            self.xte.predict(dt, self.c.xte_accel_m_s2, decay)
            self.hdg.predict(dt, self.c.heading_accel_deg_s2, decay)
            self.t = t_s

    def gate(self, m: Measurement, pose: VehiclePose | None, r: tuple[float, float]) -> float:
        yx, sx = self.xte.innovation(m.xte_m, r[0])
        yh, sh = self.hdg.innovation(m.heading_err_deg, r[1])
        return max(abs(yx) / math.sqrt(sx), abs(yh) / math.sqrt(sh))

    def update(self, m: Measurement, pose: VehiclePose | None, r: tuple[float, float]) -> None:
        self.xte.update(m.xte_m, r[0])
        self.hdg.update(m.heading_err_deg, r[1])

    def errors(self, t_s: float, pose: VehiclePose | None, coasting: bool
               ) -> tuple[float, float]:
        dt = max(t_s - self.t, 0.0)
        decay = COAST_RATE_DECAY_S if coasting else None
        return self.xte.predicted(dt, decay), self.hdg.predicted(dt, decay)


class _LineModel:
    """The model with a pose: the lane line in the local frame."""

    line = True

    def __init__(self, c: GuidanceConfig, t_s: float, m: Measurement, pose: VehiclePose,
                 r: tuple[float, float]) -> None:
        self.f = LaneLineFilter(c.line_offset_walk_m, c.line_direction_walk_deg)
        self.f.start(t_s, pose, m.xte_m, m.heading_err_deg, r[0], r[1])

    def predict(self, t_s: float, coasting: bool) -> None:
        self.f.predict(t_s)

    @staticmethod
    def _r(r: tuple[float, float]) -> tuple[float, float]:
        return r[0], math.radians(1.0) ** 2 * r[1]

    def gate(self, m: Measurement, pose: VehiclePose | None, r: tuple[float, float]) -> float:
        assert pose is not None
        y, s = self.f.innovation(pose, m.xte_m, m.heading_err_deg, self._r(r))
        return max(abs(y[0]) / math.sqrt(s[0]), abs(y[1]) / math.sqrt(s[3]))

    def update(self, m: Measurement, pose: VehiclePose | None, r: tuple[float, float]) -> None:
        assert pose is not None
        self.f.update(pose, m.xte_m, m.heading_err_deg, self._r(r))

    def errors(self, t_s: float, pose: VehiclePose | None, coasting: bool
               ) -> tuple[float, float] | None:
        return None if pose is None else self.f.errors(pose)


class GuidanceFilter:
    """Feed it one measurement (or None) per frame, in capture-time order, with the
    vehicle's pose at capture when known (:meth:`step`); ask for the estimate at any
    later moment with :meth:`tick`."""

    def __init__(self, config: GuidanceConfig | None = None) -> None:
        self.config = config or GuidanceConfig()
        self.model: _ErrorFilters | _LineModel | None = None
        self._t: float | None = None
        self._last_accept: float | None = None
        self._coasting = False
        self._outliers = 0
        self._ever = False
        self.rejected_outliers = 0
        self.out_of_order = 0
        #: When set, a tracked line is declared lost only after this long without an
        #: accepted measurement (instead of ``lost_after_s``).
        self.coast_limit_s: float | None = None

    def _lost(self, t_s: float) -> bool:
        assert self._last_accept is not None
        limit = self.config.lost_after_s
        if self.coast_limit_s is not None and isinstance(self.model, _LineModel):
            limit = max(limit, self.coast_limit_s)
        return t_s - self._last_accept >= limit - 1e-9  # float sums of frame steps

    @property
    def line(self) -> LaneLineFilter | None:
        """The lane line being tracked in the local frame, if any."""
        return self.model.f if isinstance(self.model, _LineModel) else None

    def current_xte_m(self, pose: VehiclePose | None = None) -> float | None:
        """The tracked cross-track error (of a vehicle at ``pose``, for a tracked line);
        None while nothing is tracked."""
        if self.model is None or self._t is None:
            return None
        e = self.model.errors(self._t, pose, self._coasting)
        return None if e is None else e[0]

    def translate(self, dn_m: float, de_m: float) -> None:
        """The local frame jumped by (dn, de): the tracked line goes with it."""
        if isinstance(self.model, _LineModel):
            self.model.f.translate(dn_m, de_m)

    def shift_lane(self, offset_m: float) -> None:
        """Move what is tracked across the lane by ``offset_m`` (whole row spacings: the
        vehicle is now in the neighbouring lane)."""
        if isinstance(self.model, _LineModel):
            self.model.f.shift(offset_m)
        elif isinstance(self.model, _ErrorFilters):
            self.model.xte.x[0] += offset_m

    def reset(self) -> None:
        self.model = None
        self._last_accept = None
        self._outliers = 0
        self._coasting = False

    def _noise(self, m: Measurement) -> tuple[float, float]:
        c = self.config
        return (c.xte_noise_at_spacing_m / m.confidence) ** 2, \
            (c.heading_noise_deg / m.confidence) ** 2

    def _start(self, m: Measurement, t: float, pose: VehiclePose | None) -> None:
        c = self.config
        self.model = (_LineModel(c, t, m, pose, (c.xte_noise_at_spacing_m**2,
                                                 c.heading_noise_deg**2))
                      if pose is not None else _ErrorFilters(c, t, m))
        self._last_accept = t
        self._outliers = 0
        self._coasting = False
        self._ever = True

    def step(self, t_s: float, m: Measurement | None, pose: VehiclePose | None = None
             ) -> Estimate:
        """Advance to capture time ``t_s`` with this frame's measurement (None: no rows)
        and the vehicle's ``pose`` at that moment.

        A timestamp older than the previous one is counted and treated as "now": time
        never runs backwards inside the filter. A tracked line needs the pose: a frame
        without it is not used (the estimate coasts)."""
        c = self.config
        if self._t is not None and t_s < self._t:
            self.out_of_order += 1
            t_s = self._t
        self._t = t_s
        usable = m is not None and m.confidence >= c.min_confidence and all(
            math.isfinite(v) for v in (m.xte_m, m.heading_err_deg))
        if self.model is None:
            if usable:
                assert m is not None
                self._start(m, t_s, pose)
                return self._estimate(t_s, pose, RowState.TRACKING, m.confidence, True, False)
            state = RowState.LOST if self._ever else RowState.SEARCHING
            return self._estimate(t_s, pose, state, 0.0, False, False)
        if self.model.line != (pose is not None) and usable:
            # The pose came (the first frames may precede it), or went (the autopilot no
            # longer trusts its position): track with what there is, from this
            # measurement on. Without a pose that is vision alone.
            assert m is not None
            self._start(m, t_s, pose)
            return self._estimate(t_s, pose, RowState.TRACKING, m.confidence, True, False)
        assert self._last_accept is not None
        self._coasting = t_s - self._last_accept > 0.0 and not usable
        self.model.predict(t_s, self._coasting)
        accepted = outlier = False
        conf = 0.0
        if usable:
            assert m is not None
            conf = m.confidence
            r = self._noise(m)
            if self.model.gate(m, pose, r) > c.gate_sigma:
                outlier = True
                self.rejected_outliers += 1
                self._outliers += 1
                if self._outliers >= c.reset_after_outliers:
                    self._start(m, t_s, pose)
                    return self._estimate(t_s, pose, RowState.TRACKING, conf, True, False)
            else:
                self.model.update(m, pose, r)
                self._last_accept = t_s
                self._outliers = 0
                accepted = True
        if accepted:
            self._coasting = False
            return self._estimate(t_s, pose, RowState.TRACKING, conf, True, False)
        self._coasting = True
        if self._lost(t_s):
            self.reset()
            return self._estimate(t_s, pose, RowState.LOST, 0.0, False, outlier)
        return self._estimate(t_s, pose, RowState.COASTING, conf, False, outlier)

    def tick(self, t_s: float, pose: VehiclePose | None = None,
             confidence: float = 0.0) -> Estimate:
        """The estimate at ``t_s`` (no new frame), for a vehicle at ``pose``; the rows are
        declared lost once ``lost_after_s`` (or ``coast_limit_s``) passed without an
        accepted measurement."""
        if self.model is None or self._last_accept is None:
            state = RowState.LOST if self._ever else RowState.SEARCHING
            return self._estimate(t_s, pose, state, 0.0, False, False)
        if self._lost(t_s):
            self.reset()
            return self._estimate(t_s, pose, RowState.LOST, 0.0, False, False)
        state = RowState.COASTING if self._coasting else RowState.TRACKING
        return self._estimate(t_s, pose, state, confidence, False, False)

    def _estimate(self, t: float, pose: VehiclePose | None, state: RowState, conf: float,
                  accepted: bool, outlier: bool) -> Estimate:
        if self.model is None or state in (RowState.LOST, RowState.SEARCHING):
            return Estimate(t, state, None, None, conf, accepted, outlier)
        e = self.model.errors(t, pose, state is RowState.COASTING)
        if e is None:  # a tracked line, and no pose to see it from
            return Estimate(t, RowState.COASTING, None, None, conf, accepted, outlier, True)
        return Estimate(t, state, e[1], e[0], conf, accepted, outlier, self.model.line)
