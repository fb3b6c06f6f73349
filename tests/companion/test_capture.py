"""Live cameras: any path to the device is taken, a path that is not one is refused
saying what it is, and what the capture is asked for is applied and read back."""

import os
import stat

import cv2
import numpy as np
import pytest

from paddypilot.companion.capture import (
    CaptureConfig,
    Delivered,
    capture_mismatches,
    fourcc_text,
    is_video_device,
    video_device,
)
from paddypilot.companion.config import ConfigError, parse_config
from paddypilot.companion.sources import LiveCaptureSource, open_source


def test_a_v4l2_character_device_is_a_camera_and_other_devices_are_not():
    assert is_video_device(stat.S_IFCHR | 0o660, os.makedev(81, 0))
    assert not is_video_device(stat.S_IFCHR | 0o660, os.makedev(188, 0))  # /dev/ttyUSB0
    assert not is_video_device(stat.S_IFBLK | 0o660, os.makedev(81, 0))
    assert not is_video_device(stat.S_IFREG | 0o644, 0)


def test_a_link_to_a_device_that_is_not_a_camera_is_refused_naming_both(tmp_path):
    link = tmp_path / "rowcam"
    link.symlink_to("/dev/null")
    with pytest.raises(ValueError, match=r"rowcam \(-> /dev/null\) is not a video device: "
                       r"it is a character device of major 1"):
        video_device(str(link))
    with pytest.raises(ValueError, match="is not a video device"):
        open_source("/dev/null")


def test_a_missing_device_and_a_plain_file_are_refused_with_what_to_do(tmp_path):
    with pytest.raises(ValueError, match=r"no such device .*by-id"):
        open_source("/dev/v4l/by-id/usb-no-such-camera-video-index0")
    plain = tmp_path / "cam"
    plain.write_text("")
    with pytest.raises(ValueError, match="it is not a device"):
        video_device(str(plain))


def test_capture_settings_are_checked_where_they_are_given():
    with pytest.raises(ValueError, match="set both or neither"):
        CaptureConfig(width_px=1280)
    with pytest.raises(ValueError, match="four ASCII characters"):
        CaptureConfig(fourcc="MJPEG")
    with pytest.raises(ValueError, match='"auto" or a number'):
        CaptureConfig(exposure="manual")
    cfg = parse_config({"run": {"capture": {"width_px": 1280, "height_px": 720, "fps": 30,
                                            "fourcc": "MJPG", "exposure": "auto"}}})
    assert cfg.run.capture == CaptureConfig(1280, 720, 30.0, "MJPG", "auto")
    assert parse_config({"run": {"capture": {"exposure": 120}}}).run.capture.exposure == 120
    with pytest.raises(ConfigError, match=r"\[run.capture\] fps = -5"):
        parse_config({"run": {"capture": {"fps": -5}}})


def test_what_the_camera_gives_other_than_asked_is_said():
    asked = CaptureConfig(1280, 720, 30.0, "MJPG")
    got = Delivered("V4L2", 640, 480, 15.0, "YUYV", 3.0, 156.0)
    said = capture_mismatches(asked, got)
    assert said == ["asked 1280x720, the camera gives 640x480",
                    "asked 30 fps, the camera says 15", "asked MJPG, the camera gives YUYV"]
    # A frame's real size outranks the driver's report; what was not asked is not said.
    assert capture_mismatches(CaptureConfig(640, 480), got, (640, 480)) == []
    assert capture_mismatches(CaptureConfig(), got) == []
    assert fourcc_text(cv2.VideoWriter_fourcc(*"MJPG")) == "MJPG" and fourcc_text(0) == ""


@pytest.mark.integration
def test_a_live_capture_reads_back_what_it_delivers(tmp_path):
    # A capture that cannot change its size (a file behind OpenCV's capture API, as a
    # camera whose driver ignores the request): the source says what it really gives.
    path = tmp_path / "cam.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240))
    for i in range(60):
        writer.write(np.full((240, 320, 3), 2 * i, np.uint8))
    writer.release()
    src = LiveCaptureSource(str(path), capture=CaptureConfig(width_px=640, height_px=480))
    try:
        assert src.wait_first_frame(10.0)
        assert (src.delivered.width_px, src.delivered.height_px) == (320, 240)
        assert src.mismatches == ["asked 640x480, the camera gives 320x240"]
        described = src.describe()
        assert described["asked"] == {"width_px": 640, "height_px": 480}
        assert described["delivered"]["width_px"] == 320
        frame = src.read(timeout_s=2.0)
        assert frame is not None and frame.image.shape == (240, 320, 3)
    finally:
        src.close()
