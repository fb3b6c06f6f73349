"""A tap on the companion's link: a TCP relay between the companion and an autopilot's
TCP serial port (ArduPilot SITL's SERIAL0) that reads every MAVLink message crossing it,
and can be cut for a while to drop the companion's link while the autopilot runs on.

It answers what a fault test must know from outside the companion: which setpoints went
out, and what the autopilot had last told the companion (its mode and armed flag) when
each did.

When the autopilot's side closes (SITL killed and restarted: an autopilot reboot) the
tap keeps the companion's side open and silent, as a serial link to a rebooting
autopilot is, and connects again once the autopilot listens; what the companion sends
meanwhile goes nowhere and is counted. It can also put bytes on the companion's side
(heartbeats of another vehicle, say) as if the autopilot's link carried them.
"""

from __future__ import annotations

import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from paddypilot.mavlink import ROVER_GUIDED, mav

SETPOINTS = frozenset({"SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED",
                       "SET_POSITION_TARGET_GLOBAL_INT"})


@dataclass(frozen=True)
class Relayed:
    """A setpoint the companion sent, what the autopilot had last told it when it did,
    and how long before (s) it had been told so."""

    t_s: float
    kind: str
    guided: bool
    armed: bool
    told_s_ago: float


@dataclass
class ToldState:
    """What the autopilot's heartbeats last told the companion: in the mode it steers in
    (``steering``), and armed; since when (``since_t``, monotonic s), and every change
    as (t, steering, armed)."""

    in_steering_mode: Callable[[int], bool]  # of a heartbeat's custom_mode
    steering: bool = False
    armed: bool = False
    since_t: float = 0.0
    changes: list[tuple[float, bool, bool]] = field(default_factory=list)

    def note(self, parser: mav.MAVLink, data: bytes) -> None:
        """Read the autopilot's (component 1) heartbeats in ``data``."""
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                now_told = (self.in_steering_mode(m.custom_mode),
                            bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED))
                if now_told != (self.steering, self.armed):
                    self.since_t = time.monotonic()
                    self.changes.append((self.since_t, *now_told))
                self.steering, self.armed = now_told

    def forget(self, now: float) -> None:
        """Nothing told any more (the link went and came back, the autopilot rebooted)."""
        self.steering = self.armed = False
        self.since_t = now
        self.changes.append((now, False, False))


class LinkTap:
    """Relay ``tcp:127.0.0.1:<port>`` (the companion connects here) to ``upstream``.

    Call :meth:`start`; :meth:`cut` drops the companion side for a while; :attr:`setpoints`
    lists every setpoint relayed; :meth:`close` ends it."""

    #: Seconds between attempts to reach a restarting autopilot.
    RECONNECT_S = 0.2

    def __init__(self, upstream: tuple[str, int]) -> None:
        self.upstream = upstream
        self._listen = socket.create_server(("127.0.0.1", 0))
        self.port = self._listen.getsockname()[1]
        self._up: socket.socket | None = None
        self._down: socket.socket | None = None
        self._refuse_until = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="link-tap", daemon=True)
        self._autopilot_parser = mav.MAVLink(None)
        self._companion_parser = mav.MAVLink(None)
        self._autopilot_parser.robust_parsing = self._companion_parser.robust_parsing = True
        self._lock = threading.Lock()
        self.told = ToldState(lambda custom_mode: custom_mode == ROVER_GUIDED)
        self.setpoints: list[Relayed] = []
        self.cuts: list[tuple[float, float]] = []
        #: (lost, back) monotonic times of the autopilot's side going away; back is None
        #: while it is away.
        self.upstream_outages: list[tuple[float, float | None]] = []
        #: When the companion sent a setpoint while the autopilot was away (it went
        #: nowhere).
        self.dropped: list[float] = []
        self._inject: list[bytes] = []

    @property
    def connection(self) -> str:
        return f"tcp:127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 20.0) -> LinkTap:
        """Connect to the autopilot (waiting for it to listen: SITL opens its other
        serial ports only once SERIAL0 has a client) and start relaying."""
        end = time.monotonic() + timeout_s
        while True:
            try:
                self._up = socket.create_connection(self.upstream, timeout=10)
                break
            except OSError:
                if time.monotonic() > end:
                    raise
                time.sleep(self.RECONNECT_S)
        self._thread.start()
        return self

    def cut(self, seconds: float) -> None:
        """Drop the companion's connection and refuse it for ``seconds``."""
        with self._lock:
            now = time.monotonic()
            self._refuse_until = now + seconds
            self.cuts.append((now, self._refuse_until))
            if self._down is not None:
                self._down.shutdown(socket.SHUT_RDWR)  # the relay loop unregisters it

    def to_companion(self, data: bytes) -> None:
        """Deliver ``data`` to the companion as if the autopilot's link had carried it."""
        with self._lock:
            self._inject.append(data)

    def forbidden(self, grace_s: float = 0.05) -> list[Relayed]:
        """Setpoints relayed while the autopilot had told the companion it was not armed
        in GUIDED; the first ``grace_s`` after the news are the companion's reading time
        (one turn of its loop), not a choice to command."""
        return [r for r in self.setpoints
                if not (r.guided and r.armed) and r.told_s_ago > grace_s]

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listen, selectors.EVENT_READ, "listen")
        assert self._up is not None
        sel.register(self._up, selectors.EVENT_READ, "up")
        next_try = 0.0
        while not self._stop.is_set():
            if self._up is None and time.monotonic() >= next_try:
                self._up = self._reconnect()
                next_try = time.monotonic() + self.RECONNECT_S
                if self._up is not None:
                    sel.register(self._up, selectors.EVENT_READ, "up")
            self._send_injected()
            for key, _ in sel.select(timeout=0.05):
                if key.data == "listen":
                    self._accept(sel)
                elif key.data == "up":
                    if not self._from_autopilot(sel):
                        break
                else:
                    self._from_companion(sel, key.fileobj)  # type: ignore[arg-type]
        sel.close()

    @staticmethod
    def _send(sock: socket.socket | None, data: bytes) -> None:
        """Send, where a side that went away shows on its own read, not here."""
        if sock is not None and data:
            try:
                sock.sendall(data)
            except OSError:
                pass

    def _send_injected(self) -> None:
        with self._lock:
            inject, self._inject = self._inject, []
            down = self._down
        self._send(down, b"".join(inject))

    def _accept(self, sel: selectors.BaseSelector) -> None:
        """The companion connecting: one at a time, none while the link is cut."""
        conn, _ = self._listen.accept()
        with self._lock:
            if time.monotonic() < self._refuse_until or self._down is not None:
                conn.close()
                return
            self._down = conn
        sel.register(conn, selectors.EVENT_READ, "down")

    def _from_autopilot(self, sel: selectors.BaseSelector) -> bool:
        """Relay the autopilot's bytes; False when it went away (wait for it, the
        companion's link kept)."""
        assert self._up is not None
        try:
            data = self._up.recv(65536)
        except OSError:
            data = b""
        if not data:
            sel.unregister(self._up)
            self._up.close()
            self._up = None
            self.upstream_outages.append((time.monotonic(), None))
            return False
        self._note_autopilot(data)
        with self._lock:
            down = self._down
        self._send(down, data)
        return True

    def _from_companion(self, sel: selectors.BaseSelector, sock: socket.socket) -> None:
        """Relay the companion's bytes; a closed or superseded connection is dropped."""
        try:
            data = sock.recv(65536)
        except OSError:
            data = b""
        with self._lock:
            current = sock is self._down
        if not data or not current:
            sel.unregister(sock)
            sock.close()
            with self._lock:
                if current:
                    self._down = None
            return
        self._note_companion(data)
        self._send(self._up, data)

    def _reconnect(self) -> socket.socket | None:
        """The autopilot's side again, once it listens; what the companion was told is
        forgotten (a rebooted autopilot has said nothing yet)."""
        try:
            up = socket.create_connection(self.upstream, timeout=1.0)
        except OSError:
            return None
        with self._lock:
            self.told.forget(time.monotonic())
            lost, _ = self.upstream_outages[-1]
            self.upstream_outages[-1] = (lost, time.monotonic())
        self._autopilot_parser = mav.MAVLink(None)
        self._autopilot_parser.robust_parsing = True
        return up

    def _note_autopilot(self, data: bytes) -> None:
        self.told.note(self._autopilot_parser, data)

    def _note_companion(self, data: bytes) -> None:
        now = time.monotonic()
        for m in self._companion_parser.parse_buffer(data) or []:
            kind = m.get_type()
            if kind in SETPOINTS:
                if self._up is None:
                    self.dropped.append(now)
                    continue
                self.setpoints.append(Relayed(now, kind, self.told.steering,
                                              self.told.armed, now - self.told.since_t))

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2)
        for s in (self._down, self._up, self._listen):
            if s is not None:
                s.close()
