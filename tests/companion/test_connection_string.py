"""MAVLink connection strings are checked when the config is made: pymavlink takes a
misspelt scheme for a UDP address and a file for a log to replay, and the link would
then retry for ever without a word."""

import pytest

from paddypilot.companion.connection import connection_problem
from paddypilot.companion.desk.cli import main
from paddypilot.companion.link import LinkConfig


@pytest.mark.parametrize("connection", [
    "udpin:0.0.0.0:14550", "udpout:127.0.0.1:14551", "udp:127.0.0.1:14550",
    "tcp:127.0.0.1:5760", "tcpin:0.0.0.0:5760", "udpin:0.0.0.0:0", "127.0.0.1:14550",
    "/dev/ttyAMA0,921600", "/dev/ttyUSB0", "/dev/serial/by-id/usb-ArduPilot_Pixhawk-if00",
    "COM3", "COM3,57600"])
def test_the_forms_pymavlink_opens_as_a_link_pass(connection):
    assert connection_problem(connection) is None
    assert LinkConfig(connection=connection).connection == connection


@pytest.mark.parametrize(("connection", "says"), [
    ("bogus:thing", "no such scheme 'bogus:'"),
    ("udpin:14550", "udpin: wants HOST:PORT"),
    ("tcp:127.0.0.1:port", "tcp: wants HOST:PORT"),
    ("udpout:127.0.0.1:70000", "udpout: wants HOST:PORT"),
    ("flight.tlog", "a log file"),
    ("/dev/ttyUSB0,fast", "the baud after the comma must be a number"),
])
def test_a_string_pymavlink_would_misread_is_refused_with_the_forms(connection, says):
    problem = connection_problem(connection)
    assert problem is not None and says in problem
    with pytest.raises(ValueError, match="connection"):
        LinkConfig(connection=connection)


def test_a_regular_file_is_no_link(tmp_path):
    (tmp_path / "paddypilot.toml").write_text("")
    assert "not a link" in connection_problem(str(tmp_path / "paddypilot.toml"))


def test_run_refuses_a_misspelt_link_at_start_up(tmp_path, capsys):
    cfg = tmp_path / "p.toml"
    cfg.write_text("[camera]\nheight_m = 1.5\npitch_deg = 60.0\nhfov_deg = 60.0\n")
    assert main(["run", "--source", str(tmp_path), "--mavlink", "updin:0.0.0.0:14550",
                 "--config", str(cfg), "--dry-run"]) == 2
    assert "no such scheme 'updin:'" in capsys.readouterr().err


def test_run_says_when_the_autopilot_link_does_not_open(tmp_path, capsys):
    import cv2

    from paddypilot.sim.dataset import synth_frames

    for i, (img, _) in enumerate(synth_frames(3, "weak", seed=1)):
        cv2.imwrite(str(tmp_path / f"{i}.jpg"), img)
    cfg = tmp_path / "p.toml"
    cfg.write_text("[camera]\nheight_m = 1.5\npitch_deg = 60.0\nhfov_deg = 60.0\n"
                   f"[run]\nlog_dir = \"{tmp_path / 'runs'}\"\n")
    absent = tmp_path / "ttyUSB9"  # a serial adapter that is not plugged in
    assert main(["run", "--source", str(tmp_path), "--mavlink", f"{absent},57600",
                 "--config", str(cfg), "--dry-run", "--duration", "1", "--quiet"]) == 0
    assert f"the autopilot link {absent},57600 does not open" in capsys.readouterr().err
