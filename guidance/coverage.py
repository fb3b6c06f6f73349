"""Whole-field coverage: lane after lane, with a turn in the headland between them.

The boat follows a lane by vision (``guidance.follower``). At the end of its rows,
if lanes are left, :class:`FieldPass` takes over: it runs the boat out into the headland
along the lane line it has tracked in the autopilot's local frame, turns it into the
planned next lane, and steers it along that lane's predicted centre line until vision
finds the lane's rows and guidance locks onto them (the predicted line is guidance's
lane reference, so a neighbour one row spacing away is not taken). After the last lane
it stops and holds. The lanes are planned from what the boat has seen, not from a map:
the next lane's centre is the tracked line moved ``lane_step`` row spacings to the side
of the turn, running the other way.

The turns themselves are planned by ``guidance.turns``.

While the rows are out of sight the boat runs on the autopilot's position alone, so the
pass holds the boat (brakes, then the companion's stop action) and says why when the
position is stale or untrusted, the turn takes far longer or goes far further than
planned, the boat strays from the path, or the rows are not found within
``entry_search_m`` of the new lane's start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from paddypilot.guidance.config import GPS_FIX_LABELS, GPS_FIXES, CoverageConfig
from paddypilot.guidance.control import SteeringCommand, pursuit_command
from paddypilot.guidance.current import INITIAL_CURRENT_SD_M_S, DriftObserver
from paddypilot.guidance.follower import Guidance
from paddypilot.guidance.lane_lock import LaneState
from paddypilot.guidance.turns import (
    TurnPlan,
    plan_turn,
    turn_kind,
    turn_side,
)
from paddypilot.guidance.types import GuidanceOutput, LaneLine, Phase, VehiclePose

#: The finished lane's line is fitted to where its centre was seen over the last
#: LINE_FIT_M (m) of it, at most LINE_FIT_POINTS frames, if they span LINE_FIT_MIN_M.
LINE_FIT_M = 10.0
LINE_FIT_POINTS = 400
LINE_FIT_MIN_M = 2.0
#: A turn holds once its GNSS fix has been short of the turns' need this long (s): an
#: RTK fix falls to float for a moment when a correction comes late, and the position
#: moves centimetres in that time; a turn is never started on a short fix.
FIX_LOSS_GRACE_S = 2.0
#: Below this speed over ground (m/s) the pursuit steers the heading, not the course.
COURSE_MIN_SPEED_M_S = 0.2
#: A current weaker than this (m/s) is not named in a held turn's reason.
MIN_REPORTED_CURRENT_M_S = 0.05
#: A turn goes at least this many times as fast as the water it turns in (see
#: ``CoverageConfig.turn_speed_m_s``). Over ground the boat turns on the planned radius
#: R, through the water on one that tightens by about c / v where the current carries
#: it round: at 4x (0.4-0.5 m/s in 0.1 m/s) the bulb's last arc into the current comes
#: within 7 % of the boat's tightest turn (0.97 m against 1.3 m / 1.25), and on SITL at
#: 0.2 m rows the lane after it fell to 96.8-96.9 % in lane in 2 of 4 passes; at 0.7 m/s,
#: 16 lanes of 16 at 100 %.
CURRENT_TURN_SPEED_RATIO = 7.0


# -- following a path -----------------------------------------------------------------------
@dataclass(frozen=True)
class Turn:
    """One headland manoeuvre, for the log and the summary."""

    from_lane: int
    to_lane: int
    started_s: float
    kind: str
    ended_s: float | None = None
    outcome: str | None = None  # "entered", or why it was held
    #: How far the lane vision locked onto lay from the planned next lane when vision
    #: took over (m): what the position alone got wrong over the turn.
    entry_offset_m: float | None = None
    #: Where the boat was handed to vision: how far before the rows' start (m, negative
    #: among the rows already), and its course off the lane's direction (deg, signed as
    #: the heading error: positive = the lane runs to its right).
    entry_before_rows_m: float | None = None
    entry_course_deg: float | None = None


class FieldPass:
    """The pass over the field: call :meth:`steer` with every guidance output."""

    def __init__(self, config: CoverageConfig, guidance: Guidance) -> None:
        self.config = config
        self.guidance = guidance
        config.check_fits(guidance.config.row_spacing_m)
        self.lane = config.start_index
        self.phase = Phase.FOLLOWING
        self.reason: str | None = None  # why the pass holds, or ended
        self.turns: list[Turn] = []
        self.frame: LaneLine | None = None
        self.plan: TurnPlan | None = None
        self._disputed_m: float | None = None  # the rows' offset from the planned lane
        self._fix_short_since: float | None = None  # in a turn, the GNSS fix short since
        self._progress_i = 0
        self._travelled_m = 0.0
        self._last_xy: tuple[float, float] | None = None
        self._tracked_frames = 0
        self._entry_xte_m: float | None = None  # the last tracked frame's, entering
        self._lanes_disagreed = False  # entering, a tracked frame saw another lane
        self._seen: list[tuple[float, float, float]] = []  # (t, N, E) of the lane centre
        self._current_m_s = 0.0
        self._current_known: tuple[float, float] | None = None  # (when, its sd m/s)
        self._drift = DriftObserver()
        self._water_m_s = 0.0  # the current the last turn drifted in
        self.turn_speed_m_s = config.turn_speed_m_s
        self._jumps = guidance.position_jumps

    @property
    def lanes_completed(self) -> int:
        done = self.lane - self.config.start_index
        return done + (self.phase is Phase.DONE)

    @property
    def lane_label(self) -> str:
        """The lane being worked, of all the pass's lanes: "2/4"."""
        return f"{self.lane + 1}/{self.config.lanes}"

    @property
    def last_lane(self) -> bool:
        return self.lane >= self.config.lanes - 1

    def operator_took_over(self, t_s: float) -> None:
        """The operator has the vehicle: the pass is over (resume with ``start_lane``)."""
        if self.phase not in (Phase.DONE, Phase.ENDED):
            self._end_turn("operator took over", t_s)
            self.phase, self.reason = Phase.ENDED, "operator took over"

    def steer(self, t_s: float, pose: VehiclePose | None, out: GuidanceOutput,
              gps_fix: str | None = None) -> GuidanceOutput:
        """Guidance's output while following a lane, or the pass's own command.
        ``gps_fix``: the autopilot's GNSS fix now (one of ``GPS_FIXES``; None: not
        reported), which the turns must have (``CoverageConfig.min_gps_fix``)."""
        if self.phase is Phase.FOLLOWING:
            if out.end_of_rows:
                if self.last_lane:
                    self.phase = Phase.DONE
                else:
                    self._start_turn(t_s, pose, out, gps_fix)
        if self.phase is Phase.DONE:  # stopped at the end of the last lane's rows
            return replace(out, phase=self.phase.value)
        if self.phase is Phase.HELD:
            return self._hold(out, self.reason or "held")
        if self.phase in (Phase.FOLLOWING, Phase.ENDED):
            return replace(out, phase=self.phase.value)
        return self._follow_path(t_s, pose, out, gps_fix)

    # -- inside --------------------------------------------------------------------------
    def fix_short_of_turns(self, gps_fix: str | None) -> bool:
        """The GNSS fix is worse than the turns need (an unreported one is not; a single
        lane has no turn)."""
        need = self.config.min_gps_fix
        return self.config.lanes > 1 and gps_fix is not None and need != "none" and \
            GPS_FIXES.index(gps_fix) < GPS_FIXES.index(need)

    def _fix_lost_too_long(self, t_s: float, gps_fix: str | None) -> bool:
        """In a turn, the GNSS fix has been short of the turns' need for longer than
        ``FIX_LOSS_GRACE_S``."""
        if not self.fix_short_of_turns(gps_fix):
            self._fix_short_since = None
            return False
        if self._fix_short_since is None:
            self._fix_short_since = t_s
        return t_s - self._fix_short_since > FIX_LOSS_GRACE_S

    def _fix_reason(self, gps_fix: str | None) -> str:
        """"GPS 3D, not RTK fixed: ..." (the ground station's 50 characters end after
        the fixes)."""
        have = GPS_FIX_LABELS[gps_fix or "none"]
        need = GPS_FIX_LABELS[self.config.min_gps_fix]
        spacing = self.guidance.config.row_spacing_m
        return (f"GPS {have}, not {need}: the position cannot tell {spacing:.2f} m lanes "
                "apart over a turn")

    def _start_turn(self, t_s: float, pose: VehiclePose | None, out: GuidanceOutput,
                    gps_fix: str | None) -> None:
        c, g = self.config, self.guidance
        # The water's drift as measured along the lane, before the turn's frames (rows
        # seen askew, or none) can sway the observer; the next lane runs the other way.
        self._current_m_s = -g.current_across_m_s
        self._current_known = (t_s, g.current_sd_m_s)
        line = self._fitted_line(g.lane)
        if line is None and pose is not None and out.estimate.heading_err_deg is not None \
                and out.estimate.xte_m is not None:
            line = LaneLine.from_estimate(pose, out.estimate.heading_err_deg,
                                          out.estimate.xte_m, t_s)
        side = turn_side(self.lane, c.first_turn)
        step = c.lane_step * g.config.row_spacing_m
        self.turns.append(Turn(self.lane, self.lane + 1, t_s, turn_kind(step, c.turn_radius_m)))
        if line is None or pose is None:
            self._held("no lane line for the turn", t_s)
            return
        if self.fix_short_of_turns(gps_fix):  # a turn is never started on a short fix
            self._held(self._fix_reason(gps_fix), t_s)
            return
        self._fix_short_since = None
        along = line.along_from(pose)
        ahead = max(out.rows_left_m or 0.0, 0.0)
        r = math.radians(line.yaw_deg)
        self.frame = LaneLine(line.north_m + (along + ahead) * math.cos(r),
                               line.east_m + (along + ahead) * math.sin(r), line.yaw_deg)
        x0, _ = self.frame.to_lane(pose.north_m, pose.east_m)
        self.plan = plan_turn(step, side, c.turn_radius_m, c.headland_m, c.entry_search_m,
                              start_x_m=min(x0, 0.0))
        self._progress_i = 0
        self._travelled_m = 0.0
        self._last_xy = None
        self._drift = DriftObserver()
        self.turn_speed_m_s = self._turn_speed_in(self._water_m_s)
        g.leave_lane()  # its line is the plan's now; the turn follows no lane
        self._set_phase(Phase.HEADLAND, t_s)

    def _set_phase(self, phase: Phase, t_s: float) -> None:
        self.phase = phase

    def _held(self, reason: str, t_s: float) -> None:
        self._end_turn(reason, t_s)
        self.phase, self.reason = Phase.HELD, reason

    def _end_turn(self, outcome: str, t_s: float) -> None:
        if self.turns and self.turns[-1].outcome is None:
            self.turns[-1] = replace(self.turns[-1], ended_s=t_s, outcome=outcome)
        water = self._drift.current_ne()
        if water is not None:  # the next turn's speed allows for it
            self._water_m_s = float(np.hypot(*water))

    def _hold(self, out: GuidanceOutput, reason: str) -> GuidanceOutput:
        return replace(out, command=SteeringCommand(0.0, 0.0, 0.0), phase=self.phase.value,
                       halted=reason)

    def _follow_path(self, t_s: float, pose: VehiclePose | None, out: GuidanceOutput,
                     gps_fix: str | None) -> GuidanceOutput:
        c, plan, frame = self.config, self.plan, self.frame
        assert plan is not None and frame is not None
        if pose is None:
            self._held("position stale in the turn", t_s)
            return self._hold(out, self.reason or "")
        if self._fix_lost_too_long(t_s, gps_fix):
            self._held(self._fix_reason(gps_fix), t_s)
            return self._hold(out, self.reason or "")
        x, y = frame.to_lane(pose.north_m, pose.east_m)
        self._drift.add(math.radians(pose.yaw_deg), pose.vn_m_s, pose.ve_m_s)
        water = self._drift.current_ne()
        if water is not None:  # known once the heading has swept enough of the turn
            self.turn_speed_m_s = max(self.turn_speed_m_s,
                                      self._turn_speed_in(float(np.hypot(*water))))
        if self._last_xy is not None:
            self._travelled_m += math.hypot(x - self._last_xy[0], y - self._last_xy[1])
        self._last_xy = (x, y)
        pts, arc = plan.points, plan.arc_m
        i, off_m = self._progress(x, y)
        s = arc[i]
        if off_m > c.max_path_error_m:
            self._held(f"{off_m:.1f} m off the turn path{self._carried_by()}", t_s)
            return self._hold(out, self.reason or "")
        planned_s = plan.length_m / self.turn_speed_m_s
        elapsed = t_s - (self.turns[-1].started_s if self.turns else t_s)
        if elapsed > c.overrun_factor * planned_s + c.overrun_slack_s or \
                self._travelled_m > c.overrun_factor * plan.length_m + c.overrun_slack_m:
            self._held("turn overran", t_s)
            return self._hold(out, self.reason or "")
        phase = Phase.HEADLAND if s < plan.turn_from_m else \
            Phase.TURNING if s < plan.turn_to_m else Phase.ENTERING
        if phase is not self.phase:
            if phase is Phase.ENTERING:
                self._enter_next_lane(t_s)
            self._set_phase(phase, t_s)
        if self.phase is Phase.ENTERING:
            if out.halted is not None and not out.end_of_rows:
                self._held(f"{out.halted} entering lane {self.lane + 2}", t_s)
                return self._hold(out, self.reason or "")
            # The entry runs back along -x: its direction is the frame's plus 180 deg.
            course_deg = math.degrees((math.radians(frame.yaw_deg) - self._course_rad(pose))
                                      % (2 * math.pi) - math.pi)
            lined_up = off_m <= c.lined_up_m and abs(course_deg) <= c.lined_up_deg
            handed = self._maybe_hand_over(t_s, out, lined_up or x <= 0.0,
                                           self._entry_offset_m(pose), x, course_deg)
            if handed is not None:
                return handed
            if i >= len(pts) - 2 or x < -c.entry_search_m:  # at the path's end
                self._held(self._entry_failure(), t_s)
                return self._hold(out, self.reason or "")
        carrot = self._carrot(s)
        gc = self.guidance.config
        cmd = pursuit_command((x, y), self._course_rad(pose) - math.radians(frame.yaw_deg),
                              (float(carrot[0]), float(carrot[1])),
                              self.turn_speed_m_s, gc.max_heading_change_deg * 3,
                              gc.max_yaw_rate_deg_s * 2)
        return replace(out, command=cmd, phase=self.phase.value, halted=None)

    def _progress(self, x: float, y: float) -> tuple[int, float]:
        """The path point the boat at lane coordinates (x, y) has reached, and how far off
        the path it is: the nearest point ahead of the last one (a window, so that the
        bulb's crossing of itself is never taken for a jump ahead)."""
        assert self.plan is not None
        pts, arc, i0 = self.plan.points, self.plan.arc_m, self._progress_i
        window = np.flatnonzero((arc >= arc[i0]) &
                                (arc <= arc[i0] + 2.0 * self.config.lookahead_m))
        d = np.hypot(pts[window, 0] - x, pts[window, 1] - y)
        self._progress_i = int(window[np.argmin(d)])
        return self._progress_i, float(d.min())

    def _carrot(self, s_m: float) -> np.ndarray:
        """The pursuit's aim, a look-ahead along the path from arc length ``s_m`` (past
        the path's end: beyond it, straight on)."""
        assert self.plan is not None
        pts, arc, ahead = self.plan.points, self.plan.arc_m, self.config.lookahead_m
        j = int(np.searchsorted(arc, s_m + ahead))
        if j < len(pts):
            return pts[j]
        last = pts[-1] - pts[-2]
        return pts[-1] + last / max(float(np.hypot(*last)), 1e-9) * ahead

    def _turn_speed_in(self, water_m_s: float) -> float:
        """The turn's speed in a current of ``water_m_s``: at least
        ``CURRENT_TURN_SPEED_RATIO`` times it, up to the cruise speed."""
        c = self.config
        return min(max(c.turn_speed_m_s, CURRENT_TURN_SPEED_RATIO * water_m_s),
                   max(self.guidance.config.cruise_speed_m_s, c.turn_speed_m_s))

    def _carried_by(self) -> str:
        """", carried by a 0.20 m/s current from 350 deg": what the turn's drift says of
        the water, for the operator of a pass held off its path (empty for a current
        too weak to tell, or headings not yet spread enough to tell it)."""
        c = self._drift.current_ne()
        if c is None or float(np.hypot(*c)) < MIN_REPORTED_CURRENT_M_S:
            return ""
        from_deg = math.degrees(math.atan2(-c[1], -c[0])) % 360.0
        return f", carried by a {float(np.hypot(*c)):.2f} m/s current from {from_deg:.0f} deg"

    def _fitted_line(self, line: LaneLine | None) -> LaneLine | None:
        """The finished lane's centre line fitted (least squares, principal axis) to
        where it was seen over its last ``LINE_FIT_M`` metres: one frame's direction
        is good to about a degree, which is 9 cm at the far side of a 5 m headland, a
        fit over 10 m of points to a tenth of that. ``line`` (the last frame's) when
        too little of the lane was seen."""
        if line is None or len(self._seen) < 3:
            return line
        pts = np.array([(n, e) for _, n, e in self._seen])
        r = math.radians(line.yaw_deg)
        along = (pts - pts[-1]) @ np.array([math.cos(r), math.sin(r)])
        pts = pts[along >= -LINE_FIT_M]
        if np.ptp(pts @ np.array([math.cos(r), math.sin(r)])) < LINE_FIT_MIN_M:
            return line
        centre = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - centre)
        d = vt[0] if vt[0] @ np.array([math.cos(r), math.sin(r)]) > 0 else -vt[0]
        # The fitted line's point abeam the last one seen.
        last = np.array([line.north_m, line.east_m])
        abeam = centre + ((last - centre) @ d) * d
        return LaneLine(float(abeam[0]), float(abeam[1]),
                        math.degrees(math.atan2(d[1], d[0])) % 360.0, line.t_s)

    @staticmethod
    def _course_rad(pose: VehiclePose) -> float:
        """The direction the boat goes over ground (its heading when nearly at rest).

        The pursuit steers the course, not the heading, onto the carrot: in a current
        the boat then crabs as much as the water needs. Steering the heading, it sat
        atan(e / L) = asin(c / v) off the path, 0.25-0.35 m downstream in 0.15 m/s at
        0.5 m/s on the twin: in the neighbour lane when the rows came into view."""
        if math.hypot(pose.vn_m_s, pose.ve_m_s) < COURSE_MIN_SPEED_M_S:
            return math.radians(pose.yaw_deg)
        return math.atan2(pose.ve_m_s, pose.vn_m_s)

    def _enter_next_lane(self, t_s: float) -> None:
        """Guidance's lane becomes the planned next one (the rows to look for)."""
        assert self.frame is not None and self.plan is not None
        line = self.frame.next_lane(self.plan.step_m, self.plan.side, t_s)
        self._disputed_m = None
        self.guidance.enter_lane(line, self._current_m_s, self._current_sd_m_s(t_s))
        self._tracked_frames = 0
        self._entry_xte_m = None
        self._lanes_disagreed = False

    def _current_sd_m_s(self, t_s: float) -> float:
        """How well the current is known entering the next lane: as the last lane's
        observer left it, grown by its random walk over the turn (m/s)."""
        if self._current_known is None:
            return INITIAL_CURRENT_SD_M_S
        t0, sd = self._current_known
        walk = self.guidance.config.current_walk_m_s
        return min(math.sqrt(sd * sd + walk * walk * max(t_s - t0, 0.0)),
                   INITIAL_CURRENT_SD_M_S)

    def _entry_failure(self) -> str:
        """Why the new lane was not entered by the entry path's end."""
        if self._disputed_m is not None:
            return f"{abs(self._disputed_m) * 100:.0f} cm off plan"
        if self._lanes_disagreed:
            return f"lane {self.lane + 2} ambiguous: its rows jump a lane frame to frame"
        return f"rows not found in lane {self.lane + 2}"

    def _entry_offset_m(self, pose: VehiclePose) -> float | None:
        """Distance across the rows from the planned next lane to the lane vision
        tracks, abeam the boat (None before vision has a line)."""
        tracked, planned = self.guidance.lane, self.guidance.lanes.planned
        if tracked is None or planned is None:
            return None
        along, _ = tracked.to_lane(pose.north_m, pose.east_m)
        return planned.to_lane(*tracked.to_ned(along, 0.0))[1]

    def saw_frame(self, out: GuidanceOutput) -> None:
        """A frame's own guidance output (with its measurement): while following, keep
        where the lane's centre line was seen; while entering, count the frames in a
        row whose measurement of the new lane guidance accepted."""
        line = self.guidance.lane
        if self.guidance.position_jumps != self._jumps:  # the local frame moved under them
            self._jumps = self.guidance.position_jumps
            self._seen.clear()
        # Only once committed: a boat seeking its lane moves it a spacing when it drifts
        # over a row (twin, 0.2 m rows: a third of the first lane's line seen in the lane
        # it left put the next lane's prediction half a lane off).
        if self.phase is Phase.FOLLOWING and line is not None and \
                self.guidance.lanes.state is LaneState.COMMITTED and out.estimate.accepted and \
                (not self._seen or self._seen[-1][0] != line.t_s):
            self._seen.append((line.t_s, line.north_m, line.east_m))
            del self._seen[:-LINE_FIT_POINTS]
        if self.phase is not Phase.ENTERING:
            return
        est, m = out.estimate, out.measurement
        if m is None or est.xte_m is None or not est.accepted or \
                m.confidence < self.guidance.config.min_confidence:
            self._tracked_frames, self._entry_xte_m = 0, None
            return
        lanes = self.guidance.lanes
        same_lane = lanes.same_lane(m.xte_m, est.xte_m) and \
            (self._entry_xte_m is None or lanes.same_lane(m.xte_m, self._entry_xte_m))
        self._tracked_frames = self._tracked_frames + 1 if same_lane else 1
        self._entry_xte_m = m.xte_m
        self._lanes_disagreed |= not same_lane

    def _maybe_hand_over(self, t_s: float, out: GuidanceOutput, ready: bool,
                         offset_m: float | None, before_rows_m: float, course_deg: float
                         ) -> GuidanceOutput | None:
        """Vision takes over once it has tracked the new lane for ``entry_frames`` and
        the boat is ``ready``: lined up on the entry (or among the rows already)."""
        if self._tracked_frames < self.config.entry_frames or not ready:
            return None
        limit_m = self.config.entry_max_offset_lanes * self.guidance.config.row_spacing_m
        if offset_m is not None and abs(offset_m) > limit_m:
            self._disputed_m = offset_m
            return None
        if self.turns:
            self.turns[-1] = replace(self.turns[-1], entry_offset_m=offset_m,
                                     entry_before_rows_m=before_rows_m,
                                     entry_course_deg=course_deg)
        self.guidance.lanes.entered()
        self._end_turn("entered", t_s)
        self._seen.clear()  # the last lane's line
        self.lane += 1
        self._set_phase(Phase.FOLLOWING, t_s)
        return replace(out, phase=self.phase.value)
