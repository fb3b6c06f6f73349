"""Where the detector fails on a labelled set: ``evaluate``'s anatomy of its misses
(no line or the wrong one, a true row under the camera, outermost rows, false positives
beyond them) and ``evaluate --frames``."""

import json

import numpy as np
import pytest

from paddypilot.companion.desk.cli import main
from paddypilot.companion.desk.evaluate import (
    ALL_CONDITIONS,
    Tally,
    add_score,
    compare_frames,
    format_table,
    frame_score,
)
from paddypilot.sim.dataset import synth_dataset
from paddypilot.sim.labels import ImageLine, Label
from paddypilot.vision import central_line
from paddypilot.vision.detector import Detection
from paddypilot.vision.rows import RowLine

W, H = 640, 480


def vertical(x: float) -> ImageLine:
    return ImageLine(x, 0.0, x, H - 1.0)


def detection(xs: list[float]) -> Detection:
    rows = [RowLine(x, x, H, 20, 1.0, 0.0, H - 1.0) for x in xs]
    guidance = central_line(np.array(xs), np.array(xs), W, H)
    lane = (rows[guidance.left], rows[guidance.right]) if guidance else None
    return Detection(W, H, rows, guidance, lane, rows, "otsu2", 0, {"total": 1.0})


# Three true rows 200 px apart, the middle one 2 px right of the bottom-centre pixel
# (319.5): the true lane is the one left of it.
TRUTH = Label("f.png", W, H, "c", [vertical(119.5), vertical(321.5), vertical(519.5)])


def test_a_row_end_a_few_px_off_under_the_camera_gives_the_wrong_lane():
    # The middle row found 4 px left of its place, the right-hand row missed, and a
    # weed line beyond it: the bottom-centre pixel now lies in the lane to the right.
    s = frame_score(detection([119.5, 317.5, 620.0]), TRUTH)
    assert s.guidance is False and s.guidance_err_px == pytest.approx(248.25, abs=0.01)
    assert s.row_under_camera and s.row_under_camera_spacings == pytest.approx(0.01)
    assert (s.missed_outermost, s.n_false_positive, s.false_positives_beyond) == (1, 1, 1)
    rec = s.record()
    assert rec["guidance"] == "wrong" and rec["missed_outermost"] == 1

    ok = frame_score(detection([119.5, 321.5, 519.5]), TRUTH)
    assert ok.guidance is True and ok.record()["guidance"] == "ok"
    assert (ok.missed_outermost, ok.false_positives_beyond) == (0, 0)
    # One row only: no line at all.
    none = frame_score(detection([119.5]), TRUTH)
    assert none.guidance is False and none.record()["guidance"] == "none"
    # A false positive between the labelled rows is not "beyond" them.
    between = frame_score(detection([119.5, 221.0, 321.5, 519.5]), TRUTH)
    assert (between.n_false_positive, between.false_positives_beyond) == (1, 0)

    t = Tally()
    for score in (s, ok, none, between):
        add_score(t, score)
    summary = t.summary()
    assert (summary["guidance_none"], summary["guidance_wrong"],
            summary["guidance_wrong_row_under_camera"]) == (1, 1, 1)
    assert summary["missed_outermost"] == 2  # the wrong frame's and the lone row's
    table = format_table({("c", "auto"): t})
    assert "auto: guidance missed in 2 of 4 frames: 1 no line, 1 the wrong one (1 with " \
        "a true row under the camera)" in table


def test_a_row_away_from_the_camera_is_not_under_it():
    label = Label("f.png", W, H, "c", [vertical(219.5), vertical(419.5)])
    s = frame_score(detection([219.5, 419.5]), label)
    assert s.row_under_camera_spacings == pytest.approx(0.5) and not s.row_under_camera


@pytest.fixture(scope="module")
def two_conditions(tmp_path_factory):
    root = tmp_path_factory.mktemp("set")
    for level, seed in (("moderate", 5), ("strong", 6)):
        part = tmp_path_factory.mktemp(level)
        for image in synth_dataset(part, 2, level, seed=seed):
            # one folder, two conditions: each frame under a name of its own
            label = json.loads(image.with_suffix(".json").read_text())
            label["image"] = f"{level}_{image.name}"
            (root / label["image"]).write_bytes(image.read_bytes())
            (root / f"{level}_{image.stem}.json").write_text(json.dumps(label))
    return root


def test_evaluate_frames_lists_every_frame_and_method(two_conditions, tmp_path, capsys):
    out = tmp_path / "frames.jsonl"
    assert main(["evaluate", str(two_conditions), "--method", "auto", "--method", "otsu3",
                 "--quiet", "--frames", str(out)]) == 0
    table = capsys.readouterr().out
    recs = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(recs) == 8  # 4 frames x 2 methods
    assert {(r["condition"], r["method"]) for r in recs} == {
        (c, m) for c in ("moderate", "strong") for m in ("auto", "otsu3")}
    for r in recs:
        assert r["guidance"] in ("ok", "wrong", "none")
        assert len(r["d_bar_px"]) == r["matched_rows"] <= r["true_rows"]
        assert (r["guidance"] == "none") == (r["guidance_err_px"] is None)
    # The whole-set line names every method, with the counts the frames add up to.
    for method in ("auto", "otsu3"):
        mine = [r for r in recs if r["method"] == method]
        missed = sum(r["guidance"] != "ok" for r in mine)
        none = sum(r["guidance"] == "none" for r in mine)
        assert f"{method}: guidance missed in {missed} of 4 frames: {none} no line" in table
    assert ALL_CONDITIONS in table


def test_evaluate_frames_to_a_path_it_cannot_write_is_a_clear_error(two_conditions,
                                                                     tmp_path):
    with pytest.raises(SystemExit, match="cannot write --frames"):
        main(["evaluate", str(two_conditions), "--quiet",
              "--frames", str(tmp_path / "no" / "such" / "dir" / "f.jsonl")])


def _rec(image, guidance, matched, method="auto"):
    return {"image": image, "method": method, "guidance": guidance, "matched_rows": matched}


def test_two_runs_compared_name_the_frames_fixed_and_broken():
    before = [_rec("a.jpg", "ok", 3), _rec("b.jpg", "wrong", 2), _rec("c.jpg", "none", 1),
              _rec("d.jpg", "ok", 3), {"image": "e.jpg", "method": "auto", "unreadable": True}]
    after = [_rec("a.jpg", "wrong", 2), _rec("b.jpg", "ok", 3), _rec("c.jpg", "ok", 3),
             _rec("d.jpg", "ok", 3), _rec("e.jpg", "ok", 3), _rec("f.jpg", "ok", 2)]
    head, fixed, broken = compare_frames(before, after)
    # (e.jpg was unreadable before, f.jpg was not there)
    assert head == "auto: 4 frames in both runs (2 in this one only); guidance fixed in " \
        "2, broken in 1; rows matched +3 -1"
    assert fixed == "  fixed: b.jpg, c.jpg" and broken == "  broken: a.jpg"
    # Many changes: the first ten by name, the rest counted.
    many = [_rec(f"{i:02d}.jpg", "none", 0) for i in range(13)]
    lines = compare_frames(many, [_rec(f"{i:02d}.jpg", "ok", 2) for i in range(13)])
    assert lines[1].endswith("09.jpg and 3 more")


def test_evaluate_against_an_earlier_run(two_conditions, tmp_path, capsys):
    first = tmp_path / "first.jsonl"
    assert main(["evaluate", str(two_conditions), "--method", "auto", "--quiet",
                 "--frames", str(first)]) == 0
    capsys.readouterr()
    # The same detector again: nothing fixed, nothing broken, every frame compared.
    assert main(["evaluate", str(two_conditions), "--method", "auto", "--quiet",
                 "--against", str(first)]) == 0
    out = capsys.readouterr().out
    assert "auto: 4 frames in both runs (0 in this one only); guidance fixed in 0, broken " \
        "in 0; rows matched +0 -0" in out
    # A detector that sees no rows at all breaks every frame the first got right.
    cfg = tmp_path / "blind.toml"
    cfg.write_text("[detector]\ncrop_min_exg = 0.99\n")
    ok = sum(json.loads(line)["guidance"] == "ok" for line in first.read_text().splitlines())
    assert ok >= 3  # the synthetic frames' lines are right
    assert main(["evaluate", str(two_conditions), "--method", "auto", "--quiet",
                 "--config", str(cfg), "--against", str(first)]) == 0
    assert f"guidance fixed in 0, broken in {ok};" in capsys.readouterr().out


def test_against_a_file_that_is_no_frames_record_is_a_clear_error(two_conditions,
                                                                   tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"image": "a.jpg", "method": "auto"}\n')
    with pytest.raises(SystemExit, match="line 1 is not a record of evaluate --frames"):
        main(["evaluate", str(two_conditions), "--against", str(bad)])
    bad.write_text("not json\n")
    with pytest.raises(SystemExit, match="line 1 is not a record"):
        main(["evaluate", str(two_conditions), "--against", str(bad)])
    with pytest.raises(SystemExit, match="cannot read --against"):
        main(["evaluate", str(two_conditions), "--against", str(tmp_path / "none.jsonl")])
