"""The steering and speed controllers of ArduPilot Rover, as the twin models them.

Rover turns a heading target into a turn rate, and a turn rate and a speed into steering
and throttle (``AR_AttitudeControl``); the parameters below carry ArduPilot's names and
the values of its ``rover.parm`` defaults, so that a boat set up like the real one
responds like it:

* heading: r_d = clip(ATC_STR_ANG_P * wrap(psi_t - psi), +-ATC_STR_RAT_MAX), changed by at
  most ATC_STR_ACC_MAX per second;
* turn rate: steering = clip(ATC_STR_RAT_FF * r_d + ATC_STR_RAT_P * (r_d - r), +-1) (the
  integrator is left out: on SITL it adds under 2 % over 6 s of a steady turn), scaled
  down by MOT_SPD_SCA_BASE / u above that speed;
* speed: the target speed is ramped at ATC_ACCEL_MAX, and throttle = CRUISE_THROTTLE *
  u_d / CRUISE_SPEED + ATC_SPEED_P * (u_d - u) + ATC_SPEED_I * integral(u_d - u),
  slewed at MOT_SLEWRATE; below ATC_STOP_SPEED with a zero target the motor is off.

Since a rudder boat's yaw rate grows with its speed, the same turn-rate demand is met
less and less as the boat slows: at 0.8 m/s the steady rate is about 0.76 of the demand,
at 0.4 m/s about 0.4 (measured on SITL, ``tests/data/sitl``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from paddypilot.sim.boat import wrap_pi


@dataclass(frozen=True)
class RoverControlParams:
    """ArduPilot Rover's controller parameters (rover.parm defaults)."""

    ATC_STR_ANG_P: float = 2.0
    ATC_STR_RAT_MAX: float = 120.0  # deg/s
    ATC_STR_ACC_MAX: float = 120.0  # deg/s/s
    ATC_STR_RAT_FF: float = 0.75
    ATC_STR_RAT_P: float = 0.2
    ATC_SPEED_P: float = 0.1
    ATC_SPEED_I: float = 0.2
    ATC_SPEED_IMAX: float = 1.0
    ATC_ACCEL_MAX: float = 1.0  # m/s/s
    ATC_STOP_SPEED: float = 0.1  # m/s
    CRUISE_SPEED: float = 5.0  # m/s
    CRUISE_THROTTLE: float = 30.0  # percent
    MOT_SLEWRATE: float = 100.0  # percent per second
    MOT_SPD_SCA_BASE: float = 1.0  # m/s


class RoverControl:
    """Heading / turn-rate / speed controllers with their memory."""

    def __init__(self, params: RoverControlParams | None = None) -> None:
        self.p = params or RoverControlParams()
        self.reset()

    def reset(self) -> None:
        self._rate_d: float | None = None
        self._speed_d: float | None = None
        self._speed_i = 0.0
        self._throttle = 0.0

    def steering_for_heading(self, heading_rad: float, yaw_rad: float, yaw_rate_rad_s: float,
                             speed_m_s: float, dt: float) -> float:
        p = self.p
        rate = p.ATC_STR_ANG_P * wrap_pi(heading_rad - yaw_rad)
        return self.steering_for_rate(rate, yaw_rate_rad_s, speed_m_s, dt)

    def steering_for_rate(self, rate_rad_s: float, yaw_rate_rad_s: float, speed_m_s: float,
                          dt: float) -> float:
        p = self.p
        if self._rate_d is None:
            self._rate_d = yaw_rate_rad_s
        step = math.radians(p.ATC_STR_ACC_MAX) * dt
        rate = max(self._rate_d - step, min(self._rate_d + step, rate_rad_s))
        lim = math.radians(p.ATC_STR_RAT_MAX)
        rate = max(-lim, min(lim, rate))
        self._rate_d = rate
        steering = p.ATC_STR_RAT_FF * rate + p.ATC_STR_RAT_P * (rate - yaw_rate_rad_s)
        steering = max(-1.0, min(1.0, steering))
        if p.MOT_SPD_SCA_BASE > 0 and abs(speed_m_s) > p.MOT_SPD_SCA_BASE:
            steering *= p.MOT_SPD_SCA_BASE / abs(speed_m_s)
        return steering

    def throttle_for_speed(self, speed_m_s: float, current_m_s: float, dt: float) -> float:
        p = self.p
        if self._speed_d is None:
            self._speed_d = current_m_s
        step = p.ATC_ACCEL_MAX * dt
        target = max(self._speed_d - step, min(self._speed_d + step, speed_m_s))
        self._speed_d = target
        if speed_m_s == 0.0 and abs(current_m_s) < p.ATC_STOP_SPEED:
            self._speed_i = 0.0
            wanted = 0.0
        else:
            err = target - current_m_s
            self._speed_i = max(-p.ATC_SPEED_IMAX, min(p.ATC_SPEED_IMAX,
                                                      self._speed_i + p.ATC_SPEED_I * err * dt))
            ff = p.CRUISE_THROTTLE / 100.0 * target / p.CRUISE_SPEED
            wanted = ff + p.ATC_SPEED_P * err + self._speed_i
        slew = p.MOT_SLEWRATE / 100.0 * dt
        self._throttle = max(self._throttle - slew, min(self._throttle + slew,
                                                        max(-1.0, min(1.0, wanted))))
        return self._throttle
