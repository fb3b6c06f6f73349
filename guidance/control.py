"""Steering laws: from heading and cross-track error to a heading change and a yaw rate.

Every law returns a desired heading change delta (deg, positive = turn right) and the
yaw rate that asks for it, saturated and rate limited by :class:`SteeringLimiter`.

The default, line of sight (LOS), is the marine path-following law: aim at the lane
centre a fixed distance ahead. It suits a rudder boat under an autopilot's heading loop:
that loop answers a heading step like a first-order lag of time constant tau(v), and
because a rudder turns the boat in proportion to its speed, v tau(v) is nearly constant
(ArduPilot SITL's motorboat: tau = 0.66 s at 0.8 m/s, 1.2 s at 0.4 m/s, 0.48 s at
1.2 m/s). With delta ~ psi_e + e / Delta the cross-track error obeys
tau e'' + e' + (v / Delta) e = 0, whose damping zeta = sqrt(Delta / (4 v tau)) then
does not depend on the speed: Delta = 4 zeta^2 v tau is one number for the boat (1.4 m
for zeta = 0.8 on SITL's boat). Stanley's gain k / (v + v0) instead grows as the boat
slows, and the loop swings.

The lag has a second cost: a boat whose course crosses the lane runs on across it for
about v tau before its heading answers, and the plain law, which steers by where the
boat is, not where its course takes it, lets it: a boat started 6.7 cm off a 0.2 m
lane's centre and 8 deg away from it goes out to 10.2 cm, past the half lane. The law
therefore aims from the cross-track error the boat will have by then, e + L sin psi_e
with L = v tau (``los_lag_m``): tau e'' + (1 + L / Delta) e' + (v / Delta) e = 0, a
derivative term that damps the loop further (zeta = (1 + L / Delta) sqrt(Delta /
(4 v tau)), 1.1 for SITL's boat) and, like Delta, does not depend on the speed.

References: T. I. Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*,
Wiley 2011, ch. 10 (LOS guidance); G. M. Hoffmann et al., "Autonomous Automobile
Trajectory Tracking for Off-Road Driving", ACC 2007 (Stanley); R. C. Coulter,
"Implementation of the Pure Pursuit Path Tracking Algorithm", CMU-RI-TR-92-01, 1992.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from paddypilot.guidance.config import GuidanceConfig


def line_of_sight(heading_err_deg: float, xte_m: float, lookahead_m: float,
                  lag_m: float = 0.0) -> float:
    """Line of sight: delta = psi_e + atan((e + L sin psi_e) / Delta), degrees.

    psi_e is the heading (or course) error and e the cross-track error, both positive
    when the lane is to the right; Delta (m) the lookahead distance along the lane.
    L (m) is the way the boat runs on its present course before the autopilot's
    heading loop has turned it (v tau): e + L sin psi_e is the cross-track error it
    will have by then, so the law answers a course across the lane before the offset
    it leads to (0: the plain law)."""
    lead_m = xte_m + lag_m * math.sin(math.radians(heading_err_deg))
    return heading_err_deg + math.degrees(math.atan2(lead_m, lookahead_m))


def stanley(heading_err_deg: float, xte_m: float, speed_m_s: float, gain: float,
            softening_m_s: float) -> float:
    """Stanley law: delta = psi_e + atan(k e / (v + v0)), degrees.

    psi_e is the heading error and e the cross-track error, both positive when the lane
    is to the right; k (1/s) the gain and v0 a softening speed (m/s)."""
    return heading_err_deg + math.degrees(math.atan2(gain * xte_m, speed_m_s + softening_m_s))


def pure_pursuit(heading_err_deg: float, xte_m: float, lookahead_m: float) -> float:
    """Pure pursuit: aim at the lane centre ``lookahead_m`` ahead; returns the angle
    alpha (deg) of that point off the bow.

    The lane centre passes xte_m to the right of the control point at angle psi_e, so
    the point at distance L_d along it is at (L cos psi_e - e sin psi_e, e cos psi_e + L
    sin psi_e) with L = sqrt(L_d^2 - e^2) (the closest point plus the run along the
    line); alpha = atan2(y, x). The yaw rate is v * 2 sin(alpha) / L_d."""
    psi = math.radians(heading_err_deg)
    run = math.sqrt(max(lookahead_m**2 - xte_m**2, 0.0))
    x = run * math.cos(psi) - xte_m * math.sin(psi)
    y = run * math.sin(psi) + xte_m * math.cos(psi)
    return math.degrees(math.atan2(y, x))


@dataclass(frozen=True)
class SteeringCommand:
    heading_change_deg: float
    yaw_rate_deg_s: float
    speed_m_s: float


class SteeringLimiter:
    """Saturation of the heading change and yaw rate, and a rate limit on the yaw rate."""

    def __init__(self, config: GuidanceConfig) -> None:
        self.config = config
        self._last_rate: float | None = None
        self._last_t: float | None = None

    def reset(self) -> None:
        self._last_rate = self._last_t = None

    def __call__(self, t_s: float, delta_deg: float, yaw_rate_deg_s: float) -> tuple[float, float]:
        c = self.config
        delta = max(-c.max_heading_change_deg, min(c.max_heading_change_deg, delta_deg))
        rate = max(-c.max_yaw_rate_deg_s, min(c.max_yaw_rate_deg_s, yaw_rate_deg_s))
        if self._last_rate is not None and self._last_t is not None:
            step = c.max_yaw_accel_deg_s2 * max(t_s - self._last_t, 0.0)
            rate = max(self._last_rate - step, min(self._last_rate + step, rate))
        self._last_rate, self._last_t = rate, t_s
        return delta, rate


def desired_speed(heading_err_deg: float, xte_m: float, confidence: float,
                  config: GuidanceConfig) -> float:
    """Cruise speed, reduced with low confidence or large errors (m/s).

    v = v_cruise * max(f_min, min(conf', 1 - |e| / e_slow, 1 - |psi| / psi_slow)), with
    conf' the confidence rescaled from ``min_confidence`` (0) to ``full_speed_confidence``
    (1)."""
    c = config
    span = max(c.full_speed_confidence - c.min_confidence, 1e-6)
    conf = (confidence - c.min_confidence) / span
    f = min(conf, 1.0 - abs(xte_m) / c.slow_xte_m, 1.0 - abs(heading_err_deg) / c.slow_heading_deg)
    return c.cruise_speed_m_s * max(c.min_speed_fraction, min(1.0, f))


class Controller:
    """The configured law with its limits and the cross-track integral.

    The law sees e + i, where i = clip(k_i * integral(e dt), +-limit) integrates the
    cross-track error while the rows are tracked and the vehicle makes way (a boat held
    at rest must not wind it up), and is forgotten when the rows are lost."""

    def __init__(self, config: GuidanceConfig | None = None) -> None:
        self.config = config or GuidanceConfig()
        self.limiter = SteeringLimiter(self.config)
        self.integral_m = 0.0
        self._last_t: float | None = None

    def reset(self) -> None:
        self.limiter.reset()
        self.integral_m = 0.0
        self._last_t = None

    def command(self, t_s: float, heading_err_deg: float, xte_m: float,
                confidence: float, making_way: bool = True) -> SteeringCommand:
        c = self.config
        speed = desired_speed(heading_err_deg, xte_m, confidence, c)
        if self._last_t is not None and t_s > self._last_t and making_way:
            lim = c.xte_integral_limit_m
            self.integral_m = max(-lim, min(lim, self.integral_m + c.xte_integral_gain * xte_m
                                            * (t_s - self._last_t)))
        self._last_t = t_s
        xte_m = xte_m + self.integral_m
        if c.control_law == "los":
            delta = line_of_sight(heading_err_deg, xte_m, c.los_lookahead_m, c.los_lag_m)
            rate = delta / c.heading_time_constant_s
        elif c.control_law == "stanley":
            delta = stanley(heading_err_deg, xte_m, speed, c.stanley_gain,
                            c.stanley_softening_m_s)
            rate = delta / c.heading_time_constant_s
        else:
            lookahead = max(c.pursuit_min_lookahead_m, speed * c.pursuit_lookahead_s)
            delta = pure_pursuit(heading_err_deg, xte_m, lookahead)
            rate = math.degrees(speed * 2.0 * math.sin(math.radians(delta)) / lookahead)
        delta, rate = self.limiter(t_s, delta, rate)
        return SteeringCommand(delta, rate, speed)

    @staticmethod
    def stop() -> SteeringCommand:
        return SteeringCommand(0.0, 0.0, 0.0)


def pursuit_command(pose_xy: tuple[float, float], yaw_rad: float, carrot: tuple[float, float],
                    speed_m_s: float, max_heading_change_deg: float, max_yaw_rate_deg_s: float
                    ) -> SteeringCommand:
    """Pure pursuit to a carrot point: alpha = bearing to the carrot - heading,
    curvature kappa = 2 sin(alpha) / L_d, yaw rate = v kappa (Coulter 1992). Heading
    outputs get alpha itself (the autopilot turns to face the carrot)."""
    dx, dy = carrot[0] - pose_xy[0], carrot[1] - pose_xy[1]
    ld = max(math.hypot(dx, dy), 1e-3)
    alpha = (math.atan2(dy, dx) - yaw_rad + math.pi) % (2 * math.pi) - math.pi
    rate = math.degrees(speed_m_s * 2.0 * math.sin(alpha) / ld)
    lim = max_heading_change_deg
    return SteeringCommand(max(-lim, min(lim, math.degrees(alpha))),
                           max(-max_yaw_rate_deg_s, min(max_yaw_rate_deg_s, rate)), speed_m_s)
