"""Replay of a recorded video reproduces the detections of ``detect`` frame by frame."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from paddypilot.companion.desk.cli import main
from paddypilot.companion.run_log import read_log
from paddypilot.sim.dataset import synth_frames
from paddypilot.sim.loopback import free_udp_port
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


@pytest.mark.slow
@pytest.mark.integration
def test_a_runs_own_recording_replays_with_the_poses_it_was_taken_at(tmp_path, capsys):
    """``run --record`` against ``paddypilot sim`` (its own process, real MAVLink on
    loopback, waves on), then ``replay RUN.raw.mp4 --poses RUN.jsonl``: each frame is
    processed at the run's capture time and pose, so the replay sees what the run saw.
    Under way the twin's hull sits bow-up, and a replay taken from a level hull puts the
    VP band where the frames do not have it: their pencils are moved onto its edge
    (``DetectorConfig.vp_band_clamp``), and the lane is measured at the wrong
    attitude."""
    port = free_udp_port()
    sim = subprocess.Popen([sys.executable, "-m", "paddypilot", "sim", "--engage",
                            "--mavlink", f"udpin:127.0.0.1:{port}", "--duration", "60"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert main(["run", "--source", "synthetic:", "--mavlink",
                     f"udpout:127.0.0.1:{port}", "--record", "--duration", "6", "--quiet",
                     "--log-dir", str(tmp_path / "runs")]) == 0
    finally:
        sim.terminate()
        sim.wait(10)
    run_log = next((tmp_path / "runs").glob("*.jsonl"))
    raw = run_log.with_suffix(".raw.mp4")
    _, run_records = read_log(run_log)
    ran = [r for r in run_records if r["type"] == "frame" and "error" not in r]
    assert sum(r["pose"] is not None for r in ran) >= 0.9 * len(ran) >= 20
    capsys.readouterr()

    def replayed(*extra):
        log = tmp_path / f"replay{len(extra)}.jsonl"
        assert main(["replay", str(raw), "--synthetic-camera", "--quiet", "--log", str(log),
                     *extra]) == 0
        return [r for r in read_log(log)[1] if r["type"] == "frame"]

    with_poses, level = replayed("--poses", str(run_log)), replayed()
    # The level replay, and only it, says how to give the run's poses.
    assert capsys.readouterr().err.count(f"'--poses {run_log}' replays it") == 1
    assert len(with_poses) == len(ran)
    assert [r["t_capture_s"] for r in with_poses] == [r["t_capture_s"] for r in ran]
    same_state = np.mean([a["estimate"]["state"] == b["estimate"]["state"]
                          for a, b in zip(ran, with_poses, strict=True)])
    assert same_state >= 0.9
    dx = [abs(a["measurement"]["xte_m"] - b["measurement"]["xte_m"])
          for a, b in zip(ran, with_poses, strict=True) if a["measurement"] and b["measurement"]]
    assert len(dx) >= 0.8 * len(ran) and np.median(dx) < 0.01  # the frames are re-encoded

    def off_the_run(frames, key):  # the median difference from the run's measurements
        return np.median([abs(a["measurement"][key] - b["measurement"][key])
                          for a, b in zip(ran, frames, strict=True)
                          if a["measurement"] and b["measurement"]])

    # One run: the lane's width 3.1 mm off the run's with the poses, 9.1 mm level; its
    # heading 0.09 and 0.20 deg.
    assert off_the_run(with_poses, "row_spacing_m") < 0.6 * off_the_run(level, "row_spacing_m")
    assert off_the_run(with_poses, "heading_err_deg") < off_the_run(level, "heading_err_deg")


def test_poses_that_cannot_be_used_are_refused(tmp_path, capsys):
    write_video(tmp_path / "clip.mp4", "mp4v", 2)
    base = ["replay", str(tmp_path / "clip.mp4"), "--synthetic-camera", "--quiet"]
    with pytest.raises(SystemExit, match="no such log"):
        main([*base, "--poses", str(tmp_path / "none.jsonl")])
    # A run's log without an autopilot's position (a file's frames, no autopilot there).
    (tmp_path / "cam.toml").write_text("[camera]\nhfov_deg = 60.0\nheight_m = 1.0\n"
                                       "pitch_deg = 50.0\n")
    assert main(["run", "--source", str(tmp_path / "clip.mp4"), "--config",
                 str(tmp_path / "cam.toml"), "--mavlink", "udpout:127.0.0.1:9",
                 "--duration", "2", "--quiet", "--dry-run",
                 "--log-dir", str(tmp_path / "runs")]) == 0
    log = next((tmp_path / "runs").glob("*.jsonl"))
    with pytest.raises(SystemExit, match="no frame has a pose"):
        main([*base, "--poses", str(log)])
    with pytest.raises(SystemExit, match="belong to one recording"):
        main([*base[:2], str(tmp_path / "clip.mp4"), "--synthetic-camera", "--poses", str(log)])


def test_the_guidance_lines_jitter_is_measured_on_the_ground_the_camera_sees():
    """A forward camera that sees the horizon: a row's line above the ground is its
    extrapolation into the sky, where a small turn of the fit moves it most. Lines
    turning 2 px at the ground's top and 6 px at the frame's top, about their point at
    the bottom, jitter by the 2 px below the ground's top, not the frame's 6."""
    from paddypilot.companion.desk.replay import TrackingStats

    h, ground_top = 721, 480.0  # (x moves linearly with y: 6 px at y 0, 2 at y 480)
    lines = [(600.0 + 6.0 * (i % 2), 640.0) for i in range(8)]
    sky, ground = TrackingStats(settle_s=0.0), TrackingStats(settle_s=0.0)
    for i, line in enumerate(lines):
        sky.add(i * 0.1, "tracking", line, 1280, h)
        ground.add(i * 0.1, "tracking", line, 1280, h, ground_top_px=ground_top)
    assert sky.summary()["jitter_px_median"] == pytest.approx(3.0, abs=0.05)  # (6 + 0) / 2
    assert ground.summary()["jitter_px_median"] == pytest.approx(1.0, abs=0.05)  # (2 + 0) / 2


def test_lanes_right_on_the_median_but_spread_are_told_from_a_wrong_camera():
    """Doubted by the spacing check, lanes measured at the spacing on the median but
    spread frame to frame (a camera whose attitude replay does not know) point at the
    spacing check's tolerance; lanes half as wide again point at the camera's height."""
    from paddypilot.companion.desk.replay import TrackingStats

    def stats(scale: float) -> str:
        s = TrackingStats(settle_s=0.0, row_spacing_m=0.3)
        widths = scale * 0.3 * (1.0 + 0.15 * np.sin(np.arange(40)))  # spread about 15 %
        for i, w in enumerate(widths):
            tracking = abs(w / (scale * 0.3) - 1.0) < 0.1
            s.add(i * 0.1, "tracking" if tracking else "coasting", (300.0, 320.0), 640, 480,
                  None if tracking else "low confidence: spacing", float(w))
        return s.describe()

    spread = stats(1.0)
    assert "spreads" in spread and "row_spacing_tolerance" in spread
    assert "check [camera] height_m" not in spread
    wide = stats(1.5)
    assert "check [camera] height_m" in wide and "spreads" not in wide
