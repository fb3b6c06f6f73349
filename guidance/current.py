"""The water's current: one home for the two ways guidance observes it.

:class:`CurrentObserver`: across the lane being followed, from what the camera sees
(below). :class:`DriftObserver`: both components, from a turning boat's drift over
ground (a field pass's headland turn, where no lane is seen).


A boat in a cross current moves sideways over the lane faster or slower than its heading
explains. With ``e`` the cross-track error (positive: the lane centre to the right of
the boat), ``h`` the heading error (positive: the lane points right of the bow), ``u``
the speed along the heading and ``c`` the current across the lane (to its right)::

    de/dt = u sin(h) - c

A two-state Kalman filter on x = (e, c) takes u sin(h) as its input and the measured
``e`` as its observation, with ``c`` a random walk. The rate and the input are thus
compared at the same instant (a slope fitted over a window lags the boat's own swing
and read a turn as a current), and neither the EKF's position nor its velocity enters:
a GPS glitch that drags both across the lane (measured on SITL) is no current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Initial uncertainty of the current, m/s, when nothing is known of the water.
INITIAL_CURRENT_SD_M_S = 0.3


@dataclass
class CurrentObserver:
    """Kalman filter of the cross-track error and the current across the lane.

    Parameters
    ----------
    xte_noise_m : float
        Standard deviation of a measured cross-track error, m.
    sway_noise_m_s : float
        Sideways velocity the model does not explain (sideslip in a turn, gusts, the
        heading error's noise), as white noise: m/s per square-root hertz.
    current_walk_m_s : float
        How fast the current may change (random walk), m/s per square-root second. A boat
        at rest drifts with the wind more than under way: it must follow that change
        over a few seconds.
    lane_jump_m : float
        A measurement this far from the prediction is another lane's centre: the
        cross-track state jumps to it and the current is kept.
    current_m_s, current_sd_m_s : float
        The current and its uncertainty (standard deviation), m/s: at the start, and
        as estimated since. Nothing is known (``INITIAL_CURRENT_SD_M_S``) by default; a
        field pass's next lane starts from what the last one measured, grown by the
        walk over the turn. A boat entering a lane is still swung out of its turn: its
        first cross-track errors scatter, and a sideslip its heading does not explain
        would otherwise be read as a current.
    """

    xte_noise_m: float
    sway_noise_m_s: float
    current_walk_m_s: float
    lane_jump_m: float
    current_m_s: float = 0.0
    current_sd_m_s: float = INITIAL_CURRENT_SD_M_S
    # The state (e, c) and its covariance (p00, p01, p10, p11), on floats: a 2-state
    # filter costs less written out than through NumPy's per-call overhead.
    _x: tuple[float, float] | None = field(default=None, repr=False)
    _p: tuple[float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0), repr=False)
    _t_s: float = field(default=0.0, repr=False)
    _input_m_s: float = field(default=0.0, repr=False)

    def update(self, t_s: float, xte_m: float, heading_err_deg: float,
               speed_m_s: float) -> float:
        """Take one measurement (time s, cross-track error m, heading error deg, speed
        along the heading m/s); return the current across the lane, m/s."""
        u_sin_h = speed_m_s * math.sin(math.radians(heading_err_deg))
        r = self.xte_noise_m ** 2
        if self._x is None:
            self._x = (xte_m, self.current_m_s)
            self._p = (r, 0.0, 0.0, self.current_sd_m_s ** 2)
            self._t_s, self._input_m_s = t_s, u_sin_h
            return self.current_m_s
        dt = max(t_s - self._t_s, 0.0)
        # Predict, x' = F x + (input dt, 0) with F = [[1, -dt], [0, 1]] (the input held
        # over the interval since the last measurement); P' = F P F^T + Q.
        (e, c), (p00, p01, p10, p11) = self._x, self._p
        e, c = e - dt * c + self._input_m_s * dt, c
        p00, p01, p10 = (p00 - dt * (p01 + p10) + dt * dt * p11
                         + self.sway_noise_m_s ** 2 * dt, p01 - dt * p11, p10 - dt * p11)
        p11 = p11 + self.current_walk_m_s ** 2 * dt
        if abs(xte_m - e) > self.lane_jump_m:
            e = xte_m  # the neighbouring lane's centre: same water, new reference
        # Correct with the measured cross-track error (observation matrix [1, 0]).
        k0, k1 = p00 / (p00 + r), p10 / (p00 + r)
        y = xte_m - e
        self._x = (e + k0 * y, c + k1 * y)
        self._p = (p00 - k0 * p00, p01 - k0 * p01, p10 - k1 * p00, p11 - k1 * p01)
        self._t_s, self._input_m_s = t_s, u_sin_h
        self.current_m_s = self._x[1]
        self.current_sd_m_s = math.sqrt(max(self._p[3], 0.0))
        return self.current_m_s


class DriftObserver:
    """The water's current from a turning boat's drift, by least squares.

    Rover holds the speed over ground *along* the heading (its controllers regulate the
    EKF velocity dotted with the heading), so the current shows only across it: with
    ``n`` the heading's normal, ``n . c = n . v`` for the velocity over ground ``v``.
    As the heading sweeps through a turn, each sample fixes ``c`` in another direction
    and both of its components are determined (the boat's sideslip in a turn is taken
    as small)."""

    def __init__(self) -> None:
        self._nn = np.zeros((2, 2))
        self._nv = np.zeros(2)

    def add(self, yaw_rad: float, vn_m_s: float, ve_m_s: float) -> None:
        n = np.array([-math.sin(yaw_rad), math.cos(yaw_rad)])
        self._nn += np.outer(n, n)
        self._nv += n * float(n @ np.array([vn_m_s, ve_m_s]))

    def current_ne(self, min_spread: float = 0.1) -> np.ndarray | None:
        """(north, east) m/s, or None until the headings are spread enough: the smaller
        eigenvalue of the normals' scatter, over the samples, at least ``min_spread``
        (0.1: about 37 deg of heading swept evenly)."""
        count = float(np.trace(self._nn))
        if count == 0 or np.linalg.eigvalsh(self._nn)[0] / count < min_spread:
            return None
        return np.linalg.solve(self._nn, self._nv)
