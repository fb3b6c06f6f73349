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

from paddypilot.guidance.types import VehiclePose

#: The anchor is moved to the vehicle when it is this far from it (m).
REANCHOR_M = 1.0


def wrap_deg(a: float) -> float:
    """Angle in (-180, 180] degrees."""
    return (a + 180.0) % 360.0 - 180.0


class LaneLineFilter:
    """Kalman filter of one lane centre line (d, theta) in the local frame.

    Two states, so the algebra is written out on floats (``d``, ``theta`` and the
    covariance ``p = (p00, p01, p10, p11)``): NumPy's per-call overhead on 2x2 matrices
    costs more than the arithmetic, at every frame and command.

    Parameters
    ----------
    offset_walk_m, direction_walk_deg : float
        Random-walk process noise of the line, per square-root second.
    """

    def __init__(self, offset_walk_m: float, direction_walk_deg: float) -> None:
        self.q = (offset_walk_m**2, math.radians(direction_walk_deg) ** 2)
        self.d, self.theta = 0.0, 0.0  # offset (m), direction (rad)
        self.p = (1.0, 0.0, 0.0, 1.0)
        self.anchor = (0.0, 0.0)  # north, east (m)
        self.t: float | None = None

    # -- the line ------------------------------------------------------------------------
    @property
    def theta_deg(self) -> float:
        return math.degrees(self.theta) % 360.0

    def start(self, t_s: float, pose: VehiclePose, xte_m: float, heading_err_deg: float,
              xte_var: float, heading_var_deg2: float) -> None:
        """Begin on one measurement (the anchor at the vehicle, so d = e)."""
        self.anchor = (pose.north_m, pose.east_m)
        self.d, self.theta = xte_m, math.radians(pose.yaw_deg + heading_err_deg)
        self.p = (xte_var, 0.0, 0.0, math.radians(1.0) ** 2 * heading_var_deg2)
        self.t = t_s

    def predict(self, t_s: float) -> None:
        """Let the random walk run to ``t_s`` (never backwards)."""
        if self.t is not None and t_s > self.t:
            dt = t_s - self.t
            p00, p01, p10, p11 = self.p
            self.p = (p00 + self.q[0] * dt, p01, p10, p11 + self.q[1] * dt)
        self.t = t_s if self.t is None else max(self.t, t_s)

    def _rel(self, pose: VehiclePose) -> tuple[float, float]:
        return pose.north_m - self.anchor[0], pose.east_m - self.anchor[1]

    def errors(self, pose: VehiclePose) -> tuple[float, float]:
        """(cross-track error m, heading error deg) of a vehicle at ``pose``."""
        rn, re = self._rel(pose)
        across = -rn * math.sin(self.theta) + re * math.cos(self.theta)  # (p - a) . n
        return (self.d - across, wrap_deg(math.degrees(self.theta) - pose.yaw_deg))

    def along_m(self, pose: VehiclePose) -> float:
        """How far along the line a vehicle at ``pose`` is, from the anchor (m)."""
        rn, re = self._rel(pose)
        return rn * math.cos(self.theta) + re * math.sin(self.theta)

    def innovation(self, pose: VehiclePose, xte_m: float, heading_err_deg: float,
                   r: tuple[float, float]) -> tuple[tuple[float, float],
                                                   tuple[float, float, float, float]]:
        """(y, S): measurement minus prediction (m, rad) and its covariance, for
        measurement variances ``r`` (m^2, rad^2); S = H P H^T + R, H = [[1, a], [0, 1]]."""
        y, s, _ = self._innovation(pose, xte_m, heading_err_deg, r)
        return y, s

    def _innovation(self, pose: VehiclePose, xte_m: float, heading_err_deg: float,
                    r: tuple[float, float]) -> tuple[tuple[float, float],
                                                    tuple[float, float, float, float], float]:
        """:meth:`innovation`, and the lever arm ``a`` of H it was taken with."""
        e, psi_e = self.errors(pose)
        y = (xte_m - e, math.radians(wrap_deg(heading_err_deg - psi_e)))
        a = self.along_m(pose)
        p00, p01, p10, p11 = self.p
        return y, (p00 + a * (p01 + p10) + a * a * p11 + r[0], p01 + a * p11,
                   p10 + a * p11, p11 + r[1]), a

    def update(self, pose: VehiclePose, xte_m: float, heading_err_deg: float,
               r: tuple[float, float]) -> None:
        """The Kalman update: K = P H^T S^-1, x += K y, P = (I - K H) P."""
        (y0, y1), (s00, s01, s10, s11), a = self._innovation(pose, xte_m, heading_err_deg, r)
        p00, p01, p10, p11 = self.p
        pht = (p00 + a * p01, p01, p10 + a * p11, p11)  # P H^T
        det = s00 * s11 - s01 * s10
        k00 = (pht[0] * s11 - pht[1] * s10) / det
        k01 = (pht[1] * s00 - pht[0] * s01) / det
        k10 = (pht[2] * s11 - pht[3] * s10) / det
        k11 = (pht[3] * s00 - pht[2] * s01) / det
        self.d += k00 * y0 + k01 * y1
        self.theta += k10 * y0 + k11 * y1
        i00, i01 = 1.0 - k00, -(k00 * a + k01)  # I - K H
        i10, i11 = -k10, 1.0 - (k10 * a + k11)
        self.p = (i00 * p00 + i01 * p10, i00 * p01 + i01 * p11,
                  i10 * p00 + i11 * p10, i10 * p01 + i11 * p11)
        self._reanchor(pose)

    def translate(self, dn_m: float, de_m: float) -> None:
        """Move the line with the local frame (the EKF's position jumped by this)."""
        self.anchor = (self.anchor[0] + dn_m, self.anchor[1] + de_m)

    def shift(self, offset_m: float) -> None:
        """Move the line across itself (to the neighbouring lane: whole row spacings)."""
        self.d += offset_m

    def _reanchor(self, pose: VehiclePose) -> None:
        rn, re = self._rel(pose)
        if math.hypot(rn, re) < REANCHOR_M:
            return
        # d' = d - delta . n(theta); the Jacobian J = [[1, delta . f], [0, 1]] of that map
        # carries the covariance, P' = J P J^T.
        c, s = math.cos(self.theta), math.sin(self.theta)
        j = rn * c + re * s
        self.d -= -rn * s + re * c
        p00, p01, p10, p11 = self.p
        self.p = (p00 + j * (p01 + p10) + j * j * p11, p01 + j * p11, p10 + j * p11, p11)
        self.anchor = (pose.north_m, pose.east_m)
