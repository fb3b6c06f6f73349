"""The rows' vanishing point held near the horizon the camera model gives."""

import math

import numpy as np
import pytest

from paddypilot.guidance import Guidance, GuidanceConfig
from paddypilot.guidance.camera import CameraModel
from paddypilot.guidance.types import VehiclePose
from paddypilot.sim.dataset import SynthCamera, drive_frames
from paddypilot.sim.field import FieldLayout, generate_field
from paddypilot.sim.levels import appearance_for
from paddypilot.sim.render import FieldPose, render_frame
from paddypilot.sim.world import synthetic_camera
from paddypilot.vision import CropRowDetector, DetectorConfig
from paddypilot.vision.detector import in_vp_band, vp_band_middle


def test_the_band_brackets_the_horizon_and_holds_only_vps_inside_it():
    cam = synthetic_camera()
    g = Guidance(cam, GuidanceConfig(vp_band_deg=5.0))
    upper, lower = g.vp_band_px(640, 480)
    horizon = cam.horizon_row_px(0.0)
    assert upper[0] < horizon < lower[0] and upper[1] < horizon < lower[1]
    assert in_vp_band(np.array([320.0, horizon, 1.0]), (upper, lower), 640)
    assert not in_vp_band(np.array([320.0, -30.0, 1.0]), (upper, lower), 640)  # far below
    assert not in_vp_band(np.array([1.0, 0.0, 0.0]), (upper, lower), 640)  # parallel rows
    mid = vp_band_middle((upper, lower), 640, 300.0)
    assert mid[0] == 300.0 and upper[0] < mid[1] < lower[0]
    assert Guidance(cam, GuidanceConfig(vp_band_deg=0.0)).vp_band_px(640, 480) is None


@pytest.mark.parametrize("pitch_deg", [3.0, 87.0, 90.0])
def test_a_camera_near_the_horizontal_or_the_vertical_has_a_band(pitch_deg):
    # The band's cameras, pitched 5 deg either way, may look up or past the vertical:
    # the band still brackets the horizon (open above when it is out of view).
    cam = CameraModel.from_hfov(640, 480, 60.0, height_m=1.0, pitch_deg=pitch_deg)
    upper, lower = Guidance(cam, GuidanceConfig(vp_band_deg=5.0)).vp_band_px(640, 480)
    horizon = cam.horizon_row_px(0.0)
    assert upper[0] < horizon < lower[0] or horizon == upper[0] == -math.inf
    assert in_vp_band(np.array([320.0, cam.horizon_row_px(), 1.0]), (upper, lower), 640)
    assert in_vp_band(np.array([1.0, 0.0, 0.0]), (upper, lower), 640) == (pitch_deg > 85.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_narrow_rows_stay_tracked_until_their_end_is_near(seed):
    # 0.2 m rows, the boat coming up to their end: with the headland in the top of the
    # view, the short rows fitted a pencil through a VP far below the horizon as well
    # (the lane's rows askew on the water, confidence 0) from 1.6 m (seed 0) or 1.2 m
    # (seed 1) before the end. Within the band they stay tracked until under a metre.
    lay = FieldLayout(row_spacing_m=0.2, n_rows=13, row_length_m=15.0, headland_m=5.0)
    cam = synthetic_camera()
    fld = generate_field(lay, appearance_for("moderate"), seed)
    g = Guidance(cam, GuidanceConfig(row_spacing_m=0.2))
    det = CropRowDetector()
    previous, lost_at = None, None
    for x in np.arange(11.0, 15.0, 0.08):
        img = render_frame(fld, cam, FieldPose(x, lay.lane_centre_y_m(6), 0.0),
                           np.random.default_rng(int(x * 100)))
        previous = det.detect(img, previous, g.ground_top_px(640, 480),
                              g.vp_band_px(640, 480))
        m = g.measure_rows(previous.lane_rows, previous.lane, 640, 480)
        if m is None or m.confidence < g.config.min_confidence:
            lost_at = 15.0 - x
            break
    assert lost_at is None or lost_at < 1.0, lost_at


@pytest.mark.parametrize(("seed", "yaw_deg", "roll_deg"), [(2, 0.0, 0.0), (2, -14.0, -1.0),
                                                     (1, 8.0, 1.0)])
def test_rows_whose_end_is_in_view_stay_tracked_with_their_vp_on_the_bands_edge(
        seed, yaw_deg, roll_deg):
    # PX4's rover (0.3 m rows, camera 60 deg down, up to 14 deg off the rows): from
    # about a metre before the rows' end their free pencil put the VP 20-30 px outside
    # a band 400 px high, every row was refused (9 frames running on SITL), and the lane
    # coasted blind past its end. Fitted with the VP on the band's edge they are
    # tracked to 0.7 m before it; refusing them (vp_band_clamp = 0) loses 1-4 of these
    # frames, the first 0.9-1.2 m before the end.
    lay = FieldLayout(row_spacing_m=0.3, n_rows=13, row_length_m=10.0, headland_m=7.0)
    fld = generate_field(lay, appearance_for("moderate"), seed)
    pose = VehiclePose(0.0, 0.0, 0.0, roll_deg=roll_deg)
    cam = synthetic_camera()
    g = Guidance(cam, GuidanceConfig(row_spacing_m=0.3))
    seen = cam.with_hull_attitude(roll_deg, 0.0)
    for clamp, all_tracked in ((1.0, True), (0.0, False)):
        det = CropRowDetector(DetectorConfig(vp_band_clamp=clamp))
        previous, tracked = None, []
        for x in np.arange(7.0, 9.3, 0.06):
            img = render_frame(fld, seen, FieldPose(x, lay.lane_centre_y_m(6), yaw_deg),
                               np.random.default_rng(int(x * 100)))
            previous = det.detect(img, previous, g.ground_top_px(640, 480, pose),
                                  g.vp_band_px(640, 480, pose))
            m = g.measure_rows(previous.lane_rows, previous.lane, 640, 480, pose)
            tracked.append(m is not None and m.confidence >= g.config.min_confidence and
                           abs(m.xte_m) < 0.5 * lay.row_spacing_m)
        assert all(tracked) == all_tracked, (clamp, tracked)


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_a_camera_looking_straight_down_tracks_rows_whose_vp_is_at_infinity():
    # Straight down, the rows are parallel in the image: the last frame's VP is at
    # infinity, and a frame whose pencil fit lies outside the band was searched about
    # the band's middle at the column of that VP (inf: NaN cast to a bin, ValueError).
    # Five of these frames fit a VP outside the band (nearly parallel lines place it
    # poorly) and give no rows: a limit of the band for a camera looking straight down.
    cam = CameraModel.from_hfov(640, 480, 60.0, height_m=1.0, pitch_deg=90.0)
    g = Guidance(cam, GuidanceConfig())
    det, previous, found = CropRowDetector(), None, 0
    for img, _ in drive_frames("moderate", 20, seed=5, camera=SynthCamera(
            hfov_deg=60.0, height_m=1.0, pitch_deg=90.0)):
        previous = det.detect(img, previous, g.ground_top_px(640, 480),
                              g.vp_band_px(640, 480))
        found += len(previous.rows) >= 2
    assert found >= 15
