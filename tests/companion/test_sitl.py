"""The whole loop against the real ArduPilot Rover firmware (SITL), when it is here.

Runs ``paddypilot demo --mavlink sitl`` as a user would: it starts SITL in a private
network namespace, waits for the EKF, a simulated operator arms and engages GUIDED from
a ground-station link, and the companion follows a short lane to its end, turns in the
headland into the next lane, follows it and stops at its end."""

import json
import subprocess
import sys

import pytest

from paddypilot.sim.sitl import SitlUnavailable, find_sitl

pytestmark = [pytest.mark.sitl, pytest.mark.integration]


def _sitl_or_skip() -> None:
    """Skip, saying why, unless SITL and a private network namespace are to be had."""
    try:
        find_sitl()
    except SitlUnavailable as e:
        pytest.skip(str(e))
    _sitl_or_skip_namespace()


def test_two_short_lanes_on_the_real_firmware(tmp_path):
    _sitl_or_skip()
    r = subprocess.run([sys.executable, "-m", "paddypilot", "demo", "--mavlink", "sitl",
                        "--distance", "10", "--lanes", "2", "--level", "moderate", "--json",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=420)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["autopilot"] == "sitl"
    assert s["lanes_completed"] == 2 and s["turns"] == 1, s
    assert s["wrong_lane_entries"] == 0, s
    for lane in s["lanes"]:
        assert lane["in_lane_fraction"] == 1.0, s["lanes"]
        assert lane["followed_m"] >= 0.7 * 10.0, s["lanes"]  # not cut short
        assert lane["rms_xte_m"] <= 0.05 and lane["max_xte_m"] <= 0.10, s["lanes"]
    assert s["reached_end"] and s["stopped_at_end"], s
    # A command per fresh frame, up to the 10 Hz rate: the rate is the commander's, the
    # frame rate the machine's (a busy CI host ran the detector at 55 ms, 5.3 fps).
    frames = [json.loads(line) for line in (tmp_path / "run.jsonl").read_text().splitlines()]
    commanding = [f["t_capture_s"] for f in frames
                  if f.get("type") == "frame" and f.get("link") == "commanding"]
    frame_rate_hz = (len(commanding) - 1) / (commanding[-1] - commanding[0])
    assert s["command_rate_hz"] >= 0.9 * min(10.0, frame_rate_hz), (s, frame_rate_hz)
    # What the companion says reached the ground station through the autopilot.
    gcs = s["ground_station"]
    assert gcs["companion_heartbeat"], gcs
    assert {"xte", "hdg_err", "conf", "lane", "phase"} <= set(gcs["named_values"]), gcs
    assert "PADDYPILOT COMMANDING" in gcs["statustexts"], gcs
    assert any(t.startswith("PADDYPILOT LANE") for t in gcs["statustexts"]), gcs
    # Every phase was announced (the log keeps what was said: over SITL's 57600 baud
    # SERIAL1 a forwarded STATUSTEXT may be dropped, as over a telemetry radio).
    said = [f["text"] for f in frames if f.get("type") == "status"]
    for text in ("PADDYPILOT LANE 1/2: HEADLAND", "PADDYPILOT LANE 1/2: TURNING",
                 "PADDYPILOT LANE 1/2: ENTERING", "PADDYPILOT LANE 2/2: FOLLOWING",
                 "PADDYPILOT FIELD DONE: 2 LANES"):
        assert text in said, said


def test_the_next_lane_at_narrow_rows_in_a_current_on_the_real_firmware(tmp_path):
    """0.25 m rows with a current of 0.1 m/s across them, the case that entered the
    neighbour's lane on every turn on SITL while the twin entered each right: out of the
    turn the boat can be a lane off, and the next lane is the one nearest the plan."""
    _sitl_or_skip()
    r = subprocess.run([sys.executable, "-m", "paddypilot", "demo", "--mavlink", "sitl",
                        "--distance", "10", "--lanes", "2", "--level", "moderate",
                        "--row-spacing", "0.25", "--current", "0.1", "--current-from", "right",
                        # (started near the lane's centre: this is about the next lane, and
                        # the default start, a third of a lane off and turned 8 deg away,
                        # swings 3-4 cm further while the rows are acquired)
                        "--start-offset", "0.03", "--start-heading", "2",
                        "--seed", "7", "--json", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=420)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["lanes_completed"] == 2 and s["wrong_lane_entries"] == 0, s
    turn = s["turn_log"][0]
    assert turn["outcome"] == "entered", s["turn_log"]
    # Vision's rows and the plan agreed where the pass entered (within 0.4 spacings,
    # [coverage] entry_max_offset_lanes; SITL's 4-lane runs gave 1-6 cm).
    assert abs(turn["entry_offset_m"]) <= 0.4 * 0.25, s["turn_log"]
    for lane in s["lanes"]:  # half a 0.25 m lane is 12.5 cm
        assert lane["in_lane_fraction"] == 1.0, s["lanes"]
        assert lane["rms_xte_m"] <= 0.05 and lane["max_xte_m"] <= 0.10, s["lanes"]
    assert s["reached_end"] and s["stopped_at_end"], s


#: Run inside the private network namespace: SITL, then ``paddypilot doctor`` against it
#: until its EKF has settled (about 30 s after start), printing the last report.
DOCTOR_ON_SITL = """
import json, subprocess, sys, time
from paddypilot.sim.sitl import SitlConfig, SitlProcess, reexec_in_private_network
reexec_in_private_network()  # already in one: brings its loopback up
source, config = sys.argv[1], sys.argv[2]
# FS_GCS_ENABLE 1, as docs/field-setup.md tells the operator to set (SITL's default is 0).
with SitlProcess(SitlConfig(params={"FS_GCS_ENABLE": 1})) as sitl:
    end = time.monotonic() + 120
    while True:
        r = subprocess.run([sys.executable, "-m", "paddypilot", "doctor", "--json", "--source",
                            source, "--config", config, "--mavlink", sitl.connection,
                            "--sample", "2", "--timeout", "20"], capture_output=True, text=True)
        report = json.loads(r.stdout)
        settled = any(c["name"] == "position estimate" and c["status"] == "pass"
                      for c in report["checks"])
        if settled or time.monotonic() > end:
            print(json.dumps({"code": r.returncode, "report": report}))
            break
        time.sleep(3)
"""


def test_doctor_on_the_real_firmware(tmp_path):
    _sitl_or_skip()
    import cv2

    from paddypilot.sim.dataset import synth_frames

    video = tmp_path / "field.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 15, (640, 480))
    for img, _ in synth_frames(30, "weak", seed=2):
        writer.write(img)
    writer.release()
    config = tmp_path / "p.toml"
    config.write_text("[camera]\nheight_m = 1.5\npitch_deg = 60.0\nhfov_deg = 60.0\n"
                      f"[run]\nlog_dir = \"{tmp_path / 'runs'}\"\n")
    script = tmp_path / "doctor_on_sitl.py"
    script.write_text(DOCTOR_ON_SITL)
    flags = ["-n"] if subprocess.run(["id", "-u"], capture_output=True,
                                     text=True).stdout.strip() == "0" else ["-rn"]
    r = subprocess.run(["unshare", *flags, sys.executable, str(script), str(video),
                        str(config)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    checks = {f"{c['area']}: {c['name']}": c for c in out["report"]["checks"]}
    assert checks["link: heartbeat"]["found"].startswith("ArduPilot surface_boat"), checks
    for name in ("link: vehicle", "link: position estimate", "link: local position",
                 "link: GPS", "link: ATTITUDE rate", "link: LOCAL_POSITION_NED rate",
                 "link: guided timeout", "config: output", "config: speed limit"):
        assert checks[name]["status"] == "pass", checks[name]
    assert checks["link: mode"]["found"] == "MANUAL, disarmed", checks["link: mode"]
    assert out["code"] == 0 and out["report"]["ok"], checks
    # A boat set up as the field setup says: nothing to warn of.
    assert all(c["status"] == "pass" for c in checks.values()), checks


def test_a_serial_link_to_the_real_firmware(tmp_path):
    """The companion on a serial line at a TELEM port's default 57600 baud (a pty pair
    paced at that rate on SITL's SERIAL0): the single-lane targets hold."""
    _sitl_or_skip()
    r = subprocess.run([sys.executable, "-m", "paddypilot", "demo", "--mavlink", "sitl",
                        "--sitl-serial", "57600", "--distance", "10", "--level", "moderate",
                        "--json", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=420)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["link"]["serial_baud"] == 57600 and s["link"]["to_autopilot"] > 0, s["link"]
    assert s["in_lane_fraction"] == 1.0, s
    assert s["rms_xte_m"] <= 0.05 and s["max_xte_m"] <= 0.10, s
    assert s["reached_end"] and s["stopped_at_end"], s
    header = json.loads((tmp_path / "run.jsonl").read_text().splitlines()[0])
    assert header["run"]["link"]["connection"].endswith(",57600"), header["run"]["link"]


def _px4_sitl_or_skip() -> None:
    from paddypilot.sim.px4_sitl import find_px4_sitl

    try:
        find_px4_sitl()
    except SitlUnavailable as e:
        pytest.skip(str(e))
    _sitl_or_skip_namespace()


def _sitl_or_skip_namespace() -> None:
    flags = ["-n"] if subprocess.run(["id", "-u"], capture_output=True,
                                     text=True).stdout.strip() == "0" else ["-rn"]
    probe = subprocess.run(["unshare", *flags, "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"no private network namespace here: {probe.stderr.strip()}")


def test_a_short_lane_on_the_real_px4_firmware(tmp_path):
    """PX4 SITL's SIH Ackermann rover: the companion streams zero motion until the
    operator's OFFBOARD is accepted, then follows the lane by velocity setpoints (output
    auto -> px4) and stops at its end."""
    _px4_sitl_or_skip()
    r = subprocess.run([sys.executable, "-m", "paddypilot", "demo", "--mavlink", "px4-sitl",
                        "--distance", "10", "--level", "moderate", "--json",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["autopilot"] == "px4-sitl"
    assert "PADDYPILOT COMMANDING" in s["ground_station"]["statustexts"], s["ground_station"]
    assert s["distance_m"] >= 0.7 * 10.0, s  # it drove the lane, not stalled at the start
    assert s["reached_end"] and s["stopped_at_end"], s  # at its own braking
    # Within its lane (half a 0.3 m lane is 0.15 m) nearly throughout. The SIH rover
    # slips sideways 7-10 deg and overshoots its speed by half: runs of 10-20 m gave RMS
    # 4.6-7.6 cm, max 7.9-15.4 cm, 97.8-100 % in lane. These bounds are what it holds,
    # not ArduPilot's 5 / 10 cm (see docs/real-firmware.md).
    assert s["in_lane_fraction"] >= 0.95, s
    assert s["rms_xte_m"] <= 0.10 and s["max_xte_m"] <= 0.20, s
    records = [json.loads(line) for line in (tmp_path / "run.jsonl").read_text().splitlines()]
    frames = [f for f in records if f.get("type") == "frame" and f.get("command")]
    assert any(f["command"]["kind"] == "guidance" for f in frames), frames[:3]
    # OFFBOARD is accepted only after setpoints streamed, so zero motion went out while the
    # operator waited (between frames, so not in the frame log). How many depends on when
    # the operator's once-a-second request lands (CI saw 9, 19 here), so no count is asked.
    assert s["zero_motion_setpoints"] >= 1, s
    end = next(r for r in records if r.get("type") == "end")
    assert end["counters"]["zero_motion"] == s["zero_motion_setpoints"], end
    for f in frames:  # motion only in OFFBOARD
        if f["command"]["kind"] == "guidance":
            assert f["mode"] == "OFFBOARD" and f["link"] == "commanding", f


def test_a_two_lane_pass_on_the_real_px4_firmware(tmp_path):
    """PX4's SIH rover turns at the speed it moves at all (it creeps below 0.75 m/s):
    at a boat's 0.5 m/s the creep read as a current, the turn sped up mid-bulb and the
    pass held 1 m off the turn path in 6 of 11 runs. Its simulated GPS says 3D, so the
    pass is told that a 3D fix will do."""
    _px4_sitl_or_skip()
    cfg = tmp_path / "px4.toml"
    cfg.write_text('[coverage]\nmin_gps_fix = "3d"\n')
    r = subprocess.run([sys.executable, "-m", "paddypilot", "demo", "--mavlink", "px4-sitl",
                        "--lanes", "2", "--distance", "15", "--config", str(cfg), "--json",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["pass_phase"] != "held", s["pass_reason"]
    assert s["lanes_completed"] == 2 and s["wrong_lane_entries"] == 0, s["turn_log"]
    assert abs(s["stopped_past_end_m"]) <= 0.5, s  # 6 runs: 0.12-0.18 m short
