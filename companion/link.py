"""The MAVLink link to the autopilot: the one module of the companion that imports pymavlink.

Connection strings are pymavlink's: ``udpin:0.0.0.0:14550``, ``udpout:127.0.0.1:14550``,
``tcp:127.0.0.1:5760``, ``/dev/ttyAMA0,921600`` (serial through pyserial). MAVLink 2 is
forced. The companion identifies as component 191 (``MAV_COMP_ID_ONBOARD_COMPUTER``) of
the vehicle's system (its id learned from the autopilot's heartbeat unless configured),
heartbeating as ``MAV_TYPE_ONBOARD_CONTROLLER`` / ``MAV_AUTOPILOT_INVALID`` so that no
ground station mistakes it for a vehicle.

The guidance setpoints themselves are ``companion.setpoints``'s.

Setpoints are never acknowledged; their effect is seen in ATTITUDE / VFR_HUD.
"""

from __future__ import annotations

import math
import socket
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from paddypilot.companion.clock import Clock, RealClock
from paddypilot.companion.connection import connection_problem
from paddypilot.companion.setpoints import guidance_setpoint
from paddypilot.companion.vehicle import (
    AutopilotTime,
    VehicleState,
)
from paddypilot.mavlink import (
    MASK_POSITION,
    MASK_VEL,
    NOT_AUTOPILOT_TYPES,
    STEERED_VEHICLE_TYPES,
    mav,
    mavutil,
    vehicle_type_name,
)

COMPANION_COMPONENT_ID = mav.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
#: Outputs that carry an absolute heading, the current yaw plus the change: they wait
#: for ATTITUDE.
HEADING_OUTPUTS = ("attitude", "velocity", "px4")
#: The speed (m/s) of a stop on PX4's rover: a direction for its heading, 1 mm/s, far
#: below what moves any rover (PX4's RO_SPEED_TH, the wheels' friction).
HOLD_HEADING_M_S = 1e-3
#: The autopilot's boot clock stepping back by more than this (ms) is a reboot.
REBOOT_BACKSTEP_MS = 1000

#: Telemetry the loop needs, with the rate asked of the autopilot (Hz). HEARTBEAT too:
#: it carries the mode and the armed flag, and at ArduPilot's own 1 Hz a companion would
#: go on commanding for up to a second after the operator took the vehicle (ArduPilot
#: honours 5 Hz: a mode change is seen within 0.2 s).
STREAMS_HZ = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 5.0,
    mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 5.0,  # ArduPilot's estimator status
    mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 5.0,  # PX4's (the same flags' meaning)
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 5.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
}




@dataclass(frozen=True)
class LinkConfig:
    """The ``[run.link]`` section: how to reach the autopilot, and when it counts as
    gone.

    Attributes
    ----------
    connection : str
        pymavlink connection string to the autopilot (``--mavlink``).
    baud : int
        Serial baud rate, for a serial device named without one.
    system_id : int
        The autopilot's MAVLink system id, and so ours; unset = learned from its heartbeat.
    autopilot_component_id : int
        The autopilot's component id; unset = whichever component heartbeats as one.
    heartbeat_timeout_s : float
        Autopilot heartbeat silence after which the link counts as lost.
    silence_timeout_s : float
        Silence of every message after which the link counts as lost (it streams at 20 Hz).
    quiet_s : float
        Stream pause (s) after which nothing is sent until the autopilot heartbeats again.
        It may have rebooted; the link counts as lost only after ``silence_timeout_s``.
    tlog_path : str
        Also write the link's MAVLink traffic to this .tlog.
        (``[run] tlog = true`` puts one beside the run's log.)
    signing_key_hex : str
        MAVLink 2 signing key (64 hex digits); unsigned or wrongly signed input ignored.
    """

    connection: str = "udpin:0.0.0.0:14550"
    baud: int = 57600
    system_id: int | None = None
    autopilot_component_id: int | None = None
    heartbeat_timeout_s: float = 3.0
    silence_timeout_s: float = 1.2
    quiet_s: float = 0.5
    tlog_path: str | None = None
    signing_key_hex: str | None = None

    def __post_init__(self) -> None:
        if not self.connection:
            raise ValueError("connection must name the autopilot's link")
        problem = connection_problem(self.connection)
        if problem:
            raise ValueError(f"connection {self.connection!r}: {problem}")
        if self.baud <= 0:
            raise ValueError(f"baud must be > 0, got {self.baud}")
        for name in ("system_id", "autopilot_component_id"):
            value = getattr(self, name)
            if value is not None and not 1 <= value <= 255:
                raise ValueError(f"{name} must be in [1, 255], got {value}")
        if not 0 < self.quiet_s <= self.silence_timeout_s <= self.heartbeat_timeout_s:
            raise ValueError("need 0 < quiet_s <= silence_timeout_s <= heartbeat_timeout_s, "
                             f"got {self.quiet_s}, {self.silence_timeout_s}, "
                             f"{self.heartbeat_timeout_s}")
        if self.signing_key_hex is not None:
            try:
                key = bytes.fromhex(self.signing_key_hex)
            except ValueError:
                raise ValueError("signing_key_hex must be hexadecimal") from None
            if len(key) != 32:
                raise ValueError("signing_key_hex must be 32 bytes (64 hex digits)")


class MavLink:
    """A connection to one autopilot: non-blocking :meth:`poll`, named senders.

    ``clock`` is the run's clock (monotonic seconds, or the simulation's)."""

    def __init__(self, config: LinkConfig, clock: Clock | None = None) -> None:
        self.config = config
        self._clock: Clock = clock or RealClock()
        self.vehicle = VehicleState()
        self.stats: Counter[str] = Counter()
        self.statustexts: list[str] = []
        self.acks: list[tuple[int, int]] = []
        self._conn: mavutil.mavfile | None = None
        self.last_error: str | None = None  # why the link last failed to open or send
        self._next_connect_s = 0.0
        self._backoff_s = 0.0
        self._streams_requested_for: int | None = None
        self._autopilot_time = AutopilotTime()
        self._t0 = self.clock()
        self.connect()

    def clock(self) -> float:
        return self._clock.now()

    # -- connection ------------------------------------------------------------------------
    def connect(self) -> bool:
        """(Re)open the connection; False (and a later retry) when it fails."""
        if self.clock() < self._next_connect_s:
            return False
        self.close()
        c = self.config
        try:
            # The link reconnects itself, with backoff, without blocking the loop:
            # pymavlink's own reconnection sleeps in the loop and prints on every try.
            conn = mavutil.mavlink_connection(
                c.connection, baud=c.baud, source_system=c.system_id or 1,
                source_component=COMPANION_COMPONENT_ID, autoreconnect=False, retries=0,
                robust_parsing=True, dialect="ardupilotmega")
        except (OSError, ValueError) as e:  # serial port absent, TCP refused, ...
            self.stats["connect_failed"] += 1
            self._backoff_s = min(max(self._backoff_s * 2, 0.5), 8.0)
            self._next_connect_s = self.clock() + self._backoff_s
            self.last_error = str(e)
            return False
        conn.mav.WIRE_PROTOCOL_VERSION = "2.0"
        if c.tlog_path:
            conn.setup_logfile(c.tlog_path, mode="ab")
        if c.signing_key_hex:
            conn.setup_signing(bytes.fromhex(c.signing_key_hex), sign_outgoing=True,
                               allow_unsigned_callback=lambda _m, _id: False)
        self._conn = conn
        self._backoff_s = 0.0
        self.stats["connected"] += 1
        return True

    def close(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except OSError:
                pass
            self._conn = None

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def wrong_vehicle(self) -> str | None:
        """The type, named, of a vehicle paddypilot does not steer that heartbeated under
        the autopilot's ids within ``heartbeat_timeout_s`` (the autopilot is a copter, or
        a copter and a boat share the ids: which of them would take the setpoint?);
        else None."""
        v = self.vehicle
        if v.wrong_vehicle_s is not None and v.wrong_vehicle_type is not None and \
                self.clock() - v.wrong_vehicle_s <= self.config.heartbeat_timeout_s:
            return vehicle_type_name(v.wrong_vehicle_type)
        return None

    def streaming(self) -> bool:
        """The telemetry streams were asked for and have begun."""
        return self._streams_requested_for is not None and \
            self.vehicle.attitude_t_s is not None

    def heard_within(self, seconds: float) -> bool:
        """Some message of the autopilot within ``seconds`` (always True before its
        streams flow: heartbeats alone come at 1-5 Hz)."""
        heard = self.vehicle.last_message_s
        return not self.streaming() or (heard is not None and self.clock() - heard <= seconds)

    def heartbeat_since_pause(self) -> bool:
        """The last heartbeat came after the streams' last pause: its mode and armed
        flag are what the autopilot says now. A rebooted autopilot may stream before it
        heartbeats; what it said before it went quiet is not its word any more."""
        v = self.vehicle
        return v.last_heartbeat_s is not None and (
            v.spoke_again_s is None or v.last_heartbeat_s >= v.spoke_again_s)

    def heartbeat_fresh(self) -> bool:
        """The autopilot is there: a heartbeat within ``heartbeat_timeout_s`` and some
        message of it within ``silence_timeout_s`` (it streams ATTITUDE at 20 Hz on our
        request, so a dead link shows within about a second, not only after the 1 Hz
        heartbeats have been missing for three)."""
        t = self.vehicle.last_heartbeat_s
        now = self.clock()
        if t is None or now - t > self.config.heartbeat_timeout_s:
            return False
        return self.heard_within(self.config.silence_timeout_s)

    # -- receiving -----------------------------------------------------------------------
    def poll(self, max_messages: int = 500) -> int:
        """Handle every message waiting (up to ``max_messages``, so that a flood cannot
        stall the loop); returns how many were read."""
        if self._conn is None and not self.connect():
            return 0
        assert self._conn is not None
        n = 0
        while n < max_messages:
            try:
                msg = self._conn.recv_msg()
            except (OSError, ConnectionError) as e:
                self.stats["receive_failed"] += 1
                self.last_error = str(e)
                self.close()
                self._next_connect_s = self.clock() + 0.5
                break
            except Exception:  # a parser fault must never take the loop down
                self.stats["parse_exceptions"] += 1
                continue
            if msg is None:
                break
            n += 1
            self._handle(msg)
        if self._conn is not None and _peer_closed(self._conn):
            self.stats["peer_closed"] += 1  # a TCP autopilot link that the far end closed
            self.close()
            self._next_connect_s = self.clock() + 0.5
        self.stats["bad_data"] = getattr(self._conn.mav, "total_receive_errors", 0) \
            if self._conn is not None else self.stats["bad_data"]
        return n

    def _configured(self, src: int, comp: int) -> bool:
        """The sender is the autopilot the configuration names (or names none)."""
        c = self.config
        return (c.system_id is None or src == c.system_id) and (
            c.autopilot_component_id is None or comp == c.autopilot_component_id)

    def _is_autopilot(self, msg) -> bool:  # type: ignore[no-untyped-def]
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        v = self.vehicle
        return self._configured(src, comp) and (
            v.system_id is None or (src, comp) == (v.system_id, v.component_id))

    def _handle(self, msg) -> None:  # type: ignore[no-untyped-def]
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.stats["bad_data_msgs"] += 1
            return
        self.stats["rx_" + kind] += 1
        now = self.clock()
        if kind == "HEARTBEAT":
            self._handle_heartbeat(msg, now)
        elif not self._is_autopilot(msg):
            self.stats["ignored_foreign"] += 1
        else:
            self._heard(now)
            self._handle_stream(kind, msg, now)

    def _handle_heartbeat(self, msg, now: float) -> None:  # type: ignore[no-untyped-def]
        """A heartbeat: the autopilot to follow (learned, or changed after a silence),
        its vehicle type, mode and armed flag."""
        v = self.vehicle
        if msg.type in NOT_AUTOPILOT_TYPES or msg.autopilot == mav.MAV_AUTOPILOT_INVALID:
            self.stats["other_heartbeats"] += 1
            return
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if not self._configured(src, comp):
            self.stats["foreign_heartbeats"] += 1
            return
        steered = msg.type in STEERED_VEHICLE_TYPES
        silent = v.last_heartbeat_s is not None and \
            now - v.last_heartbeat_s > self.config.heartbeat_timeout_s
        if v.system_id is not None and (src, comp) != (v.system_id, v.component_id):
            # A boat heard beside the copter that was learned first is the one to
            # follow; a copter beside the boat is someone else's vehicle.
            better = steered and v.vehicle_type not in STEERED_VEHICLE_TYPES
            if not (silent or v.last_heartbeat_s is None or better):
                self.stats["foreign_heartbeats"] += 1
                return
            self.stats["autopilot_changed"] += 1  # re-learn after a silent spell
        if v.system_id != src or silent:
            # Another autopilot, or the same one back after a silence in which it may
            # have rebooted and forgotten the message intervals: ask again.
            self._streams_requested_for = None
        v.system_id, v.component_id = src, comp
        if self._conn is not None and self.config.system_id is None:
            self._conn.mav.srcSystem = src  # speak as part of the vehicle's system
        if not steered:
            self.stats["wrong_vehicle_heartbeats"] += 1
            v.wrong_vehicle_type, v.wrong_vehicle_s = int(msg.type), now
        v.autopilot, v.vehicle_type = msg.autopilot, msg.type
        v.custom_mode = msg.custom_mode
        v.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        self._heard(now)
        v.last_heartbeat_s = now
        v.heartbeats += 1

    def _handle_stream(self, kind: str, msg, now: float) -> None:  # type: ignore[no-untyped-def]
        """One of the autopilot's streamed messages, an answer or a text."""
        v = self.vehicle
        if kind == "ATTITUDE":
            if v.boot_ms is not None and msg.time_boot_ms < v.boot_ms - REBOOT_BACKSTEP_MS:
                self.stats["autopilot_rebooted"] += 1
                self._streams_requested_for = None  # a rebooted autopilot forgot them
                v.spoke_again_s = now
            v.add_attitude(msg, now, self._autopilot_time.local(msg.time_boot_ms, now))
        elif kind == "LOCAL_POSITION_NED":
            v.add_position(msg, now, self._autopilot_time.local(msg.time_boot_ms, now))
        elif kind == "VFR_HUD":
            v.groundspeed_m_s = float(msg.groundspeed)
        elif kind in ("EKF_STATUS_REPORT", "ESTIMATOR_STATUS"):
            v.ekf_flags = int(msg.flags)
        elif kind == "GPS_RAW_INT":
            v.gps_fix_type = int(msg.fix_type)
        elif kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            name = name.rstrip("\x00")
            v.params[name] = float(msg.param_value)
            if name == "WP_SPEED":
                v.wp_speed_m_s = float(msg.param_value)
        elif kind == "STATUSTEXT":
            self.statustexts.append(str(msg.text))
            del self.statustexts[:-50]
        elif kind == "COMMAND_ACK":
            self.acks.append((int(msg.command), int(msg.result)))
            del self.acks[:-50]

    def _heard(self, now: float) -> None:
        """A message of the autopilot at ``now``; the first after a pause of its streams
        is when it spoke again."""
        v = self.vehicle
        if self.streaming() and v.last_message_s is not None and \
                now - v.last_message_s > self.config.quiet_s:
            v.spoke_again_s = now
        v.last_message_s = now

    # -- sending -------------------------------------------------------------------------
    def _send(self, fn: str, *args: object) -> bool:
        if self._conn is None:
            return False
        try:
            getattr(self._conn.mav, fn)(*args)
        except (OSError, ConnectionError) as e:
            self.stats["send_failed"] += 1
            self.last_error = str(e)
            self.close()
            return False
        self.stats["tx_" + fn.removesuffix("_send")] += 1
        return True

    def _target(self) -> tuple[int, int]:
        v = self.vehicle
        return (v.system_id or self.config.system_id or 1), (v.component_id or 1)

    def _time_boot_ms(self) -> int:
        return int((self.clock() - self._t0) * 1000) & 0xFFFFFFFF

    def send_heartbeat(self, active: bool = True) -> bool:
        state = mav.MAV_STATE_ACTIVE if active else mav.MAV_STATE_STANDBY
        return self._send("heartbeat_send", mav.MAV_TYPE_ONBOARD_CONTROLLER,
                          mav.MAV_AUTOPILOT_INVALID, 0, 0, state)

    def request_streams(self) -> None:
        """Ask for the telemetry the loop needs (once per learned autopilot) and for
        WP_SPEED (ArduPilot scales thrust by it)."""
        if self.vehicle.system_id is None or self._streams_requested_for == \
                self.vehicle.system_id:
            return
        ts, tc = self._target()
        for msg_id, hz in STREAMS_HZ.items():
            self._send("command_long_send", ts, tc, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                       msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        self.request_param("WP_SPEED")
        self._streams_requested_for = self.vehicle.system_id

    def request_param(self, name: str) -> bool:
        """PARAM_REQUEST_READ of ``name``; the answer lands in ``vehicle.params``."""
        ts, tc = self._target()
        return self._send("param_request_read_send", ts, tc, name.encode(), -1)

    def command_long(self, command: int, *params: float) -> bool:
        ts, tc = self._target()
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        return self._send("command_long_send", ts, tc, command, 0, *p)

    def set_mode(self, custom_mode: int) -> bool:
        """MAV_CMD_DO_SET_MODE (only ever used with --allow-mode-change, in simulation)."""
        return self.command_long(mav.MAV_CMD_DO_SET_MODE,
                                 mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)

    def arm(self, armed: bool = True) -> bool:
        return self.command_long(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if armed else 0.0)

    def send_guidance(self, output: str, *, heading_change_deg: float, yaw_rate_deg_s: float,
                      speed_m_s: float) -> bool:
        """One guidance setpoint of the chosen ``output`` kind (``companion.setpoints``).

        The absolute target heading is the current yaw (ATTITUDE) plus the heading
        change, recomputed on every call."""
        v = self.vehicle
        if output in HEADING_OUTPUTS and v.yaw_deg is None:
            self.stats["no_attitude_for_setpoint"] += 1
            return False
        wp_speed = v.wp_speed_m_s if v.wp_speed_m_s and v.wp_speed_m_s > 0 else None
        sender, fields = guidance_setpoint(output, v.yaw_deg or 0.0, wp_speed,
                                           heading_change_deg, yaw_rate_deg_s, speed_m_s)
        return self._send(sender, self._time_boot_ms(), *self._target(), *fields)

    def send_hold_position(self, north_m: float, east_m: float) -> bool:
        """A position target in LOCAL_NED: ArduPilot drives there (WP sub-mode, no 3 s
        timeout) and a boat then station-keeps on the spot."""
        ts, tc = self._target()
        return self._send("set_position_target_local_ned_send", self._time_boot_ms(), ts, tc,
                          mav.MAV_FRAME_LOCAL_NED, MASK_POSITION, north_m, east_m, 0.0,
                          0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def send_stop(self, output: str, speed_m_s: float = 0.0) -> bool:
        """Zero speed (or a small braking speed, negative = astern), holding the current
        heading (zero yaw rate). The heading outputs need the current yaw; before ATTITUDE
        has arrived the stop goes as a turn rate."""
        if output == "px4" and (self.vehicle.yaw_deg is None or speed_m_s <= 0.0):
            return self.send_zero_motion()  # (PX4's rover cannot go astern)
        if output in HEADING_OUTPUTS and self.vehicle.yaw_deg is None:
            output = "turn-rate"
        return self.send_guidance(output, heading_change_deg=0.0, yaw_rate_deg_s=0.0,
                                  speed_m_s=speed_m_s)

    def send_zero_motion(self) -> bool:
        """A velocity setpoint that moves nothing (LOCAL_NED, everything but the velocity
        ignored): what PX4 wants to have streamed before it accepts OFFBOARD, and its
        rover's stop. PX4's rover takes its heading from the velocity's direction, so a
        zero vector would turn it to north; the vector is ``HOLD_HEADING_M_S`` along the
        current heading instead (exactly zero before ATTITUDE has come)."""
        ts, tc = self._target()
        yaw = self.vehicle.yaw_deg
        vn, ve = (0.0, 0.0) if yaw is None else (
            HOLD_HEADING_M_S * math.cos(math.radians(yaw)),
            HOLD_HEADING_M_S * math.sin(math.radians(yaw)))
        return self._send("set_position_target_local_ned_send", self._time_boot_ms(), ts, tc,
                          mav.MAV_FRAME_LOCAL_NED, MASK_VEL, 0.0, 0.0, 0.0, vn, ve, 0.0,
                          0.0, 0.0, 0.0, 0.0, 0.0)

    def send_named_floats(self, values: dict[str, float]) -> None:
        """NAMED_VALUE_FLOAT per value (names up to 10 characters)."""
        t_ms = self._time_boot_ms()
        for name, value in values.items():
            if len(name) > 10:
                raise ValueError(f"NAMED_VALUE_FLOAT name {name!r} is longer than 10")
            self._send("named_value_float_send", t_ms, name.encode(), float(value))

    def send_statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> bool:
        return self._send("statustext_send", severity, text[:50].encode())

    def signing_rejected(self) -> int:
        """Incoming messages dropped for a bad or missing signature."""
        sig = getattr(self._conn.mav, "signing", None) if self._conn is not None else None
        return 0 if sig is None else int(sig.badsig_count + sig.reject_count)

    @staticmethod
    def severity(name: str) -> int:
        return int(getattr(mav, f"MAV_SEVERITY_{name.upper()}"))


def _peer_closed(conn: mavutil.mavfile) -> bool:
    """A TCP connection whose far end has closed (reads give end-of-file)."""
    port = getattr(conn, "port", None)
    if not isinstance(conn, mavutil.mavtcp) or port is None:
        return False
    try:
        return port.recv(1, socket.MSG_PEEK) == b""
    except (BlockingIOError, InterruptedError):
        return False  # open, nothing waiting
    except OSError:
        return True


def tlog_path_for(log_path: Path) -> str:
    return str(log_path.with_suffix(".tlog"))
