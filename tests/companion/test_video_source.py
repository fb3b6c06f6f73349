"""A recorded video that is cut short or is no video at all ends, with a reason, instead
of being reopened for ever (real files through OpenCV's encoder and decoder)."""

import cv2
import numpy as np
import pytest

from paddypilot.companion.sources import REOPENS_BEFORE_GIVING_UP, VideoFileSource
from paddypilot.sim.clock import SimClock

FRAMES = 20


@pytest.fixture()
def avi(tmp_path):
    """An MJPG AVI of FRAMES distinct frames, and the same file cut in half (a recorder
    that lost power): its header still claims FRAMES."""
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (160, 120))
    rng = np.random.default_rng(1)
    for _ in range(FRAMES):
        w.write(rng.integers(0, 255, (120, 160, 3), np.uint8))
    w.release()
    cut = tmp_path / "cut.avi"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    return path, cut


def decodable(path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    return n


def drain(src: VideoFileSource, clock: SimClock, max_reads: int = 500) -> int:
    frames = 0
    for _ in range(max_reads):
        if src.exhausted:
            break
        frames += src.read() is not None
        clock.advance(1.0)  # past any backoff
    return frames


def test_a_recording_cut_short_ends_where_its_data_does(avi):
    whole, cut = avi
    there = decodable(cut)
    assert 0 < there < FRAMES  # the cut file holds only part of what it claims
    assert int(cv2.VideoCapture(str(cut)).get(cv2.CAP_PROP_FRAME_COUNT)) == FRAMES
    clock = SimClock()
    src = VideoFileSource(cut, fps=0, clock=clock)
    assert drain(src, clock) == there and src.exhausted
    assert src.stats["truncated"] == 1
    assert src.stats["read_failed"] == REOPENS_BEFORE_GIVING_UP
    clock = SimClock()
    src = VideoFileSource(whole, fps=0, clock=clock)  # the whole file: no such reason
    assert drain(src, clock) == FRAMES and src.exhausted and not src.stats["truncated"]


def test_a_looped_recording_cut_short_starts_again(avi):
    _, cut = avi
    clock = SimClock()
    src = VideoFileSource(cut, fps=0, loop=True, clock=clock)
    assert drain(src, clock, max_reads=200) > 2 * decodable(cut)
    assert src.stats["loops"] >= 2 and not src.exhausted


def test_a_file_that_is_no_video_is_refused_and_one_that_turns_into_none_ends(tmp_path):
    path = tmp_path / "clip.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, (160, 120))
    rng = np.random.default_rng(2)
    for _ in range(5):
        w.write(rng.integers(0, 255, (120, 160, 3), np.uint8))
    w.release()
    data = path.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])  # an MP4's index (moov) is written last
    with pytest.raises(ValueError, match=r"cut\.mp4: not a video this OpenCV can read"):
        VideoFileSource(cut, fps=0, clock=SimClock())
    # A looped file overwritten by one that is no video: its reopenings fail, and it ends.
    clock = SimClock()
    src = VideoFileSource(path, fps=0, loop=True, clock=clock)
    assert [src.read() is not None for _ in range(5)] == [True] * 5
    path.write_bytes(data[: len(data) // 2])
    assert drain(src, clock) == 0 and src.exhausted and src.stats["unreadable"] == 1
