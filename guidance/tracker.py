"""The lane's centre line tracked in the autopilot's local frame.

A frame tells where the lane lies relative to the vehicle when it was taken: heading
error psi_e and cross-track error e. With the vehicle's pose at that moment (position p
and yaw psi from the autopilot's EKF, ``LOCAL_POSITION_NED`` and ``ATTITUDE``) that is
a line on the water in the local frame,

    direction  theta = psi + psi_e,
    offset     d = e + (p - a) . n(theta),   n(theta) = (-sin theta, cos theta),

the signed distance of the line from an anchor point ``a`` along the normal ``n`` to the
right of the line's direction. Crop rows do not move, so (d, theta) is a constant,
filtered here as a random walk (a two-state Kalman filter whose process noise absorbs
the EKF's slow drift and gently curving rows). The errors that steer are evaluated from
the line at any later time, with the pose then:

    e(t) = d - (p(t) - a) . n(theta),    psi_e(t) = theta - psi(t).

So the steering sees the vehicle's motion at the autopilot's stream rate, without the
camera's latency or any filter lag; vision only corrects where the line is. The
measurement model is linear in d and nearly so in theta:

    H = [[1, (p - a) . f(theta)],    f(theta) = (cos theta, sin theta),
         [0, 1]]

and the anchor ``a`` follows the vehicle (re-anchored every ``REANCHOR_M``) so that the
lever arm (p - a) . f stays short and the two states stay nearly uncorrelated.
"""

from __future__ import annotations

import math

import numpy as np

from paddypilot.guidance.types import VehiclePose

#: The anchor is moved to the vehicle when it is this far from it (m).
REANCHOR_M = 1.0


def wrap_deg(a: float) -> float:
    """Angle in (-180, 180] degrees."""
    return (a + 180.0) % 360.0 - 180.0


def _forward(theta: float) -> np.ndarray:
    return np.array([math.cos(theta), math.sin(theta)])


def _normal(theta: float) -> np.ndarray:
    return np.array([-math.sin(theta), math.cos(theta)])


class LaneLineFilter:
    """Kalman filter of one lane centre line (d, theta) in the local frame.

    Parameters
    ----------
    offset_walk_m, direction_walk_deg : float
        Random-walk process noise of the line, per square-root second.
    """

    def __init__(self, offset_walk_m: float, direction_walk_deg: float) -> None:
        self.q = np.diag([offset_walk_m**2, math.radians(direction_walk_deg) ** 2])
        self.x = np.zeros(2)  # d (m), theta (rad)
        self.p = np.eye(2)
        self.anchor = np.zeros(2)
        self.t: float | None = None

    # -- the line ------------------------------------------------------------------------
    @property
    def theta_deg(self) -> float:
        return math.degrees(self.x[1]) % 360.0

    def start(self, t_s: float, pose: VehiclePose, xte_m: float, heading_err_deg: float,
              xte_var: float, heading_var_deg2: float) -> None:
        """Begin on one measurement (the anchor at the vehicle, so d = e)."""
        self.anchor = pose.position
        self.x = np.array([xte_m, math.radians(pose.yaw_deg + heading_err_deg)])
        self.p = np.diag([xte_var, math.radians(1.0) ** 2 * heading_var_deg2])
        self.t = t_s

    def predict(self, t_s: float) -> None:
        """Let the random walk run to ``t_s`` (never backwards)."""
        if self.t is not None and t_s > self.t:
            self.p = self.p + self.q * (t_s - self.t)
        self.t = t_s if self.t is None else max(self.t, t_s)

    def errors(self, pose: VehiclePose) -> tuple[float, float]:
        """(cross-track error m, heading error deg) of a vehicle at ``pose``."""
        rel = pose.position - self.anchor
        return (float(self.x[0] - rel @ _normal(self.x[1])),
                wrap_deg(math.degrees(self.x[1]) - pose.yaw_deg))

    def along_m(self, pose: VehiclePose) -> float:
        """How far along the line a vehicle at ``pose`` is, from the anchor (m)."""
        return float((pose.position - self.anchor) @ _forward(self.x[1]))

    def _jacobian(self, pose: VehiclePose) -> np.ndarray:
        return np.array([[1.0, self.along_m(pose)], [0.0, 1.0]])

    def innovation(self, pose: VehiclePose, xte_m: float, heading_err_deg: float,
                   r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(y, S): measurement minus prediction (m, rad) and its covariance."""
        e, psi_e = self.errors(pose)
        y = np.array([xte_m - e, math.radians(wrap_deg(heading_err_deg - psi_e))])
        h = self._jacobian(pose)
        return y, h @ self.p @ h.T + r

    def update(self, pose: VehiclePose, xte_m: float, heading_err_deg: float,
               r: np.ndarray) -> None:
        y, s = self.innovation(pose, xte_m, heading_err_deg, r)
        h = self._jacobian(pose)
        k = self.p @ h.T @ np.linalg.inv(s)
        self.x = self.x + k @ y
        self.p = (np.eye(2) - k @ h) @ self.p
        self._reanchor(pose)

    def translate(self, dn_m: float, de_m: float) -> None:
        """Move the line with the local frame (the EKF's position jumped by this)."""
        self.anchor = self.anchor + np.array([dn_m, de_m])

    def shift(self, offset_m: float) -> None:
        """Move the line across itself (to the neighbouring lane: whole row spacings)."""
        self.x[0] += offset_m

    def _reanchor(self, pose: VehiclePose) -> None:
        delta = pose.position - self.anchor
        if float(np.hypot(*delta)) < REANCHOR_M:
            return
        # d' = d - delta . n(theta); the Jacobian of that map carries the covariance.
        j = np.array([[1.0, float(delta @ _forward(self.x[1]))], [0.0, 1.0]])
        self.x[0] -= float(delta @ _normal(self.x[1]))
        self.p = j @ self.p @ j.T
        self.anchor = pose.position
