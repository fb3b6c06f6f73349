"""A simulated operator at a ground station: its own MAVLink connection to the autopilot.

On the water an operator engages GUIDED (PX4: OFFBOARD) and arms from a ground station;
the companion never does (``paddypilot run`` never changes the mode or arms). In
simulation this class plays that operator, on a link of its own (ArduPilot SITL's
SERIAL1, PX4's ground-station port, or one of the built-in autopilot's links),
heartbeating as a ground station (``MAV_TYPE_GCS``, system 255): exactly what the
companion sees when a person does it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from paddypilot.guidance import VehiclePose
from paddypilot.mavlink import PX4_MAIN_MODE_OFFBOARD, ROVER_GUIDED, mav, mavutil

#: MAVLink's ground-station system id (ArduPilot's MAV_GCS_SYSID default).
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = mav.MAV_COMP_ID_MISSIONPLANNER  # 190
EARTH_RADIUS_M = 6378137.0
#: An autopilot silent this long (s) may have rebooted: its streams are asked for again.
HEARTBEAT_TIMEOUT_S = 3.0


@dataclass
class SeenVehicle:
    """What the ground station knows of the vehicle."""

    custom_mode: int | None = None
    autopilot: int | None = None
    armed: bool = False
    last_heartbeat_s: float | None = None
    boot_ms: int | None = None
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float | None = None
    yaw_rate_deg_s: float = 0.0
    north_m: float | None = None
    east_m: float | None = None
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    groundspeed_m_s: float | None = None
    ekf_uses_gps: bool = False
    statustexts: list[str] = field(default_factory=list)
    statustext_times: list[float] = field(default_factory=list)
    named_values: dict[str, float] = field(default_factory=dict)
    #: (system, component) of every heartbeat heard, with its MAV_TYPE.
    heartbeats_from: dict[tuple[int, int], int] = field(default_factory=dict)
    params: dict[str, float] = field(default_factory=dict)
    acks: list[tuple[int, int]] = field(default_factory=list)
    #: (time, lat deg, lon deg) of the simulated vehicle's true position, where the
    #: simulator reports it (ArduPilot SITL's SIMSTATE): the truth behind the EKF.
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    truth_attitude_deg: tuple[float, float, float] | None = None  # roll, pitch, yaw
    #: The EKF's local origin (GPS_GLOBAL_ORIGIN), lat and lon in degrees.
    origin: tuple[float, float] | None = None

    @property
    def px4(self) -> bool:
        return self.autopilot == mav.MAV_AUTOPILOT_PX4

    @property
    def guided(self) -> bool:
        """In the mode the companion steers in: ArduPilot's GUIDED, PX4's OFFBOARD (its
        main mode, bits 16-23 of custom_mode)."""
        if self.custom_mode is None:
            return False
        if self.px4:
            return (self.custom_mode >> 16) & 0xFF == PX4_MAIN_MODE_OFFBOARD
        return self.custom_mode == ROVER_GUIDED


class GroundStation:
    """The operator's link. Call :meth:`poll` often; the other methods send.

    Parameters
    ----------
    connection : str
        pymavlink connection string to one of the autopilot's links.
    clock : callable
        Seconds (monotonic, or the simulation's).
    """

    def __init__(self, connection: str, clock: Callable[[], float] = time.monotonic,
                 stream_hz: float = 10.0) -> None:
        self.clock = clock
        self.conn = mavutil.mavlink_connection(connection, source_system=GCS_SYSTEM_ID,
                                               source_component=GCS_COMPONENT_ID,
                                               autoreconnect=True, robust_parsing=True)
        self.conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
        self.vehicle = SeenVehicle()
        self.stream_hz = stream_hz
        self._next_heartbeat = -math.inf
        self._next_request = -math.inf
        self._streams_asked = False
        self._next_origin_request = -math.inf

    # -- receiving ------------------------------------------------------------------------
    def poll(self) -> None:
        """Read what arrived; heartbeat at 1 Hz."""
        now = self.clock()
        if now >= self._next_heartbeat:
            self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mav.MAV_STATE_ACTIVE)
            self._next_heartbeat = now + 1.0
        while True:
            try:
                msg = self.conn.recv_msg()
            except (OSError, ConnectionError):
                return
            if msg is None:
                return
            self._handle(msg, now)

    def _handle(self, msg, now: float) -> None:  # type: ignore[no-untyped-def]
        v = self.vehicle
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            v.heartbeats_from[src] = int(msg.type)
            if msg.autopilot == mav.MAV_AUTOPILOT_INVALID or msg.type == mav.MAV_TYPE_GCS:
                return
            if v.last_heartbeat_s is not None and now - v.last_heartbeat_s > \
                    HEARTBEAT_TIMEOUT_S:
                self._streams_asked = False  # back after a silence: it may have rebooted
            v.custom_mode = int(msg.custom_mode)
            v.autopilot = int(msg.autopilot)
            v.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            v.last_heartbeat_s = now
            if not self._streams_asked:
                self._ask_streams(src)
            if v.origin is None and now >= self._next_origin_request:
                # The EKF's origin, to place a simulator's truth in its frame; it exists
                # only once the EKF has a position, so ask until it comes.
                self.conn.mav.command_long_send(src[0], src[1], mav.MAV_CMD_REQUEST_MESSAGE,
                                                0, mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
                                                0, 0, 0, 0, 0, 0)
                self._next_origin_request = now + 2.0
        elif kind == "ATTITUDE":
            v.boot_ms = int(msg.time_boot_ms)
            v.roll_deg, v.pitch_deg = math.degrees(msg.roll), math.degrees(msg.pitch)
            v.yaw_deg = math.degrees(msg.yaw) % 360.0
            v.yaw_rate_deg_s = math.degrees(msg.yawspeed)
        elif kind == "LOCAL_POSITION_NED":
            v.north_m, v.east_m = float(msg.x), float(msg.y)
            v.vn_m_s, v.ve_m_s = float(msg.vx), float(msg.vy)
        elif kind == "VFR_HUD":
            v.groundspeed_m_s = float(msg.groundspeed)
        elif kind == "STATUSTEXT":
            text = str(msg.text)
            v.statustexts.append(text)
            v.statustext_times.append(now)
            if "is using GPS" in text:
                v.ekf_uses_gps = True
        elif kind == "NAMED_VALUE_FLOAT":
            name = msg.name if isinstance(msg.name, str) else msg.name.decode()
            v.named_values[name.rstrip("\x00")] = float(msg.value)
        elif kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            v.params[name.rstrip("\x00")] = float(msg.param_value)
        elif kind == "COMMAND_ACK":
            v.acks.append((int(msg.command), int(msg.result)))
        elif kind == "SIMSTATE":
            v.truth.append((now, msg.lat / 1e7, msg.lng / 1e7))
            del v.truth[:-20000]
            v.truth_attitude_deg = (math.degrees(msg.roll), math.degrees(msg.pitch),
                                    math.degrees(msg.yaw) % 360.0)
        elif kind == "GPS_GLOBAL_ORIGIN" and v.origin is None:
            # The first origin only: the field was laid in that frame. An EKF that starts
            # afresh (an autopilot reboot) announces another, which would move the world
            # under the simulated camera.
            v.origin = (msg.latitude / 1e7, msg.longitude / 1e7)

    def truth_pose(self) -> VehiclePose | None:
        """Where the simulated vehicle really is, in the EKF's local frame (SITL's
        SIMSTATE against the EKF's origin): what a camera on it sees, whatever the EKF
        believes. None where the simulator does not tell (the built-in twin)."""
        v = self.vehicle
        if not v.truth or v.origin is None or v.truth_attitude_deg is None:
            return None
        _, lat, lon = v.truth[-1]
        k = math.radians(1.0) * EARTH_RADIUS_M
        north = (lat - v.origin[0]) * k
        east = (lon - v.origin[1]) * k * math.cos(math.radians(v.origin[0]))
        roll, pitch, yaw = v.truth_attitude_deg
        return VehiclePose(north, east, yaw, v.vn_m_s, v.ve_m_s, roll, pitch)

    def _ask_streams(self, target: tuple[int, int]) -> None:
        interval_us = 1e6 / self.stream_hz
        for msg_id in (mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                       mav.MAVLINK_MSG_ID_VFR_HUD, mav.MAVLINK_MSG_ID_SIMSTATE):
            self.conn.mav.command_long_send(target[0], target[1],
                                            mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                            interval_us, 0, 0, 0, 0, 0)
        self._streams_asked = True

    # -- sending --------------------------------------------------------------------------
    def command(self, command: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.conn.mav.command_long_send(1, 1, command, 0, *p)

    def set_mode(self, custom_mode: int, sub_mode: int = 0) -> None:
        """ArduPilot: its mode number; PX4: its main mode, and the sub mode."""
        self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     custom_mode, sub_mode)

    def arm(self, armed: bool = True) -> None:
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if armed else 0.0)

    def set_param(self, name: str, value: float) -> None:
        self.conn.mav.param_set_send(1, 1, name.encode(), float(value),
                                     mav.MAV_PARAM_TYPE_REAL32)

    def engage(self, now: float | None = None) -> bool:
        """One step of the operator's routine: arm, then GUIDED (PX4: OFFBOARD, which it
        accepts once the companion's setpoints stream), retrying each second. True once
        the vehicle is armed in that mode."""
        now = self.clock() if now is None else now
        v = self.vehicle
        if v.armed and v.guided:
            return True
        if v.last_heartbeat_s is None or now < self._next_request:
            return False
        if not v.armed:
            self.arm(True)
        elif not v.guided:
            # PX4 takes the main mode as param2 (OFFBOARD 6), ArduPilot its mode number.
            self.set_mode(PX4_MAIN_MODE_OFFBOARD if v.px4 else ROVER_GUIDED)
        self._next_request = now + 1.0
        return False

    def close(self) -> None:
        self.conn.close()
