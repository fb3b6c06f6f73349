import math
from dataclasses import replace

import numpy as np
import pytest

from paddypilot.guidance.camera import MERGE_ROW_PRECISION_PX, CameraModel, pitch_from_vertical


def cam(**kw):
    base = dict(height_m=1.5, pitch_deg=60.0)
    base.update(kw)
    return CameraModel.from_hfov(640, 480, 60.0, **base)


def test_straight_row_is_vertical_through_principal_point():
    c = cam()
    pts = np.array([[0.5, 0.0], [1.0, 0.0], [2.0, 0.0]])
    uv, ok = c.ground_to_pixels(pts)
    assert ok.all()
    np.testing.assert_allclose(uv[:, 0], c.cx_px, atol=1e-9)
    assert uv[0, 1] > uv[1, 1] > uv[2, 1]  # farther is higher in the image


def test_optical_axis_hits_ground_at_h_over_tan_pitch():
    c = cam()
    xy, ok = c.pixels_to_ground(np.array([[c.cx_px, c.cy_px]]))
    assert ok[0]
    assert xy[0, 0] == pytest.approx(1.5 / math.tan(math.radians(60)))
    assert xy[0, 1] == pytest.approx(0.0)


def test_hand_computed_point():
    # Pitch 90 (looking down), f = 320 px: a ground point 0.3 m right and 0.15 m ahead
    # of the camera is 320*0.3/1.5 = 64 px right and 32 px up of the centre.
    c = CameraModel(640, 480, 320.0, 320.0, 320.0, 240.0, height_m=1.5, pitch_deg=90.0)
    uv, _ = c.ground_to_pixels(np.array([[0.15, 0.3]]))
    np.testing.assert_allclose(uv[0], [320 + 64, 240 - 32], atol=1e-9)


def test_camera_yawed_right_sees_rows_tilt_left():
    # Camera turned right: the row straight ahead of the vehicle now points to the left
    # of the camera axis, so its far end is left of its near end in the image.
    c = cam(yaw_deg=5.0)
    uv, _ = c.ground_to_pixels(np.array([[0.5, 0.0], [3.0, 0.0]]))
    assert uv[1, 0] < uv[0, 0]
    c = cam(yaw_deg=-5.0)
    uv, _ = c.ground_to_pixels(np.array([[0.5, 0.0], [3.0, 0.0]]))
    assert uv[1, 0] > uv[0, 0]


def test_lateral_row_appears_on_its_side():
    c = cam()
    uv, _ = c.ground_to_pixels(np.array([[1.0, 0.3], [1.0, -0.3]]))
    assert uv[0, 0] > c.cx_px > uv[1, 0]


@pytest.mark.parametrize("kw", [dict(), dict(roll_deg=3.0, yaw_deg=-4.0),
                                dict(forward_offset_m=0.4, lateral_offset_m=-0.1),
                                dict(dist_coeffs=(-0.2, 0.05, 0.001, -0.001, 0.0))])
def test_round_trip_pixels_ground_pixels(kw):
    c = cam(**kw)
    uv = np.array([[10.0, 470.0], [320.0, 240.0], [600.0, 100.0], [100.0, 5.0]])
    xy, ok = c.pixels_to_ground(uv)
    assert ok.all()
    back, in_front = c.ground_to_pixels(xy)
    assert in_front.all()
    np.testing.assert_allclose(back, uv, atol=1e-3)


def test_pixels_above_horizon_rejected_not_nan():
    c = cam(pitch_deg=10.0)  # the horizon is in the image
    horizon = c.horizon_row_px()
    assert 0 < horizon < 480
    xy, ok = c.pixels_to_ground(np.array([[320.0, horizon - 20], [320.0, horizon + 20]]))
    assert not ok[0] and ok[1]
    assert np.isfinite(xy).all()


def test_homography_matches_projection():
    c = cam(roll_deg=2.0, yaw_deg=3.0, lateral_offset_m=0.1)
    g = np.array([[1.0, 0.2], [2.0, -0.4]])
    h = c.ground_homography()
    p = np.column_stack((g, np.ones(2))) @ h.T
    np.testing.assert_allclose(p[:, :2] / p[:, 2:], c.ground_to_pixels(g)[0], atol=1e-9)


def test_with_size_scales_consistently():
    c = cam()
    small = c.with_size(320, 240)
    g = np.array([[1.2, 0.1]])
    np.testing.assert_allclose(small.ground_to_pixels(g)[0] + 0.5,
                               (c.ground_to_pixels(g)[0] + 0.5) / 2, atol=1e-9)


def test_a_field_of_view_alone_fits_frames_of_any_aspect_with_square_pixels():
    c = cam()  # from_hfov(640, 480, 60 deg)
    wide = c.with_size(1280, 720)
    assert wide.fx_px == wide.fy_px == pytest.approx(640.0 / math.tan(math.radians(30.0)))
    assert (wide.cx_px, wide.cy_px) == (639.5, 359.5)


def test_calibrated_intrinsics_refuse_another_aspect_saying_what_to_set():
    c = replace(cam(), hfov_deg=None)  # as from 'paddypilot calibrate'
    assert c.with_size(1280, 960).fx_px == pytest.approx(2 * c.fx_px)  # 4:3 scales
    with pytest.raises(ValueError, match=r"1280x720 .* 640x480 .*calibrate.*hfov_deg"):
        c.with_size(1280, 720)


def test_rows_merge_under_the_horizon_of_a_low_camera_and_nowhere_for_a_steep_one():
    low = CameraModel.from_hfov(1280, 720, 69.0, height_m=0.9, pitch_deg=15.0)
    v = low.rows_merge_row_px(0.3, 12.8)
    assert low.horizon_row_px() < v < 0.4 * 720
    # There, two points a spacing apart across the view are 12.8 px apart.
    xy, ok = low.pixels_to_ground(np.array([[low.cx_px, v]]))
    assert ok[0]
    uv, _ = low.ground_to_pixels(np.array([[xy[0, 0], -0.15], [xy[0, 0], 0.15]]))
    assert abs(uv[1, 0] - uv[0, 0]) == pytest.approx(12.8, rel=0.02)
    assert cam().rows_merge_row_px(0.3, 6.4) == -math.inf  # the paper's 60 deg camera


@pytest.mark.parametrize("pitch_deg, roll_deg, hull", [(15.0, 0.0, (0.0, 0.0)),
                                                    (30.0, 2.0, (3.0, -4.0)),
                                                    (50.0, -1.0, (-2.0, 2.0))])
def test_the_closed_form_merge_row_is_the_bisections(pitch_deg, roll_deg, hull):
    # An ideal lens takes the closed form; a distortion too small to matter takes the
    # bisection over the projection itself: the two must find the same row.
    ideal = CameraModel.from_hfov(1280, 720, 69.0, height_m=0.9, pitch_deg=pitch_deg,
                                  roll_deg=roll_deg).with_hull_attitude(*hull)
    lens = replace(ideal, dist_coeffs=(1e-12, 0.0, 0.0, 0.0, 0.0))
    inside = 0  # rows found inside the image (not -inf, not the bottom row)
    for u in (0.0, 640.0, 1279.0):
        for min_px in (12.8, 120.0, 200.0):
            a = ideal.rows_merge_row_px(0.25, min_px, u, plane_height_m=0.1)
            b = lens.rows_merge_row_px(0.25, min_px, u, plane_height_m=0.1)
            assert a == b or abs(a - b) <= 2 * MERGE_ROW_PRECISION_PX, (u, min_px, a, b)
            inside += 0.0 < a < 719.0
    assert inside >= 3


def test_a_camera_pitched_past_the_vertical_sees_no_forward_horizon():
    c = cam(pitch_deg=88.0)
    assert c.horizon_row_px() < -1000  # far above the view
    assert c.horizon_ends_px(pitch_change_deg=5.0) == (-math.inf,) * 2  # (93 deg: back)
    tilted = cam(pitch_deg=83.0, roll_deg=3.0)
    ends = replace(tilted, pitch_deg=88.0).horizon_ends_px(pitch_change_deg=-5.0)
    assert ends == pytest.approx((tilted.horizon_row_px(0.0), tilted.horizon_row_px(639.0)))


@pytest.mark.parametrize("pitch_deg, change_deg, mount, hull", [
    (15.0, 5.0, dict(), (0.0, 0.0)),
    (20.0, -8.0, dict(roll_deg=2.0, yaw_deg=-3.0), (3.0, -4.0)),
    (60.0, 10.0, dict(roll_deg=-1.0, yaw_deg=5.0), (-2.0, 6.0))])
def test_the_horizon_of_a_camera_pitched_further_is_that_cameras_own(pitch_deg, change_deg,
                                                                      mount, hull):
    # The VP band takes the horizon of the mount pitched further from the hull's down
    # row alone (a shortcut of the full rotation): it must be the horizon of a camera
    # built at that pitch, on the same hull, with the mount's roll and yaw.
    c = cam(pitch_deg=pitch_deg, **mount).with_hull_attitude(*hull)
    pitched = cam(pitch_deg=pitch_deg + change_deg, **mount).with_hull_attitude(*hull)
    want = (pitched.horizon_row_px(0.0), pitched.horizon_row_px(639.0))
    assert all(math.isfinite(v) for v in want)
    assert c.horizon_ends_px(change_deg) == pytest.approx(want, abs=1e-9)


@pytest.mark.parametrize("lens", [(0.0,) * 5, (-0.2, 0.05, 0.0, 0.0, 0.0)])
def test_ground_points_are_pixels_to_ground(lens):
    # Guidance projects a frame's row ends in float arithmetic (an ideal lens) or
    # through the vectorised projection (a distorted one): both are the one mapping,
    # down to which pixels see the water.
    c = replace(cam(pitch_deg=20.0, roll_deg=2.0, yaw_deg=-3.0, dist_coeffs=lens),
                lateral_offset_m=0.1).with_hull_attitude(3.0, -4.0)
    uv = [(u, v) for u in (0.0, 200.0, 319.5, 639.0) for v in (0.0, 60.0, 240.0, 479.0)]
    pts, ok = c.pixels_to_ground(np.array(uv), plane_height_m=0.1)
    got = c.ground_points(uv, plane_height_m=0.1)
    assert [g is not None for g in got] == ok.tolist() and 0 < ok.sum() < len(uv)
    for g, p, k in zip(got, pts, ok, strict=True):
        if k:
            assert g == pytest.approx(tuple(p), abs=1e-9)


def test_bad_values_raise_clear_errors():
    with pytest.raises(ValueError, match="pitch_deg"):
        cam(pitch_deg=120.0)
    with pytest.raises(ValueError, match="height_m"):
        cam(height_m=0.0)
    assert pitch_from_vertical(30.0) == 60.0


@pytest.mark.parametrize(("roll", "pitch"), [(0.0, 8.5), (0.0, -8.5), (6.0, 0.0), (-4.0, 7.0)])
def test_camera_on_a_rolled_and_pitched_hull_round_trips(roll, pitch):
    c = cam(forward_offset_m=0.3).with_hull_attitude(roll, pitch)
    uv = np.array([[10.0, 470.0], [320.0, 240.0], [600.0, 300.0]])
    xy, ok = c.pixels_to_ground(uv)
    assert ok.all()
    np.testing.assert_allclose(c.ground_to_pixels(xy)[0], uv, atol=1e-6)
    h = c.ground_homography()
    p = np.column_stack((xy, np.ones(len(xy)))) @ h.T
    np.testing.assert_allclose(p[:, :2] / p[:, 2:], uv, atol=1e-6)


def test_hull_pitch_moves_the_lens_and_turns_the_view():
    c = cam(forward_offset_m=0.0)
    up = c.with_hull_attitude(0.0, 5.0)  # bow up 5 deg: the lens swings back and looks higher
    assert up.position_m[0] == pytest.approx(-1.5 * math.sin(math.radians(5.0)))
    assert up.height_above_water_m == pytest.approx(1.5 * math.cos(math.radians(5.0)))
    # The optical axis now meets the water where a camera 55 deg below the horizon at
    # that spot would see it.
    xy, _ = up.pixels_to_ground(np.array([[c.cx_px, c.cy_px]]))
    expect = up.position_m[0] + up.height_above_water_m / math.tan(math.radians(55.0))
    assert xy[0, 0] == pytest.approx(expect)
    rolled = c.with_hull_attitude(3.0, 0.0)  # right side down: the lens moves right
    assert rolled.position_m[1] == pytest.approx(1.5 * math.sin(math.radians(3.0)))
    assert c.with_hull_attitude(0.0, 0.0) is c
