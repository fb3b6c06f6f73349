"""Faults on the real firmware (``benchmarks/sitl_faults.py``): one lane on ArduPilot SITL
with an operator takeover, a camera freeze, a dropped companion link, a GPS glitch, the
GPS lost, a copter's heartbeats on the link and an autopilot reboot."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.companion.test_sitl import _sitl_or_skip

pytestmark = [pytest.mark.sitl, pytest.mark.integration]

ROOT = Path(__file__).resolve().parents[2]


def test_faults_on_the_real_firmware(tmp_path):
    _sitl_or_skip()
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "sitl_faults.py"), "--json",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=420)
    assert r.stdout.strip(), r.stderr[-2000:]
    report = json.loads(r.stdout.strip().splitlines()[-1])
    faults = {f["fault"]: f for f in report["faults"]}
    # Not one setpoint once the autopilot had said it was not armed in GUIDED.
    assert report["setpoints_while_forbidden"] == 0, report
    assert report["setpoints"] > 100
    assert report["log_lines_torn"] == 0
    takeover = faults["operator takes over"]
    assert takeover["first_reaction"]["statustext"].startswith("PADDYPILOT ADVISORY")
    assert takeover["first_reaction"]["after_s"] < 0.5, takeover
    freeze = faults["camera freezes"]
    assert freeze["at_rest_after_s"] is not None and freeze["at_rest_after_s"] < 5.0, freeze
    drop = faults["companion link drops"]
    assert any("target not received" in text and t < 3.5
               for t, text in drop["autopilot_said"]), drop
    wrong = faults["wrong vehicle"]
    assert wrong["copter_heartbeats"] >= 3
    assert wrong["setpoints_while_copter_heard"] == 0, wrong
    assert wrong["first_reaction"]["statustext"] == \
        "PADDYPILOT ADVISORY (wrong vehicle quadrotor)", wrong
    reboot = faults["autopilot reboot"]
    assert reboot["first_reaction"]["statustext"] == "PADDYPILOT AUTOPILOT LINK LOST"
    assert reboot["first_reaction"]["after_s"] < 1.5, reboot
    # Not one setpoint to the rebooted autopilot before the operator armed it in GUIDED;
    # then the companion commands it again.
    assert reboot["setpoints_before_guided_and_armed"] == 0, reboot
    assert reboot["first_setpoint_after_s"] is not None, reboot
    assert reboot["first_setpoint_after_s"] >= reboot["guided_and_armed_again_after_s"]
    # ... and finishes the lane: stopped at the end of the rows, where the boat really is.
    assert report["stopped_at_end"] and abs(report["past_end_m"]) <= 0.5, report["past_end_m"]
    for f in report["faults"]:
        if f["fault"] != "autopilot reboot":  # the boat drifts while the autopilot boots
            assert f["lane_before"] == f["lane_after"], f
    assert r.returncode == 0, report["misses"]


def test_faults_on_the_real_px4_firmware(tmp_path):
    """``benchmarks/px4_faults.py``: the operator leaves OFFBOARD, the companion link
    drops, PX4 restarts; checked on the bytes PX4 received (a UDP tap)."""
    from tests.companion.test_sitl import _px4_sitl_or_skip

    _px4_sitl_or_skip()
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "px4_faults.py"), "--json",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.stdout.strip(), r.stderr[-2000:]
    report = json.loads(r.stdout.strip().splitlines()[-1])
    faults = {f["fault"]: f for f in report["faults"]}
    # Not one motion setpoint once PX4 had said it was not armed in OFFBOARD, had said
    # nothing since the link came back, or had gone quiet; zero-motion ones go on, so
    # that OFFBOARD can be engaged.
    assert report["motion_while_forbidden"] == 0, report
    assert report["motion_setpoints"] > 50 and report["zero_motion_setpoints"] > 10, report

    def said_within(fault: dict, text: str, seconds: float) -> bool:
        return any(t <= seconds and said.startswith(text) for t, said in fault["said"])

    # PX4 heartbeats at 1 Hz: a mode change is news within a second; silence is a lost
    # link after the 1.2 s silence timeout.
    assert said_within(faults["operator leaves OFFBOARD"], "PADDYPILOT ADVISORY", 1.5), faults
    drop = faults["companion link drops"]
    assert said_within(drop, "PADDYPILOT AUTOPILOT LINK LOST", 1.5), drop
    assert drop["px4_mode_main_after"] != 6, drop  # PX4's offboard-loss failsafe
    assert said_within(faults["PX4 restarts"], "PADDYPILOT AUTOPILOT LINK LOST", 1.5), faults
    for f in faults.values():  # and on the operator's OFFBOARD it steers again
        assert f.get("commanding_again_s") is not None, f
    assert r.returncode == 0, report["misses"]
