"""``paddypilot doctor``: the pre-flight table, against the twin over real MAVLink, a
recorded video, a camera and a link that are not there, and what it says of frames and
parameters."""

import json
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from paddypilot.companion.doctor import (
    CameraFindings,
    LinkFindings,
    _scene_checks,
    _speed_check,
    check_config,
    check_disk,
    check_field_pass,
    format_table,
)
from paddypilot.guidance import CameraConfig, CoverageConfig
from paddypilot.mavlink import mav
from paddypilot.sim.dataset import synth_frames
from paddypilot.sim.loopback import free_udp_port
from paddypilot.vision import DetectorConfig

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A short recording of the synthetic paddy, MJPG at 15 frames/s."""
    path = tmp_path_factory.mktemp("doctor") / "field.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15, (640, 480))
    for img, _ in synth_frames(30, "weak", seed=2):
        writer.write(img)
    writer.release()
    return path


@pytest.fixture
def config(tmp_path) -> Path:
    cfg = tmp_path / "p.toml"
    cfg.write_text("[camera]\nheight_m = 1.5\npitch_deg = 60.0\nhfov_deg = 60.0\n"
                   f"[run]\nlog_dir = \"{tmp_path / 'runs'}\"\n")
    return cfg


def doctor(*args: str, timeout: float = 60) -> tuple[int, dict]:
    r = subprocess.run([sys.executable, "-m", "paddypilot", "doctor", "--json", *args],
                       capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    return r.returncode, json.loads(r.stdout)


def by_name(report: dict) -> dict[str, dict]:
    return {f"{c['area']}: {c['name']}": c for c in report["checks"]}


@pytest.mark.integration
@pytest.mark.slow
def test_against_the_twin_every_check_passes_but_the_failsafe(recording, config):
    port = free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "paddypilot", "sim", "--mavlink",
                            f"udpin:127.0.0.1:{port}", "--duration", "60"], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    config.write_text(config.read_text() + "[coverage]\nlanes = 4\n")  # a field pass
    try:
        time.sleep(2.0)  # the twin binds its socket
        code, report = doctor("--config", str(config), "--source", str(recording),
                              "--mavlink", f"udpout:127.0.0.1:{port}", "--sample", "2")
    finally:
        sim.terminate()
        sim.wait(10)
    checks = by_name(report)
    assert code == 0 and report["ok"], report
    assert checks["link: heartbeat"]["found"].startswith("ArduPilot surface_boat")
    for name in ("link: position estimate", "link: local position", "link: GPS",
                 "link: ATTITUDE rate", "link: LOCAL_POSITION_NED rate", "config: output",
                 "config: speed limit", "config: camera model", "camera: rows in view",
                 "camera: frame rate", "disk: log folder", "config: field pass"):
        assert checks[name]["status"] == "pass", checks[name]
    assert checks["link: mode"]["found"] == "MANUAL, disarmed"
    # The twin, as ArduPilot by default, has no GCS failsafe: a warning with its fix.
    assert checks["link: GCS failsafe"]["status"] == "warn"
    assert "FS_GCS_ENABLE" in checks["link: GCS failsafe"]["fix"]


@pytest.mark.integration
@pytest.mark.slow
def test_a_recording_without_a_link_is_checked_as_a_camera(recording, config):
    code, report = doctor("--config", str(config), "--source", str(recording), "--no-link",
                          "--sample", "1")
    checks = by_name(report)
    assert code == 0, report
    assert checks["camera: frame size"]["found"].startswith("640x480")
    assert "frames/s measured" in checks["camera: frame rate"]["found"]
    assert not any(name.startswith("link:") for name in checks)


@pytest.mark.integration
def test_frames_the_source_lost_are_a_warning_with_their_count(config, tmp_path):
    """A folder with an image that does not decode: the camera opens with a warning that
    names what was lost (a run would skip and count it), not a plain pass."""
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, (img, _) in enumerate(synth_frames(3, "weak", seed=2)):
        cv2.imwrite(str(frames / f"{i:03d}.jpg"), img)
    (frames / "003.jpg").write_bytes(b"broken")
    code, report = doctor("--config", str(config), "--no-link", "--source", str(frames),
                          "--sample", "1")
    check = by_name(report)["camera: opens"]
    assert code == 0 and check["status"] == "warn", report
    assert "3 frames; lost 1 image file(s) that do not decode" in check["found"]


@pytest.mark.integration
def test_a_recording_that_is_no_video_fails_as_such_not_as_a_cable(recording, config,
                                                                   tmp_path):
    cut = tmp_path / "cut.mp4"  # an MP4 cut before its index: OpenCV cannot open it
    w = cv2.VideoWriter(str(tmp_path / "whole.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10,
                        (640, 480))
    for img, _ in synth_frames(4, "weak", seed=2):
        w.write(img)
    w.release()
    whole = (tmp_path / "whole.mp4").read_bytes()
    cut.write_bytes(whole[: len(whole) // 2])
    code, report = doctor("--config", str(config), "--no-link", "--source", str(cut),
                          "--sample", "1")
    check = by_name(report)["camera: opens"]
    assert code == 1 and check["status"] == "fail"
    assert "not a video" in check["found"] and "cable" not in check["fix"]


@pytest.mark.integration
def test_a_camera_that_is_not_there_fails_with_its_fix(config):
    code, report = doctor("--config", str(config), "--no-link",
                          "--source", "/dev/v4l/by-id/usb-no-such-camera-video-index0")
    check = by_name(report)["camera: opens"]
    assert code == 1 and not report["ok"]
    assert check["status"] == "fail" and "no such device" in check["found"]
    assert "/dev/v4l/by-id" in check["fix"]


@pytest.mark.integration
@pytest.mark.slow
def test_a_silent_link_fails_with_what_to_check(recording, config):
    code, report = doctor("--config", str(config), "--source", str(recording), "--timeout",
                          "1", "--sample", "1", "--mavlink", f"udpout:127.0.0.1:{free_udp_port()}")
    check = by_name(report)["link: heartbeat"]
    assert code == 1 and check["status"] == "fail"
    assert "no autopilot heartbeat" in check["found"] and "connection string" in check["fix"]
    code, report = doctor("--config", str(config), "--source", str(recording), "--timeout",
                          "1", "--sample", "1", "--mavlink", "/dev/ttyNOSUCH0,57600")
    check = by_name(report)["link: opens"]
    assert code == 1 and check["status"] == "fail" and "SERIALn_BAUD" in check["fix"]


def test_dark_and_burnt_out_frames_and_bare_water_are_told_apart():
    dark = [np.full((120, 160, 3), (16, 20, 26), np.uint8)] * 3  # dark soil, BGR
    checks = {c.name: c for c in _scene_checks(dark, DetectorConfig())}
    assert checks["exposure"].status == "warn" and "dark" in checks["exposure"].found
    assert checks["rows in view"].status == "warn"
    assert "hardly any vegetation" in checks["rows in view"].found
    glare = [np.full((120, 160, 3), 255, np.uint8)] * 3
    assert "overexposed" in _scene_checks(glare, DetectorConfig())[0].found
    paddy = [img for img, _ in synth_frames(3, "weak", seed=5)]
    checks = {c.name: c for c in _scene_checks(paddy, DetectorConfig())}
    assert checks["exposure"].status == "pass" and checks["rows in view"].status == "pass"
    # The same paddy from a monochrome camera (or a grey format): it says why no rows.
    mono = [cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
            for img in paddy]
    check = {c.name: c for c in _scene_checks(mono, DetectorConfig())}["rows in view"]
    assert check.status == "fail" and "no colour" in check.found, check


def test_the_config_is_judged_against_what_was_found():
    model = CameraConfig(height_m=1.5, pitch_deg=60.0, fx_px=500.0, fy_px=500.0, cx_px=320.0,
                         cy_px=240.0, width_px=640, height_px=480).model()
    ardupilot = LinkFindings(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, {"WP_SPEED": 0.5})
    checks = {c.name: c for c in check_config(model, CameraFindings((1280, 720), 30.0),
                                                ardupilot, "px4", 0.8)}
    assert checks["camera model"].status == "fail"  # 4:3 intrinsics, 16:9 frames
    assert checks["output"].status == "fail" and "ArduPilot takes" in checks["output"].fix
    assert checks["speed limit"].status == "warn" and "0.5 m/s" in checks["speed limit"].fix
    px4 = LinkFindings(mav.MAV_AUTOPILOT_PX4, {})
    checks = {c.name: c for c in check_config(None, CameraFindings(), px4, "attitude", 0.8)}
    assert checks["camera model"].status == "fail" and checks["output"].status == "fail"
    # ArduPilot falls back to CRUISE_SPEED where WP_SPEED is 0.
    assert _speed_check({"WP_SPEED": 0.0, "CRUISE_SPEED": 1.0}, 0.8).status == "pass"


def test_a_field_pass_without_the_gps_fix_its_turns_need_is_a_warning_with_its_fix():
    four = CoverageConfig(lanes=4)
    (plain,) = check_field_pass(four, LinkFindings(gps_fix="3d"))
    assert plain.status == "warn" and plain.found.startswith(
        "4 lanes: GPS 3D, the turns need RTK fixed; the pass will hold"), plain.found
    assert "min_gps_fix" in plain.fix
    (rtk,) = check_field_pass(four, LinkFindings(gps_fix="rtk_fixed"))
    assert rtk.status == "pass"
    (float_ok,) = check_field_pass(CoverageConfig(lanes=4, min_gps_fix="rtk_float"),
                                   LinkFindings(gps_fix="rtk_float"))
    assert float_ok.status == "pass"
    # One lane has no turn; a link not checked (or silent on its GPS) says nothing.
    assert check_field_pass(CoverageConfig(), LinkFindings(gps_fix="3d")) == []
    assert check_field_pass(four, LinkFindings()) == []


def test_the_disk_check_and_the_table(tmp_path):
    checks = check_disk(tmp_path / "runs", log_max_mb=64.0)
    assert checks[0].status == "pass" and "free" in checks[0].found
    assert check_disk(tmp_path, log_max_mb=1e12)[0].status == "fail"
    table = format_table(checks + check_disk(tmp_path, log_max_mb=1e12))
    assert table.splitlines()[-1] == "1 pass, 0 warn, 1 fail"
    assert "-> free at least" in table
