"""The commander: which setpoint goes to the autopilot, and when.

* Commands follow fresh frames on the schedule of ``command_rate_hz``: a frame's command
  goes out from 10 % of a period before its slot (so that a camera at exactly the
  command rate triggers every frame), and the slots advance a period at a time (at most
  half a period behind), so that a camera a little faster than the rate, or a loop that is late
  now and then, still commands at the rate, not every other frame. Only a gap of
  ``KEEPALIVE_PERIODS`` periods past the last slot is filled, with a command from the
  pose now, so that a camera near the command rate is never phase-locked behind a timer
  and the autopilot's 3 s GUIDED timeout never fires while guidance holds.
* Guidance that holds the rows sends its steering; otherwise the vehicle is stopped:
  zero speed with the heading held (``stop_action = "zero-speed"``), or, after
  ``brake_s``, a position target where the vehicle came to rest
  (``"hold-position"``; ArduPilot outputs with a known position only).
* Stopping brakes actively: ArduPilot cuts the motor once the speed falls below
  ATC_STOP_SPEED (0.1 m/s), and a hull with little drag at low speed then coasts on
  (SITL's boat crept 2-4 m past the end of the rows at 0.09 m/s); so while the vehicle
  still makes way along its heading the stop asks for v = -BRAKE_GAIN * v_forward astern
  (at most ``BRAKE_MAX_M_S``), and plain zero once it is within ``STILL_M_S`` of rest.
* The latency from a frame's capture to its command leaving the socket is measured in
  wall time, so that it is real even on the simulated clock.
* The output is the configured one, or (``auto``) the autopilot's own
  (``companion.setpoints.output_for``). Where the gate lets only zero motion out (PX4,
  armed, not yet in OFFBOARD), a zero-velocity setpoint takes the command's slot.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from paddypilot.companion.clock import Clock
from paddypilot.companion.link import MavLink
from paddypilot.companion.setpoints import output_for
from paddypilot.companion.vehicle import POSE_FRESH_S
from paddypilot.guidance import GuidanceOutput

KEEPALIVE_PERIODS = 1.5
#: Active braking: astern speed per m/s of headway (1/s), its limit, and the speed
#: below which the vehicle counts as at rest (m/s).
BRAKE_GAIN = 1.0
BRAKE_MAX_M_S = 0.2
STILL_M_S = 0.03
#: A fresh frame's command may go this fraction of a period early.
FRESH_SLACK = 0.9
#: A late command's slot lags now by at most this many periods (how far the schedule
#: catches up after a late turn).
CATCH_UP_PERIODS = 0.5
#: Latencies kept for the summary.
LATENCY_SAMPLES = 10000


@dataclass
class CommandCounts:
    commands: int = 0
    stops: int = 0
    zero_motion: int = 0  # PX4: the stream that lets the operator engage OFFBOARD
    latency_ms: list[float] = field(default_factory=list)


class Commander:
    """Sends guidance or stop setpoints through ``link``; see the module docstring."""

    def __init__(self, link: MavLink, clock: Clock, output: str, command_rate_hz: float,
                 stop_action: str = "zero-speed", brake_s: float = 1.5) -> None:
        self.link = link
        self.clock = clock
        self.configured_output = output
        self.period_s = 1.0 / command_rate_hz
        self.stop_action = stop_action
        self.brake_s = brake_s
        self.counts = CommandCounts()
        self._slot_t = -float("inf")  # when the last command's slot was
        self._stop_since: float | None = None
        self._hold_point: tuple[float, float] | None = None

    @property
    def output(self) -> str:
        """What goes out: the configured output, or the autopilot's own for ``auto``
        (the first heartbeat tells it; the gate lets nothing out before)."""
        chosen = output_for(self.configured_output, self.link.vehicle.autopilot)
        return chosen or (self.configured_output if self.configured_output != "auto"
                          else "attitude")

    def due(self, fresh: bool) -> bool:
        """A command is due: for a fresh frame, or to fill a gap between frames."""
        waited = self.clock.now() - self._slot_t
        return waited >= (FRESH_SLACK if fresh else KEEPALIVE_PERIODS) * self.period_s

    def send(self, out: GuidanceOutput, allowed: bool,
             latency_base: tuple[float, float] | None = None,
             zero_motion: bool = False) -> dict[str, Any] | None:
        """Send ``out``'s command if ``allowed`` (else, if ``zero_motion``, a setpoint of
        velocity 0); returns what went out (for the log).

        ``latency_base``: (wall time the frame was read, its age then)."""
        # This command takes the next slot, a period after the last one, but never more
        # than half a period behind now (no burst after a gap).
        self._slot_t = max(self._slot_t + self.period_s,
                           self.clock.now() - CATCH_UP_PERIODS * self.period_s)
        if not allowed:
            if zero_motion and self.link.send_zero_motion():
                self.counts.zero_motion += 1
                return {"kind": "zero-motion", "output": self.output}
            return None
        cmd = out.command
        if out.steers:
            self._stop_since = None
            ok = self.link.send_guidance(self.output, heading_change_deg=cmd.heading_change_deg,
                                         yaw_rate_deg_s=cmd.yaw_rate_deg_s,
                                         speed_m_s=cmd.speed_m_s)
            kind = "guidance"
            self.counts.commands += ok
        else:
            ok, kind = self._stop()
            self.counts.stops += ok
        if not ok:
            return None
        sent: dict[str, Any] = {"kind": kind, "output": self.output,
                                "heading_change_deg": round(cmd.heading_change_deg, 3),
                                "yaw_rate_deg_s": round(cmd.yaw_rate_deg_s, 3),
                                "speed_m_s": round(cmd.speed_m_s, 3)}
        if latency_base is not None:
            lat = ((time.perf_counter() - latency_base[0]) + latency_base[1]) * 1e3
            sent["latency_ms"] = round(lat, 3)
            self.counts.latency_ms.append(lat)
            del self.counts.latency_ms[:-LATENCY_SAMPLES]
        return sent

    def _stop(self) -> tuple[bool, str]:
        """One stop setpoint: zero speed, then (hold-position) a position target."""
        now = self.clock.now()
        v = self.link.vehicle
        if self._stop_since is None:
            self._stop_since = now
            self._hold_point = None
        braked = now - self._stop_since >= self.brake_s
        if self.stop_action == "hold-position" and self.output != "px4" and braked:
            if self._hold_point is None and v.north_m is not None and v.east_m is not None:
                # Where the boat came to rest, not where braking began: a point left
                # behind would make the autopilot turn round to reach it.
                self._hold_point = (v.north_m, v.east_m)
            if self._hold_point is not None:
                return self.link.send_hold_position(*self._hold_point), "hold"
        return self.link.send_stop(self.output, self._braking_speed()), "stop"

    def _braking_speed(self) -> float:
        """Astern speed that takes the remaining headway off (0 once at rest)."""
        v = self.link.vehicle
        if v.yaw_deg is None or v.position_t_s is None or \
                self.clock.now() - v.position_t_s > POSE_FRESH_S:
            return 0.0  # a velocity not heard of lately is no reason to go astern
        y = math.radians(v.yaw_deg)
        forward = v.vn_m_s * math.cos(y) + v.ve_m_s * math.sin(y)
        if abs(forward) < STILL_M_S:
            return 0.0
        return max(-BRAKE_MAX_M_S, min(BRAKE_MAX_M_S, -BRAKE_GAIN * forward))

    def final_stop(self) -> None:
        """The last word when the companion shuts down while commanding."""
        self.link.send_stop(self.output)
