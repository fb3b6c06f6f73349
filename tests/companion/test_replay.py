"""Replay of a recorded video reproduces the detections of ``detect`` frame by frame."""

import json

import cv2

from paddypilot.companion.desk.cli import main
from paddypilot.companion.run_log import read_log
from paddypilot.sim.dataset import synth_frames
from paddypilot.vision import CropRowDetector, DetectorConfig


def write_video(path, fourcc: str, frames: int) -> None:
    """``frames`` moderate synthetic frames, 640x480 at 10 frames/s."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, (640, 480))
    for img, _ in synth_frames(frames, "moderate", seed=8):
        w.write(img)
    w.release()


def test_replay_of_a_video_matches_detect(tmp_path, capsys):
    video = tmp_path / "clip.mp4"
    write_video(video, "mp4v", 6)
    log = tmp_path / "clip.jsonl"
    out = tmp_path / "annotated.mp4"
    assert main(["replay", str(video), "--synthetic-camera", "--log", str(log),
                 "--overlay", str(out), "--quiet"]) == 0
    header, records = read_log(log)
    frames = [r for r in records if r["type"] == "frame"]
    assert header["mode"] == "replay" and len(frames) == 6
    # The same decoded frames through the detector, in sequence as run's loop sees them
    # (each frame's VP searched near the last one's), give the same rows.
    cap = cv2.VideoCapture(str(video))
    det = CropRowDetector()
    previous = None
    for rec in frames:
        ok, img = cap.read()
        assert ok
        previous = det.detect(img, previous)
        rows = [r.as_dict() for r in previous.rows]
        assert json.loads(json.dumps(rows)) == rec["rows"]
    assert frames[-1]["t_capture_s"] > frames[0]["t_capture_s"]  # the recording's clock
    ann = cv2.VideoCapture(str(out))
    assert int(ann.get(cv2.CAP_PROP_FRAME_COUNT)) == 6


def test_replay_needs_a_camera_and_says_how_to_get_one(tmp_path):
    import pytest

    (tmp_path / "f").mkdir()
    with pytest.raises(SystemExit, match="camera") as e:
        main(["replay", str(tmp_path / "f")])
    # A user with footage and no [camera] is pointed at the command that makes one.
    assert f"calibrate --from-footage {tmp_path / 'f'}" in str(e.value)


def test_replay_of_a_recording_that_is_not_there_says_so(tmp_path):
    import pytest

    with pytest.raises(SystemExit, match=r"no such recording: .*nothere\.mp4"):
        main(["replay", str(tmp_path / "nothere.mp4"), "--synthetic-camera"])


def test_replay_counts_the_frames_it_skipped_and_those_without_colour(tmp_path, capsys):
    folder = tmp_path / "shots"
    folder.mkdir()
    for k, (img, _) in enumerate(synth_frames(3, "moderate", seed=8)):
        cv2.imwrite(str(folder / f"{k}.png"), img)
    cv2.imwrite(str(folder / "3.png"), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    (folder / "4.png").write_bytes(b"not a png")
    log = tmp_path / "shots.jsonl"
    assert main(["replay", str(folder), "--synthetic-camera", "--log", str(log),
                 "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "skipped 1 frame(s): corrupt" in err and "1 of 4 frames have no colour" in err
    _, records = read_log(log)
    end = records[-1]
    assert end["frames"] == 4 and end["skipped"] == {"corrupt": 1}, end
    assert end["colourless_frames"] == 1, end


def test_replay_of_a_recording_cut_short_replays_what_is_there_and_says_so(tmp_path, capsys):
    import pytest

    video = tmp_path / "clip.avi"
    write_video(video, "MJPG", 8)
    data = video.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])  # a recorder that lost power
    cap, there = cv2.VideoCapture(str(cut)), 0
    while cap.read()[0]:
        there += 1
    assert 0 < there < 8
    assert main(["replay", str(cut), "--synthetic-camera", "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert f"replayed {there} frames" in out
    assert f"stops after frame {there} of the 8 it claims" in err
    # An MP4 cut before its index is no video at all: said at once, not retried.
    mp4 = tmp_path / "clip.mp4"
    write_video(mp4, "mp4v", 4)
    (tmp_path / "cut.mp4").write_bytes(mp4.read_bytes()[: mp4.stat().st_size // 2])
    with pytest.raises(SystemExit, match="not a video this OpenCV can read"):
        main(["replay", str(tmp_path / "cut.mp4"), "--synthetic-camera", "--quiet"])


def test_replay_of_frames_named_by_a_glob(tmp_path, capsys):
    for i, (img, _) in enumerate(synth_frames(3, "moderate", seed=8)):
        cv2.imwrite(str(tmp_path / f"{i:03d}.jpg"), img)
    assert main(["replay", str(tmp_path / "*.jpg"), "--synthetic-camera", "--quiet",
                 "--log", str(tmp_path / "glob.jsonl")]) == 0
    assert "replayed 3 frames" in capsys.readouterr().out


def test_replay_at_another_working_width(tmp_path, capsys):
    # --work-width reaches the detector: the log says so, and the rows are those of a
    # detector at that width, in the frames' own pixels.
    for i, (img, _) in enumerate(synth_frames(3, "moderate", seed=8)):
        cv2.imwrite(str(tmp_path / f"{i:03d}.png"), img)
    log = tmp_path / "w320.jsonl"
    assert main(["replay", str(tmp_path), "--synthetic-camera", "--quiet", "--log", str(log),
                 "--work-width", "320"]) == 0
    header, records = read_log(log)
    assert header["detector"]["work_width_px"] == 320
    first = next(r for r in records if r["type"] == "frame")
    img = cv2.imread(str(tmp_path / "000.png"))
    det = CropRowDetector(DetectorConfig(work_width_px=320)).detect(img)
    assert first["rows"] == json.loads(json.dumps([r.as_dict() for r in det.rows]))
    assert first["rows"] != json.loads(json.dumps(
        [r.as_dict() for r in CropRowDetector().detect(img).rows]))
