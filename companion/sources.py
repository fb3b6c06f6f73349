"""Frame sources: one interface for cameras, streams, files and folders (and, behind the
same interface, ``sim``'s synthetic camera, which the desk's ``run`` opens for
``synthetic:field.toml``: the boat's runtime never loads the simulator).

``--source`` takes:

==========================  =========================================================
``0``, ``/dev/video0``      V4L2/USB/CSI device (index, or any path to the device:
                            ``/dev/rowcam``, ``/dev/v4l/by-id/...``), live; asked for
                            ``[run.capture]``'s size, rate, format and exposure
``rtsp://...``, ``http://`` network stream through OpenCV's FFmpeg backend, live
``run.mp4``                 video file, replayed at its own fps (or ``fps``)
``frames/``, ``'*.jpg'``    image folder or glob, replayed at ``fps`` (default 10)
==========================  =========================================================

Live sources are read by a grabber thread that keeps only the newest frame, so the loop
never works on a stale frame and latency never queues up (overwritten frames are counted
as ``dropped``). Every frame is timestamped at capture with the run's clock. A source that
stalls or fails is reopened with exponential backoff; an unreadable or malformed frame is
counted under its reason and skipped, never passed on.
"""

from __future__ import annotations

import glob
import math
import threading
import time
from abc import ABC, abstractmethod
from collections import Counter, deque
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from paddypilot.companion.capture import (
    CaptureConfig,
    Delivered,
    apply_capture,
    capture_mismatches,
    video_device,
)
from paddypilot.companion.clock import Clock, RealClock

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
#: Frames over which a live camera's delivered rate is measured.
FPS_WINDOW_FRAMES = 60
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mjpeg", ".mjpg")


@dataclass(frozen=True)
class Frame:
    """A frame as captured: BGR uint8 (H, W, 3), capture time on the run's clock (s)."""

    image: np.ndarray
    t_capture_s: float
    seq: int
    name: str = ""


#: What each of a source's counters of lost frames and failures means, for people (a
#: source's ``stats``; ``frames``, ``opened``, ``loops`` and ``dropped`` are not losses:
#: a live camera's older frame is dropped for the newer one by design).
SOURCE_LOSSES = {
    "corrupt": "image file(s) that do not decode",
    "empty": "frame(s) without image data",
    "non_finite": "frame(s) with NaN or infinite pixels",
    "bad_dtype": "frame(s) of a pixel type it does not take",
    "bad_channels": "frame(s) of a channel count it does not take",
    "wrong_size": "frame(s) of another size than the camera model's",
    "read_failed": "failed read(s) of the video",
    "truncated": "video(s) cut short of the frames they claim",
    "unreadable": "video(s) that stopped opening",
    "missing": "wait(s) for a file that was not there",
    "open_failed": "failed opening(s) of the camera or stream",
    "stalled": "stall(s) of the camera or stream (reopened)",
}


def source_losses(stats: dict[str, int]) -> str:
    """The frames a source lost and why, in words (``""`` when it lost none): what a
    run and its report tell the operator from the source's counters."""
    return ", ".join(f"{stats[k]} {what}" for k, what in SOURCE_LOSSES.items()
                     if stats.get(k))


class FrameError(ValueError):
    """A frame that cannot be used; ``reason`` is the counter it goes under."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def normalise_frame(img: object, expected_size: tuple[int, int] | None = None) -> np.ndarray:
    """Bring a decoded frame to BGR uint8, or raise :class:`FrameError` saying why not.

    Grayscale and BGRA frames are converted, 16-bit frames scaled to 8 bits; frames of
    another size than ``expected_size`` (W, H) are rejected, since the camera model
    belongs to one size."""
    if not isinstance(img, np.ndarray) or img.size == 0:
        raise FrameError("empty", "no image data")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype in (np.float32, np.float64):
        if not np.isfinite(img).all():
            raise FrameError("non_finite", "NaN or infinite pixel values")
        img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise FrameError("bad_dtype", f"pixel type {img.dtype}")
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    elif img.ndim != 3 or img.shape[2] != 3:
        raise FrameError("bad_channels", f"shape {img.shape}")
    if expected_size is not None and (img.shape[1], img.shape[0]) != expected_size:
        raise FrameError("wrong_size", f"{img.shape[1]}x{img.shape[0]}, expected "
                         f"{expected_size[0]}x{expected_size[1]}")
    return np.ascontiguousarray(img)


class FrameSource(ABC):
    """Base of every source: ``read()`` returns the next usable frame or None."""

    #: The exact camera model of the source, when it has one (the synthetic camera).
    camera = None

    def __init__(self, clock: Clock | None = None) -> None:
        self.clock: Clock = clock or RealClock()
        self.stats: Counter[str] = Counter()
        self._seq = 0

    def _frame(self, img: np.ndarray, name: str = "", t: float | None = None) -> Frame:
        self._seq += 1
        self.stats["frames"] += 1
        return Frame(img, self.clock.now() if t is None else t, self._seq, name)

    def _reject(self, err: FrameError) -> None:
        self.stats[err.reason] += 1

    @abstractmethod
    def read(self, timeout_s: float = 0.0) -> Frame | None:
        """The next frame, waiting up to ``timeout_s``; None if none is ready."""

    def close(self) -> None:  # noqa: B027 - sources without resources need nothing
        pass

    def describe(self) -> dict[str, object]:
        """What the source is, for the run log's header."""
        return {"kind": type(self).__name__}

    @property
    def exhausted(self) -> bool:
        """True when a finite source has nothing more to give."""
        return False


class Backoff:
    """Exponential backoff between reopen attempts: 0.5, 1, 2, ... up to ``max_s``."""

    def __init__(self, clock: Clock, first_s: float = 0.5, max_s: float = 8.0) -> None:
        self.clock, self.first, self.max = clock, first_s, max_s
        self.delay = 0.0
        self.next_t = 0.0

    def ready(self) -> bool:
        return self.clock.now() >= self.next_t

    def failed(self) -> None:
        self.delay = self.first if self.delay == 0 else min(self.delay * 2, self.max)
        self.next_t = self.clock.now() + self.delay

    def succeeded(self) -> None:
        self.delay = 0.0


class LiveCaptureSource(FrameSource):
    """A camera device or network stream, read by a grabber thread (newest frame only)."""

    def __init__(self, target: int | str, clock: Clock | None = None,
                 stall_s: float = 2.0, expected_size: tuple[int, int] | None = None,
                 capture: CaptureConfig | None = None,
                 api_preference: int = cv2.CAP_ANY) -> None:
        super().__init__(clock)
        self.target = target
        self.stall_s = stall_s
        self.expected_size = expected_size
        self.capture = capture or CaptureConfig()
        self.api_preference = api_preference
        #: What the camera reported at its last opening, and how that differs from
        #: ``capture`` (see companion.capture); None until it first opens.
        self.delivered: Delivered | None = None
        self.mismatches: list[str] = []
        self._grabbed_s: deque[float] = deque(maxlen=FPS_WINDOW_FRAMES)
        self._opened = threading.Event()
        self._latest: Frame | None = None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._grab, name="frame-grabber", daemon=True)
        self._thread.start()

    def _grab(self) -> None:
        backoff = Backoff(self.clock)
        cap = None
        last_ok = self.clock.now()
        just_opened = False
        while not self._stop.is_set():
            if cap is None:
                if not backoff.ready():
                    time.sleep(0.05)
                    continue
                cap = self._open()
                if cap is None:
                    backoff.failed()
                    continue
                last_ok = self.clock.now()
                just_opened = True
            ok, img = cap.read()
            t = self.clock.now()
            if ok and just_opened and self.delivered is not None and img is not None:
                # A frame's own size outranks what the driver reports.
                self.mismatches = capture_mismatches(self.capture, self.delivered,
                                                     (img.shape[1], img.shape[0]))
                just_opened = False
                self._opened.set()
            if not ok:
                if t - last_ok > self.stall_s:
                    self.stats["stalled"] += 1
                    cap.release()
                    cap = None
                    backoff.failed()
                else:
                    time.sleep(0.01)
                continue
            last_ok = t
            backoff.succeeded()
            self._grabbed_s.append(t)
            try:
                img = normalise_frame(img, self.expected_size)
            except FrameError as e:
                self._reject(e)
                continue
            with self._cond:
                if self._latest is not None:
                    self.stats["dropped"] += 1
                self._latest = self._frame(img, str(self.target), t)
                self._cond.notify_all()
        if cap is not None:
            cap.release()

    def _open(self) -> cv2.VideoCapture | None:
        """The capture, opened and set up as ``capture`` asks (None if it does not open)."""
        cap = cv2.VideoCapture(self.target, self.api_preference)
        if not cap.isOpened():
            cap.release()
            self.stats["open_failed"] += 1
            return None
        self.stats["opened"] += 1
        self.delivered = apply_capture(cap, self.capture)
        return cap

    def wait_first_frame(self, timeout_s: float) -> bool:
        """Wait until the camera has opened and delivered a frame (then ``delivered``
        and ``mismatches`` say what it gives); False if it has not within ``timeout_s``."""
        return self._opened.wait(timeout_s)

    @property
    def measured_fps(self) -> float | None:
        """Frames per second the camera delivered over its last ``FPS_WINDOW_FRAMES``
        frames (counting those the loop never took), None before two."""
        t = list(self._grabbed_s)
        return (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else None

    def describe(self) -> dict[str, object]:
        return {"kind": "live", "target": str(self.target),
                "asked": {k: v for k, v in asdict(self.capture).items() if v is not None},
                "delivered": None if self.delivered is None else self.delivered.to_json(),
                "mismatches": self.mismatches}

    def read(self, timeout_s: float = 0.0) -> Frame | None:
        with self._cond:
            if self._latest is None and timeout_s > 0:
                self._cond.wait(timeout_s)
            frame, self._latest = self._latest, None
            return frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


class PacedSource(FrameSource):
    """A finite sequence replayed at ``fps`` (0 = as fast as the loop asks)."""

    def __init__(self, fps: float, loop: bool, clock: Clock) -> None:
        super().__init__(clock)
        self.fps = fps
        self.loop = loop
        self._next_t: float | None = None
        self._done = False

    @property
    def exhausted(self) -> bool:
        return self._done

    def _due(self, timeout_s: float) -> bool:
        """Wait for the next frame's slot; False if it is not due within the timeout."""
        if self.fps <= 0:
            return True
        now = self.clock.now()
        if self._next_t is None:
            self._next_t = now
        wait = self._next_t - now
        if wait > timeout_s:
            self.clock.sleep(timeout_s)  # the caller's wait is spent here, not spun
            return False
        if wait > 0:
            self.clock.sleep(wait)
        # Late frames are not made up for: a slow consumer sees real time, not a backlog.
        self._next_t = max(self._next_t + 1.0 / self.fps, self.clock.now() - 1.0 / self.fps)
        return True


#: Reopenings after which a video file that will not read at one frame is taken to end
#: there: a recording cut short (a recorder that lost power) claims frames its data does
#: not hold, and a file OpenCV cannot open is no video. Retrying either for ever hangs an
#: offline replay and keeps a loop waiting on frames that never come.
REOPENS_BEFORE_GIVING_UP = 3


class VideoFileSource(PacedSource):
    """A recorded video, replayed at its own frame rate (or ``fps``), optionally looped.

    A file that disappears or fails mid-way is reopened with backoff; reading resumes at
    the position reached. A file that is there but is no video OpenCV can open is
    refused (ValueError); one that fails to open again, or to read at the same frame,
    ``REOPENS_BEFORE_GIVING_UP`` times in a row ends (counted ``unreadable`` or
    ``truncated``; a looped one starts again)."""

    def __init__(self, path: str | Path, fps: float | None = None, loop: bool = False,
                 clock: Clock | None = None,
                 expected_size: tuple[int, int] | None = None) -> None:
        self.path = Path(path)
        self.expected_size = expected_size
        self._cap: cv2.VideoCapture | None = None
        self._pos = 0
        self._failures = 0  # in a row, at position _pos (opening or reading)
        super().__init__(fps if fps is not None else 0.0, loop, clock)
        self._backoff = Backoff(self.clock)
        if not self._open() and self.path.exists():
            raise ValueError(f"{self.path}: not a video this OpenCV can read (corrupt, cut "
                             "short before its index was written, or an unknown codec)")
        if fps is None and self._cap is not None:
            native = self._cap.get(cv2.CAP_PROP_FPS)
            self.fps = native if native and math.isfinite(native) and native > 0 else 30.0

    def _open(self) -> bool:
        if not self.path.exists():
            self.stats["missing"] += 1
            self._backoff.failed()
            return False
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            self.stats["open_failed"] += 1
            self._backoff.failed()
            self._give_up_after_failure("unreadable")
            return False
        if self._pos:
            cap.set(cv2.CAP_PROP_POS_FRAMES, self._pos)
        self._cap = cap
        self.stats["opened"] += 1
        self._backoff.succeeded()
        return True

    def read(self, timeout_s: float = 0.0) -> Frame | None:
        if self._done:
            return None
        if self._cap is None and not (self._backoff.ready() and self._open()):
            return None
        if not self._due(timeout_s):
            return None
        assert self._cap is not None
        ok, img = self._cap.read()
        if not ok:
            total = self._cap.get(cv2.CAP_PROP_FRAME_COUNT)
            self._cap.release()
            self._cap = None
            if self.path.exists() and total > 0 and self._pos >= total:
                if self.loop:
                    self._pos = 0
                    self.stats["loops"] += 1
                    return None
                self._done = True
                return None
            self.stats["read_failed"] += 1
            self._backoff.failed()
            self._give_up_after_failure("truncated")
            return None
        self._pos += 1
        self._failures = 0
        try:
            img = normalise_frame(img, self.expected_size)
        except FrameError as e:
            self._reject(e)
            return None
        return self._frame(img, f"{self.path.name}#{self._pos}")

    def _give_up_after_failure(self, reason: str) -> None:
        """Count a failure at the current frame; after too many in a row the file ends
        there (a looped one starts again, unless it failed at its first frame)."""
        self._failures += 1
        if self._failures < REOPENS_BEFORE_GIVING_UP:
            return
        self.stats[reason] += 1
        self._failures = 0
        self._backoff.succeeded()
        if self.loop and self._pos > 0:
            self._pos = 0
            self.stats["loops"] += 1
        else:
            self._done = True

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()


class ImageFolderSource(PacedSource):
    """Images of a folder or glob in name order, at ``fps`` (default 10), optionally
    looped. Unreadable images are counted (``corrupt``) and skipped."""

    def __init__(self, pattern: str | Path, fps: float = 10.0, loop: bool = False,
                 clock: Clock | None = None,
                 expected_size: tuple[int, int] | None = None) -> None:
        super().__init__(fps, loop, clock)
        p = Path(pattern)
        if p.is_dir():
            self.paths = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        else:
            self.paths = sorted(Path(q) for q in glob.glob(str(pattern)))
        if not self.paths:
            raise ValueError(f"{pattern}: no images found")
        self.expected_size = expected_size
        self._i = 0

    def read(self, timeout_s: float = 0.0) -> Frame | None:
        while not self._done:
            if self._i >= len(self.paths):
                if not self.loop:
                    self._done = True
                    return None
                self._i = 0
                self.stats["loops"] += 1
            if not self._due(timeout_s):
                return None
            path = self.paths[self._i]
            self._i += 1
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                self.stats["corrupt"] += 1
                continue
            try:
                img = normalise_frame(img, self.expected_size)
            except FrameError as e:
                self._reject(e)
                continue
            return self._frame(img, path.name)
        return None


def is_glob(spec: str | Path) -> bool:
    """Whether a source names its frames by a pattern (``frames/*.jpg``)."""
    return any(ch in str(spec) for ch in "*?[")


def open_source(spec: str, *, fps: float | None = None, loop: bool = False,
                clock: Clock | None = None, expected_size: tuple[int, int] | None = None,
                capture: CaptureConfig | None = None) -> FrameSource:
    """The camera, stream, file or folder named by ``spec`` (see the module docstring;
    the synthetic camera is ``sim``'s, chosen by the desk's ``run``); ``capture`` is
    what a camera or stream is asked for."""
    if spec.isdigit():
        return LiveCaptureSource(int(spec), clock, expected_size=expected_size,
                                 capture=capture)
    if spec.startswith("/dev/"):
        return LiveCaptureSource(video_device(spec), clock, expected_size=expected_size,
                                 capture=capture, api_preference=cv2.CAP_V4L2)
    if spec.startswith(("rtsp://", "rtsps://", "http://", "https://", "udp://", "tcp://")):
        return LiveCaptureSource(spec, clock, expected_size=expected_size, capture=capture)
    p = Path(spec)
    if p.is_dir() or is_glob(spec) or p.suffix.lower() in IMAGE_SUFFIXES:
        return ImageFolderSource(spec, fps if fps is not None else 10.0, loop, clock,
                                 expected_size)
    if p.suffix.lower() in VIDEO_SUFFIXES or p.is_file():
        if not p.exists():
            raise ValueError(f"{spec}: no such video file")
        return VideoFileSource(p, fps, loop, clock, expected_size)
    raise ValueError(f"{spec!r} is not a camera index, video device (/dev/...), stream URL, "
                     "video file or image folder/glob")
