"""``calibrate --from-footage`` on synthetic recordings of known geometry (with waves), and
``replay`` of a forward camera's recording with the camera it gave."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from paddypilot.companion.desk.footage_calibration import (
    FootageCalibration,
    calibrate_from_footage,
    intrinsics_from_hfov,
)
from paddypilot.sim.footage import FootageEffects, ForwardCamera, drive_footage, write_footage

pytestmark = pytest.mark.slow

HFOV = 69.0


def footage(tmp_path, pitch, height, n=12, fps=5.0, size=(640, 360), name="lane.avi"):
    cam = ForwardCamera(width_px=size[0], height_px=size[1], pitch_deg=pitch, height_m=height,
                        hfov_deg=HFOV)
    path = tmp_path / name
    write_footage(path, drive_footage(n, seed=4, camera=cam, effects=FootageEffects(),
                                      fps=fps), fps=fps)
    return path


@pytest.mark.parametrize(("pitch", "height", "pitch_tol_deg"), [
    (15.0, 0.9, 1.0), (15.0, 1.5, 1.0), (35.0, 0.9, 1.0), (35.0, 1.5, 1.0), (55.0, 1.5, 1.0),
    # Plants 0.18 m tall under a lens 0.9 m up, seen steeply: the rows the camera sees are
    # foliage at heights that change with distance, not lines on one plane, and their
    # VP sits above the horizon (measured +2.4 deg here, +0.9 deg with 0.06 m plants).
    (55.0, 0.9, 3.5)])
def test_pitch_and_spacing_from_footage_of_known_geometry(tmp_path, pitch, height,
                                                          pitch_tol_deg):
    path = footage(tmp_path, pitch, height, n=10, size=(960, 540))
    result = FootageCalibration(path, intrinsics_from_hfov(HFOV))
    for _ in calibrate_from_footage(path, result.intrinsics, height_m=height, result=result):
        pass
    m = result.mount
    assert m is not None and m.frames >= 8
    assert abs(m.pitch_deg - pitch) <= pitch_tol_deg
    assert abs(m.row_spacing_m / 0.3 - 1.0) <= 0.05
    assert abs(m.roll_deg) <= 1.5  # the mount has none; the hull rolls +-0.6 deg


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "paddypilot", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def test_the_camera_it_writes_is_what_replay_tracks_with(tmp_path):
    path = footage(tmp_path, 15.0, 0.9, n=45, fps=15.0)
    cfg = tmp_path / "paddypilot.toml"
    r = run_cli("calibrate", "--from-footage", path, "--row-spacing", 0.3, "--hfov", HFOV,
                "--write", cfg, "--quiet")
    assert r.returncode == 0, r.stderr
    assert "pitch" in r.stdout and "[camera]" in cfg.read_text()
    r = run_cli("replay", path, "--config", cfg, "--quiet")
    assert r.returncode == 0, r.stderr
    end = [json.loads(line) for line in (tmp_path / "lane.replay.jsonl").read_text()
           .splitlines() if '"end"' in line][-1]
    tracking = end["tracking"]
    assert tracking["frames"] >= 25
    assert tracking["tracking_frac"] >= 0.9
    assert tracking["jitter_width_frac_median"] <= 0.01
    assert "tracking in" in r.stdout and "check [camera] height_m" not in r.stdout
    # The camera said to sit half as high again: every lane is measured half as wide
    # again as the spacing, and replay says that this is why it does not track.
    text = cfg.read_text()
    height = float(re.search(r"^height_m = ([0-9.]+)$", text, re.M).group(1))
    cfg.write_text(re.sub(r"^height_m = .*$", f"height_m = {1.5 * height:.3f}", text,
                          flags=re.M))
    r = run_cli("replay", path, "--config", cfg, "--quiet")
    assert r.returncode == 0, r.stderr
    end = [json.loads(line) for line in (tmp_path / "lane.replay.jsonl").read_text()
           .splitlines() if '"end"' in line][-1]["tracking"]
    assert end["tracking_frac"] < 0.5
    assert next(iter(end["not_tracking"])) == "low confidence: spacing", end
    assert end["lane_width_m_median"] == pytest.approx(1.5 * 0.3, rel=0.1)
    assert "check [camera] height_m and pitch_deg" in r.stdout


@pytest.fixture(scope="module")
def foliage(tmp_path_factory):
    """35 deg down over foliage: the lattice of all the rows and the lane width the loop
    measures between its own two rows come out 9 % apart."""
    return footage(tmp_path_factory.mktemp("foliage"), 35.0, 0.9, n=10, size=(960, 540))


def test_the_loop_measures_the_row_spacing_it_was_calibrated_with(foliage, tmp_path):
    # The height written is the one at which the loop's lane width is the given spacing.
    cfg, log = tmp_path / "paddypilot.toml", tmp_path / "lane.replay.jsonl"
    r = run_cli("calibrate", "--from-footage", foliage, "--row-spacing", 0.3, "--hfov", HFOV,
                "--write", cfg, "--quiet")
    assert r.returncode == 0, r.stderr
    r = run_cli("replay", foliage, "--config", cfg, "--log", log, "--quiet")
    assert r.returncode == 0, r.stderr
    widths = [f["measurement"]["row_spacing_m"] for f in map(json.loads,
                                                               log.read_text().splitlines())
        if f.get("type") == "frame" and f.get("measurement")]
    assert len(widths) >= 8
    assert abs(float(np.median(widths)) / 0.3 - 1.0) <= 0.03, np.median(widths)


def test_bad_input_gets_a_clear_error(tmp_path):
    path = footage(tmp_path, 15.0, 0.9, n=2)
    r = run_cli("calibrate", "--from-footage", path, "--hfov", HFOV)
    assert r.returncode != 0 and "--height" in r.stderr and "--row-spacing" in r.stderr
    r = run_cli("calibrate", "--from-footage", path, "--height", 0.9)
    assert r.returncode != 0 and "--intrinsics" in r.stderr
    r = run_cli("calibrate", "--from-footage", path, "--height", 0.9, "--row-spacing", 0.3,
                "--hfov", HFOV)
    assert r.returncode != 0 and "not allowed with" in r.stderr
    # 4:3 intrinsics from a chessboard against 16:9 footage: refused, saying what to set.
    cam = tmp_path / "camera.toml"
    cam.write_text("[camera]\nwidth_px = 640\nheight_px = 480\nfx_px = 500.0\nfy_px = 500.0\n"
                   "cx_px = 319.5\ncy_px = 239.5\n")
    r = run_cli("calibrate", "--from-footage", path, "--height", 0.9, "--intrinsics", cam)
    assert r.returncode != 0 and "aspect" in r.stderr and "hfov_deg" in r.stderr
    r = run_cli("calibrate", "--from-footage", tmp_path / "missing.avi", "--height", 0.9,
                "--hfov", HFOV)
    assert r.returncode != 0 and "missing.avi" in r.stderr


def test_a_recording_without_rows_is_refused(tmp_path):
    import cv2

    folder = tmp_path / "frames"
    folder.mkdir()
    for k in range(3):
        cv2.imwrite(str(folder / f"{k}.png"), np.full((360, 640, 3), 90, np.uint8))
    r = run_cli("calibrate", "--from-footage", folder, "--height", 0.9, "--hfov", HFOV)
    assert r.returncode != 0 and "three rows" in r.stderr


def test_footage_of_two_frame_sizes_is_refused(tmp_path):
    import cv2

    frames = [f.image for f in drive_footage(2, seed=4, camera=ForwardCamera(
        width_px=640, height_px=360, hfov_deg=HFOV), effects=FootageEffects(), fps=5.0)]
    cv2.imwrite(str(tmp_path / "0.png"), frames[0])
    cv2.imwrite(str(tmp_path / "1.png"), cv2.resize(frames[1], (960, 540)))
    result = FootageCalibration(tmp_path, intrinsics_from_hfov(HFOV))
    with pytest.raises(ValueError, match=r"1\.png: 960x540, where the footage began at 640x360"):
        for _ in calibrate_from_footage(tmp_path, result.intrinsics, height_m=0.9,
                                        result=result):
            pass


def test_a_height_the_loop_disagrees_with_is_said(foliage, tmp_path):
    # The height given: the spacing written is the lattice's, and the loop's lane comes
    # out 9 % wider; replay would doubt it, so calibrate says so.
    cfg = tmp_path / "paddypilot.toml"
    r = run_cli("calibrate", "--from-footage", foliage, "--height", 0.9, "--hfov", HFOV,
                "--write", cfg, "--quiet")
    assert r.returncode == 0, r.stderr
    assert "warning: on these frames the loop measures the lane +" in r.stderr, r.stderr
    text = cfg.read_text()
    assert "# The loop measures the lane" in text and "--row-spacing" in text
    width = float(re.search(r"wider on these frames \((\d+\.\d+) m\)", text).group(1))
    spacing = float(re.search(r"^row_spacing_m = (\S+)", text, re.M).group(1))
    assert width / spacing - 1.0 > 0.05


@pytest.mark.parametrize(("spread", "tolerance"), [(0.05, None), (0.10, None), (0.13, 0.26)])
def test_footage_whose_lane_widths_spread_widens_the_spacing_check(tmp_path, spread,
                                                                   tolerance):
    """A low forward camera replayed without the hull's attitude measures its lanes
    4 % off per degree of pitch: the spacing check the section writes allows twice the
    footage's spread, never less than the default (the default's 0.2 is a 10 % spread's).
    What it writes is what ``run`` and ``replay`` load."""
    from paddypilot.companion.config import load_config
    from paddypilot.guidance.config import GuidanceConfig
    from paddypilot.guidance.selfcal import FootageMount

    result = FootageCalibration(tmp_path / "lane.mp4", intrinsics_from_hfov(HFOV).with_size(
        1280, 720))
    result.mount = FootageMount(pitch_deg=4.3, pitch_sd_deg=2.0, roll_deg=3.0,
                                roll_sd_deg=3.4, height_m=0.91, row_spacing_m=0.75,
                                spacing_sd_frac=spread, frames=150)
    cfg = tmp_path / "paddypilot.toml"
    cfg.write_text(result.section())
    loaded = load_config(cfg).guidance
    assert loaded.row_spacing_m == pytest.approx(0.75)
    if tolerance is None:
        assert result.spacing_tolerance() is None
        assert loaded.row_spacing_tolerance == GuidanceConfig().row_spacing_tolerance
    else:
        assert loaded.row_spacing_tolerance == pytest.approx(tolerance, abs=1e-3)
        assert f"spreads {100 * spread:.1f} %" in cfg.read_text()


@pytest.mark.parametrize(("roll_sd", "written"), [(0.5, 0.0), (3.4, 3.4)])
def test_footage_whose_roll_spreads_is_replayed_at_the_roll_its_rows_fit(tmp_path, roll_sd,
                                                                         written):
    # A hull that rolls a degree or more over the footage: replay without its attitude
    # searches the roll within that spread (GuidanceConfig.unknown_roll_deg).
    from paddypilot.companion.config import load_config
    from paddypilot.guidance.selfcal import FootageMount

    result = FootageCalibration(tmp_path / "lane.mp4", intrinsics_from_hfov(HFOV).with_size(
        1280, 720))
    result.mount = FootageMount(pitch_deg=4.3, pitch_sd_deg=2.0, roll_deg=3.0,
                                roll_sd_deg=roll_sd, height_m=0.91, row_spacing_m=0.75,
                                spacing_sd_frac=0.05, frames=150)
    cfg = tmp_path / "paddypilot.toml"
    cfg.write_text(result.section())
    assert load_config(cfg).guidance.unknown_roll_deg == pytest.approx(written)
