"""Which lane guidance follows: locked against the neighbours' rows, remembered, planned.

Near a row the image's bottom-centre pixel can fall into the neighbouring lane, whose
centre is one row spacing away; rows lost for a moment may come back with the boat
drifted over a row; a field pass steers into a lane it predicted. :class:`LaneLock`
keeps the lane's identity through all of that, in one explicit state:

=============  =========================================================================
``SEEKING``    following a lane the vehicle has not made way along yet (a boat put in
               GUIDED while it drifts has no steerage): the lane is the one it is in
``COMMITTED``  under way along it: a neighbour's rows are moved back onto it
``PLANNED``    a field pass's next lane, its centre predicted, until the pass hands it over
``BETWEEN``    a field pass in the headland and the turn: no lane, nothing locked
``LOST``       the remembered lane lies too many rows away to go back to: held
``FINISHED``   the lane's rows were seen to end and the vehicle stopped there: held
=============  =========================================================================

Held states last until the operator takes over (:meth:`LaneLock.forget`).
"""

from __future__ import annotations

from dataclasses import replace
from enum import Enum

from paddypilot.guidance.config import GuidanceConfig
from paddypilot.guidance.filter import GuidanceFilter
from paddypilot.guidance.measurement import Measurement
from paddypilot.guidance.types import LaneLine, VehiclePose

#: A measurement within this fraction of a row spacing of a whole lane away from the
#: tracked one is taken for the neighbouring lane (see :meth:`LaneLock.lock`).
LANE_LOCK_TOLERANCE = 0.3


class LaneState(Enum):
    SEEKING = "seeking"
    COMMITTED = "committed"
    PLANNED = "planned"
    BETWEEN = "between"
    LOST = "lost"
    FINISHED = "finished"


class LaneLock:
    """The lane followed: its state, its remembered centre line (``lane``, in the local
    frame), and how often a neighbour's rows were moved back (``lane_shifts``) or the
    lane found again after a drift (``lane_restores``)."""

    def __init__(self, config: GuidanceConfig, filter_: GuidanceFilter) -> None:
        self.config = config
        self.filter = filter_
        self.state = LaneState.SEEKING
        self.lane: LaneLine | None = None
        self.planned: LaneLine | None = None  # a planned lane's predicted centre line
        self.lane_shifts = 0
        self.lane_restores = 0

    @property
    def committed(self) -> bool:
        return self.state in (LaneState.COMMITTED, LaneState.PLANNED, LaneState.FINISHED)

    @property
    def halted(self) -> str | None:
        """Why the vehicle is held until the operator takes over, else None."""
        return {LaneState.FINISHED: "end of rows", LaneState.LOST: "lane lost"}.get(self.state)

    # -- transitions --------------------------------------------------------------------
    def forget(self) -> None:
        """No lane (the operator took over: the next lane is theirs)."""
        self.state, self.lane = LaneState.SEEKING, None

    def leave(self) -> None:
        """A field pass left its lane for the headland and the turn: no lane is followed,
        none remembered, and no measurement locked to one (rows seen askew in the turn
        would "restore" the finished lane a dozen times a turn) until :meth:`enter`."""
        self.state, self.lane = LaneState.BETWEEN, None

    def enter(self, line: LaneLine) -> None:
        """Look for the rows of a planned lane whose centre is predicted at ``line``:
        measurements are locked to it until the new rows are tracked, and the lane is
        committed to (the pass steers the boat into it)."""
        self.state, self.lane, self.planned = LaneState.PLANNED, line, line

    def entered(self) -> None:
        """The field pass handed the planned lane over to vision: from here it is
        locked as any lane is, against the rows tracked."""
        if self.state is LaneState.PLANNED:
            self.state, self.planned = LaneState.COMMITTED, None

    def tracked(self, line: LaneLine | None) -> None:
        """The lane's rows were tracked with its centre at ``line`` (None: not to be
        remembered)."""
        if self.state is LaneState.BETWEEN:
            return
        if line is not None:
            self.lane = line

    def finish(self) -> None:
        """The rows were seen to end, and the vehicle stops there."""
        if self.committed:
            self.state = LaneState.FINISHED

    # -- locking ------------------------------------------------------------------------
    def lock(self, m: Measurement | None, t_s: float | None = None,
             pose: VehiclePose | None = None) -> Measurement | None:
        """Keep following the lane being tracked.

        A measurement that differs from the tracked cross-track error by a whole number
        of spacings (within ``LANE_LOCK_TOLERANCE`` of one) is the neighbour's, and is
        moved back by that many spacings.

        While nothing is tracked (the rows were lost), the reference is the remembered
        lane line seen from the vehicle's ``pose``, for ``lane_memory_s`` and within
        ``lane_memory_m`` of where it was seen: a vehicle that drifted over a row while
        stopped finds its own lane again, not the next. Until a planned lane is handed over
        (:meth:`entered`), its predicted line is the reference, without those limits, and
        the lane nearest to it is taken, however far from a whole lane the difference.

        The lane is committed to once the vehicle makes way under guidance (``pose``
        faster than ``making_way_m_s`` along its heading). Before that the lane is the
        one the vehicle is in: a whole-spacing jump moves the tracked lane, not the
        measurement, so the boat does not cross a row twice to get back; and the lane it
        commits to is the one it is in then."""
        if m is None or self.state is LaneState.BETWEEN:
            return m  # (between lanes there is no lane to lock to: rows are seen askew)
        if m.confidence < self.config.min_confidence:
            # The filter will not use it: nor may it move the lane, or lose it (SITL: a
            # zero-confidence glimpse of rows askew at a turn's end, two lanes off the
            # predicted line, held a field pass as "lane lost").
            return m
        if self.state is LaneState.PLANNED and self.planned is not None and pose is not None:
            # Until the pass hands over, the lane is the one nearest the predicted line,
            # not near the filter's state: out of a turn in a current the boat may start
            # a lane off (SITL, 0.25 m rows) and cross rows while vision watches, swung
            # 10 deg, and a measurement 0.3-0.7 lanes from the filter's state, passed on
            # unshifted, walked the tracked lane onto the neighbour's.
            k = round((m.xte_m - self.planned.xte_from(pose)) / self.config.row_spacing_m)
            self.lane_shifts += k != 0
            return replace(m, xte_m=m.xte_m - k * self.config.row_spacing_m) if k else m
        current = self.filter.current_xte_m(pose)
        if current is not None and self.state is LaneState.SEEKING:
            return self._seeking(m, current, pose)
        restoring = current is None
        if restoring:
            current = self._remembered_xte(t_s, pose)
            if current is None:
                return m
        k = self._whole_lanes(m.xte_m - current)
        if k == 0:
            return m
        if restoring:
            if abs(k) > self.config.max_restore_lanes:
                self.state = LaneState.LOST  # not back across that many rows: stop, and stay
                return None
            self.lane_restores += 1
        else:
            self.lane_shifts += 1
        return replace(m, xte_m=m.xte_m - k * self.config.row_spacing_m)

    def _seeking(self, m: Measurement, current: float, pose: VehiclePose | None
                 ) -> Measurement:
        """Before the lane is committed to: follow the lane the vehicle is in."""
        s = self.config.row_spacing_m
        if pose is not None and pose.forward_speed_m_s >= self.config.making_way_m_s:
            self.state = LaneState.COMMITTED
            # Committed to the lane it is in: pushed past a row before it had steerage,
            # it keeps the lane it is in rather than crossing back.
            k = round(current / s)
            if k:
                self.filter.shift_lane(-k * s)
                return replace(m, xte_m=m.xte_m - k * s)
            return m
        k = self._whole_lanes(m.xte_m - current)
        if k:
            self.filter.shift_lane(k * s)
        return m

    def _remembered_xte(self, t_s: float | None, pose: VehiclePose | None) -> float | None:
        """The cross-track error to the remembered lane line, where it is to be trusted,
        else None."""
        c = self.config
        if pose is None or self.lane is None or t_s is None:
            return None
        if t_s - self.lane.t_s > c.lane_memory_s or \
                abs(self.lane.along_from(pose)) > c.lane_memory_m:
            return None
        return self.lane.xte_from(pose)

    def same_lane(self, xte_a_m: float, xte_b_m: float) -> bool:
        """Whether two cross-track errors are of one lane (within ``LANE_LOCK_TOLERANCE``
        spacings of each other)."""
        return abs(xte_a_m - xte_b_m) <= LANE_LOCK_TOLERANCE * self.config.row_spacing_m

    def _whole_lanes(self, difference_m: float) -> int:
        """The number of lanes a cross-track difference is, or 0 if it is not near a
        whole number of them (within ``LANE_LOCK_TOLERANCE``)."""
        k = round(difference_m / self.config.row_spacing_m)
        return k if self.same_lane(difference_m, k * self.config.row_spacing_m) else 0
