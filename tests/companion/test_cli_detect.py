"""The detect / evaluate / synth commands, through the real CLI entry point."""

import argparse
import json

import cv2
import numpy as np
import pytest

from paddypilot.companion.desk.cli import main
from paddypilot.sim.dataset import synth_dataset


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("set")
    list(synth_dataset(root, 3, "moderate", seed=5))
    return root


def test_detect_json_lines_exact_shape(small_set, capsys):
    assert main(["detect", str(small_set / "0000.jpg"), str(small_set / "0001.jpg"),
                 "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    rec = json.loads(lines[0])
    assert set(rec) == {"image", "width", "height", "ms", "rows", "guidance"}
    assert (rec["width"], rec["height"]) == (640, 480)
    assert rec["rows"] and set(rec["rows"][0]) == {"x_top", "x_bottom", "points"}
    xb = [r["x_bottom"] for r in rec["rows"]]
    assert xb == sorted(xb)
    assert rec["guidance"] is None or set(rec["guidance"]) == {"x_top", "x_bottom"}


def test_detect_skips_unreadable_and_reports_it(small_set, tmp_path, capsys):
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"\xff\xd8 not really a jpeg")
    code = main(["detect", str(bad), str(small_set / "0000.jpg"), "--json",
                 "--overlay", str(tmp_path / "ov")])
    out = capsys.readouterr()
    assert code == 1
    assert "broken.jpg" in out.err and len(out.out.strip().splitlines()) == 1
    overlay = cv2.imread(str(tmp_path / "ov" / "0000.png"))
    assert overlay is not None and overlay.shape == (480, 640, 3)


def test_a_grey_image_is_said_to_have_no_colour(small_set, tmp_path, capsys):
    img = cv2.imread(str(small_set / "0000.jpg"))
    cv2.imwrite(str(tmp_path / "mono.png"), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert main(["detect", str(tmp_path / "mono.png"), str(small_set / "0000.jpg")]) == 0
    mono, colour = capsys.readouterr().out.strip().splitlines()
    assert "no guidance line" in mono and "has no colour" in mono, mono
    assert "has no colour" not in colour, colour


def test_detect_folder(small_set, capsys):
    assert main(["detect", str(small_set)]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 3


def test_evaluate_table_and_json(small_set, capsys):
    assert main(["evaluate", str(small_set), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "otsu3" in out and "otsu2" in out and "moderate" in out
    assert main(["evaluate", str(small_set), "--method", "auto", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    s = res["moderate/auto"]
    assert s["frames"] == 3 and 0.0 <= s["recall"] <= 1.0


def test_evaluate_says_which_images_it_could_not_read(small_set, tmp_path, capsys):
    import shutil

    for f in small_set.iterdir():
        shutil.copy(f, tmp_path / f.name)
    (tmp_path / "0001.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    assert main(["evaluate", str(tmp_path), "--quiet", "--method", "auto"]) == 1
    out = capsys.readouterr()
    assert "1 image(s) could not be read" in out.err
    assert main(["evaluate", str(tmp_path), "--json", "--method", "auto"]) == 1
    assert json.loads(capsys.readouterr().out)["moderate/auto"]["frames"] == 2


def test_evaluate_bad_folder_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no label files"):
        main(["evaluate", str(tmp_path)])


def test_config_file_sets_detector(small_set, tmp_path, capsys):
    cfg = tmp_path / "p.toml"
    cfg.write_text('[detector]\nmethod = "otsu2"\nstrip_height_px = 24\n')
    assert main(["detect", str(small_set / "0000.jpg"), "--config", str(cfg)]) == 0
    assert "otsu2" in capsys.readouterr().out
    cfg.write_text('[detector]\nstrip_heigth_px = 24\n')
    assert main(["detect", str(small_set / "0000.jpg"), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "strip_heigth_px" in err and "unknown" in err
    cfg.write_text('[detector]\nstrip_height_px = "tall"\n')
    assert main(["detect", str(small_set / "0000.jpg"), "--config", str(cfg)]) == 2
    assert "whole number" in capsys.readouterr().err


def test_synth_cli_deterministic(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        assert main(["synth", str(d), "--frames", "2", "--level", "strong", "--seed", "3",
                     "--size", "160x120", "--quiet"]) == 0
    ia = cv2.imread(str(a / "0001.jpg"))
    ib = cv2.imread(str(b / "0001.jpg"))
    assert ia.shape == (120, 160, 3) and np.array_equal(ia, ib)
    assert json.loads((a / "0001.json").read_text()) == json.loads((b / "0001.json").read_text())


def test_config_init_writes_a_file_that_checks_and_round_trips(tmp_path, capsys):
    import tomllib

    path = tmp_path / "p.toml"
    assert main(["config", "--init", str(path)]) == 0
    assert main(["config", "--check", str(path)]) == 0
    assert "valid" in capsys.readouterr().out
    data = tomllib.loads(path.read_text())
    assert {"run", "detector", "guidance", "coverage"} <= set(data) and "camera" not in data
    assert data["detector"]["strip_height_px"] == 20 and data["run"]["command_rate_hz"] == 10
    assert data["run"]["link"]["heartbeat_timeout_s"] == 3.0
    # With the camera filled in, it still checks; a bad value names key and value.
    text = path.read_text().replace("# [camera]", "[camera]").replace(
        "# height_m = ...", "height_m = 1.4 #").replace("# pitch_deg = ...", "pitch_deg = 55 #")
    text = text.replace("# hfov_deg =", "hfov_deg = 62.0 #")
    path.write_text(text)
    assert main(["config", "--check", str(path)]) == 0, capsys.readouterr().err
    path.write_text(text.replace("command_rate_hz = 10.0", "command_rate_hz = 0.5"))
    assert main(["config", "--check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "command_rate_hz" in err and "0.5" in err


def test_config_template_says_each_thing_once():
    """Keys described together (fx_px, fy_px, ...) share one comment, a required key says
    'required' once, and every key has a description of its own (no bare type names)."""
    from paddypilot.companion.desk.config import template

    text = template()
    intrinsics = "# Calibrated intrinsics (``paddypilot calibrate`` writes them)."
    assert text.count(intrinsics) == 1
    assert "\n# fy_px =\n# cx_px =\n# cy_px =\n" in text
    assert text.count("# Image size the calibrated intrinsics belong to") == 1
    assert "required" not in text.split("# height_m = ...")[1].split("\n")[0].replace(
        "# required:", "", 1)
    hfov = text.split("# hfov_deg =")[0].rsplit("\n# [camera]", 1)[1]
    assert "field of view" in hfov
    assert "int\nreference_height_px" not in text and "# int\n" not in text


def test_clustering_option_selects_the_row_grouping(small_set, capsys):
    # Both groupings find the frame's rows; the paper's chains and the pencil differ in
    # the lines they fit, so the same frame gives two different answers.
    out = {}
    for clustering in ("pencil", "paper"):
        assert main(["detect", str(small_set / "0000.jpg"), "--json", "--clustering",
                     clustering]) == 0
        out[clustering] = json.loads(capsys.readouterr().out)["rows"]
        assert len(out[clustering]) >= 4
    assert out["pencil"] != out["paper"]


def test_run_refuses_a_field_pass_it_cannot_do_before_anything_starts(tmp_path, capsys):
    """A headland too short for the turn, or a lane to resume that the pass has not, is a
    configuration error naming what to change; no log is started."""
    base = ["run", "--source", "synthetic:", "--mavlink", "udpout:127.0.0.1:9",
            "--log-dir", str(tmp_path / "runs"), "--duration", "0.1", "--quiet"]
    assert main([*base, "--lanes", "3", "--headland", "2"]) == 2
    err = capsys.readouterr().err
    assert "[coverage]" in err and "headland" in err and "lane_step of at least" in err
    assert main([*base, "--lanes", "2", "--start-lane", "3"]) == 2
    assert "--start-lane must be a lane of the pass, 1 to 2" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_run_on_a_camera_without_a_camera_section_stops_before_opening_anything(tmp_path,
                                                                                capsys):
    """No [camera]: refused at once, before the camera is waited for (index 9 is no
    camera here: the old order waited 5 s for it first) and before a log is started."""
    with pytest.raises(SystemExit) as e:
        main(["run", "--source", "9", "--mavlink", "udpout:127.0.0.1:9", "--dry-run",
              "--log-dir", str(tmp_path / "runs"), "--duration", "0.1", "--quiet"])
    assert "the camera is not configured" in str(e.value)
    assert "no frame from" not in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_detect_on_a_folder_without_images_says_so(tmp_path, capsys):
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "notes.txt").write_text("not a frame")
    with pytest.raises(SystemExit) as e:
        main(["detect", str(tmp_path / "frames")])
    assert "no images in this folder" in str(e.value)


def test_the_start_lane_counts_from_1_in_the_config_as_on_the_command_line():
    import argparse

    from paddypilot.companion.config import parse_config
    from paddypilot.companion.desk.common import coverage_from_args

    from_file = parse_config({"coverage": {"lanes": 3, "start_lane": 2}}).coverage
    given = argparse.Namespace(lanes=3, lane_step=None, first_turn=None, headland_m=None,
                               turn_radius_m=None, start_lane=2)
    assert coverage_from_args(parse_config({}).coverage, given) == from_file
    assert from_file.start_index == 1  # the second lane, inside the pass


@pytest.mark.slow  # seconds of real time on loopback
@pytest.mark.parametrize(("cruise", "warned"), [(0.8, False), (2.0, True)])
def test_run_warns_when_the_boat_cannot_stop_within_what_it_sees(cruise, warned, tmp_path,
                                                                 capsys):
    """At 2 m/s the stop takes 2.6 m (0.3 s, 1 m/s/s) and the synthetic camera sees 2.0 m
    ahead: the operator is told, with a speed that fits, before anything moves."""
    cfg = tmp_path / "p.toml"
    cfg.write_text(f"[guidance]\ncruise_speed_m_s = {cruise}\n")
    assert main(["run", "--config", str(cfg), "--source", "synthetic:", "--mavlink",
                 "udpout:127.0.0.1:9", "--log-dir", str(tmp_path / "runs"), "--duration",
                 "0.1", "--quiet", "--dry-run"]) == 0
    err = capsys.readouterr().err
    assert ("needs 2.6 m to stop and the camera sees 2.0 m ahead" in err) is warned, err
    if warned:
        assert "Lower [guidance] cruise_speed_m_s to 1.7" in err, err


@pytest.mark.parametrize(("argv", "said"), [
    (["demo", "--autopilot", "sitl"], "--autopilot is now --mavlink"),
    (["demo", "--operator", "tcp:127.0.0.1:5762"], "--operator is now --gcs"),
    (["synth", "out", "--n", "5"], "--n is now --frames"),
    (["calibrate", "shots", "--out", "camera.toml"], "--out is now --write")])
def test_an_old_option_name_is_refused_naming_the_new_one(argv, said, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2 and said in capsys.readouterr().err


def test_every_option_of_every_subcommand_has_help():
    from paddypilot.companion.desk.cli import SUBCOMMANDS, build_parser

    for name in SUBCOMMANDS:
        parser = build_parser(name)
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        for action in sub.choices[name]._actions:
            if action.help == argparse.SUPPRESS or isinstance(action, argparse._HelpAction):
                continue
            option = "/".join(action.option_strings) or action.dest
            assert action.help, f"paddypilot {name} {option}"


def test_every_key_of_run_has_a_flag_and_they_meet_in_one_config():
    """[run]'s keys and run's options are one set of names: a flag given overrides the
    key, and a key given in the file holds without its flag."""
    import dataclasses

    from paddypilot.companion.desk import run as run_command
    from paddypilot.companion.desk.cli import build_parser
    from paddypilot.companion.run import RunConfig

    keys = {f.name for f in dataclasses.fields(RunConfig)} - {"link", "capture"}
    argv = ["run", "--telemetry-rate", "5", "--stop-action", "hold-position", "--brake", "2",
            "--log-max-mb", "8", "--preview", "127.0.0.1:8089", "--record"]
    args = build_parser("run").parse_args(argv)
    dests = {a.dest for a in build_parser("run")._subparsers._group_actions[0]
             .choices["run"]._actions}
    assert keys <= dests, keys - dests
    _, run, _ = run_command._settings(args)
    assert (run.telemetry_rate_hz, run.stop_action, run.brake_s, run.log_max_mb, run.preview,
            run.record) == (5.0, "hold-position", 2.0, 8.0, "127.0.0.1:8089", True)


def test_overlay_of_a_frame_wider_than_the_working_width(small_set, tmp_path, capsys):
    # Detected at 640 wide (work_width_px), drawn on the 1280x960 frame: the mask and the
    # points are scaled up to it (they came out at a quarter of the frame, or raised).
    from paddypilot.vision import CropRowDetector, DetectorConfig
    from paddypilot.vision.overlay import _PALETTE, draw_detection

    img = cv2.resize(cv2.imread(str(small_set / "0000.jpg")), (1280, 960))
    cv2.imwrite(str(tmp_path / "wide.png"), img)
    assert main(["detect", str(tmp_path / "wide.png"), "--overlay", str(tmp_path / "ov")]) == 0
    assert cv2.imread(str(tmp_path / "ov" / "wide.png")).shape == (960, 1280, 3)
    det = CropRowDetector(DetectorConfig(keep_debug=True)).detect(img)
    out = draw_detection(img, det, show_mask=True)
    chain = det.debug["row_clusters"][0]
    x, y = (chain.x[0] + 0.5) * 2 - 0.5, (chain.y[0] + 0.5) * 2 - 0.5
    assert tuple(out[round(y), round(x)]) == _PALETTE[0]  # the point is on its own pixel


def test_work_width_option_sets_the_detectors_working_size(small_set, tmp_path, capsys):
    # A 640x480 frame at --work-width 320 is detected on a half-size copy: the rows come
    # back in the frame's own pixels, near where they are at full size, and not the same.
    frame = str(small_set / "0000.jpg")
    rows = {}
    for width in ("0", "320"):
        assert main(["detect", frame, "--json", "--work-width", width]) == 0
        rec = json.loads(capsys.readouterr().out)
        assert (rec["width"], rec["height"]) == (640, 480)
        rows[width] = [r["x_bottom"] for r in rec["rows"]]
    assert len(rows["0"]) == len(rows["320"]) >= 4
    assert rows["0"] != rows["320"]
    assert np.allclose(rows["0"], rows["320"], atol=15.0)
    assert main(["detect", frame, "--work-width", "-1"]) != 0
    assert "work_width_px must be >= 0" in capsys.readouterr().err


def test_run_takes_the_working_width_and_refuses_a_bad_one_before_anything_starts(
        tmp_path, capsys):
    from paddypilot.companion.run_log import read_log

    runs = tmp_path / "runs"
    base = ["run", "--source", "synthetic:", "--mavlink", "udpout:127.0.0.1:9",
            "--log-dir", str(runs), "--duration", "0.3", "--quiet", "--dry-run"]
    assert main([*base, "--work-width", "-1"]) == 2
    assert "[detector] work_width_px must be >= 0" in capsys.readouterr().err
    assert not runs.exists()  # no log was started
    assert main([*base, "--work-width", "320"]) == 0
    header, _ = read_log(next(runs.glob("*.jsonl")))
    assert header["detector"]["work_width_px"] == 320
