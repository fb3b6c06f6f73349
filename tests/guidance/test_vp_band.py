"""The rows' vanishing point held near the horizon the camera model gives."""

import math

import numpy as np
import pytest

from paddypilot.guidance import Guidance, GuidanceConfig
from paddypilot.guidance.camera import CameraModel
from paddypilot.guidance.types import LaneLine, VehiclePose
from paddypilot.sim.dataset import SynthCamera, drive_frames
from paddypilot.sim.field import FieldLayout, generate_field
from paddypilot.sim.levels import appearance_for
from paddypilot.sim.render import FieldPose, render_frame
from paddypilot.sim.world import synthetic_camera
from paddypilot.vision import CropRowDetector
from paddypilot.vision.detector import in_vp_band, vp_band_middle


def lane_field(row_spacing_m: float, headland_m: float, level: str, seed: int):
    """A 15 m field of 13 rows and guidance for the synthetic camera over it."""
    lay = FieldLayout(row_spacing_m=row_spacing_m, n_rows=13, row_length_m=15.0,
                      headland_m=headland_m)
    return (lay, generate_field(lay, appearance_for(level), seed),
            Guidance(synthetic_camera(), GuidanceConfig(row_spacing_m=row_spacing_m)))


def drive_lane(fld, lay, g: Guidance, xs, pose: VehiclePose | None = None):
    """(x, detection, measurement) of frames taken down the field's middle lane at
    ``xs`` (m), from a hull at ``pose``'s attitude and heading (level, along the rows,
    without one), with guidance told the attitude, each frame tracked from the last."""
    cam = g.camera if pose is None else g.camera.with_hull_attitude(pose.roll_deg,
                                                                      pose.pitch_deg)
    yaw = 0.0 if pose is None else pose.yaw_deg
    det, previous = CropRowDetector(), None
    for x in xs:
        img = render_frame(fld, cam, FieldPose(x, lay.lane_centre_y_m(6), yaw),
                           np.random.default_rng(int(x * 100)))
        previous = det.detect(img, previous, g.ground_top_px(640, 480, pose),
                              g.vp_band_px(640, 480, pose), g.lattice_px(640, 480, pose))
        yield x, previous, g.measure_rows(previous.lane_rows, previous.lane, 640, 480, pose)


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
    lay, fld, g = lane_field(0.2, 5.0, "moderate", seed)
    lost_at = None
    for x, _, m in drive_lane(fld, lay, g, np.arange(11.0, 15.0, 0.08)):
        if m is None or m.confidence < g.config.min_confidence:
            lost_at = 15.0 - x
            break
    assert lost_at is None or lost_at < 1.0, lost_at


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_a_camera_looking_straight_down_tracks_rows_whose_vp_is_at_infinity():
    # Straight down, the rows are parallel in the image: the last frame's VP is at
    # infinity, and a frame whose pencil fit lies outside the band was searched about
    # the band's middle at the column of that VP (inf: NaN cast to a bin, ValueError).
    # Five of these frames fit a VP outside the band (nearly parallel lines place it
    # poorly) and gave no rows; held on the band's edge, every frame gives its rows.
    cam = CameraModel.from_hfov(640, 480, 60.0, height_m=1.0, pitch_deg=90.0)
    g = Guidance(cam, GuidanceConfig())
    det, previous, found = CropRowDetector(), None, 0
    for img, _ in drive_frames("moderate", 20, seed=5, camera=SynthCamera(
            hfov_deg=60.0, height_m=1.0, pitch_deg=90.0)):
        previous = det.detect(img, previous, g.ground_top_px(640, 480),
                              g.vp_band_px(640, 480), g.lattice_px(640, 480))
        found += len(previous.rows) >= 2
    assert found == 20


@pytest.mark.parametrize("seed", [3, 4])
def test_rows_short_of_their_end_under_a_pitched_hull_keep_a_vp_on_the_band(seed):
    # The twin, 0.3 m rows, a current from the right: the hull pitched 7-8 deg bow down
    # and crabbed 8.6 deg into the water as the rows' end came into view. The short rows
    # fitted a pencil whose VP lay 400 px above a band 700 px deep, every search was
    # refused, and the lane was lost 1.6 m before its end: the pass never turned. Held
    # on the band's edge, the pencil is the rows' in every frame until 0.8 m before the
    # end (refused, 3 and 1 frames of these 20 gave none).
    lay, fld, g = lane_field(0.3, 7.0, "moderate", seed)
    pose = VehiclePose(0.0, 0.0, 8.6, roll_deg=1.0, pitch_deg=-8.0)
    # 1.6 m to 0.8 m before the end
    measured = [m is not None and m.confidence >= g.config.min_confidence
                for _, _, m in drive_lane(fld, lay, g, np.arange(13.4, 14.2, 0.04), pose)]
    assert all(measured), (sum(measured), len(measured))


@pytest.mark.slow
def test_weeds_in_the_headland_are_not_held_on_the_band_as_rows():
    # Past the rows' end a strong field's weeds and glints still fit a pencil, whose VP
    # lies anywhere. Held on the band's edge whatever its lattice, they made "rows" in
    # 85 of these 108 frames (refused whenever the VP left the band, 37), and a turn
    # that sees rows in the headland enters and ends lanes on them. Held only on the
    # camera's lattice: 23.
    with_rows = []
    for seed in (1, 2):
        lay, fld, g = lane_field(0.2, 7.0, "strong", seed)
        for pitch in (0.0, 6.0):
            with_rows += [len(d.rows) >= 2 for _, d, _ in drive_lane(
                fld, lay, g, np.arange(15.3, 18.0, 0.1),  # the camera sees only headland
                VehiclePose(0.0, 0.0, 0.0, pitch_deg=pitch))]
    assert sum(with_rows) <= 0.25 * len(with_rows), (sum(with_rows), len(with_rows))


@pytest.mark.parametrize("pitch_deg", [90.0, 60.0, 20.0])
def test_the_lattice_the_camera_expects_is_two_rows_projected(pitch_deg):
    # The spacing at the image's bottom of rows 0.3 m apart: the ground point seen at
    # the bottom centre, and the point 0.3 m to its side, projected back.
    cam = CameraModel.from_hfov(640, 480, 60.0, height_m=1.2, pitch_deg=pitch_deg)
    g = Guidance(cam, GuidanceConfig(row_spacing_m=0.3))
    xy, ok = cam.pixels_to_ground(np.array([[cam.cx_px, 479.0]]))
    assert ok[0]
    uv, _ = cam.ground_to_pixels(np.array([xy[0], xy[0] + [0.0, 0.3]]))
    assert g.lattice_px(640, 480) == pytest.approx(abs(uv[1, 0] - uv[0, 0]), rel=1e-6)
    if pitch_deg == 90.0:
        assert g.lattice_px(640, 480) == pytest.approx(cam.fx_px * 0.3 / 1.2)


def test_only_a_lane_being_followed_has_its_rows_held_on_the_band():
    # A field pass's headland, turn and entry see the new lane's rows begin: held on the
    # band there, a boat still swung out of its turn took the lane over early.
    g = Guidance(synthetic_camera(), GuidanceConfig())
    assert g.follows_a_lane  # seeking the lane it is in
    g.lanes.leave()
    assert not g.follows_a_lane
    g.lanes.enter(LaneLine(0.0, 0.3, 0.0))
    assert not g.follows_a_lane
    g.lanes.entered()
    assert g.follows_a_lane
