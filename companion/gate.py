"""The command gate: when the companion may command the vehicle, in one place.

Guidance messages go out only while the autopilot heartbeats (and streams), reports
itself armed, and is in a guidance mode (ArduPilot GUIDED, PX4 OFFBOARD), is a rover or
a boat (a copter's GUIDED is not ours to fly), takes the configured output (attitude
targets move no PX4 rover), and never in a dry run. Otherwise the companion is
*advisory*: it detects, logs and telemeters, and sends no guidance at all. It never
changes the mode and never arms: the operator does.

One exception, PX4's: PX4 accepts OFFBOARD only once setpoints have streamed for a
second, so while a PX4 vehicle is armed and not in OFFBOARD (the rest of the rule
holding) the companion streams *zero-motion* setpoints, velocity 0, and nothing else
(:meth:`CommandGate.primes_offboard`): an operator can then engage OFFBOARD, and the
vehicle starts from rest. Motion setpoints wait for OFFBOARD; leaving it stops them at
once.
"""

from __future__ import annotations

import enum

from paddypilot.companion.link import MavLink
from paddypilot.companion.setpoints import autopilot_name, output_for
from paddypilot.mavlink import mav


class LinkState(enum.Enum):
    WAITING = "waiting"  # no autopilot heartbeat yet
    ADVISORY = "advisory"  # autopilot there, not (armed and in a guidance mode), or dry run
    COMMANDING = "commanding"
    LINK_LOST = "link_lost"


class CommandGate:
    """The link state and the one rule that lets setpoints out.

    Parameters
    ----------
    link : MavLink
        What the autopilot last said (heartbeat, mode, armed).
    dry_run : bool
        Never command.
    output : str
        The configured output (``"auto"``: the autopilot's own, see
        ``companion.setpoints.output_for``).
    """

    def __init__(self, link: MavLink, dry_run: bool = False, output: str = "auto") -> None:
        self.link = link
        self.dry_run = dry_run
        self.output = output
        self.state = LinkState.WAITING
        self._reason: str | None = None  # why advisory, as last announced

    def permitted(self) -> bool:
        """The autopilot lets the companion command: the rule of the COMMANDING state."""
        return self._may_speak() and self.link.vehicle.in_guidance_mode

    def _may_speak(self) -> bool:
        """Everything of the rule but the mode: not a dry run, the autopilot heard and
        armed, a vehicle paddypilot steers, by an output it takes."""
        v = self.link.vehicle
        return (not self.dry_run and self.link.heartbeat_fresh() and v.armed
                and self.link.wrong_vehicle() is None
                and output_for(self.output, v.autopilot) is not None)

    def primes_offboard(self) -> bool:
        """A zero-motion setpoint may go out now: a PX4 vehicle armed and not (yet) in
        OFFBOARD, which it accepts only after setpoints have streamed."""
        v = self.link.vehicle
        return v.autopilot == mav.MAV_AUTOPILOT_PX4 and not v.in_guidance_mode and \
            self._may_speak() and self.link.heard_within(self.link.config.quiet_s)

    def allowed(self) -> bool:
        """A setpoint may go out now: commanding is permitted, the autopilot's stream has
        not paused for ``quiet_s`` (what it last said may no longer hold: it may be
        rebooting), and after a pause it has heartbeated again (a rebooted ArduPilot
        streams before its first heartbeat says it is disarmed). A pause sends nothing
        but does not change the state."""
        return self.permitted() and self.link.heard_within(self.link.config.quiet_s) \
            and self.link.heartbeat_since_pause()

    def operator_has_vehicle(self) -> bool:
        """The autopilot is heard and not armed in a guidance mode: the operator (or the
        autopilot itself) is in charge, and where it is brought back into guidance is
        theirs to choose."""
        v = self.link.vehicle
        return v.last_heartbeat_s is not None and not (v.armed and v.in_guidance_mode)

    def why_advisory(self) -> str:
        v = self.link.vehicle
        if self.dry_run:
            return "dry run"
        wrong = self.link.wrong_vehicle()
        if wrong is not None:
            return f"wrong vehicle {wrong}"  # fits STATUSTEXT's 50 characters
        if v.autopilot is not None and output_for(self.output, v.autopilot) is None:
            return f"{autopilot_name(v.autopilot)} takes no {self.output} output"
        if not v.armed:
            return "disarmed"
        return f"mode {v.mode}"

    def update(self) -> LinkState | None:
        """Re-evaluate the state; returns the old state when it (or the reason it is
        advisory) changed, else None."""
        v = self.link.vehicle
        if v.last_heartbeat_s is None:
            new = LinkState.WAITING
        elif not self.link.heartbeat_fresh():
            new = LinkState.LINK_LOST
        elif not self.link.heartbeat_since_pause():
            new = self.state  # heard again, its mode not told yet: wait for the heartbeat
        elif self.permitted():
            new = LinkState.COMMANDING
        else:
            new = LinkState.ADVISORY
        reason = self.why_advisory() if new is LinkState.ADVISORY else None
        if new is self.state and reason == self._reason:
            return None
        old, self.state, self._reason = self.state, new, reason
        return old

    def announcement(self) -> tuple[str, str]:
        """(STATUSTEXT, severity) of the current state."""
        return {LinkState.COMMANDING: ("PADDYPILOT COMMANDING", "notice"),
                LinkState.ADVISORY: (f"PADDYPILOT ADVISORY ({self.why_advisory()})", "notice"),
                LinkState.LINK_LOST: ("PADDYPILOT AUTOPILOT LINK LOST", "warning"),
                LinkState.WAITING: ("PADDYPILOT WAITING FOR AUTOPILOT", "info")}[self.state]
