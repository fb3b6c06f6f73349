"""The live preview page, end to end in a real headless Chromium."""

import re
import shutil
import subprocess
import threading
import time
import urllib.request

import cv2
import numpy as np
import pytest

from paddypilot.companion.link import LinkConfig, MavLink
from paddypilot.companion.preview import Preview
from paddypilot.companion.run import Companion, RunConfig
from paddypilot.companion.sources import ImageFolderSource
from paddypilot.sim.loopback import free_tcp_port
from paddypilot.sim.world import synthetic_camera
from tests.mavpeer import free_udp_port

pytestmark = pytest.mark.integration  # a browser and a running loop (the slow ones are marked so)


CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def chromium():
    """Debian's chromium (``make browser`` installs it where apt can; else this skips)."""
    path = shutil.which("chromium")
    if path is None:
        pytest.skip("no chromium on this machine: 'make browser' installs it (Debian's "
                    "package, as root)")
    return path


@pytest.fixture
def running(frames, tmp_path):
    link_cfg = LinkConfig(connection=f"udpout:127.0.0.1:{free_udp_port()}")
    comp = Companion(RunConfig(link=link_cfg, dry_run=True),
                     ImageFolderSource(frames / "rows", fps=20, loop=True), MavLink(link_cfg),
                     synthetic_camera(), preview=Preview("127.0.0.1", free_tcp_port()))
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            comp.step(frame_timeout_s=0.005)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    yield comp
    stop.set()
    t.join(5)
    comp.shutdown()


def dump_dom(chromium, url, tmp_path, budget_ms=3000) -> str:
    profile = tmp_path / f"profile-{time.monotonic_ns()}"
    r = subprocess.run([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                        f"--virtual-time-budget={budget_ms}", "--dump-dom", url],
                       capture_output=True, text=True, timeout=120)
    return r.stdout


@pytest.mark.slow
@pytest.mark.browser
def test_page_loads_stream_shows_frames_and_numbers_update(chromium, running, tmp_path):
    host, port = running.sinks.preview.address
    url = f"http://{host}:{port}/"
    time.sleep(1.0)
    # The stream: real JPEG frames of the camera's size.
    with urllib.request.urlopen(url + "stream.mjpg", timeout=10) as r:
        data = r.read(400_000)
    start = data.index(b"\xff\xd8")
    end = data.index(b"\xff\xd9", start) + 2
    img = cv2.imdecode(np.frombuffer(data[start:end], np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (480, 640, 3)
    # The page in a browser: JS fills in the figures and sees the stream's frames.
    dom1 = dump_dom(chromium, url, tmp_path)
    frames1 = int(re.search(r'id="frames">(\d+)<', dom1).group(1))
    assert frames1 > 0
    assert re.search(r'id="img">640x480<', dom1), dom1[-600:]
    assert re.search(r'id="xte">[-+]?\d+\.\d cm<', dom1)
    time.sleep(1.0)
    dom2 = dump_dom(chromium, url, tmp_path)
    assert int(re.search(r'id="frames">(\d+)<', dom2).group(1)) > frames1  # it updates


def test_preview_is_read_only_and_local(running):
    host, port = running.sinks.preview.address
    assert host == "127.0.0.1"
    req = urllib.request.Request(f"http://{host}:{port}/", method="POST", data=b"x")
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=5)
    assert e.value.code == 501  # no control endpoints at all
    with pytest.raises(urllib.error.HTTPError):
        urllib.request.urlopen(f"http://{host}:{port}/arm", timeout=5)


def test_close_ends_a_stream_whose_client_stays_connected():
    # A handler streaming to a client that never hangs up must end on close(): left
    # running to interpreter exit, it can be stopped inside OpenCV and abort the process.
    before = set(threading.enumerate())
    preview = Preview("127.0.0.1", free_tcp_port())
    preview.publish(np.full((48, 64, 3), 90, np.uint8), None, None, {})
    host, port = preview.address
    r = urllib.request.urlopen(f"http://{host}:{port}/stream.mjpg", timeout=5)
    assert b"\xff\xd8" in r.read(100)  # a JPEG came through
    time.sleep(0.2)
    assert preview.served_frames == 1  # no new frame published: nothing re-sent
    preview.close()
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and set(threading.enumerate()) - before:
        time.sleep(0.05)
    assert not set(threading.enumerate()) - before
    r.close()
