"""Simulated time, shared by the simulator and the companion in the closed-loop demo."""

from __future__ import annotations


class SimClock:
    """A clock that only moves when told: ``sleep`` and ``advance`` move it forward.

    Both sides of the simulation read the same instance, so every rate and timeout is
    in simulated seconds whatever the speed-up."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.t = start_s

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.advance(seconds)

    def advance(self, seconds: float) -> None:
        if seconds > 0:
            self.t += seconds
