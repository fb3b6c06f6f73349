"""``paddypilot run`` as a real process: signals, kill -9, and what the log keeps."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from paddypilot.companion.sources import VideoFileSource
from paddypilot.sim.dataset import synth_frames
from tests.mavpeer import GUIDED, AutopilotPeer, free_udp_port

pytestmark = pytest.mark.integration  # real processes and signals (the slow ones are marked so)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("imgs")
    for i, (img, _) in enumerate(synth_frames(4, "weak", seed=3)):
        cv2.imwrite(str(root / f"{i:03d}.jpg"), img)
    (root / "009.jpg").write_bytes(b"corrupt")
    return root


def start(folder: Path, logs: Path, port: int, *extra: str) -> subprocess.Popen:
    cfg = logs / "p.toml"
    cfg.write_text("[camera]\nheight_m = 1.5\npitch_deg = 60.0\nhfov_deg = 60.0\n"
                   "[guidance]\nrow_spacing_m = 0.28\n")
    cmd = [sys.executable, "-m", "paddypilot", "run", "--source", str(folder), "--loop",
           "--fps", "20", "--mavlink", f"udpout:127.0.0.1:{port}", "--config", str(cfg),
           "--log-dir", str(logs), "--quiet", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=Path(__file__).resolve().parents[2])


def wait_for_records(logs: Path, n: int, timeout_s: float = 20.0) -> Path:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        files = list(logs.glob("run-*.jsonl"))
        if files and sum(1 for _ in open(files[0])) > n:
            return files[0]
        time.sleep(0.1)
    raise AssertionError("the run wrote no log")


@pytest.mark.slow
def test_kill_9_leaves_a_log_of_whole_lines(folder, tmp_path):
    port = free_udp_port()
    proc = start(folder, tmp_path, port, "--dry-run")
    try:
        log = wait_for_records(tmp_path, 15)
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    lines = log.read_text().splitlines()
    assert len(lines) > 15
    records = [json.loads(line) for line in lines]  # every line parses
    assert records[0]["type"] == "header" and records[0]["camera"]["height_m"] == 1.5
    assert records[0]["source"] == {"kind": "ImageFolderSource"}
    assert records[0]["run"]["capture"]["width_px"] is None  # the driver's choice
    assert any(r.get("measurement") for r in records[1:])


@pytest.mark.slow
def test_sigterm_stops_the_vehicle_flushes_and_exits_0(folder, tmp_path):
    port = free_udp_port()
    peer = AutopilotPeer(port)
    peer.mode, peer.armed = GUIDED, True
    proc = start(folder, tmp_path, port)
    try:
        end = time.monotonic() + 25
        while time.monotonic() < end and not peer.received["SET_ATTITUDE_TARGET"]:
            peer.pump(0.05)
        assert peer.received["SET_ATTITUDE_TARGET"], proc.stderr.read1().decode()
        peer.pump(1.0)  # a loop through the folder, corrupt file included
        proc.send_signal(signal.SIGTERM)
        t_sig = time.monotonic()
        while proc.poll() is None and time.monotonic() < t_sig + 10:
            peer.pump(0.05)
        peer.pump(0.3)
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        peer.close()
    last = peer.received["SET_ATTITUDE_TARGET"][-1]
    assert last.thrust == 0.0  # the last word is a stop
    log = next(tmp_path.glob("run-*.jsonl"))
    records = [json.loads(x) for x in log.read_text().splitlines()]
    assert records[-1]["type"] == "end"
    assert records[-1]["source_stats"]["corrupt"] >= 1  # 009.jpg counted, skipped


def test_run_without_camera_config_is_refused(folder, tmp_path):
    r = subprocess.run([sys.executable, "-m", "paddypilot", "run", "--source", str(folder),
                        "--mavlink", f"udpout:127.0.0.1:{free_udp_port()}", "--quiet",
                        "--log-dir", str(tmp_path)], capture_output=True, text=True,
                       timeout=60, cwd=Path(__file__).resolve().parents[2])
    assert r.returncode != 0 and "height_m" in r.stderr


def test_video_file_that_disappears_is_reopened(tmp_path):
    from paddypilot.sim.clock import SimClock

    path = tmp_path / "clip.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (160, 120))
    for i in range(5):
        w.write(np.full((120, 160, 3), 40 * i, np.uint8))
    w.release()
    clock = SimClock()
    src = VideoFileSource(path, fps=0, loop=True, clock=clock)
    got = [src.read() for _ in range(5)]
    assert all(f is not None for f in got)
    hidden = tmp_path / "away.mp4"
    os.rename(path, hidden)
    for _ in range(6):  # end of file, then reopening fails while the file is gone
        assert src.read() is None
        clock.advance(1.0)
    assert src.stats["missing"] >= 1
    os.rename(hidden, path)
    frames = []
    for _ in range(10):
        clock.advance(10.0)  # past any backoff
        f = src.read()
        if f is not None:
            frames.append(f)
    assert frames, dict(src.stats)
    assert not src.exhausted
