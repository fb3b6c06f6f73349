"""What the companion knows of the autopilot and its vehicle, from its messages: the mode,
armed, its position estimate's health, and the pose (position, velocity, attitude)
at any recent moment on the companion's clock (``VehicleState``), kept by the link."""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field

from paddypilot.guidance import VehiclePose
from paddypilot.mavlink import (
    PX4_MAIN_MODE_OFFBOARD,
    ROVER_GUIDED,
    mav,
    mavutil,
)

#: The autopilot's position, velocity and attitude count as the vehicle's for this long
#: after they arrived (it streams them at 20 Hz on request).
POSE_FRESH_S = 0.5


def mode_name(autopilot: int, vehicle_type: int, custom_mode: int) -> str:
    """Human name of a flight mode (pymavlink's tables), or its number."""
    if autopilot == mav.MAV_AUTOPILOT_PX4:
        main = (custom_mode >> 16) & 0xFF
        if main == PX4_MAIN_MODE_OFFBOARD:
            return "OFFBOARD"
        name = mavutil.interpret_px4_mode(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)
        return f"PX4:{main}" if name == "UNKNOWN" else name  # LOITER, POSCTL, ...
    table = mavutil.mode_mapping_bynumber(vehicle_type) or {}
    return table.get(custom_mode, str(custom_mode))


#: Seconds of attitude and position kept to look up the pose at a frame's capture.
POSE_HISTORY_S = 2.0

#: MAVLink's GPS_FIX_TYPE as ``guidance.config.GPS_FIXES`` names the fixes.
GPS_FIX_NAMES = {
    mav.GPS_FIX_TYPE_NO_GPS: "none", mav.GPS_FIX_TYPE_NO_FIX: "none",
    mav.GPS_FIX_TYPE_2D_FIX: "2d", mav.GPS_FIX_TYPE_3D_FIX: "3d",
    mav.GPS_FIX_TYPE_DGPS: "dgps", mav.GPS_FIX_TYPE_RTK_FLOAT: "rtk_float",
    mav.GPS_FIX_TYPE_RTK_FIXED: "rtk_fixed", mav.GPS_FIX_TYPE_STATIC: "none",
    mav.GPS_FIX_TYPE_PPP: "rtk_float",
}


class AutopilotTime:
    """The autopilot's clock (``time_boot_ms``) mapped onto ours.

    offset = min(arrival - boot time) over the last ``window`` messages: the least
    delayed message best shows when the autopilot stamped it. A boot time that goes
    back (a reboot) starts over."""

    def __init__(self, window: int = 200) -> None:
        self._offsets: deque[float] = deque(maxlen=window)
        self._last_boot_s: float | None = None

    def local(self, boot_ms: int, arrival_s: float) -> float:
        boot_s = boot_ms / 1000.0
        if self._last_boot_s is not None and boot_s < self._last_boot_s - 1.0:
            self._offsets.clear()
        self._last_boot_s = boot_s
        self._offsets.append(arrival_s - boot_s)
        return boot_s + min(self._offsets)


class _Series:
    """A short history of time-stamped samples (tuples), interpolated linearly."""

    def __init__(self) -> None:
        self.t: deque[float] = deque()
        self.v: deque[tuple[float, ...]] = deque()

    def add(self, t: float, values: tuple[float, ...]) -> None:
        if self.t and t <= self.t[-1]:
            if t < self.t[-1] - 1.0:  # a new timeline (autopilot rebooted)
                self.t.clear()
                self.v.clear()
            else:
                return
        self.t.append(t)
        self.v.append(values)
        while self.t and self.t[0] < t - POSE_HISTORY_S:
            self.t.popleft()
            self.v.popleft()

    def at(self, t: float) -> tuple[float, ...] | None:
        """Values at ``t`` (clamped to the oldest and newest samples)."""
        if not self.t:
            return None
        i = bisect.bisect_left(self.t, t)
        if i == 0:
            return self.v[0]
        if i >= len(self.t):
            return self.v[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        a = (t - t0) / (t1 - t0)
        return tuple(x0 + a * (x1 - x0) for x0, x1 in zip(self.v[i - 1], self.v[i], strict=True))


@dataclass
class VehicleState:
    """What the companion knows of the vehicle, from its messages."""

    system_id: int | None = None
    component_id: int | None = None
    autopilot: int | None = None
    vehicle_type: int | None = None
    custom_mode: int | None = None
    armed: bool = False
    last_heartbeat_s: float | None = None
    heartbeats: int = 0
    yaw_deg: float | None = None
    yaw_rate_deg_s: float | None = None
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    attitude_t_s: float | None = None
    north_m: float | None = None
    east_m: float | None = None
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    position_t_s: float | None = None
    groundspeed_m_s: float | None = None
    #: What the autopilot says of its position estimate: EKF_STATUS_REPORT flags and
    #: GPS_RAW_INT fix type (None until reported; a vehicle that reports neither is
    #: taken at its word).
    ekf_flags: int | None = None
    gps_fix_type: int | None = None
    wp_speed_m_s: float | None = None
    #: The last heartbeat from the autopilot's ids that named a vehicle paddypilot does
    #: not steer (a copter, a plane), and when (our clock).
    wrong_vehicle_type: int | None = None
    wrong_vehicle_s: float | None = None
    boot_ms: int | None = None
    last_message_s: float | None = None
    #: When the autopilot last spoke again after a pause of ``quiet_s`` in its streams
    #: (or after its boot clock stepped back): the mode and armed flag heard before
    #: then may be those of an autopilot that has since rebooted.
    spoke_again_s: float | None = None
    params: dict[str, float] = field(default_factory=dict)
    #: (roll, pitch, unwrapped yaw) and (north, east, vn, ve) by the time the autopilot
    #: measured them, on our clock.
    attitudes: _Series = field(default_factory=_Series, repr=False)
    positions: _Series = field(default_factory=_Series, repr=False)

    @property
    def mode(self) -> str:
        if self.custom_mode is None or self.autopilot is None or self.vehicle_type is None:
            return "unknown"
        return mode_name(self.autopilot, self.vehicle_type, self.custom_mode)

    @property
    def in_guidance_mode(self) -> bool:
        """GUIDED on ArduPilot, OFFBOARD on PX4."""
        if self.custom_mode is None:
            return False
        if self.autopilot == mav.MAV_AUTOPILOT_PX4:
            return (self.custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD
        return self.custom_mode == ROVER_GUIDED

    @property
    def position_trusted(self) -> bool:
        """The local position can be believed: the EKF has an absolute horizontal
        position and velocity, is not holding a constant position nor flagging a GPS
        glitch, and the GPS has a 3D fix. A GPS that drops out makes the EKF dead-reckon
        and, on ArduPilot, fall back to DCM: the position then drifts metres."""
        good = mav.ESTIMATOR_POS_HORIZ_ABS | mav.ESTIMATOR_VELOCITY_HORIZ
        bad = mav.ESTIMATOR_CONST_POS_MODE | mav.ESTIMATOR_GPS_GLITCH
        ekf_ok = self.ekf_flags is None or (self.ekf_flags & good == good
                                            and not self.ekf_flags & bad)
        gps_ok = self.gps_fix_type is None or self.gps_fix_type >= mav.GPS_FIX_TYPE_3D_FIX
        return ekf_ok and gps_ok

    @property
    def gps_fix(self) -> str | None:
        """The GPS fix as ``guidance.config.GPS_FIXES`` names it (None: not reported).
        A static fix is a base station's, nothing to steer by; PPP is good to
        decimetres, as RTK float."""
        if self.gps_fix_type is None:
            return None
        return GPS_FIX_NAMES.get(self.gps_fix_type, "none")

    def pose(self) -> tuple[float, float, float] | None:
        """(north_m, east_m, yaw_deg) once position and attitude are known."""
        if self.north_m is None or self.east_m is None or self.yaw_deg is None:
            return None
        return self.north_m, self.east_m, self.yaw_deg

    def latest(self) -> VehiclePose | None:
        """The newest pose with velocity and hull attitude, once both are known."""
        if self.north_m is None or self.east_m is None or self.yaw_deg is None:
            return None
        return VehiclePose(self.north_m, self.east_m, self.yaw_deg, self.vn_m_s,
                           self.ve_m_s, self.roll_deg, self.pitch_deg)

    def add_attitude(self, msg, now: float, t_local_s: float) -> None:  # type: ignore[no-untyped-def]
        """An ATTITUDE received at ``now``, measured at ``t_local_s`` (companion clock)."""
        yaw = math.degrees(msg.yaw)
        if self.attitudes.v:  # unwrapped, so that it interpolates across north
            last = self.attitudes.v[-1][2]
            yaw = last + (yaw - last + 180.0) % 360.0 - 180.0
        self.yaw_deg = yaw % 360.0
        self.yaw_rate_deg_s = math.degrees(msg.yawspeed)
        self.roll_deg, self.pitch_deg = math.degrees(msg.roll), math.degrees(msg.pitch)
        self.attitude_t_s = now
        self.boot_ms = msg.time_boot_ms
        self.attitudes.add(t_local_s, (self.roll_deg, self.pitch_deg, yaw))

    def add_position(self, msg, now: float, t_local_s: float) -> None:  # type: ignore[no-untyped-def]
        """A LOCAL_POSITION_NED received at ``now``, measured at ``t_local_s``."""
        self.north_m, self.east_m = float(msg.x), float(msg.y)
        self.vn_m_s, self.ve_m_s = float(msg.vx), float(msg.vy)
        self.position_t_s = now
        self.positions.add(t_local_s, (self.north_m, self.east_m, self.vn_m_s, self.ve_m_s))

    def pose_at(self, t_s: float) -> VehiclePose | None:
        """The pose at ``t_s`` on our clock (a frame's capture), interpolated between the
        autopilot's samples, which are stamped with its own measurement time."""
        att, pos = self.attitudes.at(t_s), self.positions.at(t_s)
        if att is None or pos is None:
            return None
        return VehiclePose(pos[0], pos[1], att[2] % 360.0, pos[2], pos[3], att[0], att[1])
