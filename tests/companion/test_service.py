"""``paddypilot service``: the unit systemd accepts, rules udev can parse, and the unit's
own command line, as written, running the companion against the twin."""

import argparse
import json
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest

from paddypilot.companion.desk.service import UsbId, exec_start, udev_rules
from paddypilot.sim.dataset import synth_frames
from paddypilot.sim.loopback import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
#: One udev rule item: KEY, KEY{attribute}, an operator, a quoted value.
RULE_ITEM = re.compile(r'^(?P<key>[A-Z_]+)(\{[A-Za-z_]+\})?(?P<op>==|!=|\+=|=)"[^"]*"$')
MATCH_KEYS = {"SUBSYSTEM", "KERNEL", "ATTR", "ATTRS"}


def write_service(tmp_path: Path, config_text: str, *extra: str) -> Path:
    config = tmp_path / "paddypilot.toml"
    config.write_text(config_text)
    r = subprocess.run([sys.executable, "-m", "paddypilot", "service", "--config", str(config),
                        "--root", str(tmp_path / "root"), *extra], capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return tmp_path / "root"


def test_usb_ids_are_checked():
    assert UsbId.parse("046D:0825") == UsbId("046d", "0825")
    assert UsbId.parse("2dae:1016:ABC123").serial == "ABC123"
    for bad in ("046d", "46d:0825", "046d:08zz", "camera"):
        with pytest.raises(argparse.ArgumentTypeError, match="VENDOR:PRODUCT"):
            UsbId.parse(bad)


def test_the_rules_parse_and_name_both_devices():
    rules = udev_rules(UsbId("046d", "0825"), UsbId("2dae", "1016", "ABC"), None)
    lines = [line for line in rules.splitlines() if line and not line.startswith("#")]
    assert len(lines) == 2
    for line in lines:
        items = [item.strip() for item in line.split(",")]
        parsed = [RULE_ITEM.match(item) for item in items]
        assert all(parsed), line
        for m in parsed:  # matches compare, assignments assign
            assert (m["op"] in ("==", "!=")) == (m["key"] in MATCH_KEYS), m.group(0)
        assert 'TAG+="systemd"' in items
    assert 'SYMLINK+="rowcam"' in lines[0] and 'ATTRS{idProduct}=="0825"' in lines[0]
    assert 'SYMLINK+="autopilot"' in lines[1] and 'ATTRS{serial}=="ABC"' in lines[1]
    assert 'KERNEL=="ttyAMA0"' in udev_rules(None, None, "ttyAMA0")


def test_the_unit_is_one_systemd_accepts(tmp_path):
    root = write_service(tmp_path, "[camera]\nheight_m = 1.5\npitch_deg = 60.0\n"
                         "hfov_deg = 60.0\n", "--camera-usb", "046d:0825", "--uart", "ttyAMA0")
    text = (root / "etc/systemd/system/paddypilot.service").read_text()
    assert "SupplementaryGroups=video dialout" in text
    assert "Wants=dev-rowcam.device dev-autopilot.device" in text
    exec_line = next(line for line in text.splitlines() if line.startswith("ExecStart="))
    assert shlex.split(exec_line.removeprefix("ExecStart="))[0] == sys.executable
    assert (root / "etc/udev/rules.d/99-paddypilot.rules").exists()
    if shutil.which("systemd-analyze") is None:
        pytest.skip("no systemd-analyze here to verify the unit with")
    r = subprocess.run(["systemd-analyze", "verify", str(root / "etc/systemd/system/"
                                                         "paddypilot.service")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_config_the_service_cannot_start_with_is_refused(tmp_path):
    config = tmp_path / "paddypilot.toml"
    config.write_text("[run]\nrecord = \"no\"\n")
    r = subprocess.run([sys.executable, "-m", "paddypilot", "service", "--config", str(config),
                        "--root", str(tmp_path / "root")], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert r.returncode != 0 and "record" in r.stderr
    assert not (tmp_path / "root").exists()


@pytest.mark.integration
@pytest.mark.slow
def test_the_units_command_line_runs_the_companion_against_the_twin(tmp_path):
    video = tmp_path / "field.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480))
    for img, _ in synth_frames(20, "weak", seed=1):
        writer.write(img)
    writer.release()
    port = free_udp_port()
    root = write_service(tmp_path, "[camera]\nheight_m = 1.5\npitch_deg = 60.0\n"
                         f"hfov_deg = 60.0\n[run]\nsource = \"{video}\"\nloop_source = true\n"
                         f"[run.link]\nconnection = \"udpout:127.0.0.1:{port}\"\n")
    text = (root / "etc/systemd/system/paddypilot.service").read_text()
    command = shlex.split(next(line for line in text.splitlines()
                               if line.startswith("ExecStart=")).removeprefix("ExecStart="))
    assert command == exec_start(tmp_path / "paddypilot.toml")
    work = tmp_path / "var-lib-paddypilot"  # the unit's WorkingDirectory
    work.mkdir()
    twin = subprocess.Popen([sys.executable, "-m", "paddypilot", "sim", "--mavlink",
                             f"udpin:127.0.0.1:{port}", "--duration", "60"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.5)
        companion = subprocess.Popen(command, cwd=work, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE)
        time.sleep(6.0)
        companion.send_signal(signal.SIGTERM)  # the unit's KillSignal
        _, err = companion.communicate(timeout=15)
    finally:
        twin.terminate()
        twin.wait(10)
    assert companion.returncode == 0, err.decode()[-2000:]
    log = next((work / "runs").glob("run-*.jsonl"))
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert records[0]["type"] == "header" and records[-1]["type"] == "end"
    frames = [r for r in records if r.get("type") == "frame"]
    assert len(frames) >= 10
    # It found the twin (disarmed in MANUAL): advisory, never commanding.
    assert frames[-1]["link"] == "advisory", frames[-1]
    assert not any(r["link"] == "commanding" for r in frames)
