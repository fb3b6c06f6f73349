"""What a live camera is asked to deliver, and what it really delivers.

A USB camera opens at whatever its driver picks (often 640x480 YUYV at a frame rate
below 30 fps over USB 2); the ``[run.capture]`` table asks for a frame size, a frame rate,
a pixel format and an exposure through OpenCV's capture properties. Drivers accept
what they can and silently substitute the rest, so the settings are read back after
they are applied, and the source keeps what it got (:class:`Delivered`) for the run
log's header and the operator.

The order matters on V4L2: the pixel format first (a USB 2 camera gives 1280x720 at
30 fps only as MJPG), then the size, then the rate.

Exposure: ``"auto"`` asks for the driver's automatic exposure; a number sets it by hand,
in the driver's units (V4L2 ``exposure_time_absolute``: 100 µs steps). A camera over
water at a fixed exposure loses the rows in every cloud's shadow, so auto is the norm;
a fixed value is for cameras whose auto exposure hunts on glints.
"""

from __future__ import annotations

import os
import stat
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2

#: V4L2's CAP_PROP_AUTO_EXPOSURE values (OpenCV passes them through): manual exposure, and
#: aperture priority, the automatic mode UVC cameras offer.
V4L2_MANUAL_EXPOSURE = 1
V4L2_AUTO_EXPOSURE = 3
#: The character-device major number of Video4Linux devices (Linux's devices.txt).
V4L_MAJOR = 81


@dataclass(frozen=True)
class CaptureConfig:
    """The ``[run.capture]`` table: what a live camera (a device or stream) is asked
    for; unset keys keep the driver's choice. Files and folders ignore it.

    Attributes
    ----------
    width_px, height_px : int
        Frame size; set both or neither.
    fps : float
        Frame rate, frames/s.
    fourcc : str
        Pixel format, four characters: "MJPG" (compressed: full size at 30 fps over
        USB 2) or "YUYV" (raw: less latency, lower rates at large sizes).
    exposure : str or float
        "auto", or a manual exposure in the driver's units (V4L2: 100 µs steps).
    """

    width_px: int | None = None
    height_px: int | None = None
    fps: float | None = None
    fourcc: str | None = None
    exposure: str | float | None = None

    def __post_init__(self) -> None:
        if (self.width_px is None) != (self.height_px is None):
            raise ValueError("width_px and height_px: set both or neither")
        for name in ("width_px", "height_px", "fps"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if self.fourcc is not None and (len(self.fourcc) != 4 or not self.fourcc.isascii()):
            raise ValueError(f"fourcc must be four ASCII characters (MJPG, YUYV), got "
                             f"{self.fourcc!r}")
        if isinstance(self.exposure, str) and self.exposure != "auto":
            raise ValueError(f"exposure must be \"auto\" or a number, got {self.exposure!r}")
        if isinstance(self.exposure, int | float) and self.exposure <= 0:
            raise ValueError(f"exposure must be > 0, got {self.exposure}")


@dataclass(frozen=True)
class Delivered:
    """What the capture reports after the settings were applied (OpenCV's read-back;
    0 or "" where the backend does not say)."""

    backend: str
    width_px: int
    height_px: int
    fps: float
    fourcc: str
    auto_exposure: float
    exposure: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def fourcc_text(code: float) -> str:
    """The four characters of OpenCV's CAP_PROP_FOURCC value ("" if none)."""
    n = int(code)
    text = "".join(chr((n >> 8 * i) & 0xFF) for i in range(4))
    return text if n and text.isprintable() else ""


def apply_capture(cap: cv2.VideoCapture, config: CaptureConfig) -> Delivered:
    """Ask ``cap`` for ``config``'s settings (pixel format, size, rate, exposure, in
    that order) and return what it then reports."""
    if config.fourcc is not None:
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*config.fourcc))
    if config.width_px is not None and config.height_px is not None:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, config.width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, config.height_px)
    if config.fps is not None:
        cap.set(cv2.CAP_PROP_FPS, config.fps)
    if config.exposure == "auto":
        cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_AUTO_EXPOSURE)
    elif config.exposure is not None:
        cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, V4L2_MANUAL_EXPOSURE)
        cap.set(cv2.CAP_PROP_EXPOSURE, float(config.exposure))
    return read_back(cap)


def read_back(cap: cv2.VideoCapture) -> Delivered:
    """The capture's settings as it reports them."""
    try:
        backend = cap.getBackendName()
    except cv2.error:
        backend = ""
    return Delivered(backend=backend,
                     width_px=int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                     height_px=int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                     fps=round(float(cap.get(cv2.CAP_PROP_FPS)), 2),
                     fourcc=fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)),
                     auto_exposure=float(cap.get(cv2.CAP_PROP_AUTO_EXPOSURE)),
                     exposure=float(cap.get(cv2.CAP_PROP_EXPOSURE)))


def capture_mismatches(config: CaptureConfig, got: Delivered,
                       frame_size: tuple[int, int] | None = None) -> list[str]:
    """What the camera gives other than what was asked, one sentence each (empty when it
    gives everything asked). ``frame_size`` (width, height) is a frame's real size,
    which outranks the reported one."""
    width, height = frame_size or (got.width_px, got.height_px)
    said = []
    if config.width_px is not None and (width, height) != (config.width_px, config.height_px):
        said.append(f"asked {config.width_px}x{config.height_px}, the camera gives "
                    f"{width}x{height}")
    if config.fps is not None and got.fps and abs(got.fps - config.fps) > 0.5:
        said.append(f"asked {config.fps:g} fps, the camera says {got.fps:g}")
    if config.fourcc is not None and got.fourcc and got.fourcc != config.fourcc:
        said.append(f"asked {config.fourcc}, the camera gives {got.fourcc}")
    return said


def is_video_device(mode: int, rdev: int) -> bool:
    """Whether a file of ``os.stat`` mode ``mode`` and device ``rdev`` is a V4L2 device."""
    return stat.S_ISCHR(mode) and os.major(rdev) == V4L_MAJOR


def video_device(spec: str) -> str:
    """The device node that ``spec`` names (a /dev/videoN, or a link to one such as a
    udev rule's /dev/rowcam, /dev/v4l/by-id/... or /dev/v4l/by-path/...), resolved; a
    path that is not a video device is refused, saying what it is."""
    path = Path(spec)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ValueError(f"{spec}: no such device (is the camera plugged in? `ls "
                         f"/dev/v4l/by-id/` lists the cameras the system sees)") from None
    real = os.path.realpath(spec)
    if not is_video_device(st.st_mode, st.st_rdev):
        what = f"a character device of major {os.major(st.st_rdev)}" \
            if stat.S_ISCHR(st.st_mode) else "not a device"
        raise ValueError(f"{spec}" + (f" (-> {real})" if real != spec else "")
                         + f" is not a video device: it is {what}; a camera is a "
                         f"/dev/videoN (major {V4L_MAJOR}) or a link to one")
    return real
