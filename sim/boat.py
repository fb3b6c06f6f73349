"""A small motorboat on a paddy: rudder, motor, wind, waves and a water current.

The hull follows the physics of ArduPilot SITL's boat model (``motorboat``), which the
real firmware is tested against, so that the same autopilot settings give the same
response here as there (``tests/sim/test_twin.py`` compares both with traces recorded
from SITL):

* the rudder turns the boat kinematically: at forward speed u through the water and
  rudder angle s * 35 deg the boat runs on a circle of diameter
  D(s) = D_min sin(35 deg) / sin(s * 35 deg), so its yaw rate is
  r = 2 u sin(s * 35 deg) / (D_min sin(35 deg)) -- no way on, no steering;
* thrust pushes along the hull: m u' = F_max T - k u|u| + F_wind, throttle T in [-1, 1];
* the wind pushes along the hull as a drag on the apparent wind's fore-aft component,
  F_wind = -c_wind w_x |w| (w: the air's velocity relative to the boat, body frame);
* waves: the hull's roll and pitch follow the slope of a travelling sine wave
  (amplitude a, length L, speed c) split by the heading relative to the waves,
  phi' = k (sin(beta) alpha - phi), theta' = k (cos(beta) alpha - theta),
  alpha = atan(a/2 * 2 pi / L * cos(phase));
* a water current carries the boat over ground.

The reported pose carries the sensor errors of an EKF: a slowly wandering position bias
and heading noise (``SensorParams``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class HullParams:
    """The boat itself (SITL ``motorboat``'s values; the mass fitted to its speed steps).

    Attributes
    ----------
    turning_circle_m : float
        Diameter of the tightest turn, full rudder.
    rudder_max_deg : float
        Rudder angle at full steering.
    mass_kg : float
        Mass with added water mass, as the speed response shows it.
    max_thrust_n : float
        Motor force at full throttle.
    drag_n_s2_m2 : float
        Hull drag coefficient k of k u|u|.
    wind_drag_kg_m : float
        c_wind of the fore-aft wind force.
    wave_follow_per_s : float
        Rate at which roll and pitch follow the wave slope.
    """

    turning_circle_m: float = 1.8
    rudder_max_deg: float = 35.0
    mass_kg: float = 2.0
    max_thrust_n: float = 50.0
    drag_n_s2_m2: float = 0.5
    wind_drag_kg_m: float = 0.0005
    wave_follow_per_s: float = 1.0

    def yaw_rate(self, steering: float, speed_m_s: float) -> float:
        """Yaw rate (rad/s) at a steering in [-1, 1] and a forward speed (m/s)."""
        s = max(-1.0, min(1.0, steering))
        m = math.radians(self.rudder_max_deg)
        return 2.0 * speed_m_s * math.sin(s * m) / (self.turning_circle_m * math.sin(m))


@dataclass(frozen=True)
class Disturbances:
    """Water and weather (the ``[disturbances]`` of a field file, ``demo`` flags).

    Directions are compass degrees the current, wind or waves come *from*.
    The defaults are those of ArduPilot's ``motorboat.parm`` (wind 3 m/s, waves 0.5 m
    long-period swell), with no current.
    """

    current_m_s: float = 0.0
    current_from_deg: float = 90.0
    wind_m_s: float = 3.0
    wind_from_deg: float = 0.0
    wave_amplitude_m: float = 0.5
    wave_length_m: float = 10.0
    wave_speed_m_s: float = 0.5
    wave_from_deg: float = 180.0
    yaw_disturbance_deg_s: float = 0.0
    yaw_disturbance_time_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("current_m_s", "wind_m_s", "wave_amplitude_m", "wave_speed_m_s",
                     "yaw_disturbance_deg_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.wave_length_m <= 0 or self.yaw_disturbance_time_s <= 0:
            raise ValueError("wave_length_m and yaw_disturbance_time_s must be > 0")

    @classmethod
    def calm(cls) -> Disturbances:
        return cls(wind_m_s=0.0, wave_amplitude_m=0.0)

    @staticmethod
    def _towards(speed: float, from_deg: float) -> np.ndarray:
        a = math.radians(from_deg + 180.0)
        return speed * np.array([math.cos(a), math.sin(a)])

    @property
    def current_ne(self) -> np.ndarray:
        """Velocity of the water (north, east), m/s."""
        return self._towards(self.current_m_s, self.current_from_deg)

    @property
    def wind_ne(self) -> np.ndarray:
        """Velocity of the air (north, east), m/s."""
        return self._towards(self.wind_m_s, self.wind_from_deg)


@dataclass(frozen=True)
class SensorParams:
    """How the EKF's reported pose differs from the truth: a position error that wanders
    (first-order Gauss-Markov, standard deviation ``position_bias_m`` per axis, time
    constant ``position_bias_time_s``) and heading noise.

    The position error is SITL's (motorboat, 4 lanes x 20 m, EKF's LOCAL_POSITION_NED
    against SIMSTATE): across the rows 2.2 cm standard deviation, correlation 1/e after
    16 s, changing by 5.4 cm (p95) over the 25 s of a headland turn. The camera sees from
    the truth, so the error moves the lane line the companion tracks in the local frame
    and the next lane it plans, not what it sees."""

    position_bias_m: float = 0.022
    position_bias_time_s: float = 16.0
    heading_noise_deg: float = 0.2

    @classmethod
    def perfect(cls) -> SensorParams:
        return cls(0.0, 20.0, 0.0)


@dataclass
class BoatState:
    north_m: float = 0.0
    east_m: float = 0.0
    yaw_rad: float = 0.0
    speed_m_s: float = 0.0  # forward, through the water
    yaw_rate_rad_s: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0


class Boat:
    """Integrates the hull under a steering and a throttle."""

    def __init__(self, hull: HullParams | None = None, state: BoatState | None = None,
                 disturbances: Disturbances | None = None, sensors: SensorParams | None = None,
                 seed: int = 0) -> None:
        self.hull = hull or HullParams()
        self.s = state or BoatState()
        self.env = disturbances if disturbances is not None else Disturbances()
        self.sensors = sensors or SensorParams()
        self.rng = np.random.default_rng(seed)
        self._w = 0.0  # yaw disturbance, rad/s
        self._bias = np.zeros(2)  # reported position bias, m
        self._wave_phase = 0.0

    @property
    def velocity_ne(self) -> np.ndarray:
        """Velocity over ground (north, east), m/s."""
        s = self.s
        return s.speed_m_s * np.array([math.cos(s.yaw_rad), math.sin(s.yaw_rad)]) + \
            self.env.current_ne

    @property
    def forward_speed_m_s(self) -> float:
        """Velocity over ground along the hull, m/s: the speed Rover's controllers
        regulate (``AR_AttitudeControl::get_forward_speed``, the EKF's velocity along
        the heading), not the speed through the water. In a current across the boat's
        course the two differ: crabbed into it, the hull must go faster through the
        water to make the same speed along its heading."""
        s = self.s
        return float(self.velocity_ne @ np.array([math.cos(s.yaw_rad), math.sin(s.yaw_rad)]))

    def step(self, dt: float, steering: float, throttle: float) -> None:
        """Advance ``dt`` seconds at this steering and throttle (both in [-1, 1])."""
        h, s, env = self.hull, self.s, self.env
        s.yaw_rate_rad_s = h.yaw_rate(steering, s.speed_m_s)
        # Fore-aft forces: motor, hull drag, wind on the apparent wind's x component.
        c, si = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        air = env.wind_ne - self.velocity_ne
        air_x = air[0] * c + air[1] * si
        force = (h.max_thrust_n * max(-1.0, min(1.0, throttle))
                 - h.drag_n_s2_m2 * s.speed_m_s * abs(s.speed_m_s)
                 + h.wind_drag_kg_m * air_x * float(np.hypot(*air)))
        s.speed_m_s += force / h.mass_kg * dt
        # Yaw disturbance: an Ornstein-Uhlenbeck process.
        tw = env.yaw_disturbance_time_s
        sig = math.radians(env.yaw_disturbance_deg_s)
        if sig > 0:
            self._w += -self._w * dt / tw + sig * math.sqrt(2 * dt / tw) * \
                self.rng.standard_normal()
        tb = self.sensors.position_bias_time_s
        if self.sensors.position_bias_m > 0:
            self._bias += -self._bias * dt / tb + self.sensors.position_bias_m * \
                math.sqrt(2 * dt / tb) * self.rng.standard_normal(2)
        s.yaw_rad = wrap_pi(s.yaw_rad + (s.yaw_rate_rad_s + self._w) * dt)
        v = self.velocity_ne
        s.north_m += float(v[0]) * dt
        s.east_m += float(v[1]) * dt
        self._waves(dt)

    def _waves(self, dt: float) -> None:
        h, s, env = self.hull, self.s, self.env
        target_roll = target_pitch = 0.0
        if env.wave_amplitude_m > 0:
            towards = math.radians(env.wave_from_deg + 180.0)
            boat_along = float(self.velocity_ne @ [math.cos(towards), math.sin(towards)])
            self._wave_phase = (self._wave_phase + 2 * math.pi * (env.wave_speed_m_s - boat_along)
                                * dt / env.wave_length_m) % (2 * math.pi)
            slope = env.wave_amplitude_m / 2 * 2 * math.pi / env.wave_length_m * \
                math.cos(self._wave_phase)
            angle = math.atan(slope)
            rel = towards - s.yaw_rad  # waves running toward the bow's right: roll
            target_roll, target_pitch = math.sin(rel) * angle, math.cos(rel) * angle
        k = h.wave_follow_per_s
        s.roll_rad += k * (target_roll - s.roll_rad) * dt
        s.pitch_rad += k * (target_pitch - s.pitch_rad) * dt

    @property
    def reported_ne(self) -> tuple[float, float]:
        """(north, east) as the autopilot's EKF would report them (no random draw: the
        summary reads it without changing the twin's sequence of disturbances)."""
        return self.s.north_m + float(self._bias[0]), self.s.east_m + float(self._bias[1])

    def reported(self) -> tuple[float, float, float]:
        """(north, east, yaw_rad) as the autopilot's EKF would report them."""
        n, e = self.reported_ne
        noise = self.sensors.heading_noise_deg
        yaw = wrap_pi(self.s.yaw_rad + (math.radians(noise) * self.rng.standard_normal()
                                        if noise > 0 else 0.0))
        return n, e, yaw
