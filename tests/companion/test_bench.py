"""``paddypilot bench``: the figures it reports are the ratios it says they are (no
timing is asserted: speed goals are read from the benchmark, not tested)."""

import json

import pytest

from paddypilot.companion.desk.bench import time_set
from paddypilot.companion.desk.cli import main
from paddypilot.sim.dataset import synth_frames


def test_a_sets_ratios_are_its_medians_over_the_same_runs_baseline():
    frames = [img for img, _ in synth_frames(2, "weak", seed=3, width_px=320, height_px=240)]
    r = time_set(frames, repeats=2)
    assert r["frames"] == 2
    assert r["ratio_detect_over_grey_otsu"] == pytest.approx(
        r["detect_median_ms"] / r["grey_otsu_median_ms"])
    # The pixel passes are part of each detection they were timed in, the rest is its
    # point stages: neither can exceed the detection's own median.
    assert 0 < r["pixel_passes_median_ms"] <= r["detect_median_ms"]
    assert 0 < r["point_stages_median_ms"] <= r["detect_median_ms"]
    assert r["ratio_pixel_passes_over_grey_otsu"] == pytest.approx(
        r["pixel_passes_median_ms"] / r["grey_otsu_median_ms"])
    assert r["ratio_point_stages_over_grey_otsu"] == pytest.approx(
        r["point_stages_median_ms"] / r["grey_otsu_median_ms"])
    assert r["detect_median_ms"] <= r["detect_p95_ms"] <= r["detect_p99_ms"] <= \
        r["detect_max_ms"]
    assert r["ratio_max_over_median"] >= r["ratio_p99_over_median"] >= 1.0
    # The tail of each frame's best of its 2 runs: its ratio is of those bests, and half
    # the frames having every run above the median of all runs would contradict it.
    assert r["ratio_frame_max_over_median"] == pytest.approx(
        r["frame_best_max_ms"] / r["frame_best_median_ms"])
    assert r["frame_best_median_ms"] <= r["detect_median_ms"]
    assert r["frame_best_max_ms"] <= r["detect_max_ms"]


@pytest.mark.slow
def test_bench_suite_json_covers_every_level_and_the_given_dataset(tmp_path, capsys):
    assert main(["synth", str(tmp_path), "--frames", "2", "--level", "weak", "--size", "160x120",
                 "--quiet", "--workers", "1"]) == 0
    capsys.readouterr()
    assert main(["bench", "--frames", "2", "--size", "160x120", "--suite", "--dataset",
                 str(tmp_path), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    sets = r["suite"]["sets"]
    assert {"weak", "moderate", "strong", str(tmp_path)} <= set(sets)
    assert sets[str(tmp_path)]["frames"] == 2
    assert r["suite"]["ratio_320x240_over_640x480"] > 0
    widths = r["suite"]["work_widths_ms"]  # the moderate set and each folder, each width
    assert set(widths) == {"moderate", "moderate, 1280x720", "moderate, 1920x1080",
                           str(tmp_path)}
    assert all(set(v) == {"640", "480", "320"} and min(v.values()) > 0
               for v in widths.values())
    seq = r["suite"]["sequence"]  # a drive down a lane, the VP tracked as in run
    assert seq["frames"] == 4
    assert seq["ratio_tracked_over_alone"] == pytest.approx(
        seq["tracked_median_ms"] / seq["alone_median_ms"])
    loop = r["suite"]["loop"]  # run's loop commanded paddypilot sim, in its own process
    assert loop["commands"] >= 20
    assert loop["latency_p50_minus_detect_ms"] == pytest.approx(
        loop["latency_p50_ms"] - loop["detect_median_ms"])
    with pytest.raises(SystemExit, match="no such folder"):
        main(["bench", "--suite", "--dataset", str(tmp_path / "nope")])
