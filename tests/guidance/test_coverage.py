"""Field pass: lane planning, the turn's geometry, and the pass's safety rules."""

import math

import numpy as np
import pytest

from paddypilot.guidance import CoverageConfig, FieldPass, Guidance, GuidanceConfig
from paddypilot.guidance.config import GPS_FIX_LABELS
from paddypilot.guidance.control import SteeringCommand, pursuit_command
from paddypilot.guidance.current import INITIAL_CURRENT_SD_M_S
from paddypilot.guidance.filter import Estimate, RowState
from paddypilot.guidance.lane_lock import LaneState
from paddypilot.guidance.measurement import Measurement
from paddypilot.guidance.turns import lane_offsets_m, plan_turn, turn_depth_m, turn_side
from paddypilot.guidance.types import GuidanceOutput, LaneLine, Phase, VehiclePose
from paddypilot.sim.world import synthetic_camera


# -- planning ------------------------------------------------------------------------------
def test_turns_alternate_so_the_lanes_march_to_one_side():
    assert [turn_side(i, "right") for i in range(4)] == [1, -1, 1, -1]
    assert [turn_side(i, "left") for i in range(4)] == [-1, 1, -1, 1]
    assert lane_offsets_m(4, 1, 0.3, "right") == pytest.approx([0.0, 0.3, 0.6, 0.9])
    assert lane_offsets_m(3, 2, 0.3, "left") == pytest.approx([0.0, -0.6, -1.2])


def _curvature(points):
    d = np.diff(points, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    ds = np.hypot(*d.T)
    return np.diff(heading) / ds[1:], heading


@pytest.mark.parametrize("step_m, side, kind", [(0.3, 1, "bulb"), (0.6, -1, "bulb"),
                                                (3.0, 1, "u"), (2.6, -1, "u")])
def test_a_turn_ends_in_the_next_lane_headed_back_and_never_turns_tighter_than_planned(
        step_m, side, kind):
    radius, headland, search = 1.3, 5.0, 3.0
    plan = plan_turn(step_m, side, radius, headland, search)
    assert plan.kind == kind
    end = plan.points[-1]
    assert end == pytest.approx([-search, side * step_m], abs=1e-6)
    k, heading = _curvature(plan.points)
    assert np.abs(k).max() <= 1 / radius * 1.01
    assert heading[-1] - heading[0] == pytest.approx(side * math.pi, abs=0.02)
    # It stays inside the headland, reaching exactly its far edge, and starts and ends on
    # the lane's line (x along it, y across).
    assert plan.points[:, 0].max() == pytest.approx(headland, abs=0.01)
    assert plan.points[0] == pytest.approx([0.0, 0.0])
    assert turn_depth_m(step_m, radius) < headland


def test_a_headland_too_short_for_the_turn_is_a_clear_error():
    with pytest.raises(ValueError, match=r"needs .* m of headland.*lane_step of at least 9"):
        CoverageConfig(lanes=2, headland_m=3.0).check_fits(0.3)
    CoverageConfig(lanes=2, lane_step=9, headland_m=3.0).check_fits(0.3)  # a U-turn fits
    CoverageConfig(lanes=1, headland_m=0.5).check_fits(0.3)  # no turn at all
    with pytest.raises(ValueError, match="start_lane"):
        CoverageConfig(lanes=2, start_lane=3)
    with pytest.raises(ValueError, match="start_lane"):
        CoverageConfig(lanes=2, start_lane=0)  # lanes count from 1


def test_pure_pursuit_turns_towards_the_carrot():
    left = pursuit_command((0.0, 0.0), 0.0, (1.0, -1.0), 0.5, 90.0, 60.0)
    assert left.heading_change_deg == pytest.approx(-45.0)
    assert left.yaw_rate_deg_s < 0 and left.speed_m_s == 0.5
    ahead = pursuit_command((0.0, 0.0), 0.0, (1.0, 0.0), 0.5, 90.0, 60.0)
    assert ahead.heading_change_deg == pytest.approx(0.0) and ahead.yaw_rate_deg_s == 0.0


# -- the pass --------------------------------------------------------------------------------
def _output(t_s, halted=None, state=RowState.TRACKING, measured=False, xte_m=0.0,
            estimated_xte_m=0.0):
    est = Estimate(t_s, state, 0.0 if state is RowState.TRACKING else None,
                   estimated_xte_m if state is RowState.TRACKING else None, 0.6, measured,
                   False)
    m = None
    if measured:
        m = Measurement(heading_err_deg=0.0, xte_m=xte_m, row_spacing_m=0.3, confidence=0.6,
                        factors={})
    return GuidanceOutput(m, est, SteeringCommand(0.0, 0.0, 0.0 if halted else 0.8),
                          rows_left_m=0.2, halted=halted)


def _pose(x, y, yaw_deg, speed=0.5, water_ne=(0.0, 0.0)):
    """A pose going ``speed`` over ground along its heading (as Rover holds it), carried
    across its heading by the water's ``water_ne`` (m/s)."""
    r = math.radians(yaw_deg)
    h, n = np.array([math.cos(r), math.sin(r)]), np.array([-math.sin(r), math.cos(r)])
    v = speed * h + (np.asarray(water_ne) @ n) * n
    return VehiclePose(north_m=x, east_m=y, yaw_deg=yaw_deg, roll_deg=0.0, pitch_deg=0.0,
                       vn_m_s=float(v[0]), ve_m_s=float(v[1]))


def _pass_at_the_end_of_lane_1(**kw):
    """A two-lane pass whose boat reaches the end of the rows at north 10 m, heading
    north along a lane centred on east 0."""
    guidance = Guidance(synthetic_camera(), GuidanceConfig())
    guidance.lanes.lane = LaneLine(0.0, 0.0, 0.0, 0.0)
    fp = FieldPass(CoverageConfig(**({"lanes": 2} | kw)), guidance)
    out = fp.steer(10.0, _pose(9.8, 0.0, 0.0), _output(10.0, halted="end of rows"))
    assert fp.phase is Phase.HEADLAND and out.steers and out.halted is None
    return fp, guidance


def _drive_along(fp, t0, until_s, frames=None, water_ne=(0.0, 0.0), entry_yaw_off_deg=0.0):
    """Move a perfect boat along the pass's path at its speed; ``frames(t)`` gives the
    frame output seen at t (or None); ``water_ne`` shows in its velocity only; entering,
    the boat goes ``entry_yaw_off_deg`` off the path's direction (still on the path)."""
    frame, plan = fp.frame, fp.plan
    arc = plan.arc_m
    t, out = t0, None
    while t < until_s:
        t += 0.1
        s = min((t - t0) * fp.config.turn_speed_m_s + 0.2, arc[-1])
        i = min(int(np.searchsorted(arc, s)), len(arc) - 2)
        (x0, y0), (x1, y1) = plan.points[i], plan.points[i + 1]
        yaw = frame.yaw_deg + math.degrees(math.atan2(y1 - y0, x1 - x0))
        n, e = frame.to_ned(x0, y0)
        if frames is not None and (seen := frames(t)) is not None:
            fp.saw_frame(seen)
        if fp.phase is Phase.ENTERING:
            yaw += entry_yaw_off_deg
        out = fp.steer(t, _pose(n, e, yaw, water_ne=water_ne),
                       _output(t, state=RowState.LOST))
        if fp.phase in (Phase.HELD, Phase.FOLLOWING, Phase.DONE):
            break
    return t, out


def test_the_pass_turns_into_the_planned_lane_and_hands_over_to_vision():
    fp, guidance = _pass_at_the_end_of_lane_1()
    phases = []

    def frames(t):
        phases.append(fp.phase)
        return _output(t, measured=True) if fp.phase is Phase.ENTERING else None

    _drive_along(fp, 10.0, 80.0, frames)
    assert fp.phase is Phase.FOLLOWING and fp.lane == 1, (fp.phase, fp.reason)
    assert Phase.TURNING in phases and Phase.ENTERING in phases
    assert fp.turns[-1].outcome == "entered"
    # Guidance looks for the next lane 0.3 m to the right (east), running south.
    assert guidance.lane is not None and guidance.lane_committed
    assert fp.lanes_completed == 1


@pytest.mark.parametrize("course_off_deg", [6.0, -6.0, 12.0, -12.0])
def test_vision_takes_over_before_the_rows_only_with_the_course_lined_up(course_off_deg):
    # lined_up_deg (8): a boat still swinging out of the turn is handed over only once
    # among the rows; the turn log says where and at what course it was.
    fp, _ = _pass_at_the_end_of_lane_1()

    def frames(t):
        return _output(t, measured=True) if fp.phase is Phase.ENTERING else None

    _drive_along(fp, 10.0, 80.0, frames, entry_yaw_off_deg=course_off_deg)
    turn = fp.turns[-1]
    assert fp.phase is Phase.FOLLOWING and turn.outcome == "entered", (fp.phase, fp.reason)
    # The course is signed as the heading error: positive, the lane runs to its right.
    assert turn.entry_course_deg == pytest.approx(-course_off_deg, abs=0.5)
    if abs(course_off_deg) <= fp.config.lined_up_deg:
        assert turn.entry_before_rows_m > 0.5  # as soon as it tracked the lane
    else:
        assert turn.entry_before_rows_m <= 0.0  # only among the rows


def _enter_with_rows_off_the_plan(offset_m):
    """Drive the turn; while entering, vision tracks a lane ``offset_m`` across the rows
    from the planned one."""
    fp, guidance = _pass_at_the_end_of_lane_1()

    def frames(t):
        if fp.phase is not Phase.ENTERING:
            return None
        plan = guidance.lanes.planned
        n, e = plan.to_ned(0.0, offset_m)
        guidance.lanes.lane = LaneLine(n, e, plan.yaw_deg, t)
        return _output(t, measured=True)

    _drive_along(fp, 10.0, 120.0, frames)
    return fp


def test_the_pass_records_how_far_the_rows_lay_from_the_planned_lane():
    fp = _enter_with_rows_off_the_plan(0.05)
    assert fp.phase is Phase.FOLLOWING and fp.turns[-1].outcome == "entered"
    assert fp.turns[-1].entry_offset_m == pytest.approx(0.05)


def test_rows_near_half_a_lane_off_the_plan_hold_the_pass_rather_than_guess():
    # 0.14 m of a 0.3 m spacing: the position and the rows disagree on the lane.
    fp = _enter_with_rows_off_the_plan(-0.14)
    assert fp.phase is Phase.HELD and fp.reason == "14 cm off plan", fp.reason
    assert fp.lane == 0 and fp.turns[-1].entry_offset_m is None  # it entered no lane


@pytest.mark.parametrize("settles", [False, True])
def test_a_boat_entering_over_a_row_hands_over_only_once_it_sees_one_lane(settles):
    # Over the row between two lanes (0.3 m apart) the camera sees the lane on one side,
    # then the other: the measured centre jumps a spacing frame to frame, and a filter
    # handed over on that mix would sit between the lanes (twin, 0.2 m rows: it walked
    # into the wrong one). Only frames that see one lane count; the estimate that follows
    # the measurements lags them.
    fp, _ = _pass_at_the_end_of_lane_1()
    seen = []

    def frames(t):
        if fp.phase is not Phase.ENTERING:
            return None
        seen.append(t)
        xte = -0.14 if len(seen) % 2 or (settles and len(seen) > 6) else 0.16
        return _output(t, measured=True, xte_m=xte, estimated_xte_m=xte)

    _drive_along(fp, 10.0, 120.0, frames)
    if settles:
        assert fp.phase is Phase.FOLLOWING and fp.turns[-1].outcome == "entered"
        assert len(seen) == 6 + fp.config.entry_frames  # the first three in a row that agree
    else:
        assert fp.phase is Phase.HELD and fp.lane == 0, (fp.phase, fp.reason)
        assert fp.reason == "lane 2 ambiguous: its rows jump a lane frame to frame"


def test_a_measurement_the_estimate_does_not_follow_does_not_hand_over():
    fp, _ = _pass_at_the_end_of_lane_1()

    def frames(t):
        return _output(t, measured=True, xte_m=0.1, estimated_xte_m=-0.05) \
            if fp.phase is Phase.ENTERING else None

    _drive_along(fp, 10.0, 120.0, frames)
    assert fp.phase is Phase.HELD and fp.lane == 0, (fp.phase, fp.reason)


def test_the_finished_lane_is_fitted_to_where_it_was_seen_once_committed():
    # A boat that drifts over a row before it makes way seeks the lane it is in: what it
    # saw of the lane it left is not the lane it then follows, and the next lane is
    # planned from the line fitted to this one.
    guidance = Guidance(synthetic_camera(), GuidanceConfig(row_spacing_m=0.2))
    fp = FieldPass(CoverageConfig(lanes=2), guidance)
    for i in range(100):
        t = 0.1 * i
        seeking = i < 30
        guidance.lanes.state = LaneState.SEEKING if seeking else LaneState.COMMITTED
        guidance.lanes.lane = LaneLine(0.1 * i, 0.0 if seeking else 0.2, 0.0, t)
        fp.saw_frame(_output(t, measured=True))
    fp.steer(10.0, _pose(9.9, 0.2, 0.0), _output(10.0, halted="end of rows"))
    assert fp.phase is Phase.HEADLAND
    assert fp.frame.east_m == pytest.approx(0.2, abs=1e-6)
    assert fp.frame.yaw_deg == pytest.approx(0.0, abs=1e-6)


def test_rows_missing_in_the_new_lane_end_in_hold():
    fp, _ = _pass_at_the_end_of_lane_1()
    t, out = _drive_along(fp, 10.0, 120.0)
    assert fp.phase is Phase.HELD and fp.reason == "rows not found in lane 2"
    assert out.halted == "rows not found in lane 2" and not out.steers
    assert out.command.speed_m_s == 0.0
    # It stays held: the operator takes over from here.
    again = fp.steer(t + 1, _pose(0.0, 0.3, 180.0), _output(t + 1, measured=True))
    assert again.halted and not again.steers


def test_a_stale_position_in_the_turn_ends_in_hold():
    fp, _ = _pass_at_the_end_of_lane_1()
    _drive_along(fp, 10.0, 15.0)
    out = fp.steer(15.1, None, _output(15.1, state=RowState.LOST))
    assert fp.phase is Phase.HELD and "position stale" in fp.reason
    assert not out.steers and out.command.speed_m_s == 0.0


@pytest.mark.parametrize("fix", ["3d", "dgps", "rtk_float"])
def test_a_gps_short_of_rtk_fixed_holds_at_the_lanes_end_rather_than_guess_the_next(fix):
    guidance = Guidance(synthetic_camera(), GuidanceConfig(row_spacing_m=0.25))
    guidance.lanes.lane = LaneLine(0.0, 0.0, 0.0, 0.0)
    fp = FieldPass(CoverageConfig(lanes=2), guidance)
    out = fp.steer(10.0, _pose(9.8, 0.0, 0.0), _output(10.0, halted="end of rows"), fix)
    assert fp.phase is Phase.HELD and not out.steers and out.command.speed_m_s == 0.0
    assert fp.reason.startswith(f"GPS {GPS_FIX_LABELS[fix]}, not RTK fixed: the position "
                                "cannot tell 0.25 m lanes apart"), fp.reason
    assert fp.turns[-1].outcome == fp.reason  # the summary's turn log says why
    # The fix a pass asks for is the operator's: with 3D enough, the same boat turns.
    fp = FieldPass(CoverageConfig(lanes=2, min_gps_fix="3d"), guidance)
    fp.steer(10.0, _pose(9.8, 0.0, 0.0), _output(10.0, halted="end of rows"), fix)
    assert fp.phase is Phase.HEADLAND


def _drive_with_fix(fp, t0, until_s, fix):
    """As :func:`_drive_along`, with the GNSS fix ``fix(t)`` the autopilot reports."""
    frame, plan = fp.frame, fp.plan
    t, out = t0, None
    while t < until_s and fp.phase not in (Phase.HELD, Phase.FOLLOWING):
        t += 0.1
        s = min((t - fp.turns[-1].started_s) * fp.config.turn_speed_m_s, plan.arc_m[-1])
        i = min(int(np.searchsorted(plan.arc_m, s)), len(plan.arc_m) - 2)
        (x0, y0), (x1, y1) = plan.points[i], plan.points[i + 1]
        yaw = frame.yaw_deg + math.degrees(math.atan2(y1 - y0, x1 - x0))
        out = fp.steer(t, _pose(*frame.to_ned(x0, y0), yaw), _output(t, state=RowState.LOST),
                       fix(t))
    return t, out


def test_rtk_fixed_or_an_unreported_fix_turns_and_a_fix_lost_in_the_turn_holds():
    for fix in ("rtk_fixed", None):
        fp, _ = _pass_at_the_end_of_lane_1()
        out = fp.steer(10.1, _pose(9.9, 0.0, 0.0), _output(10.1, state=RowState.LOST), fix)
        assert fp.phase is Phase.HEADLAND and out.steers
    # RTK falling to float for a second (a correction late) is ridden out ...
    _drive_with_fix(fp, 10.1, 20.0, lambda t: "rtk_float" if 15.0 <= t < 16.0 else "rtk_fixed")
    assert fp.phase is Phase.TURNING, fp.reason
    # ... RTK lost for good holds the turn once it has been gone 2 s.
    t, out = _drive_with_fix(fp, 20.0, 30.0, lambda t: "3d")
    assert fp.phase is Phase.HELD and fp.reason.startswith("GPS 3D, not RTK fixed")
    assert 22.0 <= t <= 22.3 and not out.steers


def test_a_gps_fix_the_turns_cannot_ask_for_is_refused():
    with pytest.raises(ValueError, match="min_gps_fix must be one of"):
        CoverageConfig(min_gps_fix="rtk")


def test_a_turn_that_overruns_its_time_ends_in_hold():
    fp, _ = _pass_at_the_end_of_lane_1(overrun_factor=1.0, overrun_slack_s=2.0)
    planned_s = fp.plan.length_m / fp.config.turn_speed_m_s
    stuck = _pose(11.0, 0.0, 0.0, speed=0.0)  # on the path, going nowhere (weed, mud)
    t = 10.0
    while fp.phase is not Phase.HELD and t < 10.0 + 3 * planned_s:
        t += 0.5
        out = fp.steer(t, stuck, _output(t, state=RowState.LOST))
    assert fp.reason == "turn overran"
    assert planned_s + 2.0 <= t - 10.0 <= planned_s + 3.0
    assert not out.steers


def test_a_boat_pushed_off_the_turn_path_is_held():
    fp, _ = _pass_at_the_end_of_lane_1(max_path_error_m=0.5)
    out = fp.steer(10.5, _pose(10.0, 1.0, 0.0), _output(10.5, state=RowState.LOST))
    assert fp.phase is Phase.HELD and "off the turn path" in fp.reason and not out.steers


def test_the_operator_taking_over_ends_the_pass():
    fp, _ = _pass_at_the_end_of_lane_1()
    fp.operator_took_over(10.5)
    assert fp.phase is Phase.ENDED and fp.turns[-1].outcome == "operator took over"
    out = fp.steer(11.0, _pose(10.0, 0.0, 0.0), _output(11.0, halted="end of rows"))
    assert out.halted == "end of rows" and fp.phase is Phase.ENDED  # no turn any more


def test_the_last_lane_ends_the_pass_stopped():
    guidance = Guidance(synthetic_camera(), GuidanceConfig())
    fp = FieldPass(CoverageConfig(lanes=3, start_lane=3), guidance)  # resumed in lane 3
    out = fp.steer(5.0, _pose(0.0, 0.0, 0.0), _output(5.0, halted="end of rows"))
    assert fp.phase is Phase.DONE and out.halted == "end of rows" and not out.steers
    assert fp.lanes_completed == 1


def test_a_turn_tells_the_current_from_its_drift_across_the_heading():
    from paddypilot.guidance.current import DriftObserver

    # 0.2 m/s of water from 350 deg (flowing to 170 deg); Rover holds 0.5 m/s over
    # ground along the heading, so only the part across the heading shows.
    c = 0.2 * np.array([math.cos(math.radians(170.0)), math.sin(math.radians(170.0))])
    obs = DriftObserver()
    for _ in range(3):  # a straight line tells nothing across it both ways
        h = np.array([1.0, 0.0])
        v = 0.5 * h + (c - (c @ h) * h)
        obs.add(0.0, *v)
    assert obs.current_ne() is None
    for yaw_deg in np.arange(0.0, 180.0, 5.0):  # half a turn
        y = math.radians(yaw_deg)
        h = np.array([math.cos(y), math.sin(y)])
        v = 0.5 * h + (c - (c @ h) * h)
        obs.add(y, *v)
    assert obs.current_ne() == pytest.approx(c, abs=1e-9)


@pytest.mark.parametrize(("water_m_s", "turn_m_s"), [(0.2, 0.8), (0.1, 0.7)])
def test_a_turn_in_a_current_goes_faster(water_m_s, turn_m_s):
    # 0.2 m/s of water along the rows: the turn at the cruise speed, 0.8 m/s (7 x 0.2
    # capped), not 0.5 (SITL and the twin: carried 1 m off the path and held); 0.1 m/s:
    # 0.7 m/s (SITL, 0.2 m rows: at 0.5 the lane after the turn into the current fell
    # short of 100 % in lane).
    fp, guidance = _pass_at_the_end_of_lane_1(lanes=3)
    assert fp.turn_speed_m_s == 0.5

    def frames(t):
        return _output(t, measured=True) if fp.phase is Phase.ENTERING else None

    t, _ = _drive_along(fp, 10.0, 80.0, frames, water_ne=(-water_m_s, 0.0))
    assert fp.phase is Phase.FOLLOWING and fp.lane == 1, (fp.phase, fp.reason)
    # Already within the first turn, once its heading had swept enough to tell.
    assert fp.turn_speed_m_s == pytest.approx(turn_m_s)
    guidance.lanes.lane = LaneLine(0.0, 0.3, 180.0, t)  # lane 2 runs south
    fp.steer(t + 30, _pose(0.2, 0.3, 180.0), _output(t + 30, halted="end of rows"))
    assert fp.phase is Phase.HEADLAND
    assert fp.turn_speed_m_s == pytest.approx(turn_m_s)
    assert fp.plan is not None and fp.steer(t + 30.1, _pose(0.1, 0.3, 180.0), _output(
        t + 30.1, state=RowState.LOST)).command.speed_m_s == pytest.approx(turn_m_s)


def test_the_next_lane_starts_from_the_current_the_last_one_measured_and_how_well():
    """The water is the same water after the turn: the next lane's observer starts from
    the last lane's current (the other way round) and its uncertainty grown by the walk
    over the turn, not from nothing known."""
    guidance = Guidance(synthetic_camera(), GuidanceConfig())
    guidance.lanes.lane = LaneLine(0.0, 0.0, 0.0, 0.0)
    for k in range(200):  # 20 s along lane 1, carried right at 0.1 m/s: e = -0.1 t
        m = Measurement(heading_err_deg=0.0, xte_m=-0.01 * k, row_spacing_m=0.3,
                        confidence=0.6, factors={})
        guidance._update_current(0.1 * k, m, _pose(0.05 * k, 0.0, 0.0))
    measured, sd = guidance.current_across_m_s, guidance.current_sd_m_s
    assert measured == pytest.approx(0.1, abs=0.01) and sd < 0.05
    fp = FieldPass(CoverageConfig(lanes=2), guidance)
    fp.steer(20.0, _pose(9.8, 0.0, 0.0), _output(20.0, halted="end of rows"))
    entering: list[tuple[float, float, float]] = []

    def frames(t):
        if fp.phase is Phase.ENTERING and not entering:
            entering.append((t, guidance.current_across_m_s, guidance.current_sd_m_s))
        return None

    _drive_along(fp, 20.0, 80.0, frames)
    (t_entered, current, current_sd), = entering
    walk = guidance.config.current_walk_m_s
    assert current == pytest.approx(-measured)
    assert current_sd == pytest.approx(math.sqrt(sd * sd + walk * walk * (t_entered - 20.0)),
                                       rel=0.05)
    assert current_sd < 0.5 * INITIAL_CURRENT_SD_M_S
