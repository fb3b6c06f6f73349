"""A simulated ArduPilot Rover (boat frame) speaking real MAVLink 2 through pymavlink.

It behaves, as seen from a companion, like the firmware in the table "Verified against a
real ArduPilot Rover SITL" of ``../shared/mavlink-conventions.md``:

* HEARTBEAT as MAV_TYPE_SURFACE_BOAT / MAV_AUTOPILOT_ARDUPILOTMEGA with Rover's custom
  mode numbers and the armed flag; SET_MODE, MAV_CMD_DO_SET_MODE,
  MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_SET_MESSAGE_INTERVAL, all ACKed (unknown commands
  UNSUPPORTED, as MAV_CMD_NAV_SET_YAW_SPEED is in current Rover);
* setpoints act in GUIDED only and are never ACKed; outside GUIDED they are ignored;
* SET_ATTITUDE_TARGET: speed = thrust x WP_SPEED; the quaternion's heading when the body
  rates are masked out, else the body yaw rate; nothing when thrust is masked out;
* SET_POSITION_TARGET_LOCAL_NED in frames 1, 7, 8, 9 only, and only with the three
  ACC_IGNORE bits (else "Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask")
  and once the position origin exists; the yaw field wins over the velocity direction;
  BODY_NED vectors and relative yaw are re-applied to the current heading on every
  message (so a misused BODY_NED yaw turns without end, as on the real boat); a position
  target drives to the point with no timeout;
* 3 s after the last heading/rate setpoint: "target not received last 3secs, stopping",
  and the boat station-keeps while staying in GUIDED;
* speeds are clamped to WP_SPEED; PARAM_REQUEST_READ / PARAM_SET / PARAM_REQUEST_LIST for
  the parameters it models;
* ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT (from a home), VFR_HUD and SYS_STATUS
  at the requested rates, on a simulated clock (any object with ``now()``).
"""

from __future__ import annotations

import math
import os
from collections import Counter
from dataclasses import dataclass, field

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil

from paddypilot.sim.boat import Boat, BoatParams, BoatState, wrap_pi

mavutil.set_dialect("ardupilotmega")
mav = mavutil.mavlink

MODES = {"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "AUTO": 10,
         "RTL": 11, "SMART_RTL": 12, "GUIDED": 15}
GUIDED = MODES["GUIDED"]
SETPOINT_TIMEOUT_S = 3.0
ACC_IGNORE = 0x1C0
POS_IGNORE = 0x007
VEL_IGNORE = 0x038
YAW_IGNORE = 0x400
YAW_RATE_IGNORE = 0x800
EARTH_RADIUS_M = 6378137.0

DEFAULT_STREAMS_HZ = {"HEARTBEAT": 1.0, "ATTITUDE": 4.0, "LOCAL_POSITION_NED": 4.0,
                      "GLOBAL_POSITION_INT": 2.0, "VFR_HUD": 2.0, "SYS_STATUS": 1.0}
MSG_IDS = {"ATTITUDE": mav.MAVLINK_MSG_ID_ATTITUDE,
           "LOCAL_POSITION_NED": mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
           "GLOBAL_POSITION_INT": mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
           "VFR_HUD": mav.MAVLINK_MSG_ID_VFR_HUD, "SYS_STATUS": mav.MAVLINK_MSG_ID_SYS_STATUS,
           "HEARTBEAT": mav.MAVLINK_MSG_ID_HEARTBEAT}


@dataclass
class Params:
    """The parameters the simulator models."""

    values: dict[str, float] = field(default_factory=lambda: {
        "WP_SPEED": 2.0, "CRUISE_SPEED": 2.0, "FRAME_CLASS": 2.0, "MAV_GCS_SYSID": 255.0,
        "FS_GCS_ENABLE": 0.0, "SYSID_THISMAV": 1.0})


@dataclass
class Target:
    """What GUIDED is doing: a heading/rate setpoint (with its time) or a position."""

    kind: str = "none"  # none | heading | rate | position | hold
    speed_m_s: float = 0.0
    heading_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    north_m: float = 0.0
    east_m: float = 0.0
    t_s: float = -math.inf


class SimAutopilot:
    """The simulated vehicle; call :meth:`step` with the clock's time step."""

    def __init__(self, connection: str, clock, boat: Boat | None = None,  # type: ignore[no-untyped-def]
                 home_lat_deg: float = 30.27, home_lon_deg: float = 120.12,
                 system_id: int = 1, origin_delay_s: float = 0.0,
                 signing_key: bytes | None = None) -> None:
        self.clock = clock
        self.conn = mavutil.mavlink_connection(connection, source_system=system_id,
                                               source_component=1)
        self.conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
        if signing_key:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.boat = boat or Boat(BoatParams(), BoatState())
        self.home = (home_lat_deg, home_lon_deg)
        self.system_id = system_id
        self.mode = MODES["MANUAL"]
        self.armed = False
        self.params = Params()
        self.target = Target()
        self.hold_point: tuple[float, float] | None = None
        self.origin_at_s = clock.now() + origin_delay_s
        self.intervals_s = {k: 1.0 / hz for k, hz in DEFAULT_STREAMS_HZ.items()}
        self._next_send: dict[str, float] = {k: clock.now() for k in self.intervals_s}
        self._t0 = clock.now()
        self.stats: Counter[str] = Counter()
        self.statustexts: list[str] = []

    # -- I/O --------------------------------------------------------------------------------
    def _time_boot_ms(self) -> int:
        return int((self.clock.now() - self._t0) * 1000) & 0xFFFFFFFF

    def statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self.statustexts.append(text)
        self.conn.mav.statustext_send(severity, text.encode()[:50])

    def _ack(self, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result)

    def _peer_known(self) -> bool:
        c = self.conn
        return bool(getattr(c, "clients", None)) or getattr(c, "last_address", None) is not None \
            or not getattr(c, "udp_server", False)

    def poll(self) -> None:
        while True:
            try:
                msg = self.conn.recv_msg()
            except (OSError, ConnectionError):
                self.stats["receive_errors"] += 1
                return
            if msg is None:
                return
            self.stats["rx_" + msg.get_type()] += 1
            try:
                self._handle(msg)
            except (ValueError, TypeError, AttributeError):
                self.stats["handler_errors"] += 1

    def _handle(self, msg) -> None:  # type: ignore[no-untyped-def]
        kind = msg.get_type()
        if kind == "HEARTBEAT" or kind == "BAD_DATA":
            return
        if hasattr(msg, "target_system") and msg.target_system not in (0, self.system_id):
            self.stats["not_for_us"] += 1
            return
        if kind == "COMMAND_LONG":
            self._command(int(msg.command), msg)
        elif kind == "SET_MODE":
            self._set_mode(int(msg.custom_mode))
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
            self._send_param(name)
        elif kind == "PARAM_REQUEST_LIST":
            for name in self.params.values:
                self._send_param(name)
        elif kind == "PARAM_SET":
            name = msg.param_id.rstrip("\x00")
            if name in self.params.values:
                self.params.values[name] = float(msg.param_value)
                self._send_param(name)
        elif kind == "SET_ATTITUDE_TARGET":
            self._attitude_target(msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._position_target(msg)

    def _send_param(self, name: str) -> None:
        if name not in self.params.values:
            return  # ArduPilot does not answer unknown names (GUID_TIMEOUT in Rover)
        names = list(self.params.values)
        self.conn.mav.param_value_send(name.encode(), self.params.values[name],
                                       mav.MAV_PARAM_TYPE_REAL32, len(names), names.index(name))

    def _command(self, cmd: int, msg) -> None:  # type: ignore[no-untyped-def]
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            ok = self._set_mode(int(msg.param2))
            self._ack(cmd, mav.MAV_RESULT_ACCEPTED if ok else mav.MAV_RESULT_FAILED)
        elif cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 > 0.5
            if not self.armed:
                self.target = Target()
            self._ack(cmd, mav.MAV_RESULT_ACCEPTED)
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = next((k for k, v in MSG_IDS.items() if v == int(msg.param1)), None)
            if name is None:
                self._ack(cmd, mav.MAV_RESULT_DENIED)
                return
            us = msg.param2
            if us < 0:
                self.intervals_s.pop(name, None)
            elif us == 0:
                self.intervals_s[name] = 1.0 / DEFAULT_STREAMS_HZ.get(name, 1.0)
            else:
                self.intervals_s[name] = us / 1e6
            self._next_send[name] = self.clock.now()
            self._ack(cmd, mav.MAV_RESULT_ACCEPTED)
        else:
            self._ack(cmd, mav.MAV_RESULT_UNSUPPORTED)

    def _set_mode(self, mode: int) -> bool:
        if mode not in MODES.values():
            return False
        if mode != self.mode:
            self.mode = mode
            self.target = Target()
            self.hold_point = None
        return True

    # -- setpoints ----------------------------------------------------------------------------
    def _wp_speed(self) -> float:
        wp = self.params.values["WP_SPEED"]
        return wp if wp > 0 else self.params.values["CRUISE_SPEED"]

    def _clamp_speed(self, v: float) -> float:
        wp = self._wp_speed()
        return max(-wp, min(wp, v))

    def _attitude_target(self, m) -> None:  # type: ignore[no-untyped-def]
        if self.mode != GUIDED:
            self.stats["setpoint_outside_guided"] += 1
            return
        if m.type_mask & mav.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            self.stats["setpoint_ignored"] += 1
            return
        speed = self._clamp_speed(max(-1.0, min(1.0, m.thrust)) * self._wp_speed())
        now = self.clock.now()
        rates_ignored = (m.type_mask & 0x07) == 0x07
        if rates_ignored and not m.type_mask & mav.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            w, x, y, z = m.q
            yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            self.target = Target("heading", speed, heading_rad=yaw, t_s=now)
        elif not m.type_mask & mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE:
            self.target = Target("rate", speed, yaw_rate_rad_s=m.body_yaw_rate, t_s=now)
        else:
            self.stats["setpoint_ignored"] += 1
            return
        self.stats["setpoints"] += 1

    def _position_target(self, m) -> None:  # type: ignore[no-untyped-def]
        if self.mode != GUIDED:
            self.stats["setpoint_outside_guided"] += 1
            return
        frame = int(m.coordinate_frame)
        if frame not in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED,
                         mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED):
            self.stats["setpoint_ignored"] += 1
            return
        if m.type_mask & ACC_IGNORE != ACC_IGNORE:
            self.statustext("Ignoring SET_POSITION_TARGET_LOCAL_NED; set ACC_IGNORE in mask",
                            mav.MAV_SEVERITY_WARNING)
            return
        now = self.clock.now()
        if now < self.origin_at_s:
            self.stats["setpoint_no_origin"] += 1
            return
        s = self.boat.s
        body = frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED)
        cy, sy = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        mask = m.type_mask
        if not mask & POS_IGNORE:
            n, e = m.x, m.y
            if body:
                n, e = s.north_m + cy * m.x - sy * m.y, s.east_m + sy * m.x + cy * m.y
            elif frame == mav.MAV_FRAME_LOCAL_OFFSET_NED:
                n, e = s.north_m + m.x, s.east_m + m.y
            self.target = Target("position", self._wp_speed(), north_m=n, east_m=e, t_s=now)
        elif not mask & VEL_IGNORE:
            vn, ve = m.vx, m.vy
            if body:  # re-rotated by the current heading on every message
                vn, ve = cy * m.vx - sy * m.vy, sy * m.vx + cy * m.vy
            speed = self._clamp_speed(math.hypot(vn, ve))
            if body and m.vx < 0:
                speed = -speed
            if not mask & YAW_IGNORE:
                yaw = s.yaw_rad + m.yaw if body else m.yaw  # body yaw is relative
                self.target = Target("heading", speed, heading_rad=wrap_pi(yaw), t_s=now)
            elif not mask & YAW_RATE_IGNORE:
                self.target = Target("rate", speed, yaw_rate_rad_s=m.yaw_rate, t_s=now)
            else:
                heading = math.atan2(ve, vn) if speed != 0 else s.yaw_rad
                self.target = Target("heading", abs(speed), heading_rad=heading, t_s=now)
        else:
            self.stats["setpoint_ignored"] += 1
            return
        self.stats["setpoints"] += 1

    # -- simulation -----------------------------------------------------------------------------
    def _targets(self, now: float) -> tuple[float, float | None, float | None]:
        """(speed, heading, yaw rate) the controllers aim at now."""
        t = self.target
        s = self.boat.s
        if not self.armed or self.mode in (MODES["MANUAL"], MODES["ACRO"], MODES["STEERING"]):
            return 0.0, None, 0.0  # no RC throttle in simulation: drift
        if self.mode != GUIDED:
            return self._hold(now)
        if t.kind in ("heading", "rate") and now - t.t_s > SETPOINT_TIMEOUT_S:
            self.statustext("target not received last 3secs, stopping")
            self.target = Target("hold")
            self.hold_point = (s.north_m, s.east_m)
        t = self.target
        if t.kind == "heading":
            return t.speed_m_s, t.heading_rad, None
        if t.kind == "rate":
            return t.speed_m_s, None, t.yaw_rate_rad_s
        if t.kind == "position":
            dn, de = t.north_m - s.north_m, t.east_m - s.east_m
            dist = math.hypot(dn, de)
            if dist < 0.5:  # reached: a boat station-keeps on the target point
                self.target = Target("hold")
                self.hold_point = (t.north_m, t.east_m)
                return self._hold(now)
            return min(t.speed_m_s, 0.5 * dist + 0.2), math.atan2(de, dn), None
        return self._hold(now)

    def _hold(self, now: float) -> tuple[float, float | None, float | None]:
        s = self.boat.s
        if self.hold_point is None:
            self.hold_point = (s.north_m, s.east_m)
        speed, heading = self.boat.hold_targets(*self.hold_point)
        return speed, heading, None if heading is not None else 0.0

    def step(self, dt: float) -> None:
        """Read what arrived, integrate the boat over ``dt``, send what is due."""
        self.poll()
        now = self.clock.now()
        speed, heading, rate = self._targets(now)
        self.boat.step(dt, speed, heading, rate)
        self._send_streams(self.clock.now())

    def _send_streams(self, now: float) -> None:
        if not self._peer_known():
            return
        for name, interval in self.intervals_s.items():
            if now + 1e-9 < self._next_send.get(name, now):
                continue
            self._next_send[name] = max(self._next_send.get(name, now) + interval,
                                        now + 0.5 * interval)
            getattr(self, "_send_" + name.lower())()
            self.stats["tx_" + name] += 1

    def _send_heartbeat(self) -> None:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_SURFACE_BOAT, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     base, self.mode, mav.MAV_STATE_ACTIVE)

    def _send_attitude(self) -> None:
        _, _, yaw = self.boat.reported()
        self.conn.mav.attitude_send(self._time_boot_ms(), 0.0, 0.0, yaw, 0.0, 0.0,
                                    self.boat.s.yaw_rate_rad_s)

    def _velocity(self) -> tuple[float, float]:
        s = self.boat.s
        return s.speed_m_s * math.cos(s.yaw_rad), s.speed_m_s * math.sin(s.yaw_rad)

    def _send_local_position_ned(self) -> None:
        if self.clock.now() < self.origin_at_s:
            return
        n, e, _ = self.boat.reported()
        vn, ve = self._velocity()
        self.conn.mav.local_position_ned_send(self._time_boot_ms(), n, e, 0.0, vn, ve, 0.0)

    def _send_global_position_int(self) -> None:
        n, e, yaw = self.boat.reported()
        lat = self.home[0] + math.degrees(n / EARTH_RADIUS_M)
        lon = self.home[1] + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(
            self.home[0]))))
        vn, ve = self._velocity()
        hdg = int((math.degrees(yaw) % 360) * 100)
        self.conn.mav.global_position_int_send(self._time_boot_ms(), int(lat * 1e7),
                                               int(lon * 1e7), 0, 0, int(vn * 100),
                                               int(ve * 100), 0, hdg)

    def _send_vfr_hud(self) -> None:
        s = self.boat.s
        hdg = int(math.degrees(s.yaw_rad) % 360)
        self.conn.mav.vfr_hud_send(0.0, abs(s.speed_m_s), hdg, 0, 0.0, 0.0)

    def _send_sys_status(self) -> None:
        self.conn.mav.sys_status_send(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)

    def close(self) -> None:
        self.conn.close()
