"""The detector end to end: accuracy bars on rendered frames, robustness, empty frames."""

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from paddypilot.companion.desk.evaluate import Tally, add_score, frame_score
from paddypilot.guidance.camera import CameraModel
from paddypilot.sim.dataset import drive_frames, synth_frames
from paddypilot.sim.field import FieldLayout, generate_field
from paddypilot.sim.levels import appearance_for
from paddypilot.sim.render import FieldPose, render_frame
from paddypilot.vision import CropRowDetector, DetectorConfig


def tally_for(level: str, method: str, n: int = 16, clustering: str = "pencil") -> dict:
    det = CropRowDetector(DetectorConfig(method=method, clustering=clustering))
    t = Tally()
    for img, label in synth_frames(n, level, seed=77):
        add_score(t, frame_score(det.detect(img), label))
    return t.summary()


# Bars a little below what the detector measures on these 16 frames per level: a
# regression in any stage pushes a level below them. Measured, pencil (default):
# recall 0.97 / 0.98 / 0.98, precision 1.0, theta 0.61 / 0.58 / 0.54 deg, d-bar
# 5.5 / 5.0 / 5.2 px; the paper's vertical clustering: recall 0.96 / 0.94 / 0.87,
# precision 1.0 / 1.0 / 0.99, theta 0.99 / 0.90 / 0.92 deg, d-bar 6.2 / 5.9 / 6.0 px.
@pytest.mark.parametrize(("level", "clustering", "min_recall", "max_theta", "max_dbar"), [
    ("weak", "pencil", 0.93, 0.8, 6.5), ("moderate", "pencil", 0.93, 0.8, 6.5),
    ("strong", "pencil", 0.93, 0.8, 6.5),
    ("weak", "paper", 0.9, 1.3, 7.5), ("moderate", "paper", 0.9, 1.3, 7.5),
    ("strong", "paper", 0.8, 1.3, 7.5)])
@pytest.mark.slow
def test_accuracy_bars(level, clustering, min_recall, max_theta, max_dbar):
    s = tally_for(level, "auto", clustering=clustering)
    assert s["recall"] >= min_recall
    assert s["precision"] >= 0.95
    assert s["theta_deg"] <= max_theta
    assert s["d_bar_px"] <= max_dbar
    assert s["guidance_ok"] >= 0.85


@pytest.mark.parametrize("clustering", ["pencil", "paper"])
@pytest.mark.slow
def test_otsu3_beats_otsu2_under_strong_interference(clustering):
    three = tally_for("strong", "otsu3", clustering=clustering)
    two = tally_for("strong", "otsu2", clustering=clustering)
    # The pencil finds the rows in otsu2's noisier mask too (recall ties on these 16
    # frames), but otsu3's rows are the accurate ones; the paper's chains lose rows.
    assert three["recall"] >= two["recall"] and three["precision"] >= two["precision"]
    assert three["d_bar_px"] < two["d_bar_px"] and three["theta_deg"] < two["theta_deg"]
    if clustering == "paper":
        assert three["recall"] > two["recall"] and three["precision"] > two["precision"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 64), st.integers(1, 64), st.data())
def test_any_uint8_image_gives_a_result(h, w, data):
    img = data.draw(arrays(np.uint8, (h, w, 3)))
    r = CropRowDetector().detect(img)
    assert isinstance(r.rows, list)
    assert r.guidance is None or np.isfinite(r.guidance.x_bottom)


@pytest.mark.parametrize("img", [np.zeros((480, 640, 3), np.uint8),
                                 np.full((480, 640, 3), 255, np.uint8),
                                 np.dstack([np.zeros((480, 640)), np.full((480, 640), 255),
                                            np.zeros((480, 640))]).astype(np.uint8)])
def test_uniform_frames_give_no_rows(img):
    assert CropRowDetector().detect(img).rows == []


def test_rejects_non_bgr_input_clearly():
    with pytest.raises(ValueError, match="BGR"):
        CropRowDetector().detect(np.zeros((10, 10), np.uint8))


def test_bare_water_and_headland_give_no_rows():
    cam = CameraModel.from_hfov(640, 480, 60.0, height_m=1.5, pitch_deg=60.0)
    lay = FieldLayout(row_length_m=4.0, headland_m=5.0)
    fld = generate_field(lay, appearance_for("weak"), 3)
    det = CropRowDetector()
    for i in range(4):
        # Past the end of the rows: only water in view.
        img = render_frame(fld, cam, FieldPose(4.4 + 0.2 * i, 0.1, 2.0), np.random.default_rng(i))
        assert det.detect(img).rows == []


def _soil_with_plants(rows: list[tuple[float, float, int]], seed: int = 0) -> np.ndarray:
    """640x480 bare soil (JPEG-coded) with plants along lines (x at y = 0, x at y = 479,
    plants from the bottom up, one every 24 px of height)."""
    rng = np.random.default_rng(seed)
    img = np.clip(rng.normal((70, 95, 120), 8, (480, 640, 3)), 0, 255).astype(np.uint8)
    for x_top, x_bottom, n_plants in rows:
        for k in range(n_plants):
            y = 470 - 24 * k
            x = x_top + (x_bottom - x_top) * y / 479
            r = max(2, round(9 * (0.4 + 0.6 * y / 479)))  # smaller far away
            cv2.ellipse(img, (round(x), y), (r, r + 2), 0, 0, 360, (40, 150, 60), -1)
    _, jpg = cv2.imencode(".jpg", img)
    return cv2.imdecode(jpg, cv2.IMREAD_COLOR)


def test_a_lone_row_seen_over_many_strips_is_given_with_the_lane_beside_it():
    """The neighbours too sparse for a pencil row (three plants each: tiny seedlings, a
    shadow over them): a row seen over most of the image stands alone; the lane beside
    it, on the bottom centre's side, is inferred at the lattice's spacing."""
    line = (330.0, 270.0)  # the row's x at the top and the bottom: left of the centre
    img = _soil_with_plants([(*line, 19), (150.0, -20.0, 3), (500.0, 560.0, 3)])
    det = CropRowDetector().detect(img)
    assert len(det.rows) == 1
    row = det.rows[0]
    assert abs(row.x_top - line[0]) < 4.0 and abs(row.x_bottom - line[1]) < 4.0
    assert det.vanishing_point is None  # one line fixes no VP
    assert det.guidance is not None and det.lane is not None
    assert det.lane[0] is row and det.lane[1].inferred
    assert det.guidance.x_bottom > row.x_bottom  # the lane holding the bottom centre
    # Off, or seen over fewer strips than lone_row_min_strips: no rows, as a pencil
    # without a second line gives none.
    assert CropRowDetector(DetectorConfig(lone_row_min_strips=0)).detect(img).rows == []
    short = _soil_with_plants([(*line, 5), (150.0, -20.0, 3), (500.0, 560.0, 3)])
    assert CropRowDetector().detect(short).rows == []


def test_config_validation():
    with pytest.raises(ValueError, match="method"):
        DetectorConfig(method="otsu4")
    with pytest.raises(ValueError, match="strip_height_px"):
        DetectorConfig(strip_height_px=0)


def test_parameters_scale_with_image_size():
    # The same scene at half resolution keeps its rows (parameters are per 480 rows).
    det = CropRowDetector()
    for img, label in synth_frames(3, "moderate", seed=9, width_px=320, height_px=240):
        r = det.detect(img)
        assert len(r.rows) >= len(label.rows) - 2


@pytest.mark.parametrize("level", ["weak", "moderate"])
def test_a_vanishing_point_tracked_from_frame_to_frame_follows_a_sudden_turn(level):
    # In a sequence the VP is searched near the last one's: as accurate as the full
    # search on every frame, and a sudden 12 deg turn is a full search, not a VP held.
    det = CropRowDetector()
    previous, ages, err_tracked, err_full = None, [], [], []
    frames = drive_frames(level, 30, seed=3, turn_at=15, turn_deg=12.0)
    for i, (img, frame_truth) in enumerate(frames):
        tracked, full = det.detect(img, previous), det.detect(img)
        truth = frame_truth.guidance
        previous = tracked
        ages.append(tracked.vp_search_age)
        assert truth is not None and tracked.guidance is not None, i
        for d, errs in ((tracked, err_tracked), (full, err_full)):
            errs.append(max(abs(d.guidance.x_top - truth.x_at(0.0)),
                            abs(d.guidance.x_bottom - truth.x_at(479.0))))
        if i >= 15:  # after the turn: the guidance line's direction is the new one
            assert err_tracked[-1] < 12.0, (i, err_tracked[-1], err_full[-1])
    assert ages[15] == 0, ages  # the turn moved the VP beyond the tracked grid
    assert sum(a > 0 for a in ages) >= 20, ages  # tracked most of the time
    assert np.median(err_tracked) <= np.median(err_full) + 0.5
    assert np.percentile(err_tracked, 90) <= np.percentile(err_full, 90) + 1.0


def test_the_vanishing_point_is_searched_in_full_every_few_frames():
    det = CropRowDetector(DetectorConfig(vp_full_search_frames=4))
    previous, ages = None, []
    for img, _ in drive_frames("weak", 9, seed=3):
        previous = det.detect(img, previous)
        ages.append(previous.vp_search_age)
    assert ages == [0, 1, 2, 3, 0, 1, 2, 3, 0]
    off = CropRowDetector(DetectorConfig(vp_full_search_frames=1))
    img, _ = next(drive_frames("weak", 1, seed=3))
    assert off.detect(img, det.detect(img)).vp_search_age == 0
