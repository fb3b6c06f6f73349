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
