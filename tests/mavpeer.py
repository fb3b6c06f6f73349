"""A test autopilot endpoint: a real pymavlink connection on a loopback socket that
heartbeats as ArduPilot Rover, streams attitude/position, answers WP_SPEED, and records
every message the companion sends; and ``Rig``, a companion wired to one."""

from __future__ import annotations

import math
import time
from collections import defaultdict

from paddypilot.companion.link import LinkConfig, MavLink
from paddypilot.companion.run import Companion, RunConfig
from paddypilot.companion.run_log import RunLog
from paddypilot.companion.sources import ImageFolderSource
from paddypilot.guidance import GuidanceConfig
from paddypilot.mavlink import ROVER_GUIDED as GUIDED  # noqa: F401 - re-exported for tests
from paddypilot.mavlink import ROVER_HOLD as HOLD
from paddypilot.mavlink import mav, mavutil
from paddypilot.sim.loopback import free_udp_port
from paddypilot.sim.world import synthetic_camera


class AutopilotPeer:
    def __init__(self, port: int, system_id: int = 1, wp_speed: float = 2.0,
                 signing_key: bytes | None = None,
                 vehicle_type: int = mav.MAV_TYPE_SURFACE_BOAT,
                 autopilot: int = mav.MAV_AUTOPILOT_ARDUPILOTMEGA) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}",
                                               source_system=system_id, source_component=1)
        if signing_key:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.mode, self.armed, self.alive = HOLD, False, True
        self.wp_speed = wp_speed
        self.vehicle_type = vehicle_type
        self.autopilot = autopilot  # PX4's custom_mode: main mode << 16 (OFFBOARD 6 << 16)
        self.yaw_deg = 0.0
        self.booted_s = 0.0  # monotonic time of its boot: set it to now to reboot it
        self.received: dict[str, list] = defaultdict(list)
        self.t_received: dict[str, list[float]] = defaultdict(list)
        self._next_stream = 0.0
        #: Monotonic time of its next heartbeat: set it ahead to stream before heartbeating.
        self.next_heartbeat_s = 0.0

    def pump(self, duration_s: float = 0.0) -> None:
        end = time.monotonic() + duration_s
        while True:
            now = time.monotonic()
            if self.alive and now >= self._next_stream and self._known():
                # ATTITUDE and LOCAL_POSITION_NED at the 20 Hz the companion asks for,
                # HEARTBEAT at 5 Hz, as ArduPilot streams them on its request.
                if now >= self.next_heartbeat_s:
                    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                        mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                    self.conn.mav.heartbeat_send(self.vehicle_type, self.autopilot, base,
                                                 self.mode, mav.MAV_STATE_ACTIVE)
                    self.next_heartbeat_s = now + 0.2
                boot_ms = int((now - self.booted_s) * 1000) & 0xFFFFFFFF
                self.conn.mav.attitude_send(boot_ms, 0, 0,
                                            math.radians(self.yaw_deg), 0, 0, 0)
                self.conn.mav.local_position_ned_send(boot_ms,
                                                      1.0, 2.0, 0, 0, 0, 0)
                self._next_stream = now + 0.05
            while (m := self.conn.recv_msg()) is not None:
                kind = m.get_type()
                self.received[kind].append(m)
                self.t_received[kind].append(time.monotonic())
                if kind == "PARAM_REQUEST_READ" and self.alive:
                    self.conn.mav.param_value_send(b"WP_SPEED", self.wp_speed,
                                                   mav.MAV_PARAM_TYPE_REAL32, 1, 0)
            if time.monotonic() >= end:
                return
            time.sleep(0.002)

    def _known(self) -> bool:
        # udpin learns the companion's address from its first packet.
        return bool(getattr(self.conn, "clients", None)) or \
            getattr(self.conn, "last_address", None) is not None

    def count(self, kind: str, since: float = 0.0) -> int:
        return sum(1 for t in self.t_received[kind] if t >= since)

    def close(self) -> None:
        self.conn.close()


class Rig:
    """A companion on a folder of lane frames, its link to an ``AutopilotPeer``."""

    def __init__(self, frames, tmp_path, vehicle_type: int = mav.MAV_TYPE_SURFACE_BOAT,
                 link_kw: dict | None = None, autopilot: int = mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                 **run_kw):
        port = free_udp_port()
        self.peer = AutopilotPeer(port, vehicle_type=vehicle_type, autopilot=autopilot)
        link = LinkConfig(connection=f"udpout:127.0.0.1:{port}", **(link_kw or {}))
        self.run = RunConfig(link=link, **run_kw)
        self.link = MavLink(self.run.link)
        self.log_path = tmp_path / "run.jsonl"
        self.log = RunLog(self.log_path, {"test": True})
        self.comp = Companion(self.run, ImageFolderSource(frames / "rows", fps=30, loop=True),
                              self.link, synthetic_camera(),
                              guidance=GuidanceConfig(lost_after_s=0.5, coast_seen_rows_s=0.5),
                              log=self.log)

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.comp.step(frame_timeout_s=0.002)
            self.peer.pump()

    def spin_until_commanding(self, timeout_s: float = 3.0, settle_s: float = 0.2) -> None:
        """Spin until the companion's setpoints reach the peer (and ``settle_s`` more),
        or ``timeout_s``: a rig engaged in GUIDED, without a fixed wait per test."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not self.peer.received["SET_ATTITUDE_TARGET"]:
            self.spin(0.02)
        self.spin(settle_s)

    def close(self):
        self.comp.shutdown()
        self.peer.close()
