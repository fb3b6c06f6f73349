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
from collections.abc import Sequence
from dataclasses import replace

from paddypilot.guidance.camera import CameraModel
from paddypilot.guidance.config import GuidanceConfig
from paddypilot.guidance.control import Controller, desired_speed
from paddypilot.guidance.current import INITIAL_CURRENT_SD_M_S, CurrentObserver
from paddypilot.guidance.filter import Estimate, GuidanceFilter
from paddypilot.guidance.lane_lock import LaneLock, LaneState
from paddypilot.guidance.measurement import (
    GroundLine,
    Measurement,
    RowLike,
    full_support_points,
    measure,
    project_rows,
)
from paddypilot.guidance.rows_end import RowsEndTracker, stopping_distance_m
from paddypilot.guidance.types import GuidanceOutput, LaneLine, VehiclePose

#: The widest pair of rows a lane is measured between (see :meth:`Guidance.choose_lane`),
#: in row spacings: two rows missed between them.
MAX_LANE_SPAN = 3
#: Consecutive poses further apart than this (s) are not compared for a position jump.
POSE_JUMP_WINDOW_S = 0.5
#: Rolls tried for a frame without the hull's attitude (``unknown_roll_deg``) are this
#: far apart (deg): the roll moves a row about a percent of a spacing per degree.
ROLL_SEARCH_STEP_DEG = 1.0


class Guidance:
    """Stateful guidance: :meth:`step` once per processed frame, :meth:`tick` between."""

    def __init__(self, camera: CameraModel, config: GuidanceConfig | None = None) -> None:
        self.camera = camera
        self.config = config or GuidanceConfig()
        self.filter = GuidanceFilter(self.config)
        self.controller = Controller(self.config)
        self._sized: dict[tuple[int, int], CameraModel] = {}
        self._rolled: dict[tuple[int, int, float], CameraModel] = {}
        self._attitude_camera: tuple[tuple[tuple[int, int], float, float], CameraModel] \
            | None = None
        # A frame asks for its ground's top twice (the detector's blanking, the support
        # its rows are asked for) on one camera: the last one is kept.
        self._ground_top: tuple[CameraModel, tuple[float, float] | None] | None = None
        self.lanes = LaneLock(self.config, self.filter)
        self.rows_end = RowsEndTracker(self.config.coast_seen_rows_s)
        self.crab_deg = 0.0  # heading minus course the command allows for
        self.current_across_m_s = 0.0  # the water's drift across the lane (to its right)
        self._current = self._current_observer()
        self._last: GuidanceOutput | None = None
        self._last_frame_t: float | None = None
        self._last_pose: tuple[float, VehiclePose] | None = None
        self.position_jumps = 0  # jumps of the local frame followed

    # -- the lane followed (``guidance.lane_lock``) --------------------------------------
    @property
    def lane(self) -> LaneLine | None:
        """Where the tracked lane's centre line was last seen (or is planned)."""
        return self.lanes.lane

    @property
    def lane_committed(self) -> bool:
        return self.lanes.committed

    @property
    def lane_lost(self) -> bool:
        return self.lanes.state is LaneState.LOST

    @property
    def finished(self) -> bool:
        """It came to the end of the rows, and stays stopped there."""
        return self.lanes.state is LaneState.FINISHED

    @property
    def between_lanes(self) -> bool:
        return self.lanes.state is LaneState.BETWEEN

    @property
    def lane_shifts(self) -> int:
        return self.lanes.lane_shifts

    @property
    def lane_restores(self) -> int:
        """Lanes re-identified from the remembered lane line."""
        return self.lanes.lane_restores

    def lock_lane(self, m: Measurement | None, t_s: float | None = None,
                  pose: VehiclePose | None = None) -> Measurement | None:
        """``LaneLock.lock``: the measurement of the lane followed."""
        return self.lanes.lock(m, t_s, pose)

    def forget_lane(self) -> None:
        """Drop the remembered lane (the operator took over: the next lane is theirs)."""
        self.lanes.forget()
        self.rows_end.clear()

    def leave_lane(self) -> None:
        """A field pass left its lane for the headland and the turn (``LaneLock.leave``)."""
        self.lanes.leave()
        self.rows_end.clear()

    def enter_lane(self, line: LaneLine, current_across_m_s: float = 0.0,
                   current_sd_m_s: float = INITIAL_CURRENT_SD_M_S) -> None:
        """Look for the rows of a planned lane whose centre is predicted at ``line`` (a
        field pass entering its next lane, ``LaneLock.enter``): what was tracked of the
        last lane is dropped. ``current_across_m_s`` +- ``current_sd_m_s``: the water's
        drift across the new lane (to its right) as far as it is known, the observer's
        start."""
        self.rows_end.clear()
        self.filter.reset()
        self.controller.reset()
        self.lanes.enter(line)
        self.current_across_m_s = current_across_m_s
        self._current = self._current_observer(current_across_m_s, current_sd_m_s)

    @property
    def current_sd_m_s(self) -> float:
        """The uncertainty (standard deviation) of ``current_across_m_s``, m/s."""
        return self._current.current_sd_m_s

    def _current_observer(self, current_m_s: float = 0.0,
                          current_sd_m_s: float = INITIAL_CURRENT_SD_M_S) -> CurrentObserver:
        c = self.config
        return CurrentObserver(c.xte_noise_at_spacing_m, c.sway_noise_m_s, c.current_walk_m_s,
                               lane_jump_m=0.5 * c.row_spacing_m, current_m_s=current_m_s,
                               current_sd_m_s=current_sd_m_s)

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
        # A frame asks for its camera several times (the horizon, the VP band, the
        # lane's projection) at one attitude: the last one is kept.
        attitude = (key, pose.roll_deg, pose.pitch_deg)
        if self._attitude_camera is None or self._attitude_camera[0] != attitude:
            self._attitude_camera = (attitude,
                                     cam.with_hull_attitude(pose.roll_deg, pose.pitch_deg))
        return self._attitude_camera[1]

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
        if self._ground_top is not None and self._ground_top[0] is cam:
            return self._ground_top[1]
        min_px = c.merged_rows_frac * width_px
        ends = [cam.rows_merge_row_px(c.row_spacing_m, min_px, u, c.feature_height_m)
                for u in (0.0, width_px - 1.0)]
        top = None if all(e == -math.inf for e in ends) else \
            (max(ends[0], 0.0), max(ends[1], 0.0))
        self._ground_top = (cam, top)
        return top

    def vp_band_px(self, width_px: int, height_px: int, pose: VehiclePose | None = None
                   ) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """The band of image rows the rows' vanishing point lies in, for a frame of this
        size taken at ``pose``: the horizons of the camera pitched ``vp_band_deg`` more
        and less (its upper and lower lines, as rows at the left and right edges);
        None when turned off."""
        tol = self.config.vp_band_deg
        if tol <= 0:
            return None
        cam = self.camera_for(width_px, height_px, pose)
        # (A camera pitched further down sees the horizon higher: the upper line.)
        return cam.horizon_ends_px(tol), cam.horizon_ends_px(-tol)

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
        camera on the hull's attitude at ``pose`` (a pitching boat must not bias them);
        without it, at the roll within ``GuidanceConfig.unknown_roll_deg`` that gives the
        most confident measurement."""
        c = self.config
        support = full_support_points(self.ground_top_px(width_px, height_px, pose), height_px)
        best: Measurement | None = None
        for cam in self._cameras_to_measure_with(width_px, height_px, pose):
            chosen = self.choose_lane(rows, cam)
            if chosen is None and fallback is None:
                continue
            lane, ground, others, span = chosen if chosen is not None else (fallback, None, (),
                                                                            1)
            m = measure(lane[0], lane[1], cam, row_spacing_m=c.row_spacing_m,
                        full_support_points=support,
                        spacing_tolerance=c.row_spacing_tolerance,
                        plane_height_m=c.feature_height_m, ground=ground, others=others,
                        span=span)
            if m is not None and (best is None or m.confidence > best.confidence):
                best = m  # (ties keep the roll nearer the mount's, tried first)
        return best

    def _cameras_to_measure_with(self, width_px: int, height_px: int,
                                 pose: VehiclePose | None) -> list[CameraModel]:
        """The camera of a frame taken at ``pose``; for a frame without the hull's
        attitude, also the camera rolled by each whole ``ROLL_SEARCH_STEP_DEG`` within
        ``unknown_roll_deg`` of its mount, the nearer rolls first (cached)."""
        cam = self.camera_for(width_px, height_px, pose)
        c = self.config
        if c.unknown_roll_deg <= 0 or (pose is not None and c.hull_attitude):
            return [cam]
        steps = int(c.unknown_roll_deg / ROLL_SEARCH_STEP_DEG + 1e-9)
        cams = [cam]
        for k in range(1, steps + 1):
            for roll in (k * ROLL_SEARCH_STEP_DEG, -k * ROLL_SEARCH_STEP_DEG):
                key = (width_px, height_px, roll)
                if key not in self._rolled:
                    self._rolled[key] = cam.with_hull_attitude(roll, 0.0)
                cams.append(self._rolled[key])
        return cams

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
            remember = self.config.lane_memory_s > 0 or self.lanes.state is LaneState.PLANNED
            self.lanes.tracked(LaneLine.from_estimate(pose, est.heading_err_deg, est.xte_m, t_s)
                               if remember else None)
            self.rows_end.note(t_s, pose, est.heading_err_deg, m.seen_ahead_m,
                               m.rows_leave_view)
        # A boat still turning onto a planned lane sees its rows askew and late (on the
        # twin the first frames read its crossing at half the true rate): the water known
        # from the last lane stands until the pass hands the lane over.
        if est.accepted and m is not None and self.lanes.state is not LaneState.PLANNED:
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
        lane = self.lanes.lane
        if lane is not None:
            self.lanes.lane = replace(lane, north_m=lane.north_m + dn, east_m=lane.east_m + de)
        self.rows_end.translate(dn, de)

    def _allow_coasting(self, t_s: float, pose: VehiclePose | None) -> None:
        """A tracked line may coast longer while the rows seen earlier go on ahead and
        frames keep coming (a detector that falters, not a camera that went dark):
        no further than the last frame saw them (a frame whose rows ran out of the
        view says they go on that far, not for ever: on SITL, rows 0.2 m apart, the
        boat coasted 0.9 m past the field's end on a view's reach it had passed), or
        up to where they were seen to end. Rows shrink out of the view's near field
        before their end (too few strips left to be a row), and the last frames that
        find them see them short of it: on SITL (0.2 m rows, 0.45 m/s) the rows went
        0.73 m before an end seen, the boat was declared lost 0.37 m before it, a
        tenth of a metre short of its stopping distance, and the pass stopped mid-field
        instead of turning."""
        left = self.rows_end.ahead(t_s, pose)
        frames_coming = self._last_frame_t is not None and \
            t_s - self._last_frame_t <= self.config.lost_after_s
        seen = left is not None and left.distance_m > 0 and pose is not None and \
            (left.end_seen or self.rows_end.newest_ahead_m(pose) > 0)
        self.filter.coast_limit_s = self.config.coast_seen_rows_s \
            if seen and frames_coming else None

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
        ahead = self.rows_end.ahead(est.t_s, pose)
        left = ahead.distance_m if ahead is not None else None
        if ahead is not None and ahead.end_seen and ahead.distance_m <= self._stopping_m(pose):
            self.lanes.finish()  # stays stopped here until the operator takes over
        halted = self.lanes.halted
        if not est.valid or est.heading_err_deg is None or est.xte_m is None or halted:
            self.controller.reset()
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
