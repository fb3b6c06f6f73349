"""Guidance: rows -> measurement -> filtered estimate -> steering command.

Two entry points, in time order:

* :meth:`Guidance.step`: a frame, at its capture time, with the vehicle's pose then
  (from the autopilot's attitude and local position at that moment): the rows are
  measured through the camera at the hull's attitude of that frame, locked to the lane
  being followed, and filtered;
* :meth:`Guidance.tick`: any moment without a new frame, with the pose now: the
  estimate is evaluated there (a lane line tracked in the local frame moves with the
  vehicle's reported motion between frames) and a command computed. The loop calls it
  at every command slot, so the steering follows the autopilot's 20 Hz pose, not the
  camera's frame rate.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import Enum
from typing import NamedTuple

import numpy as np

from paddypilot.guidance.camera import CameraModel
from paddypilot.guidance.config import GuidanceConfig
from paddypilot.guidance.control import Controller, SteeringCommand, desired_speed
from paddypilot.guidance.current import CurrentObserver
from paddypilot.guidance.filter import Estimate, GuidanceFilter
from paddypilot.guidance.measurement import (
    GroundLine,
    Measurement,
    RowLike,
    measure,
    project_rows,
)
from paddypilot.guidance.tracker import VehiclePose

#: A measurement within this fraction of a row spacing of a whole lane away from the
#: tracked one is taken for the neighbouring lane (see :meth:`Guidance.lock_lane`).
LANE_LOCK_TOLERANCE = 0.3
#: The widest pair of rows a lane is measured between (see :meth:`Guidance.choose_lane`),
#: in row spacings: two rows missed between them.
MAX_LANE_SPAN = 3
#: Where the rows end is the median of what the frames of the last
#: ``ROWS_END_WINDOW_S`` saw (at most ``ROWS_END_FRAMES``, at least the last
#: ``ROWS_END_MIN_FRAMES``): a count of frames alone would span seconds at a few frames
#: a second, and the end comes into a 1.7 m view only two seconds before the boat is on it.
ROWS_END_FRAMES = 9
ROWS_END_MIN_FRAMES = 3
ROWS_END_WINDOW_S = 0.6
#: Consecutive poses further apart than this (s) are not compared for a position jump.
POSE_JUMP_WINDOW_S = 0.5


def stopping_distance_m(speed_m_s: float, config: GuidanceConfig) -> float:
    """How far the vehicle runs on once told to stop: ``v t + v^2 / (2 a)`` for the
    latency ``t`` and braking ``a`` of ``config`` (``stop_latency_s``,
    ``stop_decel_m_s2``)."""
    return speed_m_s * config.stop_latency_s + speed_m_s ** 2 / (2.0 * config.stop_decel_m_s2)


def speed_stopping_within_m(distance_m: float, config: GuidanceConfig) -> float:
    """The speed whose :func:`stopping_distance_m` is ``distance_m``: the root of
    ``v t + v^2 / (2 a) = d``, ``v = -a t + sqrt((a t)^2 + 2 a d)``."""
    at = config.stop_decel_m_s2 * config.stop_latency_s
    return -at + math.sqrt(at * at + 2.0 * config.stop_decel_m_s2 * distance_m)


def view_reach_m(cam: CameraModel, plane_height_m: float = 0.0) -> float:
    """How far ahead of the control point the camera sees the water (the image's top
    centre), m; infinite when that pixel looks above the horizon. Only an end of the
    rows seen stops the vehicle, and an end comes into view here."""
    ground, ok = cam.pixels_to_ground(np.array([[(cam.width_px - 1) / 2.0, 0.0]]),
                                      plane_height_m)
    return float(ground[0, 0]) if ok[0] else math.inf


class RowsAhead(NamedTuple):
    """How far along the lane the rows go on past the vehicle, m, and whether that is
    where they were seen to end (False: the view's reach, rows going on past it)."""

    distance_m: float
    end_seen: bool


class _RowsEnd(NamedTuple):
    """One frame's sight of the lane's rows ahead (at ``t_s``): their farthest point in
    the local frame, and, where they ran out of the image there (``open_ahead_m``, how
    far ahead that was), no end at all: the rows go on past the view."""

    t_s: float
    north_m: float
    east_m: float
    open_ahead_m: float | None


@dataclass(frozen=True)
class LaneLine:
    """The tracked lane's centre line in the autopilot's local NED frame.

    ``north_m``, ``east_m``: its point abeam the vehicle when it was stored;
    ``yaw_deg``: its direction (clockwise from north); ``t_s``: when it was stored."""

    north_m: float
    east_m: float
    yaw_deg: float
    t_s: float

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


class Guidance:
    """Stateful guidance: :meth:`step` once per processed frame, :meth:`tick` between."""

    def __init__(self, camera: CameraModel, config: GuidanceConfig | None = None) -> None:
        self.camera = camera
        self.config = config or GuidanceConfig()
        self.filter = GuidanceFilter(self.config)
        self.controller = Controller(self.config)
        self._sized: dict[tuple[int, int], CameraModel] = {}
        self.lane_shifts = 0
        self.lane_restores = 0  # lanes re-identified from the remembered lane line
        self.lane: LaneLine | None = None  # where the tracked lane was last seen
        self.lane_committed = False  # the vehicle has made way along this lane
        self.lane_lost = False  # its lane is too many rows away to go back to
        self.lane_planned = False  # ``lane`` is a planned lane's predicted line
        self.between_lanes = False  # a field pass left its lane and has not entered the next
        self.finished = False  # it came to the end of the rows
        self.crab_deg = 0.0  # heading minus course the command allows for
        self.current_across_m_s = 0.0  # the water's drift across the lane (to its right)
        c = self.config
        self._current = CurrentObserver(c.xte_noise_m, c.sway_noise_m_s, c.current_walk_m_s,
                                        lane_jump_m=0.5 * c.row_spacing_m)
        self._rows_ends: deque[_RowsEnd] = deque(maxlen=ROWS_END_FRAMES)
        self._rows_direction_deg = 0.0
        self._last: GuidanceOutput | None = None
        self._last_frame_t: float | None = None
        self._last_pose: tuple[float, VehiclePose] | None = None
        self.position_jumps = 0  # jumps of the local frame followed

    # -- measuring -----------------------------------------------------------------------
    def camera_for(self, width_px: int, height_px: int, pose: VehiclePose | None = None
                   ) -> CameraModel:
        """The camera model scaled to a frame size (cached), on the hull's attitude at
        ``pose`` when given."""
        key = (width_px, height_px)
        if key not in self._sized:
            same = (width_px, height_px) == (self.camera.width_px, self.camera.height_px)
            self._sized[key] = self.camera if same else self.camera.with_size(*key)
        cam = self._sized[key]
        if pose is None or not self.config.hull_attitude:
            return cam
        return cam.with_hull_attitude(pose.roll_deg, pose.pitch_deg)

    def ground_top_px(self, width_px: int, height_px: int, pose: VehiclePose | None = None
                      ) -> tuple[float, float] | None:
        """The image line (its rows at the left and right edges) above which the rows
        merge, for a frame of this size taken at ``pose`` (see
        ``GuidanceConfig.merged_rows_frac``); None when the rows are resolved up to
        the top of the image, or the band is turned off."""
        c = self.config
        if c.merged_rows_frac <= 0:
            return None
        cam = self.camera_for(width_px, height_px, pose)
        min_px = c.merged_rows_frac * width_px
        ends = [cam.rows_merge_row_px(c.row_spacing_m, min_px, u, c.feature_height_m)
                for u in (0.0, width_px - 1.0)]
        if all(e == -math.inf for e in ends):
            return None
        return (max(ends[0], 0.0), max(ends[1], 0.0))

    def choose_lane(self, rows: Sequence[RowLike], cam: CameraModel
                    ) -> tuple[tuple[RowLike, RowLike], tuple[GroundLine, GroundLine],
                               list[GroundLine], int] | None:
        """The two rows left and right of the vehicle's control point, their
        projections, the projections of the other detected (not inferred) rows, and how
        many row spacings the two are apart (the ``span`` of :func:`measure`).

        The image's central line uses the rows around the bottom-centre pixel, which sees
        the water some way ahead of the boat (and, with the boat turned, to one side):
        near a row it can fall in the neighbouring lane. Guidance steers along the lane
        the boat is in: rows are projected to the water and the pair whose lines pass
        either side of the control point is chosen, about a row spacing apart or, with
        the rows between them missed, up to ``MAX_LANE_SPAN`` spacings (SITL, rows 0.2 m
        apart: gaps near the field's end left every second row, and the boat, finding no
        lane, coasted past the end)."""
        projected = [(g.lateral_offset_m(), r, g) for r, g in zip(
            rows, project_rows(rows, cam, cam.height_px, self.config.feature_height_m),
            strict=True) if g is not None]
        projected.sort(key=lambda p: p[0])
        s = self.config.row_spacing_m
        for (off_l, left, gl), (off_r, right, gr) in itertools.pairwise(projected):
            if not off_l < 0.0 <= off_r:
                continue
            width = off_r - off_l
            span = 1 if 0.5 * s <= width <= 1.6 * s else round(width / s)
            if not 1 <= span <= MAX_LANE_SPAN:
                return None
            others = [g for _, r, g in projected if r is not left and r is not right
                      and not getattr(r, "inferred", False)]
            return (left, right), (gl, gr), others, span
        return None

    def measure_rows(self, rows: Sequence[RowLike], fallback: tuple[RowLike, RowLike] | None,
                     width_px: int, height_px: int, pose: VehiclePose | None = None
                     ) -> Measurement | None:
        """The measurement of the lane around the control point among ``rows``
        (:meth:`choose_lane`), checked against the other rows; else of ``fallback`` (the
        image's central pair); None without a lane. The rows are projected through the
        camera on the hull's attitude at ``pose`` (a pitching boat must not bias them)."""
        cam = self.camera_for(width_px, height_px, pose)
        c = self.config
        chosen = self.choose_lane(rows, cam)
        if chosen is None and fallback is None:
            return None
        lane, ground, others, span = chosen if chosen is not None else (fallback, None, (), 1)
        return measure(lane[0], lane[1], cam, row_spacing_m=c.row_spacing_m,
                       spacing_tolerance=c.row_spacing_tolerance,
                       plane_height_m=c.feature_height_m, ground=ground, others=others,
                       span=span)

    # -- lane identity ---------------------------------------------------------------------
    def lock_lane(self, m: Measurement | None, t_s: float | None = None,
                  pose: VehiclePose | None = None) -> Measurement | None:
        """Keep following the lane being tracked.

        Near a row, the bottom-centre pixel can fall into the neighbouring lane, whose
        centre is one row spacing away: a measurement that differs from the tracked
        cross-track error by a whole number of spacings (within ``LANE_LOCK_TOLERANCE``
        of one) is the neighbour's, and is moved back by that many spacings.

        While nothing is tracked (the rows were lost), the reference is the remembered
        lane line seen from the vehicle's ``pose``, for ``lane_memory_s`` and within
        ``lane_memory_m`` of where it was seen: a vehicle that drifted over a row while
        stopped finds its own lane again, not the next. A planned lane's predicted line
        (``enter_lane``) is the reference without those limits, and the lane nearest to
        it is taken, however far from a whole lane the difference.

        The lane is committed to once the vehicle makes way under guidance (``pose``
        faster than ``making_way_m_s`` along its heading). Before that (a boat put in
        GUIDED while it drifts with a current has no steerage yet) the lane is the one
        the vehicle is in: a whole-spacing jump moves the tracked lane, not the
        measurement, so the boat does not cross a row twice to get back; and the lane it
        commits to is the one it is in then (a tracked centre more than half a spacing
        away is the neighbour's)."""
        if m is None or self.between_lanes:
            return m  # (between lanes there is no lane to lock to: rows are seen askew)
        if m.confidence < self.config.min_confidence:
            # The filter will not use it: nor may it move the lane, or lose it (SITL: a
            # zero-confidence glimpse of rows askew at a turn's end, two lanes off the
            # predicted line, held a field pass as "lane lost").
            return m
        current = self.filter.current_xte_m(pose)
        if current is not None and not self.lane_committed:
            if pose is not None and pose.forward_speed_m_s >= self.config.making_way_m_s:
                self.lane_committed = True
                # Committed to the lane it is in: pushed past a row before it had
                # steerage, it keeps the lane it is in rather than crossing back.
                s = self.config.row_spacing_m
                k = round(current / s)
                if k:
                    self.filter.shift_lane(-k * s)
                    return replace(m, xte_m=m.xte_m - k * s)
            else:
                k = self._whole_lanes(m.xte_m - current)
                if k:
                    self.filter.shift_lane(k * self.config.row_spacing_m)
                return m
        restoring = False
        if current is None:
            c = self.config
            if pose is None or self.lane is None or t_s is None or \
                    (not self.lane_planned and (
                        t_s - self.lane.t_s > c.lane_memory_s
                        or abs(self.lane.along_from(pose)) > c.lane_memory_m)):
                return m
            current, restoring = self.lane.xte_from(pose), True
        if restoring and self.lane_planned:
            # A planned lane's predicted line (a field pass entering it) is the lane:
            # the rows nearest to it are its rows, however far from a whole lane the
            # difference is. A boat swung 17 cm off the line by the turn saw the
            # neighbour 0.7 lanes away; the tolerance below took it as is (SITL).
            k = round((m.xte_m - current) / self.config.row_spacing_m)
        else:
            k = self._whole_lanes(m.xte_m - current)
        if k == 0:
            return m
        if restoring:
            if abs(k) > self.config.max_restore_lanes:
                self.lane_lost = True  # not back across that many rows: stop, and stay
                return None
            if not self.lane_planned:  # (a planned lane's rows found is no drift undone)
                self.lane_restores += 1
        else:
            self.lane_shifts += 1
        return replace(m, xte_m=m.xte_m - k * self.config.row_spacing_m)

    def _whole_lanes(self, difference_m: float) -> int:
        """The number of lanes a cross-track difference is, or 0 if it is not near a
        whole number of them (within ``LANE_LOCK_TOLERANCE``)."""
        s = self.config.row_spacing_m
        k = round(difference_m / s)
        return k if abs(difference_m - k * s) <= LANE_LOCK_TOLERANCE * s else 0

    def forget_lane(self) -> None:
        """Drop the remembered lane (the operator took over: the next lane is theirs)."""
        self.lane = None
        self.lane_committed = False
        self.lane_lost = False
        self.finished = False
        self.lane_planned = False
        self.between_lanes = False
        self._rows_ends.clear()

    def leave_lane(self) -> None:
        """A field pass left its lane for the headland and the turn: no lane is followed,
        none remembered, and no measurement locked to one (rows seen askew in the turn
        would "restore" the finished lane a dozen times a turn) until ``enter_lane``."""
        self.forget_lane()
        self.between_lanes = True

    def enter_lane(self, line: LaneLine, current_across_m_s: float = 0.0) -> None:
        """Look for the rows of a planned lane whose centre is predicted at ``line`` (a
        field pass entering its next lane): what was tracked of the last lane is
        dropped, measurements are locked to the predicted line until the new rows are
        tracked, and the lane is committed to (the pass steers the boat into it).
        ``current_across_m_s``: the water's drift across the new lane (to its right)
        as far as it is known, the observer's start."""
        self.forget_lane()
        self.filter.reset()
        self.controller.reset()
        self.lane, self.lane_planned, self.lane_committed = line, True, True
        c = self.config
        self.current_across_m_s = current_across_m_s
        self._current = CurrentObserver(c.xte_noise_m, c.sway_noise_m_s, c.current_walk_m_s,
                                        lane_jump_m=0.5 * c.row_spacing_m,
                                        current_m_s=self.current_across_m_s)

    # -- time steps ------------------------------------------------------------------------
    def step(self, t_s: float, m: Measurement | None, pose: VehiclePose | None = None
             ) -> GuidanceOutput:
        """A frame's measurement ``m`` (None: no lane) at its capture time, with the
        vehicle's ``pose`` at that moment: lock it to the tracked lane, filter, command."""
        m = self.lock_lane(m, t_s, pose)
        self._last_frame_t = t_s
        self._allow_coasting(t_s, pose)
        est = self.filter.step(t_s, m, pose)
        if est.accepted and pose is not None and m is not None and \
                est.heading_err_deg is not None and est.xte_m is not None:
            if (self.config.lane_memory_s > 0 or self.lane_planned) and \
                    not self.between_lanes:
                self.lane = LaneLine.from_estimate(pose, est.heading_err_deg, est.xte_m, t_s)
            self.lane_planned = False  # the lane's own rows are tracked now
            self._note_rows_end(t_s, pose, est.heading_err_deg, m.seen_ahead_m,
                                m.rows_leave_view)
        if est.accepted and m is not None:
            self._update_current(t_s, m, pose)
        return self._output(m, est, pose)

    def tick(self, t_s: float, pose: VehiclePose | None = None) -> GuidanceOutput:
        """The estimate and command at ``t_s`` without a new frame, for a vehicle at
        ``pose`` (the latest the autopilot reported)."""
        conf = self._last.estimate.confidence if self._last is not None else 0.0
        self._follow_position_jumps(t_s, pose)
        self._allow_coasting(t_s, pose)
        return self._output(None, self.filter.tick(t_s, pose, conf), pose)

    def update_from_rows(self, t_s: float, rows: Sequence[RowLike],
                         fallback: tuple[RowLike, RowLike] | None, width_px: int,
                         height_px: int, pose: VehiclePose | None = None) -> GuidanceOutput:
        """A frame from its detected rows: :meth:`measure_rows`, then :meth:`step`."""
        return self.step(t_s, self.measure_rows(rows, fallback, width_px, height_px, pose),
                         pose)

    # -- inside ----------------------------------------------------------------------------
    def _note_rows_end(self, t_s: float, pose: VehiclePose, heading_err_deg: float,
                       ahead_m: float, leave_view: bool) -> None:
        """Keep where the lane's rows were seen to end in the last frames (local frame),
        or that they went on out of the view."""
        if not math.isfinite(ahead_m):
            return
        yaw = pose.yaw_deg + heading_err_deg
        r = math.radians(yaw)
        if self._rows_ends and t_s - self._rows_ends[-1].t_s > self.config.coast_seen_rows_s:
            self._rows_ends.clear()  # seen long ago, from somewhere else: start afresh
        self._rows_ends.append(_RowsEnd(t_s, pose.north_m + ahead_m * math.cos(r),
                                        pose.east_m + ahead_m * math.sin(r),
                                        ahead_m if leave_view else None))
        self._rows_direction_deg = yaw

    def _stopping_m(self, pose: VehiclePose | None) -> float:
        v = max(pose.forward_speed_m_s, 0.0) if pose is not None else 0.0
        return stopping_distance_m(v, self.config)

    def _follow_position_jumps(self, t_s: float, pose: VehiclePose | None) -> None:
        """An EKF that resets its position (a GPS glitch, a new GPS fix) moves the whole
        local frame under the rows: a jump of the reported position that its velocity
        does not explain moves the tracked line, the lane memory and the rows' end with
        it, so that it never turns into a steer across the rows or a lane change."""
        last, self._last_pose = self._last_pose, (t_s, pose) if pose is not None else None
        if pose is None or last is None:
            return
        t0, p0 = last
        dt = t_s - t0
        if not 0 < dt <= POSE_JUMP_WINDOW_S:
            return
        dn = pose.north_m - p0.north_m - 0.5 * (pose.vn_m_s + p0.vn_m_s) * dt
        de = pose.east_m - p0.east_m - 0.5 * (pose.ve_m_s + p0.ve_m_s) * dt
        if math.hypot(dn, de) < self.config.position_jump_m:
            return
        self.position_jumps += 1
        self.filter.translate(dn, de)
        if self.lane is not None:
            self.lane = replace(self.lane, north_m=self.lane.north_m + dn,
                                east_m=self.lane.east_m + de)
        self._rows_ends = deque((end._replace(north_m=end.north_m + dn,
                                              east_m=end.east_m + de)
                                 for end in self._rows_ends), maxlen=ROWS_END_FRAMES)

    def _allow_coasting(self, t_s: float, pose: VehiclePose | None) -> None:
        """A tracked line may coast longer while the rows seen earlier go on ahead and
        frames keep coming (a detector that falters, not a camera that went dark):
        no further than the last frame saw them (a frame whose rows ran out of the
        view says they go on that far, not for ever: on SITL, rows 0.2 m apart, the
        boat coasted 0.9 m past the field's end on a view's reach it had passed)."""
        left = self._rows_left(t_s, pose)
        frames_coming = self._last_frame_t is not None and \
            t_s - self._last_frame_t <= self.config.lost_after_s
        seen = left is not None and left.distance_m > 0 and \
            self._along_to(self._rows_ends[-1], pose) > 0
        self.filter.coast_limit_s = self.config.coast_seen_rows_s \
            if seen and frames_coming else None

    def _along_to(self, end: _RowsEnd, pose: VehiclePose) -> float:
        """Distance along the rows from ``pose`` to where a frame saw them end (or its
        view's reach)."""
        r = math.radians(self._rows_direction_deg)
        return (end.north_m - pose.north_m) * math.cos(r) + \
            (end.east_m - pose.east_m) * math.sin(r)

    def _rows_left(self, t_s: float, pose: VehiclePose | None) -> RowsAhead | None:
        """How far along the lane the rows go on past the vehicle, and whether that is
        where they were seen to end: the median of where the last frames saw them end
        (one frame's stray far point, a weed past the end, does not carry the boat on).
        A frame whose rows ran out of the image saw no end: it counts with the view's
        reach ahead of the vehicle, not as a point left behind (a median of such points
        trails the boat by half the window's travel, and at a few frames a second
        stopped it mid-lane on SITL), and, as the median, says the end is not in sight.
        Unknown once no frame has shown the rows for longer than the line may coast (the
        boat may have gone on blind, over a dropped link: where the rows were seen to end
        is then no news)."""
        if not self._rows_ends or pose is None:
            return None
        newest = self._rows_ends[-1].t_s
        if t_s - newest > self.config.coast_seen_rows_s:
            return None
        ends = [e for e in self._rows_ends if newest - e.t_s <= ROWS_END_WINDOW_S]
        if len(ends) < ROWS_END_MIN_FRAMES:
            ends = list(self._rows_ends)[-ROWS_END_MIN_FRAMES:]
        along = sorted(RowsAhead(end.open_ahead_m, False) if end.open_ahead_m is not None
                       else RowsAhead(self._along_to(end, pose), True) for end in ends)
        return along[len(along) // 2]

    def _update_current(self, t_s: float, m: Measurement, pose: VehiclePose | None) -> None:
        """Feed the current observer an accepted measurement (see ``guidance.current``)."""
        # Without a pose the speed it was told to go stands in for the speed it goes.
        u = pose.forward_speed_m_s if pose is not None else \
            self._last.command.speed_m_s if self._last is not None else 0.0
        self.current_across_m_s = self._current.update(t_s, m.xte_m, m.heading_err_deg, u)

    def _crab_deg(self, speed_m_s: float) -> float:
        """Heading into the current so that the course runs along the lane:
        psi - chi = -asin(c / u) at the speed u asked for."""
        lim = math.radians(self.config.max_crab_deg)
        ratio = self.current_across_m_s / max(speed_m_s, 0.1)
        return -math.degrees(math.asin(max(-math.sin(lim), min(math.sin(lim), ratio))))

    def _output(self, m: Measurement | None, est: Estimate, pose: VehiclePose | None
                ) -> GuidanceOutput:
        ahead = self._rows_left(est.t_s, pose)
        left = ahead.distance_m if ahead is not None else None
        if ahead is not None and ahead.end_seen and self.lane_committed and \
                ahead.distance_m <= self._stopping_m(pose):
            # (Only an end seen: at 1.5 m/s the stop takes as long as a 1.7 m view
            # reaches, and a view's reach taken for the end turned the boat into the
            # headland 2 m into a lane on SITL.)
            self.finished = True  # stays stopped here until the operator takes over
        if not est.valid or est.heading_err_deg is None or est.xte_m is None or \
                self.finished or self.lane_lost:
            self.controller.reset()
            halted = "end of rows" if self.finished else "lane lost" if self.lane_lost else None
            out = GuidanceOutput(m, est, Controller.stop(), left, self.crab_deg, halted)
        else:
            c = self.config
            conf = est.confidence if est.confidence > 0 else c.min_confidence
            moving = pose is None or pose.forward_speed_m_s >= c.making_way_m_s
            # The heading error the law sees is the course's: the boat crabs into the
            # current (at the speed it will go, known before it gets there).
            speed = desired_speed(est.heading_err_deg, est.xte_m, conf, c)
            self.crab_deg = self._crab_deg(speed)
            cmd = self.controller.command(est.t_s, est.heading_err_deg + self.crab_deg,
                                          est.xte_m, conf, moving)
            out = GuidanceOutput(m, est, cmd, left, self.crab_deg)
        self._last = out
        return out
