import math

import numpy as np
import pytest

from paddypilot.guidance import (
    CameraConfig,
    Controller,
    Guidance,
    GuidanceConfig,
    GuidanceFilter,
    ImageRow,
    RowState,
    VehiclePose,
    measure,
    pure_pursuit,
    stanley,
)
from paddypilot.guidance.lane_lock import LaneState
from paddypilot.sim.dataset import SynthCamera
from paddypilot.sim.field import FieldLayout, generate_field
from paddypilot.sim.levels import appearance_for
from paddypilot.sim.render import FieldPose, frame_truth, render_frame
from paddypilot.vision import CropRowDetector

# -- control law signs ------------------------------------------------------------------------
# (xte, heading): lane to the right / left of the vehicle, vehicle pointing toward / away.
QUADRANTS = [
    (+0.1, +5.0, +1),  # lane right, rows point right: turn right
    (+0.1, -3.0, +1),  # lane right, pointing a little toward it... (xte term wins)
    (-0.1, -5.0, -1),  # lane left, rows point left: turn left
    (-0.1, +3.0, -1),  # lane left, pointing a little away: turn left
]


@pytest.mark.parametrize(("xte", "hdg", "sign"), QUADRANTS)
def test_stanley_sign_in_all_quadrants(xte, hdg, sign):
    assert math.copysign(1, stanley(hdg, xte, 0.8, 1.5, 0.3)) == sign


@pytest.mark.parametrize(("xte", "hdg", "sign"), QUADRANTS)
def test_pure_pursuit_sign_in_all_quadrants(xte, hdg, sign):
    assert math.copysign(1, pure_pursuit(hdg, xte, 1.2)) == sign


def test_on_the_line_no_correction_and_heading_term_alone():
    assert stanley(0.0, 0.0, 1.0, 1.5, 0.3) == 0.0
    assert stanley(7.0, 0.0, 1.0, 1.5, 0.3) == pytest.approx(7.0)
    assert pure_pursuit(0.0, 0.0, 1.0) == pytest.approx(0.0)
    # Pure pursuit, lane 0.5 m right with lookahead 1 m: target at 30 deg.
    assert pure_pursuit(0.0, 0.5, 1.0) == pytest.approx(30.0)


def test_controller_saturates_and_rate_limits():
    cfg = GuidanceConfig(max_heading_change_deg=20.0, max_yaw_rate_deg_s=10.0,
                         max_yaw_accel_deg_s2=20.0)
    ctl = Controller(cfg)
    c0 = ctl.command(0.0, 0.0, 0.0, 1.0)
    c1 = ctl.command(0.1, 40.0, 0.5, 1.0)
    assert c1.heading_change_deg == 20.0
    assert c1.yaw_rate_deg_s == pytest.approx(c0.yaw_rate_deg_s + 2.0)  # 20 deg/s^2 x 0.1 s
    for k in range(2, 20):
        c = ctl.command(0.1 * k, 40.0, 0.5, 1.0)
    assert c.yaw_rate_deg_s == 10.0


def test_speed_falls_with_confidence_and_error():
    ctl = Controller(GuidanceConfig(cruise_speed_m_s=1.0))
    full = ctl.command(0.0, 0.0, 0.0, 1.0).speed_m_s
    low = Controller(GuidanceConfig(cruise_speed_m_s=1.0)).command(0.0, 0.0, 0.0, 0.4).speed_m_s
    off = Controller(GuidanceConfig(cruise_speed_m_s=1.0)).command(0.0, 0.0, 0.08, 1.0).speed_m_s
    assert full == pytest.approx(1.0)
    assert 0.3 <= low < full and 0.3 <= off < full


# -- projection agrees with the renderer ---------------------------------------------------------
def truth_rows(truth, lane):
    left, right = truth.rows[lane], truth.rows[lane + 1]
    return [ImageRow(r.x_at(0.0), r.x_bottom, r.y_top, r.y_bottom, 20, 0.0)
            for r in (left, right)]


@pytest.mark.parametrize("pose", [FieldPose(1.0, -0.05, 0.0), FieldPose(1.0, 0.08, 6.0),
                                  FieldPose(2.0, -0.1, -8.0)])
def test_true_rows_project_to_the_true_pose(pose):
    lay = FieldLayout(n_rows=9)
    fld = generate_field(lay, appearance_for("weak"), 2)
    cam = SynthCamera().model(640, 480)
    t = frame_truth(fld, cam, pose)
    lane = next(i for i in range(len(t.rows) - 1)
                if t.rows[i].x_bottom <= 319.5 <= t.rows[i + 1].x_bottom)
    left, right = truth_rows(t, lane)
    m = measure(left, right, cam, row_spacing_m=lay.row_spacing_m)
    assert m.heading_err_deg == pytest.approx(t.heading_err_deg, abs=1e-6)
    assert m.xte_m == pytest.approx(t.xte_m, abs=1e-6)
    assert m.row_spacing_m == pytest.approx(lay.row_spacing_m, rel=1e-6)
    assert m.factors["parallel"] == pytest.approx(1.0)
    assert m.factors["spacing"] == pytest.approx(1.0)


@pytest.mark.slow
def test_detected_rows_recover_the_pose_when_confident():
    # Render at known poses, detect, project: every measurement the confidence lets
    # through is within 1 deg and 3 cm; the confidence lets most frames through.
    cam = SynthCamera().model(640, 480)
    min_conf = GuidanceConfig().min_confidence
    confident = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        lay = FieldLayout(n_rows=11)
        fld = generate_field(lay, appearance_for("weak"), seed)
        pose = FieldPose(1.5, lay.lane_centre_y_m(5) + rng.uniform(-0.08, 0.08),
                         rng.uniform(-6, 6))
        t = frame_truth(fld, cam, pose)
        det = CropRowDetector().detect(render_frame(fld, cam, pose, rng))
        if det.guidance is None:
            continue
        m = measure(det.lane[0], det.lane[1], cam,
                    row_spacing_m=lay.row_spacing_m)
        if m.confidence < min_conf:
            continue
        confident += 1
        assert abs(m.heading_err_deg - t.heading_err_deg) < 1.0, seed
        assert abs(m.xte_m - t.xte_m) < 0.03, seed
    assert confident >= 6


# -- filter -------------------------------------------------------------------------------------
def meas(xte=0.0, hdg=0.0, conf=0.9):
    from paddypilot.guidance import Measurement

    return Measurement(hdg, xte, 0.3, conf, {})


def test_filter_coasts_then_declares_loss_at_configured_time():
    f = GuidanceFilter(GuidanceConfig(lost_after_s=0.5))
    for k in range(10):
        assert f.step(0.1 * k, meas(0.05)).state is RowState.TRACKING
    t0 = 0.9
    states = [f.step(t0 + 0.1 * k, None).state for k in range(1, 8)]
    # 0.1 .. 0.4 s without rows: coasting; at 0.5 s: lost.
    assert states[:4] == [RowState.COASTING] * 4
    assert states[4] is RowState.LOST
    est = f.step(t0 + 0.8, None)
    assert est.state is RowState.LOST and est.xte_m is None


def test_filter_rejects_an_outlier_and_follows_a_real_change():
    f = GuidanceFilter(GuidanceConfig(reset_after_outliers=3))
    for k in range(20):
        f.step(0.1 * k, meas(0.02, 1.0))
    e = f.step(2.0, meas(0.25, 1.0))  # one wild frame
    assert e.outlier and not e.accepted and abs(e.xte_m - 0.02) < 0.01
    for k in range(1, 4):
        e = f.step(2.0 + 0.1 * k, meas(0.25, 1.0))  # it persists: believe it
    assert e.accepted and abs(e.xte_m - 0.25) < 1e-9


@pytest.mark.parametrize(("spacing_m", "noise_m"), [(0.2, 0.02), (0.3, 0.02), (2.5, 2.5 / 15)])
def test_the_cross_track_noise_grows_with_wide_rows(spacing_m, noise_m):
    # Vine rows 2.5 m apart: where a row is found scatters by a share of the spacing,
    # and a frame 20 cm off the track is not a wild one (a real drone clip: 2 cm of
    # noise gated 5.5 % of its frames out, 14 cm off); paddy rows keep their 2 cm.
    from paddypilot.guidance import Measurement

    c = GuidanceConfig(row_spacing_m=spacing_m)
    assert c.xte_noise_at_spacing_m == pytest.approx(noise_m)
    f = GuidanceFilter(c)
    for k in range(20):
        f.step(0.1 * k, Measurement(0.0, 0.0, spacing_m, 0.7, {}))
    e = f.step(2.0, Measurement(0.0, 0.2, spacing_m, 0.7, {}))
    assert e.outlier is (spacing_m < 1.0)


def test_filter_time_never_runs_backwards():
    f = GuidanceFilter()
    f.step(1.0, meas())
    e = f.step(0.5, meas())
    assert f.out_of_order == 1 and e.t_s == 1.0


def test_low_confidence_is_not_used():
    f = GuidanceFilter(GuidanceConfig(min_confidence=0.45))
    assert f.step(0.0, meas(conf=0.2)).state is RowState.SEARCHING


def test_pipeline_stops_when_rows_are_lost():
    cam = SynthCamera().model(640, 480)
    g = Guidance(cam, GuidanceConfig(lost_after_s=0.3))
    lay = FieldLayout(n_rows=9)
    t = frame_truth(generate_field(lay, appearance_for("weak"), 2), cam,
                    FieldPose(1.0, lay.lane_centre_y_m(4) + 0.05, 2.0))
    lane = next(i for i in range(len(t.rows) - 1)
                if t.rows[i].x_bottom <= 319.5 <= t.rows[i + 1].x_bottom)
    rows = truth_rows(t, lane)
    out = g.update_from_rows(0.0, [], (rows[0], rows[1]), 640, 480)
    assert out.command.speed_m_s > 0 and out.command.heading_change_deg < 0
    assert g.tick(0.2).estimate.state is RowState.TRACKING  # between frames
    out = g.step(0.4, None)
    assert out.estimate.state is RowState.LOST and out.command.speed_m_s == 0.0


def test_camera_config_needs_intrinsics_and_validates():
    with pytest.raises(ValueError, match="intrinsics"):
        CameraConfig(height_m=1.5, pitch_deg=60.0)
    with pytest.raises(ValueError, match="pitch_deg"):
        CameraConfig(height_m=1.5, pitch_deg=95.0, hfov_deg=60.0)
    c = CameraConfig(height_m=1.5, pitch_deg=30.0, pitch_reference="from_vertical", hfov_deg=60)
    assert c.model().pitch_deg == 60.0


@pytest.mark.parametrize("level", ["weak", "strong"])
@pytest.mark.slow
def test_no_crop_frames_never_give_usable_guidance(level):
    # Duckweed-only water and the headland past the last plant can give the detector
    # phantom "rows"; on the ground they are not a lattice at the row spacing, so
    # guidance never uses them.
    cam = SynthCamera().model(640, 480)
    det = CropRowDetector()
    cases = [(FieldLayout(n_rows=1, row_length_m=0.01, headland_m=4.0),
              appearance_for(level, duckweed_cover=0.4, weeds_per_m2=0.0), FieldPose(-1, 0, 0)),
             (FieldLayout(row_length_m=4.0, headland_m=5.0), appearance_for(level),
              FieldPose(4.5, 0.1, 3.0))]
    g = Guidance(cam, GuidanceConfig(row_spacing_m=0.3))
    for lay, app, pose in cases:
        for seed in range(3):
            fld = generate_field(lay, app, seed)
            d = det.detect(render_frame(fld, cam, pose, np.random.default_rng(seed)))
            m = g.measure_rows(d.lane_rows, d.lane, 640, 480)  # as the loop measures
            assert m is None or m.confidence < g.config.min_confidence


def test_lane_lock_follows_the_tracked_lane_across_a_row():
    from paddypilot.guidance import Measurement

    cam = SynthCamera().model(640, 480)
    g = Guidance(cam, GuidanceConfig(row_spacing_m=0.30))
    g.filter.step(0.0, Measurement(0.0, 0.14, 0.3, 0.9, {}))
    g.lanes.state = LaneState.COMMITTED  # under way along this lane
    # The boat drifted onto the row: the camera now sees the next lane, 0.30 m over.
    m = g.lock_lane(Measurement(0.0, 0.145 - 0.30, 0.3, 0.9, {}))
    assert m.xte_m == pytest.approx(0.145) and g.lane_shifts == 1
    # A change that is not a whole lane is passed through.
    m = g.lock_lane(Measurement(0.0, 0.0, 0.3, 0.9, {}))
    assert m.xte_m == 0.0 and g.lane_shifts == 1


def test_lane_is_the_one_around_the_boat_not_the_bottom_centre_pixel():
    # 14 cm right of the lane centre and turned 8 deg further right: the bottom-centre
    # pixel sees the next lane (the image's central line is lane 5's), while the boat is
    # still in its own lane 4.
    lay = FieldLayout(n_rows=9)
    fld = generate_field(lay, appearance_for("weak"), 2)
    cam = SynthCamera().model(640, 480)
    pose = FieldPose(1.0, lay.lane_centre_y_m(4) + 0.14, 8.0)
    t = frame_truth(fld, cam, pose)
    assert t.lane == 5
    rows = [ImageRow(r.x_at(0.0), r.x_bottom, r.y_top, r.y_bottom, 20, 0.0) for r in t.rows]
    g = Guidance(cam, GuidanceConfig(row_spacing_m=lay.row_spacing_m))
    (left, right), ground, _others, span = g.choose_lane(rows, cam)
    assert span == 1
    m = measure(left, right, cam, row_spacing_m=lay.row_spacing_m)
    assert measure(left, right, cam, row_spacing_m=lay.row_spacing_m, ground=ground) == m
    assert m.xte_m == pytest.approx(-0.14, abs=1e-6)  # the lane it is in: to its left


@pytest.mark.parametrize("missed", ["right", "both"])
def test_a_lane_whose_rows_were_missed_is_measured_between_the_rows_either_side(missed):
    # The boat 5 cm right of lane 4's centre, turned 3 deg: its lane's right row (or
    # both of its rows) missed, as where gaps in both rows leave every second row.
    from paddypilot.guidance.measurement import project_rows

    lay = FieldLayout(n_rows=9)
    fld = generate_field(lay, appearance_for("weak"), 2)
    cam = SynthCamera().model(640, 480)
    t = frame_truth(fld, cam, FieldPose(1.0, lay.lane_centre_y_m(4) + 0.05, 3.0))
    rows = [ImageRow(r.x_at(0.0), r.x_bottom, r.y_top, r.y_bottom, 20, 0.0) for r in t.rows]
    g = Guidance(cam, GuidanceConfig(row_spacing_m=lay.row_spacing_m))
    whole = g.measure_rows(rows, None, 640, 480)
    assert whole.factors["span"] == 1.0 and whole.xte_m == pytest.approx(-0.05, abs=0.005)
    offsets = [gl.lateral_offset_m() for gl in project_rows(rows, cam, 480)]
    s = lay.row_spacing_m
    lane_rows = {"right": lambda o: 0 <= o < s, "both": lambda o: -s < o < s}[missed]
    kept = [r for r, o in zip(rows, offsets, strict=True) if not lane_rows(o)]
    assert len(kept) == len(rows) - (1 if missed == "right" else 2)
    m = g.measure_rows(kept, None, 640, 480)
    span = 2 if missed == "right" else 3
    assert m.factors["span"] == pytest.approx(1 / span)
    assert m.xte_m == pytest.approx(whole.xte_m, abs=0.005)
    assert m.heading_err_deg == pytest.approx(whole.heading_err_deg, abs=0.3)
    assert m.row_spacing_m == pytest.approx(s, rel=0.03)
    assert m.confidence == pytest.approx(whole.confidence / span, rel=0.1)
    assert m.confidence >= g.config.min_confidence
    # Rows half a spacing off the lattice are no lane of this field: a pair of rows
    # span - 1/2 spacings apart fails the spacing check as one lane 1/2 off would.
    (left, right), ground, _, chosen_span = g.choose_lane(kept, cam)
    assert chosen_span == span
    off = measure(left, right, cam, row_spacing_m=m.row_spacing_m * span / (span - 0.5),
                  ground=ground, span=span - 1)
    assert off.factors["spacing"] < 0.01


def test_lane_line_in_the_local_frame_round_trips_and_moves_with_the_vehicle():
    from paddypilot.guidance.types import LaneLine

    # Vehicle at (10, 5) heading 30 deg; rows point 4 deg right of it, lane 0.1 m right.
    lane = LaneLine.from_estimate(VehiclePose(10.0, 5.0, 30.0), 4.0, 0.10, 0.0)
    assert lane.yaw_deg == pytest.approx(34.0)
    assert lane.xte_from(VehiclePose(10.0, 5.0, 30.0)) == pytest.approx(0.10)
    # 2 m along the lane the error is the same; 0.25 m to its right it is 0.15 m left.
    r = math.radians(34.0)
    along = VehiclePose(10.0 + 2 * math.cos(r), 5.0 + 2 * math.sin(r), 34.0)
    assert lane.xte_from(along) == pytest.approx(0.10)
    right = VehiclePose(10.0 - 0.25 * math.sin(r), 5.0 + 0.25 * math.cos(r), 34.0)
    assert lane.xte_from(right) == pytest.approx(-0.15)


def test_lane_memory_finds_the_own_lane_after_drifting_over_a_row():
    # Rows run north (field x = north, field y = east). The boat tracks lane 4, loses the
    # rows, drifts east over the row into lane 5 while stopped, then sees rows again.
    lay = FieldLayout(n_rows=9, row_length_m=15.0)
    fld = generate_field(lay, appearance_for("weak"), 2)
    cam = SynthCamera().model(640, 480)
    s = lay.row_spacing_m

    def rows_at(pose: FieldPose) -> list[ImageRow]:
        t = frame_truth(fld, cam, pose)
        return [ImageRow(r.x_at(0.0), r.x_bottom, r.y_top, r.y_bottom, 20, 0.0)
                for r in t.rows]

    def run(with_pose: bool, forget: bool = False, gap_s: float = 2.0,
            moved_m: float = 0.0) -> tuple:
        g = Guidance(cam, GuidanceConfig(row_spacing_m=s))
        y0 = lay.lane_centre_y_m(4) - 0.05
        t = 0.0
        for i in range(10):  # tracking lane 4, 5 cm left of its centre
            pose = FieldPose(1.0 + 0.05 * i, y0, 0.0)
            g.update_from_rows(t, rows_at(pose), None, 640, 480,
                               VehiclePose(pose.x_m, pose.y_m, 0.0) if with_pose else None)
            t += 0.1
        lost = g.step(t + gap_s, None)
        assert lost.estimate.state is RowState.LOST
        if forget:
            g.forget_lane()
        y1 = lay.row_y_m[5] + 0.04  # 4 cm past the row between lanes 4 and 5
        pose = FieldPose(1.5 + moved_m, y1, 0.0)
        assert frame_truth(fld, cam, pose).lane == 5
        out = g.update_from_rows(t + gap_s + 0.1, rows_at(pose), None, 640, 480,
                                 VehiclePose(pose.x_m, pose.y_m, 0.0) if with_pose else None)
        return out.estimate.xte_m, g.lane_restores, lay.lane_centre_y_m(4) - y1

    xte, restores, own = run(with_pose=True)
    assert xte == pytest.approx(own, abs=0.01) and restores == 1  # lane 4, to the west
    xte, restores, own = run(with_pose=False)
    assert xte == pytest.approx(own + s, abs=0.01) and restores == 0  # lane 5 is taken
    xte, _, own = run(with_pose=True, forget=True)  # the operator took over meanwhile
    assert xte == pytest.approx(own + s, abs=0.01)
    xte, _, own = run(with_pose=True, gap_s=40.0)  # too long ago to trust
    assert xte == pytest.approx(own + s, abs=0.01)
    xte, _, own = run(with_pose=True, moved_m=10.0)  # lifted 10 m back along the rows
    assert xte == pytest.approx(own + s, abs=0.01)


def test_lattice_error_is_zero_on_the_lattice_and_grows_off_it():
    from paddypilot.guidance.measurement import GroundLine, lattice_error

    fwd = np.array([1.0, 0.0])
    centre = GroundLine(np.array([0.0, 0.05]), fwd)  # lane centre 5 cm to the right

    def row(offset_m: float) -> GroundLine:
        return GroundLine(np.array([0.5, offset_m]), fwd)

    on = [row(0.05 + 0.15 + 0.30), row(0.05 - 0.15 - 0.60)]  # next row right, two left
    assert lattice_error(centre, on, 0.30, 1.0) == pytest.approx(0.0, abs=1e-9)
    assert lattice_error(centre, [], 0.30, 1.0) == 0.0
    midway = [row(0.05 + 0.30)]  # a line in the middle of the next lane
    assert lattice_error(centre, midway, 0.30, 1.0) == pytest.approx(0.5)
    # Measured across the lane where the rows are seen: a lane turned 10 deg.
    d = np.array([math.cos(math.radians(10)), math.sin(math.radians(10))])
    n = np.array([-d[1], d[0]])
    turned_centre = GroundLine(np.zeros(2), d)
    turned = [GroundLine(0.45 * n + 0.3 * d, d)]  # 1.5 spacings right, 0.3 m ahead
    assert lattice_error(turned_centre, turned, 0.30, 1.0) == pytest.approx(0.0, abs=1e-9)


def test_the_lattice_asks_for_equal_spacing_and_leaves_the_scale_to_the_spacing_factor():
    """Rows evenly spaced 15 % wider than configured (a camera a few percent high, or
    pitched off): with two other rows or more the fitted lattice holds them (the lane's
    width is the spacing factor's to judge), where the configured lattice puts the rows
    next to the lane 0.225 spacings off. A phantom line between rows fails either way."""
    from paddypilot.guidance.measurement import GroundLine, lattice_error

    fwd = np.array([1.0, 0.0])
    centre = GroundLine(np.array([0.0, 0.0]), fwd)

    def row(offset_m: float) -> GroundLine:
        return GroundLine(np.array([0.5, offset_m]), fwd)

    wide = 0.30 * 1.15
    lane = (row(-wide / 2), row(wide / 2))
    others = [row(-1.5 * wide), row(1.5 * wide)]  # the rows next to the lane's
    assert lattice_error(centre, others, 0.30, 1.0, lane) == pytest.approx(0.0, abs=1e-9)
    configured = lattice_error(centre, others, 0.30, 1.0)  # no lane rows: not fitted
    assert configured == pytest.approx(0.225)  # (1.5 * 1.15 - 0.5) spacings from 1
    # A line in the middle of the next lane, among rows on the lattice: off by half a
    # spacing, which no spacing fits (residual standard error over 4 - 2 degrees).
    phantom = lattice_error(centre, [row(-1.5 * wide), row(wide), row(1.5 * wide)], 0.30,
                            1.0, lane)
    assert phantom > 0.2
    # One other row: on the lattice of the lane's own width, and a line in the middle
    # of the next lane fails there.
    assert lattice_error(centre, [row(1.5 * wide)], 0.30, 1.0, lane) == pytest.approx(0.0)
    assert lattice_error(centre, [row(wide)], 0.30, 1.0, lane) == pytest.approx(0.5)


@pytest.mark.parametrize("width_ratio", [0.75, 0.78])
def test_evenly_spaced_rows_fit_the_lattice_however_far_the_lane_is_off_its_spacing(
        width_ratio):
    """A camera a few degrees off its model (a drone's vineyard clip: lanes 20 % narrow)
    or a low forward one pitched off (4 % per degree on a rover's recording): rows two
    and three spacings out, their indices rounded at the configured spacing, took their
    neighbours' and the lattice failed rows evenly spaced. Indexed from the lane's own
    width too, they fit."""
    from paddypilot.guidance.measurement import GroundLine, lattice_error

    fwd = np.array([1.0, 0.0])
    centre = GroundLine(np.array([0.0, 0.0]), fwd)

    def row(offset_m: float) -> GroundLine:
        return GroundLine(np.array([0.5, offset_m]), fwd)

    w = 0.30 * width_ratio
    lane = (row(-w / 2), row(w / 2))
    others = [row(sign * (k + 0.5) * w) for k in (1, 2, 3) for sign in (-1, 1)]
    assert lattice_error(centre, others, 0.30, 1.0, lane) == pytest.approx(0.0, abs=1e-9)
    # ... and a phantom line midway in the next lane still fails.
    assert lattice_error(centre, [*others, row(w)], 0.30, 1.0, lane) > 0.2


# -- a pitching, rolling hull ----------------------------------------------------------------
@pytest.mark.parametrize(("roll", "pitch"), [(0.0, 8.5), (0.0, -8.5), (5.0, 3.0)])
def test_rows_seen_from_a_pitched_hull_give_the_truth_only_with_its_attitude(roll, pitch):
    # Waves pitch SITL's motorboat by +-8.5 deg. The image of the rows from the tilted
    # camera, projected through the camera at that attitude, gives the true pose; through
    # the level camera it does not.
    lay = FieldLayout(n_rows=9)
    fld = generate_field(lay, appearance_for("weak"), 2)
    level = SynthCamera().model(640, 480)
    tilted = level.with_hull_attitude(roll, pitch)
    pose = FieldPose(1.0, lay.lane_centre_y_m(4) + 0.06, 3.0)
    truth = frame_truth(fld, level, pose)  # errors of the pose, whatever the camera
    t = frame_truth(fld, tilted, pose)
    rows = [ImageRow(r.x_at(0.0), r.x_bottom, r.y_top, r.y_bottom, 20, 0.0) for r in t.rows]
    g = Guidance(level, GuidanceConfig(row_spacing_m=lay.row_spacing_m))
    on_hull = g.measure_rows(rows, None, 640, 480, VehiclePose(0, 0, 0, roll_deg=roll,
                                                                pitch_deg=pitch))
    assert on_hull.xte_m == pytest.approx(truth.xte_m, abs=1e-6)
    assert on_hull.heading_err_deg == pytest.approx(truth.heading_err_deg, abs=1e-6)
    assert on_hull.row_spacing_m == pytest.approx(lay.row_spacing_m, rel=1e-6)
    level_view = g.measure_rows(rows, None, 640, 480)
    # The hull turns about the control point on the water, so the cross-track error
    # there barely moves (< 2 mm); the spacing and heading of the rows ahead do.
    assert abs(level_view.xte_m - truth.xte_m) < 0.003
    assert abs(level_view.row_spacing_m - lay.row_spacing_m) > 0.004
    assert abs(level_view.heading_err_deg - truth.heading_err_deg) > 0.25


def _rows_seen_rolled(roll_deg: float, phantom: bool = False):
    """A 25 deg camera's view of 15 rows from a hull rolled ``roll_deg``, as image rows
    (below the horizon), with a phantom line midway in the lane right of the boat's;
    the level camera, and the truth of the pose."""
    from dataclasses import replace

    lay = FieldLayout(n_rows=15)
    fld = generate_field(lay, appearance_for("weak"), 2)
    level = replace(SynthCamera().model(640, 480), pitch_deg=25.0)
    rolled = level.with_hull_attitude(roll_deg, 0.0)
    pose = FieldPose(1.0, lay.lane_centre_y_m(7) + 0.06, 3.0)
    seen = frame_truth(fld, rolled, pose)
    top = rolled.horizon_row_px() + 60
    rows = sorted((ImageRow(r.x_at(0.0), r.x_bottom, max(r.y_top, top), r.y_bottom, 20, 0.0)
                   for r in seen.rows), key=lambda r: r.x_bottom)
    if phantom:
        i = next(k for k, r in enumerate(rows) if r.x_bottom > 319.5)
        a, b = rows[i], rows[i + 1]
        rows.insert(i + 1, ImageRow((a.x_top + b.x_top) / 2, (a.x_bottom + b.x_bottom) / 2,
                                    a.y_min_px, a.y_max_px, 20, 0.0))
    return rows, level, frame_truth(fld, level, pose), lay.row_spacing_m


def test_a_frame_without_the_hulls_attitude_is_measured_at_the_roll_its_rows_fit():
    """Replayed footage has no hull attitude: a camera rolled 5 deg off its model
    squeezes one side of the ground picture. Measured at the roll within
    ``unknown_roll_deg`` that makes the most confident lane, the frame gives the truth;
    a frame with the hull's attitude is measured at that attitude only."""
    rows, level, truth, spacing = _rows_seen_rolled(5.0)
    mount = Guidance(level, GuidanceConfig(row_spacing_m=spacing)).measure_rows(
        rows, None, 640, 480)
    assert abs(mount.xte_m - truth.xte_m) > 1e-3  # (at the mount's roll it is off)
    g = Guidance(level, GuidanceConfig(row_spacing_m=spacing, unknown_roll_deg=6.0))
    searched = g.measure_rows(rows, None, 640, 480)
    assert searched.xte_m == pytest.approx(truth.xte_m, abs=2e-4)
    assert searched.heading_err_deg == pytest.approx(truth.heading_err_deg, abs=5e-3)
    assert searched.confidence > mount.confidence
    on_hull = g.measure_rows(rows, None, 640, 480, VehiclePose(0, 0, 0))  # level, it says
    assert on_hull.confidence == pytest.approx(mount.confidence)
    assert on_hull.xte_m == pytest.approx(mount.xte_m)


def test_the_roll_searched_does_not_even_out_a_phantom_line():
    # A line midway in the next lane stays off the lattice at every roll tried.
    rows, level, _, spacing = _rows_seen_rolled(5.0, phantom=True)
    g = Guidance(level, GuidanceConfig(row_spacing_m=spacing, unknown_roll_deg=8.0))
    assert g.measure_rows(rows, None, 640, 480).factors["lattice"] < 0.5


# -- the lane line in the local frame ---------------------------------------------------------
def _line_errors(n, e, yaw, theta_deg, d_m):
    """(xte, heading error) of a vehicle at (n, e, yaw) to the line at distance d_m from
    the origin along the right normal of direction theta_deg."""
    th = math.radians(theta_deg)
    return d_m - (-n * math.sin(th) + e * math.cos(th)), theta_deg - yaw


def test_lane_line_filter_recovers_a_line_seen_from_a_moving_vehicle():
    from paddypilot.guidance.tracker import LaneLineFilter

    theta, d = 30.0, 0.4
    f = LaneLineFilter(0.02, 0.5)
    rng = np.random.default_rng(1)
    r = (0.01**2, math.radians(0.5) ** 2)  # variances: m^2, rad^2
    for k in range(60):  # along the line at 0.8 m/s, weaving a little
        s = 0.08 * k
        n = s * math.cos(math.radians(theta)) + 0.05 * math.sin(k / 5)
        e = s * math.sin(math.radians(theta)) - 0.3
        yaw = theta + 5 * math.sin(k / 7)
        pose = VehiclePose(n, e, yaw)
        xte, he = _line_errors(n, e, yaw, theta, d)
        if k == 0:
            f.start(0.0, pose, xte, he, 0.02**2, 1.0)
        else:
            f.predict(0.1 * k)
            f.update(pose, xte + rng.normal(0, 0.01), he + rng.normal(0, 0.5), r)
    assert f.theta_deg == pytest.approx(theta, abs=0.3)
    far = VehiclePose(10.0, 2.0, 12.0)  # anywhere: the line, not the last frame
    want = _line_errors(10.0, 2.0, 12.0, theta, d)
    got = f.errors(far)
    assert got[0] == pytest.approx(want[0], abs=0.02) and got[1] == pytest.approx(want[1],
                                                                                  abs=0.3)


def test_between_frames_the_errors_follow_the_vehicle_s_reported_motion():
    from paddypilot.guidance import Measurement

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    g.step(0.0, Measurement(0.0, 0.05, 0.3, 0.9, {}), VehiclePose(0.0, 0.0, 0.0))
    # 0.1 s later the boat is 2 cm further right and turned 3 deg right; no new frame.
    out = g.tick(0.1, VehiclePose(0.08, 0.02, 3.0))
    assert out.estimate.line
    assert out.estimate.xte_m == pytest.approx(0.03, abs=1e-9)
    assert out.estimate.heading_err_deg == pytest.approx(-3.0, abs=1e-9)
    assert out.command.heading_change_deg < 0 < out.command.speed_m_s  # back left
    # Without a pose the same frames use the error filters, and say so.
    blind = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    assert not blind.step(0.0, Measurement(0.0, 0.05, 0.3, 0.9, {})).estimate.line


def test_line_of_sight_law():
    from paddypilot.guidance.control import line_of_sight

    assert line_of_sight(0.0, 0.0, 1.4) == 0.0
    assert line_of_sight(2.0, 0.0, 1.4) == pytest.approx(2.0)
    assert line_of_sight(0.0, 1.4, 1.4) == pytest.approx(45.0)
    assert line_of_sight(-3.0, -0.14, 1.4) == pytest.approx(-3.0 - math.degrees(
        math.atan(0.1)))
    # With the heading loop's lag L the law aims from e + L sin(psi_e): a course that
    # takes the boat further out is answered before the offset it leads to.
    assert line_of_sight(0.0, 0.07, 1.4, 0.53) == line_of_sight(0.0, 0.07, 1.4)
    out = line_of_sight(-8.0, -0.067, 1.4, 0.53)
    assert out == pytest.approx(-8.0 - math.degrees(math.atan(
        (0.067 + 0.53 * math.sin(math.radians(8.0))) / 1.4)))
    assert out < line_of_sight(-8.0, -0.067, 1.4) - 3.0
    # Heading back in on a course that closes the offset within L: the cross-track
    # term vanishes, and it turns only to the lane's direction.
    assert line_of_sight(math.degrees(math.asin(0.067 / 0.53)), -0.067, 1.4, 0.53) == \
        pytest.approx(math.degrees(math.asin(0.067 / 0.53)))


def test_a_cross_current_is_measured_at_rest_and_headed_into():
    from paddypilot.guidance import Measurement

    # Lane runs north; the water carries the boat east (to the lane's right) at 0.15 m/s
    # while it has no way on: it must head left of the lane by asin(0.15 / 0.8).
    cfg = GuidanceConfig(cruise_speed_m_s=0.8)
    g = Guidance(SynthCamera().model(640, 480), cfg)
    for k in range(30):
        pose = VehiclePose(0.0, 0.015 * k, 0.0, vn_m_s=0.0, ve_m_s=0.15)
        out = g.step(0.1 * k, Measurement(0.0, -0.015 * k + 0.3 * (k > 15), 0.3, 0.9, {}),
                     pose)  # drifting over a row after 1.5 s: the same water
    assert g.current_across_m_s == pytest.approx(0.15, abs=0.005)
    u = out.command.speed_m_s
    assert out.crab_deg == pytest.approx(-math.degrees(math.asin(0.15 / u)), abs=0.2)
    # Under way at 0.8 m/s heading 10.8 deg left, going straight north: nothing more.
    # The camera sees the lane still; the EKF's velocity, dragged by a GPS glitch, says
    # it slides east at 0.5 m/s more: vision decides the current (from the EKF's
    # velocity it would be 0.65 m/s); only the speed along the heading, u, is the EKF's.
    he = math.degrees(math.asin(0.15 / 0.8))
    glitching = VehiclePose(2.0, 0.0, -he, vn_m_s=0.8 * math.cos(math.radians(he)),
                            ve_m_s=0.0 + 0.5)
    for k in range(40):
        g.step(3.0 + 0.1 * k, Measurement(he, 0.0, 0.3, 0.9, {}), glitching)
    u = glitching.forward_speed_m_s
    assert g.current_across_m_s == pytest.approx(u * math.sin(math.radians(he)), abs=0.005)
    assert g.current_across_m_s == pytest.approx(0.15, abs=0.03)


def test_the_lane_follows_a_drifting_boat_until_it_makes_way():
    from paddypilot.guidance import Measurement

    s = 0.30
    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig(row_spacing_m=s))
    at_rest = VehiclePose(0.0, 0.0, 0.0)
    g.step(0.0, Measurement(0.0, -0.12, s, 0.9, {}), at_rest)
    # Drifted over the row before it had steerage: that lane is taken.
    out = g.step(0.1, Measurement(0.0, -0.20 + s, s, 0.9, {}), at_rest)
    assert 0.08 < out.estimate.xte_m < 0.15 and g.lane_shifts == 0  # not -0.20
    moving = VehiclePose(0.0, 0.0, 0.0, vn_m_s=0.8)
    g.step(0.2, Measurement(0.0, 0.10, s, 0.9, {}), moving)
    assert g.lane_committed
    # Under way, a whole-lane jump is the neighbour lane seen: it is moved back.
    out = g.step(0.3, Measurement(0.0, 0.10 - s, s, 0.9, {}), moving)
    assert 0.06 < out.estimate.xte_m < 0.15 and g.lane_shifts == 1  # not -0.20


def test_it_stops_where_the_rows_were_last_seen():
    from paddypilot.guidance import Measurement

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    end_m = 5.0
    outs = []
    for k in range(70):  # along the rows at 0.8 m/s; they end 5 m ahead of the start
        n = 0.08 * k
        pose = VehiclePose(n, 0.0, 0.0, vn_m_s=0.8)
        seen = min(2.0, end_m - n)
        m = Measurement(0.0, 0.0, 0.3, 0.9, {}, seen) if seen > 0.2 else None
        outs.append((n, g.step(0.1 * k, m, pose)))
    moving = [n for n, o in outs if o.command.speed_m_s > 0]
    # Told to stop the braking distance before the end (0.8 x 0.3 s + 0.8^2 / 2 at 1 m/s/s).
    assert max(moving) == pytest.approx(end_m - 0.56, abs=0.1)
    stopped = [o for n, o in outs if n > end_m]
    assert stopped and all(o.end_of_rows or not o.estimate.valid for o in stopped)
    assert all(o.command.speed_m_s == 0.0 for o in stopped)


def test_rows_that_run_out_of_the_view_are_no_end_at_a_few_frames_a_second():
    """At 2 frames a second (a loaded companion on SITL) the median of where the last
    frames' view ended trails the boat by 1.6 m: with a 1.7 m view that stopped it
    mid-lane. Rows seen to the image's edge say the rows go on."""
    from paddypilot.guidance import Measurement

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    end_m, view_m, dt = 12.0, 1.7, 0.5
    outs = []
    for k in range(40):
        n = 0.8 * dt * k
        pose = VehiclePose(n, 0.0, 0.0, vn_m_s=0.8)
        seen = min(view_m, end_m - n)
        m = Measurement(0.0, 0.0, 0.3, 0.9, {}, seen, seen == view_m) if seen > 0.2 else None
        outs.append((n, g.step(dt * k, m, pose)))
        for j in range(1, 5):  # commands at 10 Hz between the frames, from the pose
            n_j = n + 0.8 * 0.1 * j
            outs.append((n_j, g.tick(dt * k + 0.1 * j, VehiclePose(n_j, 0.0, 0.0,
                                                                   vn_m_s=0.8))))
    moving = [n for n, o in outs if o.command.speed_m_s > 0]
    # Told to stop the braking distance before the end, within a command's travel.
    assert max(moving) == pytest.approx(end_m - 0.56, abs=0.1)
    assert all(o.command.speed_m_s == 0.0 for n, o in outs if n > end_m)


def _run_to_the_end(frame, speed_m_s, frames, dt_s=0.1):
    """A boat along a lane at ``speed_m_s``, a frame every ``dt_s``: ``frame(k, n)`` is
    frame k's measurement at n m along (None: no rows); the guidance and its
    (n, output) per frame."""
    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    outs = []
    for k in range(frames):
        n = speed_m_s * dt_s * k
        pose = VehiclePose(n, 0.0, 0.0, vn_m_s=speed_m_s)
        outs.append((n, g.step(dt_s * k, frame(k, n), pose)))
    return g, outs


@pytest.mark.parametrize(("strays", "ends_until_m", "weed_end_m"),
                         [((83, 86), 0.9, None), ((84, 86, 87), 0.8, None),
                          ((83, 84, 86), 0.9, 0.65)])
def test_frames_that_see_the_rows_go_on_do_not_outvote_the_end_seen_before(
        strays, ends_until_m, weed_end_m):
    """Near the end at strong interference most frames give no rows; the few that do
    see a weed in line with a row up to the top of the image, "the rows go on": on SITL
    (0.3 m rows) two such frames after a run of frames without rows, on the twin three
    out of four right after the end was seen. Each time the boat coasted 1.2-1.3 m past
    the end on them and lost the rows. On the twin (0.3 m, strong) the middle one of
    three such frames instead saw its row end at a weed ``weed_end_m`` past the end: the
    short window's median was that far end, and the boat stopped 0.76 m past the end.
    The end the frames before saw still stops it."""
    from paddypilot.guidance import Measurement

    end_m, view_m = 5.0, 1.7

    def frame(k, n):
        seen = min(view_m, end_m - n)
        if n < end_m - ends_until_m:
            return Measurement(0.0, 0.0, 0.3, 0.9, {}, seen, seen == view_m)
        if weed_end_m is not None and k == strays[len(strays) // 2]:
            return Measurement(0.0, 0.0, 0.3, 0.4, {}, end_m + weed_end_m - n, False)
        if k in strays:  # 0.6-0.8 m before the end: a stray says they go on
            return Measurement(0.0, 0.0, 0.3, 0.4, {}, view_m, True)
        return None

    g, outs = _run_to_the_end(frame, 0.5, 160)
    moving = [n for n, o in outs if o.command.speed_m_s > 0]
    # Told to stop the braking distance before the end (0.5 x 0.3 s + 0.5^2 / 2 at 1 m/s/s).
    assert max(moving) == pytest.approx(end_m - 0.275, abs=0.1)
    assert g.finished


def test_it_commits_to_the_lane_it_is_in_when_it_makes_way():
    from paddypilot.guidance import Measurement

    s = 0.30
    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig(row_spacing_m=s))
    # Drifting at rest, the tracked lane's centre slid to 16 cm left: the boat is past
    # the row, in the next lane, when it gets steerage.
    g.step(0.0, Measurement(0.0, -0.16, s, 0.9, {}), VehiclePose(0.0, 0.0, 0.0))
    out = g.step(0.1, Measurement(0.0, -0.165, s, 0.9, {}), VehiclePose(0.0, 0.0, 0.0,
                                                                         vn_m_s=0.8))
    assert g.lane_committed and out.estimate.xte_m == pytest.approx(0.135, abs=0.01)
    assert g.lane_shifts == 0


def test_a_dark_camera_stops_the_boat_but_a_faltering_detector_coasts_on():
    from paddypilot.guidance import Measurement

    cfg = GuidanceConfig(lost_after_s=1.0, coast_seen_rows_s=4.0)

    def run(frames_keep_coming: bool):
        g = Guidance(SynthCamera().model(640, 480), cfg)
        out = None
        for k in range(40):  # 0.8 m/s; the rows go on 2 m ahead, tracked for 1 s
            pose = VehiclePose(0.08 * k, 0.0, 0.0, vn_m_s=0.8)
            t = 0.1 * k
            if k < 10:
                out = g.step(t, Measurement(0.0, 0.0, 0.3, 0.9, {}, 20.0), pose)
            elif frames_keep_coming:
                out = g.step(t, None, pose)  # frames, but no rows in them
            else:
                out = g.tick(t, pose)  # no frames at all
            if k == 25:
                return out
        return out

    assert run(frames_keep_coming=True).estimate.valid  # 1.6 s without rows: coasting
    assert not run(frames_keep_coming=False).estimate.valid  # 1.6 s without frames: lost


def test_a_faltering_detector_coasts_no_further_than_the_rows_were_seen():
    from paddypilot.guidance import Measurement

    g = Guidance(SynthCamera().model(640, 480),
                 GuidanceConfig(lost_after_s=1.0, coast_seen_rows_s=4.0))
    valid = []
    for k in range(40):  # 0.8 m/s; the rows run out of the view 1.2 m ahead for 1 s
        pose = VehiclePose(0.08 * k, 0.0, 0.0, vn_m_s=0.8)
        m = Measurement(0.0, 0.0, 0.3, 0.9, {}, 1.2, True) if k < 10 else None
        valid.append(g.step(0.1 * k, m, pose).estimate.valid)
    # Last seen from x = 0.72 m, up to x = 1.92 m: passed at k = 24, 1.5 s later.
    assert all(valid[10:24])
    assert not any(valid[25:])
    assert not g.finished  # the rows were not seen to end: lost, not finished


def test_rows_that_shrink_out_of_the_view_before_their_end_seen_stop_the_boat_there():
    """As on SITL (0.2 m rows, 0.45 m/s): the rows leave the detector 0.75 m before the
    end the frames saw, and the last two frames that find them see them 0.35 m short of
    it. The boat coasts to the end and stops there, finished (a field pass turns), not
    lost a tenth of a metre before its stopping distance."""
    from paddypilot.guidance import Measurement

    end_m, view_m = 5.0, 1.7

    def frame(_k, n):
        left = end_m - n
        if left <= 0.75:
            return None
        seen = min(view_m, left - (0.35 if left < 0.85 else 0.0))
        return Measurement(0.0, 0.0, 0.3, 0.9, {}, seen, seen == view_m)

    g, outs = _run_to_the_end(frame, 0.45, 140)
    moving = [n for n, o in outs if o.command.speed_m_s > 0]
    stopped = next(o for _, o in outs if o.command.speed_m_s == 0)
    # Stopped its braking distance before the end (0.45 x 0.3 s + 0.45^2 / 2 at 1 m/s/s),
    # at the end of the rows.
    assert stopped.end_of_rows and g.finished
    assert max(moving) == pytest.approx(end_m - 0.236, abs=0.06)


@pytest.mark.parametrize("end_seen", [False, True])
def test_only_an_end_seen_stops_a_boat_that_stops_further_than_it_sees(end_seen):
    # 1.7 m/s: the stop takes 2 m (0.3 s and 1 m/s/s), the camera sees 1.7 m ahead.
    from paddypilot.guidance import Measurement

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    for k in range(30):
        x = 0.17 * k
        pose = VehiclePose(x, 0.0, 0.0, vn_m_s=1.7)
        # The rows run out of the view 1.7 m ahead, or are seen to end at x = 6 m.
        m = Measurement(0.0, 0.0, 0.3, 0.9, {}, 6.0 - x, False) if end_seen else \
            Measurement(0.0, 0.0, 0.3, 0.9, {}, 1.7, True)
        out = g.step(0.1 * k, m, pose)
    assert g.lane_committed
    assert g.finished is end_seen
    assert (out.command.speed_m_s == 0.0) is end_seen


def test_a_jump_of_the_reported_position_moves_the_lane_not_the_boat():
    from paddypilot.guidance import Measurement

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    for k in range(10):  # along the lane at 0.8 m/s, 2 cm left of its centre
        pose = VehiclePose(0.08 * k, -0.02, 0.0, vn_m_s=0.8)
        g.step(0.1 * k, Measurement(0.0, 0.02, 0.3, 0.9, {}), pose)
        g.tick(0.1 * k + 0.05, VehiclePose(0.08 * k + 0.04, -0.02, 0.0, vn_m_s=0.8))
    # The EKF takes a GPS glitch: the reported position leaps 0.5 m east (across the rows).
    out = g.tick(1.0, VehiclePose(0.8, 0.48, 0.0, vn_m_s=0.8))
    assert g.position_jumps == 1
    assert out.estimate.xte_m == pytest.approx(0.02, abs=0.005)  # not -0.48: no dash
    assert abs(out.command.heading_change_deg) < 2.0
    # Ordinary motion, even brisk, is not a jump.
    g.tick(1.05, VehiclePose(0.85, 0.49, 3.0, vn_m_s=0.8, ve_m_s=0.2))
    assert g.position_jumps == 1


def test_where_the_rows_ended_is_no_news_after_a_blind_spell():
    from paddypilot.guidance import Measurement

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    for k in range(10):  # rows seen 2 m ahead, all along
        pose = VehiclePose(0.08 * k, 0.0, 0.0, vn_m_s=0.8)
        g.step(0.1 * k, Measurement(0.0, 0.0, 0.3, 0.9, {}, 2.0), pose)
    # Blind for 6 s (the link dropped: no pose), the boat went on 4.7 m; rows again.
    out = g.step(6.9, Measurement(0.0, 0.0, 0.3, 0.9, {}, 2.0),
                 VehiclePose(5.5, 0.0, 0.0, vn_m_s=0.8))
    assert out.halted is None and out.command.speed_m_s > 0


def test_the_line_is_tracked_once_the_pose_comes_even_if_the_first_frames_lacked_it():
    from paddypilot.guidance import Measurement

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    assert not g.step(0.0, Measurement(0.0, 0.05, 0.3, 0.9, {})).estimate.line
    out = g.step(0.1, Measurement(0.0, 0.05, 0.3, 0.9, {}), VehiclePose(0.0, 0.0, 0.0))
    assert out.estimate.line and g.filter.line is not None


def test_a_glimpse_the_filter_would_not_use_neither_moves_nor_loses_the_lane():
    """A measurement below min_confidence (rows seen askew at a turn's end) two lanes
    from the remembered line must not hold the boat as 'lane lost', nor shift the lane;
    one the filter would use, that far off, is the lane lost."""
    from paddypilot.guidance.types import LaneLine

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    pose = VehiclePose(0.0, 0.0, 0.0, 0.5, 0.0)
    g.lanes.lane = LaneLine(0.0, 0.0, 0.0, 0.0)  # the lane's centre under the boat
    g.lanes.state = LaneState.COMMITTED
    glimpse = meas(xte=0.6, conf=0.5 * g.config.min_confidence)
    assert g.lock_lane(glimpse, 0.1, pose) is glimpse
    assert not g.lane_lost and g.lane_restores == 0
    assert g.lock_lane(meas(xte=0.6), 0.2, pose) is None and g.lane_lost


def test_entering_a_planned_lane_takes_the_rows_nearest_its_predicted_line():
    """A boat swung 0.17 m off a planned lane's predicted line (beyond half a lane) sees
    the neighbour's centre 0.04 m away: 0.7 lanes from the prediction, outside the lock's
    whole-lane tolerance. The planned lane is the one nearest the prediction: the
    measurement is moved one lane over, to it."""
    from paddypilot.guidance.types import LaneLine

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    pose = VehiclePose(0.0, 0.0, 0.0, 0.5, 0.0)
    g.enter_lane(LaneLine(0.0, 0.17, 0.0, 0.0))  # the planned centre 0.17 m to the right
    m = g.lock_lane(meas(xte=-0.04), 0.1, pose)
    assert m is not None and m.xte_m == pytest.approx(-0.04 + 0.30)
    assert not g.lane_lost


def test_between_lanes_nothing_is_locked_restored_or_remembered():
    """A field pass in the headland and the turn follows no lane: rows seen askew there
    neither 'restore' the finished lane (on SITL a dozen times a turn, each told to the
    ground station) nor become a lane memory; entering the next lane locks again."""
    from paddypilot.guidance.types import LaneLine

    g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
    pose = VehiclePose(0.0, 0.0, 0.0, 0.5, 0.0)
    g.lanes.lane = LaneLine(0.0, 0.0, 0.0, 0.0)  # the finished lane's centre under the boat
    g.lanes.state = LaneState.COMMITTED
    g.leave_lane()
    askew = meas(xte=0.3)  # a lane off the finished one's line
    assert g.lock_lane(askew, 0.1, pose) is askew
    g.step(0.2, askew, pose)
    assert g.lane is None and g.lane_restores == 0 and not g.lane_lost
    g.enter_lane(LaneLine(0.0, 0.0, 0.0, 0.3))
    assert not g.between_lanes
    m = g.lock_lane(meas(xte=0.3), 0.4, pose)  # the neighbour of the planned lane
    assert m is not None and m.xte_m == pytest.approx(0.0)
    assert g.lane_restores == 0  # finding a planned lane's rows is no drift undone


@pytest.mark.parametrize("distance_m", [0.3, 2.0, 5.0])
def test_the_speed_that_stops_within_a_distance_stops_there(distance_m):
    from paddypilot.guidance.rows_end import speed_stopping_within_m, stopping_distance_m

    cfg = GuidanceConfig(stop_decel_m_s2=0.8, stop_latency_s=0.4)
    v = speed_stopping_within_m(distance_m, cfg)
    assert v > 0 and stopping_distance_m(v, cfg) == pytest.approx(distance_m)


def test_a_planned_lane_takes_the_rows_nearest_its_predicted_line_until_handed_over():
    from paddypilot.guidance.measurement import Measurement
    from paddypilot.guidance.types import LaneLine, VehiclePose
    from paddypilot.sim.world import synthetic_camera

    g = Guidance(synthetic_camera(), GuidanceConfig(row_spacing_m=0.25))
    plan = LaneLine(0.0, 0.0, 0.0, 0.0)  # the next lane runs north along east 0
    g.enter_lane(plan)
    g.lanes.tracked(LaneLine(0.0, 0.17, 0.0, 1.0))  # vision's line walked 0.17 m right
    assert g.lanes.state is LaneState.PLANNED  # until the pass hands the lane over
    # Out of the turn 0.2 m right of the plan, the boat is in the neighbour lane, whose
    # centre (east 0.25) the camera sees 0.05 m to its right: the planned lane is the
    # one nearest its predicted line, 0.2 m to the left, whatever the tracked line says.
    boat = VehiclePose(north_m=1.0, east_m=0.2, yaw_deg=0.0, roll_deg=0.0, pitch_deg=0.0,
                       vn_m_s=0.5, ve_m_s=0.0)
    seen = Measurement(heading_err_deg=0.0, xte_m=0.05, row_spacing_m=0.25, confidence=0.6,
                       factors={})
    assert g.lanes.lock(seen, 1.1, boat).xte_m == pytest.approx(-0.2)
    g.lanes.entered()
    assert g.lanes.state is LaneState.COMMITTED and g.lanes.planned is None


def test_the_water_known_from_the_last_lane_stands_until_the_lane_is_handed_over():
    """A boat still turning onto its planned lane sees the rows askew and late: on the
    twin (0.2 m rows, 0.1 m/s across, seed 2) the frames of the entry read its crossing
    at half the true rate, the observer took the rest for water (0.105 -> 0.22 m/s
    before the hand-over), the law crabbed 16 deg for 8 and the boat went 12.4 cm off a
    0.2 m lane's centre. The same frames after the hand-over are the lane's own."""
    from paddypilot.guidance.types import LaneLine

    def current_after_frames(handed_over: bool) -> float:
        g = Guidance(SynthCamera().model(640, 480), GuidanceConfig())
        g.enter_lane(LaneLine(0.0, 0.0, 0.0, 0.0), current_across_m_s=0.1,
                     current_sd_m_s=0.09)
        if handed_over:
            g.lanes.entered()
        for k in range(10):  # 1 s: heading 15 deg across the lane, the xte read still
            t = 0.1 * k
            pose = VehiclePose(north_m=0.5 * t, east_m=0.0, yaw_deg=0.0, roll_deg=0.0,
                               pitch_deg=0.0, vn_m_s=0.5, ve_m_s=0.0)
            g.step(t, meas(xte=0.0, hdg=15.0), pose)
        return g.current_across_m_s

    assert current_after_frames(handed_over=False) == pytest.approx(0.1)
    assert current_after_frames(handed_over=True) > 0.12  # u sin(h) = 0.13 m/s unexplained


# -- a camera that sees the horizon ----------------------------------------------------------
def test_a_camera_that_sees_the_horizon_asks_its_rows_for_fewer_points():
    # A rover's forward camera 5 deg down: the ground starts under the horizon, 40 % of
    # the way down, and a row's points (one per strip) come from the strips below it.
    from paddypilot.guidance.camera import CameraModel
    from paddypilot.guidance.measurement import FULL_SUPPORT_POINTS, full_support_points

    assert full_support_points(None, 480) == FULL_SUPPORT_POINTS
    assert full_support_points((180.0, 180.0), 360) == pytest.approx(FULL_SUPPORT_POINTS / 2)
    assert full_support_points((360.0, 360.0), 360) == 1.0  # no ground: one point, not 0
    cam = CameraModel.from_hfov(640, 360, 69.0, height_m=0.9, pitch_deg=5.0)
    g = Guidance(cam, GuidanceConfig(row_spacing_m=0.75))
    top = g.ground_top_px(640, 360)
    assert top is not None and 0.35 < min(top) / 360 < 0.6
    # Kept for the frame's camera, and found anew for a hull pitched bow-up.
    assert g.ground_top_px(640, 360) == top
    bow_up = g.ground_top_px(640, 360, VehiclePose(0.0, 0.0, 0.0, pitch_deg=2.0))
    assert bow_up is not None and bow_up[0] > top[0] + 10
    assert g.ground_top_px(640, 360) == top

    def row(y_m):  # the image of the ground line y = y_m, 2 to 8 m ahead
        uv, _ = cam.ground_to_pixels(np.array([[2.0, y_m], [8.0, y_m]]))
        (u0, v0), (u1, v1) = uv
        slope = (u1 - u0) / (v1 - v0)
        return ImageRow(u0 - slope * v0, u0 + slope * (359 - v0), v1, 359.0, points=5)

    m = g.measure_rows([row(-0.375), row(0.375)], None, 640, 360)
    whole_frame = measure(row(-0.375), row(0.375), cam, row_spacing_m=0.75)
    assert m is not None and whole_frame is not None
    assert m.factors["support"] > whole_frame.factors["support"] + 0.15
    assert m.factors["support"] == pytest.approx(
        1 - math.exp(-5 / full_support_points(top, 360)))
