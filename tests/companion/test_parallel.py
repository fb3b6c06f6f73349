"""Batch work on several processes (and on a Dask cluster): the same results, in the
same order, as one worker."""

import json
import os

import cv2
import numpy as np
import pytest

from paddypilot.companion.desk.cli import main
from paddypilot.companion.desk.evaluate import evaluate
from paddypilot.companion.desk.parallel import check_workers, ordered_map
from paddypilot.sim.dataset import synth_frames


def pid_and_square(x: int) -> tuple[int, int]:
    return os.getpid(), x * x


def test_results_come_in_order_from_several_processes():
    out = list(ordered_map(pid_and_square, range(200), workers=2))
    assert [sq for _, sq in out] == [x * x for x in range(200)]
    pids = {pid for pid, _ in out}
    assert len(pids) == 2 and os.getpid() not in pids
    assert [sq for _, sq in ordered_map(pid_and_square, [3], workers=2)] == [9]
    assert list(ordered_map(pid_and_square, [], workers=2)) == []


def test_one_worker_runs_in_this_process_and_bad_counts_are_refused():
    assert {pid for pid, _ in ordered_map(pid_and_square, range(5), workers=1)} == \
        {os.getpid()}
    with pytest.raises(ValueError, match="--workers must be >= 1, got 0"):
        check_workers(0)
    assert check_workers(None) >= 1


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    root = tmp_path_factory.mktemp("set")
    assert main(["synth", str(root), "--frames", "6", "--level", "strong", "--seed", "11",
                 "--size", "320x240", "--quiet", "--workers", "1"]) == 0
    return root


def _without_timings(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "ms_median"}


def _evaluated(root, workers, scheduler=None):
    *_, (_, _, tallies) = evaluate(root, ["otsu3", "otsu2"], workers=workers,
                                   scheduler=scheduler)
    return {k: _without_timings(t.summary()) for k, t in tallies.items()}


@pytest.mark.slow
def test_evaluate_on_two_workers_gives_the_numbers_of_one(labelled):
    one = _evaluated(labelled, 1)
    assert one[("strong", "otsu3")]["frames"] == 6
    assert _evaluated(labelled, 2) == one


@pytest.mark.slow
def test_synth_on_two_workers_writes_the_same_files(labelled, tmp_path):
    assert main(["synth", str(tmp_path), "--frames", "6", "--level", "strong", "--seed", "11",
                 "--size", "320x240", "--quiet", "--workers", "2"]) == 0
    for name in ("index.json", *(f"{i:04d}.{ext}" for i in range(6) for ext in ("jpg", "json"))):
        assert (tmp_path / name).read_bytes() == (labelled / name).read_bytes(), name


@pytest.mark.slow
def test_detect_on_two_workers_prints_the_same_lines_in_order(labelled, capsys):
    images = sorted(str(p) for p in labelled.glob("*.jpg"))
    missing = str(labelled / "missing.jpg")
    outputs = []
    for workers in ("1", "2"):
        assert main(["detect", *images, missing, "--json", "--workers", workers]) == 1
        captured = capsys.readouterr()
        assert "cannot read" in captured.err and "missing.jpg" in captured.err
        lines = [json.loads(line) for line in captured.out.splitlines()]
        outputs.append([{k: v for k, v in d.items() if k != "ms"} for d in lines])
    assert [d["image"] for d in outputs[0]] == images
    assert outputs[1] == outputs[0]


@pytest.mark.slow
def test_replay_of_many_recordings_on_two_workers_equals_one_at_a_time(tmp_path):
    recordings = []
    for k in range(2):
        video = tmp_path / f"clip{k}.mp4"
        w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (640, 480))
        for img, _ in synth_frames(4, "moderate", seed=20 + k):
            w.write(img)
        w.release()
        recordings.append(video)

    def rows_of(video):
        records = [json.loads(line) for line in
                   video.with_suffix(".replay.jsonl").read_text().splitlines()]
        return [r["rows"] for r in records if r["type"] == "frame"]

    for video in recordings:  # one at a time, in this process
        assert main(["replay", str(video), "--synthetic-camera", "--quiet"]) == 0
    alone = [rows_of(v) for v in recordings]
    assert main(["replay", *map(str, recordings), "--synthetic-camera", "--quiet",
                 "--workers", "2"]) == 0
    assert [rows_of(v) for v in recordings] == alone and all(len(r) == 4 for r in alone)
    with pytest.raises(SystemExit, match="one recording"):
        main(["replay", *map(str, recordings), "--synthetic-camera", "--log", "x.jsonl"])


@pytest.mark.slow
def test_evaluate_on_a_dask_cluster_on_loopback_gives_the_numbers_of_one(labelled):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        assert _evaluated(labelled, 1, cluster.scheduler_address) == _evaluated(labelled, 1)


@pytest.mark.slow
def test_an_unreachable_scheduler_is_a_clear_error(labelled):
    pytest.importorskip("dask.distributed")
    with pytest.raises(SystemExit, match=r"evaluate: --scheduler tcp://127\.0\.0\.1:9: cannot"):
        main(["evaluate", str(labelled), "--scheduler", "tcp://127.0.0.1:9", "--quiet"])


def test_a_bad_worker_count_is_a_clear_error_of_the_command(tmp_path):
    image = tmp_path / "a.png"
    cv2.imwrite(str(image), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(SystemExit, match="detect: --workers must be >= 1, got 0"):
        main(["detect", str(image), "--workers", "0"])
