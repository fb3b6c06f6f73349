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
* ATTITUDE (with the roll and pitch the waves give the hull), LOCAL_POSITION_NED (with
  the velocity over ground), GLOBAL_POSITION_INT (from a home), VFR_HUD and SYS_STATUS
  at the requested rates, on a simulated clock (any object with ``now()``); the position
  and heading are the EKF's, off the truth as SITL's are (``sim.boat.SensorParams``);
* SIMSTATE, on request, as SITL sends it: the simulated vehicle's true attitude and
  position (what a camera on it sees), and GPS_GLOBAL_ORIGIN (the home) once the local
  position exists;
* several links, as the firmware's serial ports: replies go back on the link a request
  came from, streams go to every link, and messages without a target (a companion's
  HEARTBEAT, NAMED_VALUE_FLOAT, STATUSTEXT) are forwarded to the other links, never
  echoed back (ArduPilot's routing);
* GUIDED is refused ("Flight mode change failed") until the EKF is ready
  (``ekf_delay_s`` after start, about 30 s on SITL), and the local position appears
  ``origin_delay_s`` after start; EKF_STATUS_REPORT and GPS_RAW_INT say so as SITL's do
  (flags 0xa7, constant-position mode, until the EKF is ready; GPS fix 6 once the
  origin exists, none before).

The boat is steered as Rover steers it: heading -> turn rate -> rudder, speed -> throttle
(``sim.rover_control``), on the hull of ``sim.boat``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from paddypilot.mavlink import (
    ACC_IGNORE,
    MASK_ATTITUDE_THRUST,
    POS_IGNORE,
    ROVER_MODES,
    VEL_IGNORE,
    YAW_IGNORE,
    YAW_RATE_IGNORE,
    mav,
    mavutil,
)
from paddypilot.sim.boat import Boat, wrap_pi
from paddypilot.sim.rover_control import RoverControl, RoverControlParams

MODES = {name: ROVER_MODES[name] for name in ("MANUAL", "ACRO", "STEERING", "HOLD", "LOITER",
                                              "AUTO", "RTL", "SMART_RTL", "GUIDED")}
GUIDED = MODES["GUIDED"]
SETPOINT_TIMEOUT_S = 3.0
EARTH_RADIUS_M = 6378137.0

DEFAULT_STREAMS_HZ = {"HEARTBEAT": 1.0, "ATTITUDE": 4.0, "LOCAL_POSITION_NED": 4.0,
                      "GLOBAL_POSITION_INT": 2.0, "VFR_HUD": 2.0, "SYS_STATUS": 1.0,
                      "GPS_GLOBAL_ORIGIN": 0.2, "EKF_STATUS_REPORT": 1.0,
                      "GPS_RAW_INT": 1.0}
#: The messages it streams (on request, SIMSTATE too), by name and id.
MSG_IDS = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}")
           for name in (*DEFAULT_STREAMS_HZ, "SIMSTATE")}
#: EKF_STATUS_REPORT flags as SITL's motorboat reports them while its EKF settles
#: (attitude, velocities, vertical position, constant-position mode: no GPS used yet)
#: and once it is ready (horizontal positions, relative and absolute, and their
#: predictions added; constant-position mode gone).
EKF_FLAGS_SETTLING = 0xA7
EKF_FLAGS_READY = 0x33F
#: GPS_RAW_INT fix type SITL's simulated GPS reports (RTK fixed).
GPS_FIX_SITL = 6


@dataclass
class Params:
    """The parameters the simulator models."""

    values: dict[str, float] = field(default_factory=lambda: {
        "WP_SPEED": 5.0, "CRUISE_SPEED": 5.0, "FRAME_CLASS": 2.0, "MAV_GCS_SYSID": 255.0,
        "FS_GCS_ENABLE": 0.0, "SYSID_THISMAV": 1.0, "LOIT_RADIUS": 2.0})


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

    def __init__(self, connection: str | Sequence[str], clock, boat: Boat | None = None,  # type: ignore[no-untyped-def]
                 home_lat_deg: float = 30.27, home_lon_deg: float = 120.12,
                 system_id: int = 1, origin_delay_s: float = 0.0, ekf_delay_s: float = 0.0,
                 signing_key: bytes | None = None,
                 control: RoverControlParams | None = None) -> None:
        self.clock = clock
        names = [connection] if isinstance(connection, str) else list(connection)
        self.links = [mavutil.mavlink_connection(c, source_system=system_id,
                                                 source_component=1) for c in names]
        for link in self.links:
            link.mav.WIRE_PROTOCOL_VERSION = "2.0"
            if signing_key:
                link.setup_signing(signing_key, sign_outgoing=True)
        self.conn = self.links[0]  # the link a request came from, while handling it
        self.boat = boat or Boat()
        #: The fix its GPS reports once it has one (GPS_FIX_TYPE): SITL's RTK fixed;
        #: a plain GPS is 3.
        self.gps_fix_type = GPS_FIX_SITL
        self.control = RoverControl(control)
        self.home = (home_lat_deg, home_lon_deg)
        self.system_id = system_id
        self.mode = MODES["MANUAL"]
        self.armed = False
        self.params = Params()
        self.target = Target()
        self.hold_point: tuple[float, float] | None = None
        self.origin_at_s = clock.now() + origin_delay_s
        self.ekf_ready_at_s = clock.now() + ekf_delay_s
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
        for link in self._known_links():
            link.mav.statustext_send(severity, text.encode()[:50])

    def _ack(self, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result)

    @staticmethod
    def _peer_known(link) -> bool:  # type: ignore[no-untyped-def]
        return bool(getattr(link, "clients", None)) or \
            getattr(link, "last_address", None) is not None or \
            not getattr(link, "udp_server", False)

    def _known_links(self) -> list:  # type: ignore[type-arg]
        return [link for link in self.links if self._peer_known(link)]

    def poll(self) -> None:
        for link in self.links:
            self.conn = link
            while True:
                try:
                    msg = link.recv_msg()
                except (OSError, ConnectionError):
                    self.stats["receive_errors"] += 1
                    break
                if msg is None:
                    break
                self.stats["rx_" + msg.get_type()] += 1
                self._forward(link, msg)
                try:
                    self._handle(msg)
                except (ValueError, TypeError, AttributeError):
                    self.stats["handler_errors"] += 1
        self.conn = self.links[0]

    def _forward(self, came_from, msg) -> None:  # type: ignore[no-untyped-def]
        """Route a message without a target (or for another system) to the other links,
        as ArduPilot does; never back down the link it came from."""
        if len(self.links) < 2 or msg.get_type() == "BAD_DATA":
            return
        target = getattr(msg, "target_system", 0)
        if target == self.system_id:
            return
        for link in self._known_links():
            if link is not came_from:
                link.write(msg.get_msgbuf())
                self.stats["forwarded"] += 1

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
        if mode == GUIDED and self.clock.now() < self.ekf_ready_at_s:
            self.statustext("Flight mode change failed", mav.MAV_SEVERITY_WARNING)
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
        rates_ignored = (m.type_mask & MASK_ATTITUDE_THRUST) == MASK_ATTITUDE_THRUST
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
    def _targets(self, now: float) -> tuple[float | None, float | None, float | None]:
        """(speed, heading, yaw rate) the controllers aim at now; speed None = motor off
        (no RC throttle in simulation: the boat drifts)."""
        t = self.target
        s = self.boat.s
        if not self.armed or self.mode in (MODES["MANUAL"], MODES["ACRO"], MODES["STEERING"]):
            return None, None, 0.0
        if self.mode != GUIDED:
            return self._hold()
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
                return self._hold()
            return min(t.speed_m_s, 0.5 * dist + 0.2), math.atan2(de, dn), None
        return self._hold()

    def _hold(self) -> tuple[float | None, float | None, float | None]:
        """Loiter: brake to rest inside LOIT_RADIUS, else make for the hold point."""
        s = self.boat.s
        if self.hold_point is None:
            self.hold_point = (s.north_m, s.east_m)
        dn, de = self.hold_point[0] - s.north_m, self.hold_point[1] - s.east_m
        dist = math.hypot(dn, de)
        if dist < self.params.values["LOIT_RADIUS"]:
            return 0.0, None, 0.0
        return min(self._wp_speed(), 0.5 * dist), math.atan2(de, dn), None

    def step(self, dt: float) -> None:
        """Read what arrived, steer and integrate the boat over ``dt``, send what is due."""
        self.poll()
        now = self.clock.now()
        speed, heading, rate = self._targets(now)
        s = self.boat.s
        # What Rover's controllers see of the speed: over ground along the heading.
        forward = self.boat.forward_speed_m_s
        if heading is not None:
            steering = self.control.steering_for_heading(heading, s.yaw_rad, s.yaw_rate_rad_s,
                                                         forward, dt)
        else:
            steering = self.control.steering_for_rate(rate or 0.0, s.yaw_rate_rad_s,
                                                      forward, dt)
        if speed is None:
            self.control.reset()
            throttle = 0.0
        else:
            throttle = self.control.throttle_for_speed(speed, forward, dt)
        self.boat.step(dt, steering, throttle)
        self._send_streams(self.clock.now())

    def _send_streams(self, now: float) -> None:
        links = self._known_links()
        if not links:
            return
        for name, interval in self.intervals_s.items():
            if now + 1e-9 < self._next_send.get(name, now):
                continue
            self._next_send[name] = max(self._next_send.get(name, now) + interval,
                                        now + 0.5 * interval)
            msg = getattr(self, "_msg_" + name.lower())()
            if msg is None:
                continue
            for link in links:
                link.mav.send(msg)
            self.stats["tx_" + name] += 1

    def _msg_heartbeat(self):  # type: ignore[no-untyped-def]
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        return self.conn.mav.heartbeat_encode(mav.MAV_TYPE_SURFACE_BOAT,
                                              mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode,
                                              mav.MAV_STATE_ACTIVE)

    def _msg_attitude(self):  # type: ignore[no-untyped-def]
        _, _, yaw = self.boat.reported()
        s = self.boat.s
        return self.conn.mav.attitude_encode(self._time_boot_ms(), s.roll_rad, s.pitch_rad, yaw,
                                             0.0, 0.0, s.yaw_rate_rad_s)

    def _msg_local_position_ned(self):  # type: ignore[no-untyped-def]
        if self.clock.now() < self.origin_at_s:
            return None
        n, e, _ = self.boat.reported()
        vn, ve = (float(v) for v in self.boat.velocity_ne)
        return self.conn.mav.local_position_ned_encode(self._time_boot_ms(), n, e, 0.0, vn, ve,
                                                       0.0)

    def _lat_lon_e7(self, north_m: float, east_m: float) -> tuple[int, int]:
        """A local position as MAVLink's integer latitude and longitude (1e-7 deg)."""
        lat = self.home[0] + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.home[1] + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(
            self.home[0]))))
        return round(lat * 1e7), round(lon * 1e7)

    def _msg_global_position_int(self):  # type: ignore[no-untyped-def]
        n, e, yaw = self.boat.reported()
        lat, lon = self._lat_lon_e7(n, e)
        vn, ve = (float(v) for v in self.boat.velocity_ne)
        hdg = int((math.degrees(yaw) % 360) * 100)
        return self.conn.mav.global_position_int_encode(
            self._time_boot_ms(), lat, lon, 0, 0, int(vn * 100), int(ve * 100), 0, hdg)

    def _msg_simstate(self):  # type: ignore[no-untyped-def]
        s = self.boat.s
        lat, lon = self._lat_lon_e7(s.north_m, s.east_m)
        return self.conn.mav.simstate_encode(s.roll_rad, s.pitch_rad, s.yaw_rad, 0.0, 0.0,
                                             -9.81, 0.0, 0.0, s.yaw_rate_rad_s, lat, lon)

    def _msg_gps_global_origin(self):  # type: ignore[no-untyped-def]
        if self.clock.now() < self.origin_at_s:
            return None
        lat, lon = self._lat_lon_e7(0.0, 0.0)
        return self.conn.mav.gps_global_origin_encode(lat, lon, 0)

    def _msg_ekf_status_report(self):  # type: ignore[no-untyped-def]
        ready = self.clock.now() >= self.ekf_ready_at_s
        return self.conn.mav.ekf_status_report_encode(
            EKF_FLAGS_READY if ready else EKF_FLAGS_SETTLING, 0.01, 0.01, 0.01, 0.01, 0.0)

    def _msg_gps_raw_int(self):  # type: ignore[no-untyped-def]
        n, e, _ = self.boat.reported()
        lat, lon = self._lat_lon_e7(n, e)
        fixed = self.clock.now() >= self.origin_at_s
        return self.conn.mav.gps_raw_int_encode(
            int(self.clock.now() * 1e6), self.gps_fix_type if fixed else 0, lat, lon, 0, 121,
            65535,
            int(100 * math.hypot(*self.boat.velocity_ne)), 65535, 10 if fixed else 0)

    def _msg_vfr_hud(self):  # type: ignore[no-untyped-def]
        hdg = int(math.degrees(self.boat.s.yaw_rad) % 360)
        return self.conn.mav.vfr_hud_encode(0.0, float(math.hypot(*self.boat.velocity_ne)),
                                            hdg, 0, 0.0, 0.0)

    def _msg_sys_status(self):  # type: ignore[no-untyped-def]
        return self.conn.mav.sys_status_encode(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0, 0, 0, 0)

    def close(self) -> None:
        for link in self.links:
            link.close()
