"""The ``paddypilot`` command line: one module per subcommand in ``companion.desk``, each
with an ``add_parser`` and a ``main``; ``paddypilot run`` is the boat's."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: The subcommands, in the order ``--help`` lists them, with their one-line help: each is
#: a module of this package with an ``add_parser(subparsers)`` and a ``main(args)``. Only
#: the one run is imported, so ``paddypilot run`` on the boat loads no desk tool and no
#: ``sim``.
SUBCOMMANDS = {
    "demo": "the whole loop on a laptop: simulated boat, camera and autopilot",
    "run": "the companion: camera in, MAVLink guidance out",
    "doctor": "check camera, autopilot link, config and disk before the boat moves",
    "service": "install the systemd unit and udev rules that start run on boot",
    "sim": "the simulated autopilot (ArduPilot Rover, boat frame) on a socket",
    "synth": "render a labelled synthetic paddy dataset",
    "detect": "detect crop rows in images",
    "evaluate": "accuracy on a labelled dataset (the paper's Tables 2-4)",
    "replay": "detection and guidance offline on a recorded video or frame folder",
    "report": "summary, plots and an HTML page of a run's telemetry log",
    "bench": "detector speed per stage, with same-run baselines",
    "calibrate": "camera intrinsics from chessboard photos, or its mounting from footage "
                 "of the rows -> [camera] TOML",
    "config": "write a commented paddypilot.toml, or check one",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line's parser, with the full options of ``command`` (the others are
    listed by name and help only)."""
    from paddypilot import __version__

    parser = argparse.ArgumentParser(
        prog="paddypilot",
        description="Steer a boat along rice-paddy crop rows: detect rows in camera frames "
        "(Yu et al., Remote Sens. 2021, 13, 901) and guide an ArduPilot/PX4 autopilot over "
        "MAVLink.",
        epilog="Run 'paddypilot COMMAND --help' for the options of a command.")
    parser.add_argument("--version", action="version", version=f"paddypilot {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help_text in SUBCOMMANDS.items():
        if name == command:
            importlib.import_module(f"paddypilot.companion.desk.{name}").add_parser(sub)
        else:
            sub.add_parser(name, help=help_text)
    return parser


def quiet_opencv() -> None:
    """OpenCV's own warnings off (``[ WARN:0@0.07] global cap_v4l.cpp:915 ...``) unless
    OPENCV_LOG_LEVEL asks for them: every case they describe (a file that does not
    decode, a camera index that does not open) is reported by paddypilot in words that
    say what to do, and theirs came on top, several per second while a camera is retried."""
    import os

    if "OPENCV_LOG_LEVEL" not in os.environ:
        import cv2

        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)


def main(argv: Sequence[str] | None = None) -> int:
    from paddypilot.companion.config import ConfigError

    quiet_opencv()
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    args = build_parser(command).parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as e:
        print(f"paddypilot: configuration error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
