"""A tap on a UDP MAVLink link (PX4 SITL's offboard link): a relay between the port the
autopilot sends to and the companion, that reads every message crossing it and can be
cut for a while.

PX4 sends its offboard link to a fixed port on 127.0.0.1 (14540 + instance) and answers
whoever sends back. The tap takes that port; the companion listens on another
(``udpin:127.0.0.1:<port>``, :attr:`UdpTap.connection`) and answers the tap. It answers
what a fault test must know from outside the companion, as :mod:`sim.link_tap` does for
a TCP link: which setpoints went out, whether they asked for motion, and what the
autopilot had last told the companion (its mode and armed flag) when each did.
"""

from __future__ import annotations

import math
import selectors
import socket
import threading
import time
from dataclasses import dataclass

from paddypilot.mavlink import PX4_MAIN_MODE_OFFBOARD, mav
from paddypilot.sim.link_tap import SETPOINTS, ToldState

#: A velocity setpoint slower than this (m/s) asks for no motion (the companion's
#: zero-motion setpoints are 1 mm/s along the heading).
MOTION_M_S = 0.01
#: The autopilot's silence (s) after which the companion sends nothing (its link's
#: ``quiet_s``, 0.5 s), plus one turn of its loop.
QUIET_S = 0.55


@dataclass(frozen=True)
class Setpoint:
    """A setpoint the companion sent: when (monotonic s), its message, whether it asks
    for motion, what the autopilot had last told the companion and how long before, and
    how long the autopilot had been silent (s)."""

    t_s: float
    kind: str
    motion: bool
    offboard: bool
    armed: bool
    told_s_ago: float
    autopilot_silent_s: float


def asks_for_motion(m) -> bool:  # type: ignore[no-untyped-def]
    """A setpoint that would move the vehicle: any attitude target, a velocity faster
    than :data:`MOTION_M_S`, or a position target."""
    if m.get_type() != "SET_POSITION_TARGET_LOCAL_NED":
        return True
    position_ignored = m.type_mask & 0x7 == 0x7
    return not position_ignored or math.hypot(m.vx, m.vy) >= MOTION_M_S


class UdpTap:
    """Relay the autopilot's UDP link on ``autopilot_port`` to the companion.

    Call :meth:`start`; :meth:`cut` drops everything both ways for a while;
    :attr:`setpoints` lists every setpoint relayed; :meth:`close` ends it."""

    def __init__(self, autopilot_port: int) -> None:
        self._autopilot_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._autopilot_side.bind(("127.0.0.1", autopilot_port))
        self._companion_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._companion_side.bind(("127.0.0.1", 0))
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        self.companion_port = probe.getsockname()[1]  # free now; the companion binds it
        probe.close()
        self._autopilot_addr: tuple[str, int] | None = None
        self._autopilot_heard_t = 0.0
        self._autopilot_parser = mav.MAVLink(None)
        self._companion_parser = mav.MAVLink(None)
        self._autopilot_parser.robust_parsing = self._companion_parser.robust_parsing = True
        self._lock = threading.Lock()
        self._cut_until = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="udp-tap", daemon=True)
        self.told = ToldState(lambda custom_mode: (custom_mode >> 16) & 0xFF
                              == PX4_MAIN_MODE_OFFBOARD)
        self.setpoints: list[Setpoint] = []
        self.cuts: list[tuple[float, float]] = []

    @property
    def connection(self) -> str:
        return f"udpin:127.0.0.1:{self.companion_port}"

    def start(self) -> UdpTap:
        self._thread.start()
        return self

    def cut(self, seconds: float) -> None:
        """Drop every datagram, both ways, for ``seconds``. What the companion was told
        is forgotten: once the link is back, it has heard nothing of the autopilot's mode
        until the next heartbeat."""
        with self._lock:
            now = time.monotonic()
            self._cut_until = now + seconds
            self.cuts.append((now, self._cut_until))
            self.told.forget(now)

    def forbidden(self, grace_s: float = 0.05) -> list[Setpoint]:
        """Motion setpoints relayed while the autopilot had told the companion it was not
        armed in OFFBOARD, or had been silent for :data:`QUIET_S`; the first ``grace_s``
        after the news are the companion's reading time (one turn of its loop), not a
        choice to command."""
        return [s for s in self.setpoints if s.motion and (
            (not (s.offboard and s.armed) and s.told_s_ago > grace_s)
            or s.autopilot_silent_s > QUIET_S)]

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._autopilot_side.close()
        self._companion_side.close()

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._autopilot_side, selectors.EVENT_READ, "autopilot")
        sel.register(self._companion_side, selectors.EVENT_READ, "companion")
        while not self._stop.is_set():
            for key, _ in sel.select(timeout=0.05):
                try:
                    data, addr = key.fileobj.recvfrom(65536)  # type: ignore[union-attr]
                except OSError:
                    continue
                with self._lock:
                    cut = time.monotonic() < self._cut_until
                if key.data == "autopilot":
                    self._autopilot_addr = addr
                    if not cut:  # (what the companion hears)
                        self._autopilot_heard_t = time.monotonic()
                        self._note_autopilot(data)
                        self._companion_side.sendto(data, ("127.0.0.1", self.companion_port))
                elif not cut and self._autopilot_addr is not None:
                    self._note_companion(data)
                    self._autopilot_side.sendto(data, self._autopilot_addr)
        sel.close()

    def _note_autopilot(self, data: bytes) -> None:
        self.told.note(self._autopilot_parser, data)

    def _note_companion(self, data: bytes) -> None:
        now = time.monotonic()
        for m in self._companion_parser.parse_buffer(data) or []:
            if m.get_type() in SETPOINTS:
                self.setpoints.append(Setpoint(now, m.get_type(), asks_for_motion(m),
                                               self.told.steering, self.told.armed,
                                               now - self.told.since_t,
                                               now - self._autopilot_heard_t))
