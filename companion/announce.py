"""What the ground station and the console are told.

* NAMED_VALUE_FLOAT ``xte``, ``hdg_err``, ``conf``, ``rows``, ``state``, and a field
  pass's ``lane`` and ``phase`` (``guidance.coverage.Phase``), at ``telemetry_rate_hz``
  (ArduPilot forwards them to its other links);
* STATUSTEXT on every change of state (at most 50 characters), once the autopilot is
  heard, and the same line in the run's log (``{"type": "status"}``);
* a status line on the console once a second, and each announcement on a line of its own.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TextIO

from paddypilot.companion.clock import Clock
from paddypilot.companion.link import MavLink
from paddypilot.guidance import GuidanceOutput, RowState


class Announcer:
    """Announcements and periodic figures for the ground station and the console."""

    def __init__(self, link: MavLink, clock: Clock, rate_hz: float,
                 console: TextIO | None = None) -> None:
        self.link = link
        self.clock = clock
        self.period_s = 1.0 / rate_hz
        self.console = console
        self.sent = 0  # telemetry rounds sent
        self.announced = 0  # state changes announced
        self.history: list[tuple[float, str]] = []  # (time, text) of recent announcements
        #: Told of every announcement (time, text, severity): the run's log keeps them,
        #: since STATUSTEXT over a busy telemetry radio may never arrive.
        self.on_announce: Callable[[float, str, str], None] | None = None
        now = clock.now()
        self._next = now
        self._next_console = now + 1.0

    def announce(self, text: str, severity: str = "info") -> None:
        """A state change: STATUSTEXT (once the autopilot is heard) and a console line."""
        self.announced += 1
        self.history.append((self.clock.now(), text))
        del self.history[:-200]
        if self.on_announce is not None:
            self.on_announce(self.clock.now(), text, severity)
        if self.link.vehicle.last_heartbeat_s is not None:
            self.link.send_statustext(text, self.link.severity(severity))
        if self.console is not None:
            print(f"\n[{self.clock.now():9.2f}] {text}", file=self.console, flush=True)

    def tick(self, out: GuidanceOutput | None, rows_seen: int,
             extra: dict[str, float] | None = None) -> None:
        """Send the figures when due (with ``extra`` named values, e.g. ``lane``)."""
        now = self.clock.now()
        if now < self._next:
            return
        self._next = now + self.period_s
        if self.link.vehicle.last_heartbeat_s is None or out is None:
            return
        est = out.estimate
        values = {"conf": est.confidence, "rows": float(rows_seen),
                  "state": float(list(RowState).index(est.state))}
        if est.xte_m is not None and est.heading_err_deg is not None:
            values |= {"xte": est.xte_m, "hdg_err": est.heading_err_deg}
        self.link.send_named_floats(values | (extra or {}))
        self.sent += 1

    def status_line(self, line: str) -> None:
        """The console's status line, rewritten once a second."""
        now = self.clock.now()
        if self.console is None or now < self._next_console:
            return
        self._next_console = now + 1.0
        print("\r" + line, end="", file=self.console, flush=True)
