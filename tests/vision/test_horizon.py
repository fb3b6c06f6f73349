"""A forward camera that sees the horizon (sky, a tree line, a house, the far headland):
the detector finds the rows that meet there, with or without a camera model."""

import math

import cv2
import numpy as np
import pytest

from paddypilot.guidance import Guidance, GuidanceConfig
from paddypilot.sim.footage import FootageEffects, ForwardCamera, drive_footage
from paddypilot.vision import CropRowDetector, DetectorConfig
from paddypilot.vision.metrics import d_bar, match_rows

CAMERA = ForwardCamera(width_px=640, height_px=360)


@pytest.fixture(scope="module")
def frames():
    return list(drive_footage(8, seed=5, camera=CAMERA, effects=FootageEffects(), fps=10.0))


def matched(det, truth, h, w):
    def ends(lines):
        return (np.array([r.x_at(0.0) for r in lines]),
                np.array([r.x_at(h - 1.0) for r in lines]))

    return match_rows(np.array([r.x_top for r in det.rows]),
                      np.array([r.x_bottom for r in det.rows]), *ends(truth.rows), h, w,
                      *ends(truth.rows_partial))


def guidance_ok(det, truth, h, spacing_px):
    g = truth.guidance
    return det.guidance is not None and d_bar(
        det.guidance.x_top, det.guidance.x_bottom, float(g.x_at(0.0)), float(g.x_at(h - 1.0)),
        h) < 0.3 * spacing_px


def lane_px(truth, h):
    xb = sorted(r.x_bottom for r in truth.rows)
    return float(np.median(np.diff(xb)))


def test_without_a_camera_the_rows_meet_at_the_horizon_not_in_the_trees(frames):
    det = CropRowDetector(DetectorConfig())
    off, found, true, detected, false = [], 0, 0, 0, 0
    for f in frames:
        h, w = f.image.shape[:2]
        d = det.detect(f.image)
        vp = d.vanishing_point
        assert vp is not None and vp[2] > 0
        off.append(abs(vp[1] / vp[2] - f.camera.horizon_row_px(vp[0] / vp[2])) / h)
        m = matched(d, f.truth, h, w)
        found, true = found + len(m.pairs), true + m.n_true
        detected, false = detected + len(d.rows), false + m.n_false_positive
        assert guidance_ok(d, f.truth, h, lane_px(f.truth, h))
    # Measured: recall 0.86, precision 0.95 (the four false rows in one frame whose VP
    # came out 10 % of the height high; with the camera model, none).
    assert found / true >= 0.8 and 1 - false / detected >= 0.9
    # The rows' VP lies on the horizon (the frame's, shake included), not up in the tree
    # line above it: within 3 % of the height as a rule (measured: 0.3-10 %, median 2 %).
    assert np.median(off) < 0.03 and max(off) < 0.12


def test_with_the_camera_nothing_above_the_rows_merging_band_is_looked_at(frames):
    cam = CAMERA.model()
    guidance = Guidance(cam, GuidanceConfig(row_spacing_m=0.3))
    det = CropRowDetector(DetectorConfig(keep_debug=True))
    for f in frames[1::2]:
        h, w = f.image.shape[:2]
        top = guidance.ground_top_px(w, h)
        assert top is not None and top[0] > cam.horizon_row_px()
        d = det.detect(f.image, None, top)
        assert not d.debug["mask"][: math.floor(min(top))].any()
        assert (d.debug["points"].y > min(top)).all()
        m = matched(d, f.truth, h, w)
        assert len(m.pairs) >= 5 and m.n_false_positive <= 1
        assert guidance_ok(d, f.truth, h, lane_px(f.truth, h))


def test_parallel_slanted_stripes_never_come_out_as_rows_at_45_deg():
    # Green stripes at 45 deg across bare soil, all parallel: a tree line's branches,
    # tyre marks. A forward camera never sees rows parallel in the image and 45 deg off
    # its vertical (a camera looking straight down at rows across its path would).
    img = np.full((480, 640, 3), (70, 90, 110), np.uint8)
    for x0 in range(-480, 640, 64):
        cv2.line(img, (x0, 479), (x0 + 479, 0), (40, 170, 60), 9)
    d = CropRowDetector(DetectorConfig()).detect(img)
    angles = [math.degrees(math.atan2(r.x_bottom - r.x_top, 479)) for r in d.rows]
    slanted = [a for a in angles if abs(abs(a) - 45.0) < 8.0]
    assert len(slanted) < 3, angles


def test_a_wide_frame_is_detected_at_the_working_width_and_answered_in_its_own_pixels():
    wide = ForwardCamera(width_px=1280, height_px=720)
    frames = list(drive_footage(3, seed=5, camera=wide, effects=FootageEffects(), fps=10.0))
    det = CropRowDetector(DetectorConfig())  # work_width_px 640
    previous = None
    for f in frames:
        d = det.detect(f.image, previous)
        assert (d.width_px, d.height_px) == (1280, 720) and "resize" in d.timings_ms
        assert all(r.height_px == 720 for r in d.rows)
        # In the frame's own pixels: against its truth (1280x720), rows and guidance.
        m = matched(d, f.truth, 720, 1280)
        assert len(m.pairs) >= 7 and m.n_false_positive == 0
        assert guidance_ok(d, f.truth, 720, lane_px(f.truth, 720))
        previous = d
    assert previous.vp_search_age == 2  # tracked from frame to frame across the scaling


def test_a_detection_scaled_there_and_back_is_the_same():
    f = next(iter(drive_footage(1, seed=5, camera=CAMERA, effects=FootageEffects())))
    d = CropRowDetector(DetectorConfig()).detect(f.image)
    back = d.scaled(1280, 720).scaled(640, 360)
    for a, b in zip(d.rows, back.rows, strict=True):
        assert a.x_top == pytest.approx(b.x_top) and a.x_bottom == pytest.approx(b.x_bottom)
        assert a.y_min_px == pytest.approx(b.y_min_px)
    assert back.guidance.x_bottom == pytest.approx(d.guidance.x_bottom)
    vp, vp2 = d.vanishing_point, back.vanishing_point
    assert vp[:2] / vp[2] == pytest.approx(vp2[:2] / vp2[2])
    with pytest.raises(ValueError, match="work_width_px"):
        DetectorConfig(work_width_px=-1)
