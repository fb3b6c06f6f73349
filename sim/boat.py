"""A small boat on a paddy, as ArduPilot Rover's boat frame drives it.

State: position (north, east, m), heading psi (rad, clockwise from north), forward speed
u (m/s) and yaw rate r (rad/s). The autopilot's speed and steering controllers are
modelled as first-order responses with limits:

    u' = clip((u_target - u) / tau_u, +-a_max)
    r' = clip((r_target - r) / tau_r, +-alpha_max),  |r_target| <= r_max
    heading target: r_target = clip(k_psi * wrap(psi_target - psi), +-r_max)
    n' = u cos(psi) + c_n,  e' = u sin(psi) + c_e,  psi' = r + w

with a water current (c_n, c_e) and a wind-like yaw disturbance w, a first-order
(Ornstein-Uhlenbeck) random process. The reported pose carries the sensor errors of an
EKF: a slowly wandering position bias and heading noise (``BoatSensors``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class BoatParams:
    """Dynamics and disturbances (every knob of ``[boat]`` in the field file)."""

    speed_time_constant_s: float = 0.8
    max_accel_m_s2: float = 0.6
    yaw_rate_time_constant_s: float = 0.35
    max_yaw_rate_deg_s: float = 45.0
    max_yaw_accel_deg_s2: float = 120.0
    heading_gain_per_s: float = 2.0
    current_north_m_s: float = 0.0
    current_east_m_s: float = 0.02
    yaw_disturbance_deg_s: float = 1.0
    yaw_disturbance_time_s: float = 2.0
    position_bias_m: float = 0.005
    position_bias_time_s: float = 20.0
    heading_noise_deg: float = 0.2
    hold_gain_per_s: float = 0.6
    hold_radius_m: float = 0.05  # a paddy boat wants a tight LOIT_RADIUS
    hold_max_speed_m_s: float = 0.5


@dataclass
class BoatState:
    north_m: float = 0.0
    east_m: float = 0.0
    yaw_rad: float = 0.0
    speed_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0


class Boat:
    """Integrates the boat under a speed target and a heading or yaw-rate target."""

    def __init__(self, params: BoatParams | None = None, state: BoatState | None = None,
                 seed: int = 0) -> None:
        self.p = params or BoatParams()
        self.s = state or BoatState()
        self.rng = np.random.default_rng(seed)
        self._w = 0.0  # yaw disturbance, rad/s
        self._bias = np.zeros(2)  # reported position bias, m

    def step(self, dt: float, speed_target_m_s: float, heading_target_rad: float | None,
             yaw_rate_target_rad_s: float | None) -> None:
        """Advance ``dt`` seconds. Give a heading target or a yaw-rate target (or
        neither: hold the current heading)."""
        p, s = self.p, self.s
        r_max = math.radians(p.max_yaw_rate_deg_s)
        if heading_target_rad is not None:
            r_t = p.heading_gain_per_s * wrap_pi(heading_target_rad - s.yaw_rad)
        elif yaw_rate_target_rad_s is not None:
            r_t = yaw_rate_target_rad_s
        else:
            r_t = 0.0
        r_t = max(-r_max, min(r_max, r_t))
        a = (speed_target_m_s - s.speed_m_s) / p.speed_time_constant_s
        a = max(-p.max_accel_m_s2, min(p.max_accel_m_s2, a))
        alpha = (r_t - s.yaw_rate_rad_s) / p.yaw_rate_time_constant_s
        alpha_max = math.radians(p.max_yaw_accel_deg_s2)
        alpha = max(-alpha_max, min(alpha_max, alpha))
        # Disturbances: OU process for the yaw, random walk toward zero for the bias.
        tw = p.yaw_disturbance_time_s
        sig = math.radians(p.yaw_disturbance_deg_s)
        self._w += -self._w * dt / tw + sig * math.sqrt(2 * dt / tw) * self.rng.standard_normal()
        tb = p.position_bias_time_s
        self._bias += -self._bias * dt / tb + p.position_bias_m * math.sqrt(2 * dt / tb) * \
            self.rng.standard_normal(2)
        s.speed_m_s += a * dt
        s.yaw_rate_rad_s += alpha * dt
        s.yaw_rad = wrap_pi(s.yaw_rad + (s.yaw_rate_rad_s + self._w) * dt)
        s.north_m += (s.speed_m_s * math.cos(s.yaw_rad) + p.current_north_m_s) * dt
        s.east_m += (s.speed_m_s * math.sin(s.yaw_rad) + p.current_east_m_s) * dt

    def hold_targets(self, hold_n: float, hold_e: float) -> tuple[float, float | None]:
        """Station keeping: (speed, heading) that steer back to the hold point."""
        dn, de = hold_n - self.s.north_m, hold_e - self.s.east_m
        dist = math.hypot(dn, de)
        if dist < self.p.hold_radius_m:
            return 0.0, None
        return min(self.p.hold_max_speed_m_s, self.p.hold_gain_per_s * dist), math.atan2(de, dn)

    def reported(self) -> tuple[float, float, float]:
        """(north, east, yaw_rad) as the autopilot's EKF would report them."""
        n = self.s.north_m + self._bias[0]
        e = self.s.east_m + self._bias[1]
        yaw = wrap_pi(self.s.yaw_rad + math.radians(self.p.heading_noise_deg)
                      * self.rng.standard_normal())
        return n, e, yaw
