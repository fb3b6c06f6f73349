"""The run's clock: real time on the boat, simulated time in the closed-loop simulation.

Anything with ``now() -> seconds`` and ``sleep(seconds)`` will do; the loop, the link,
the sources and the log all take one, so rates, timeouts and the simulator agree on time
(``sim.clock.SimClock`` is the simulated one).
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class RealClock:
    """Monotonic wall-clock time."""

    @staticmethod
    def now() -> float:
        return time.monotonic()

    @staticmethod
    def sleep(seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)
