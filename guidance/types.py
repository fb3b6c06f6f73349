"""The types every part of guidance (and the loop) shares: the vehicle's pose, a lane's
centre line, a field pass's phase, and what guidance outputs each frame."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from paddypilot.guidance.control import SteeringCommand
    from paddypilot.guidance.filter import Estimate
    from paddypilot.guidance.measurement import Measurement


@dataclass(frozen=True)
class VehiclePose:
    """The vehicle's state in the autopilot's local NED frame at one moment.

    ``yaw_deg`` clockwise from north; ``vn_m_s``, ``ve_m_s`` the velocity over ground;
    ``roll_deg`` (right side down) and ``pitch_deg`` (bow up) the hull's attitude."""

    north_m: float
    east_m: float
    yaw_deg: float
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0

    @property
    def position(self) -> np.ndarray:
        return np.array([self.north_m, self.east_m])

    @property
    def ground_speed_m_s(self) -> float:
        return math.hypot(self.vn_m_s, self.ve_m_s)

    @property
    def forward_speed_m_s(self) -> float:
        """Speed over ground along the heading (what makes a rudder bite)."""
        y = math.radians(self.yaw_deg)
        return self.vn_m_s * math.cos(y) + self.ve_m_s * math.sin(y)

    @property
    def course_deg(self) -> float:
        """Direction of travel over ground (meaningless at rest)."""
        return math.degrees(math.atan2(self.ve_m_s, self.vn_m_s)) % 360.0


@dataclass(frozen=True)
class LaneLine:
    """A lane's centre line in the autopilot's local NED frame: what guidance tracks and
    remembers, and what a field pass plans the next lane from.

    ``north_m``, ``east_m``: a point of it (abeam the vehicle when guidance stored it; a
    field pass's lane frame has it at the rows' end); ``yaw_deg``: its direction
    (clockwise from north); ``t_s``: when it was stored. Lane coordinates
    (:meth:`to_lane`, :meth:`to_ned`) have their origin at the point, x along the line,
    y to its right."""

    north_m: float
    east_m: float
    yaw_deg: float
    t_s: float = 0.0

    @classmethod
    def from_estimate(cls, pose: VehiclePose, heading_err_deg: float, xte_m: float,
                      t_s: float) -> LaneLine:
        """The line a vehicle at ``pose`` sees at these errors: the lane runs at yaw +
        heading error (positive = to the right), its centre ``xte_m`` to the right."""
        lane_yaw = pose.yaw_deg + heading_err_deg
        r = math.radians(lane_yaw)
        return cls(pose.north_m - xte_m * math.sin(r), pose.east_m + xte_m * math.cos(r),
                   lane_yaw, t_s)

    def along_from(self, pose: VehiclePose) -> float:
        """How far along the lane a vehicle at ``pose`` is from the stored point, m."""
        r = math.radians(self.yaw_deg)
        return (pose.north_m - self.north_m) * math.cos(r) + \
            (pose.east_m - self.east_m) * math.sin(r)

    def xte_from(self, pose: VehiclePose) -> float:
        """Cross-track error of a vehicle at ``pose`` to this line (positive = the line
        lies to the right, the sign convention of ``guidance.measurement``)."""
        r = math.radians(self.yaw_deg)
        return (self.north_m - pose.north_m) * -math.sin(r) + \
            (self.east_m - pose.east_m) * math.cos(r)

    def to_lane(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(x along, y to the right of) the line, from its point, of a local NED point."""
        r = math.radians(self.yaw_deg)
        dn, de = north_m - self.north_m, east_m - self.east_m
        return dn * math.cos(r) + de * math.sin(r), -dn * math.sin(r) + de * math.cos(r)

    def to_ned(self, x_m: float, y_m: float) -> tuple[float, float]:
        """The local NED point at lane coordinates (x, y)."""
        r = math.radians(self.yaw_deg)
        return (self.north_m + x_m * math.cos(r) - y_m * math.sin(r),
                self.east_m + x_m * math.sin(r) + y_m * math.cos(r))

    def next_lane(self, step_m: float, side: int, t_s: float) -> LaneLine:
        """The next lane's predicted centre line: ``step_m`` to the ``side``, reversed."""
        n, e = self.to_ned(0.0, side * step_m)
        return LaneLine(n, e, (self.yaw_deg + 180.0) % 360.0, t_s)


class Phase(Enum):
    """Where a field pass is (``guidance.coverage``); NAMED_VALUE_FLOAT ``phase`` sends
    its index in this order (0 following, 1 headland, 2 turning, 3 entering, 4 done,
    5 held, 6 ended)."""

    FOLLOWING = "following"
    HEADLAND = "headland"
    TURNING = "turning"
    ENTERING = "entering"
    DONE = "done"
    HELD = "held"
    ENDED = "ended"  # the operator took over: the pass is over, lanes are theirs

    @property
    def code(self) -> int:
        """Its index in the order above: what NAMED_VALUE_FLOAT ``phase`` sends."""
        return _PHASE_CODES[self]


_PHASE_CODES = {p: i for i, p in enumerate(Phase)}


@dataclass(frozen=True)
class GuidanceOutput:
    """``rows_left_m``: how far the lane's rows were seen to go on ahead of the control
    point (None when unknown); ``crab_deg``: the drift angle (heading minus course over
    ground) the command allows for, heading into the current; ``halted``: why guidance
    holds the vehicle stopped until the operator takes over (``"end of rows"``, or
    ``"lane lost"`` when the remembered lane is too many rows away), else None."""

    measurement: Measurement | None
    estimate: Estimate
    command: SteeringCommand  # zero speed whenever the estimate is not valid
    rows_left_m: float | None = None
    crab_deg: float = 0.0
    halted: str | None = None
    phase: str = Phase.FOLLOWING.value

    @property
    def end_of_rows(self) -> bool:
        return self.halted == "end of rows"

    @property
    def steers(self) -> bool:
        """The command steers the vehicle on (else it is to be stopped): guidance holds
        the rows, or a field pass steers it along its path through the headland."""
        return self.halted is None and (self.estimate.valid or self.phase in PATH_PHASES)


#: ``GuidanceOutput.phase`` of a field pass steering along its path (see
#: ``guidance.coverage``), not along the rows.
PATH_PHASES = frozenset(p.value for p in (Phase.HEADLAND, Phase.TURNING, Phase.ENTERING))
