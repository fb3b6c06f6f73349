"""A report built from a recorded closed-loop run agrees with its log."""

import numpy as np
import pytest

from paddypilot.companion.desk.cli import main
from paddypilot.companion.desk.report import summarise_log
from paddypilot.companion.run_log import read_log
from paddypilot.sim.scenario import Scenario, run_builtin


@pytest.mark.slow
def test_report_of_a_closed_loop_run_matches_the_log(tmp_path, capsys):
    run_builtin(Scenario(distance_m=4.0, seed=2), tmp_path / "run")
    log = tmp_path / "run" / "run.jsonl"
    assert main(["report", str(log), "--out", str(tmp_path / "rep")]) == 0
    for name in ("index.html", "errors.png", "latency.png", "confidence.png",
                 "trajectory.png", "summary.json"):
        assert (tmp_path / "rep" / name).stat().st_size > 0, name
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "errors.png" in page and "trajectory.png" in page
    s = summarise_log(log)
    _, records = read_log(log)
    frames = [r for r in records if r["type"] == "frame"]
    assert s["frames"] == len(frames)
    lat = [f["command"]["latency_ms"] for f in frames if f["command"] and
           "latency_ms" in f["command"]]
    assert s["latency_ms_p50"] == np.percentile(lat, 50)
    assert s["commands"] == sum(1 for f in frames if f["command"])
    assert abs(sum(s["time_in_state_s"].values()) - s["duration_s"]) < 1e-6
    t0 = frames[0]["t_capture_s"]
    states = [f["estimate"]["state"] for f in frames]
    assert s["rows_lost_at_s"] == [round(f["t_capture_s"] - t0, 3) for k, f in
                                   enumerate(frames) if k and states[k] == "lost" != states[k - 1]]
    # The lane is 4 m: the companion stopped the boat where its rows end, and says when.
    (t_end, why), = [h for h in s["halted_at_s"] if h[1] == "end of rows"]
    first_end = next(f for f in frames if f["estimate"].get("halted") == "end of rows")
    assert t_end == round(first_end["t_capture_s"] - t0, 3) and why == "end of rows"
    assert 3.0 < s["distance_m"] < 6.0


def test_report_of_a_broken_log_is_a_clear_error(tmp_path):
    import pytest

    bad = tmp_path / "x.jsonl"
    bad.write_text('{"type": "header"}\n')
    with pytest.raises(SystemExit, match="no frame records"):
        main(["report", str(bad)])


def test_run_and_its_report_say_what_frames_the_source_lost(tmp_path, capsys):
    """A folder with an image that does not decode: run skips it and says so at the end,
    and the report names it; a log cut before its end record (a crash) says that
    instead of claiming the source lost nothing."""
    import cv2

    from paddypilot.sim.dataset import synth_frames

    frames = tmp_path / "frames"
    frames.mkdir()
    for i, (img, _) in enumerate(synth_frames(3, "weak", seed=4)):
        cv2.imwrite(str(frames / f"{i:03d}.jpg"), img)
    (frames / "003.jpg").write_bytes(b"not a jpeg")
    cam = tmp_path / "cam.toml"
    cam.write_text("[camera]\nheight_m = 1.5\npitch_deg = 60\nhfov_deg = 60\n")
    assert main(["run", "--config", str(cam), "--source", str(frames), "--dry-run",
                 "--mavlink", "udpout:127.0.0.1:9", "--log-dir", str(tmp_path / "runs"),
                 "--quiet"]) == 0
    assert "the source skipped or retried: 1 image file(s) that do not decode" in \
        capsys.readouterr().err
    log = next((tmp_path / "runs").glob("run-*.jsonl"))
    s = summarise_log(log)
    assert s["ended"] and s["source_losses"] == "1 image file(s) that do not decode"
    crashed = tmp_path / "crashed.jsonl"
    crashed.write_text("".join(log.read_text().splitlines(keepends=True)[:-1]))
    s = summarise_log(crashed)
    assert not s["ended"] and s["source_losses"] is None
    from paddypilot.companion.desk.report import summary_rows

    assert "no end record" in dict(summary_rows(s))["Frames the source lost"]
