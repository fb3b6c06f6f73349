"""``paddypilot doctor``: check the camera, the link, the configuration and the disk
before the boat moves (companion.doctor)."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from paddypilot.companion.desk.common import add_capture_options, capture_from_args


def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "doctor", help=SUBCOMMANDS["doctor"],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Open the camera and the autopilot's link as 'run' would, from the same "
        "configuration, and print a pass / warn / fail table, each line with what it found "
        "and its fix. It commands nothing: no setpoint, no mode change, no arming.\n\n"
        "The camera: opens, frame size and rate (measured), exposure, vegetation and rows "
        "in view. The link: heartbeat, autopilot and vehicle type, mode and armed, EKF and "
        "GPS, stream rates, speed limit and failsafe parameters. The config: a camera "
        "model for the frames' size, the output against the autopilot. The disk for logs."
        "\n\nExit status: 0 with no fail, 1 with one (warnings do not fail).",
        epilog="examples:\n"
        "  paddypilot doctor --config paddypilot.toml\n"
        "  paddypilot doctor --config paddypilot.toml --source /dev/rowcam "
        "--mavlink /dev/ttyAMA0,921600\n"
        "  paddypilot doctor --source field.mp4 --no-link   # a recording, no autopilot")
    p.add_argument("--config", type=Path, help="paddypilot.toml, as for run")
    p.add_argument("--source", help="the camera (as for run; default [run] source)")
    add_capture_options(p)
    p.add_argument("--mavlink", help="the autopilot's link (as for run; default [run.link])")
    p.add_argument("--no-link", action="store_true", help="check no autopilot link")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="wait this long for the camera's first frame and the autopilot's "
                   "first heartbeat (default 10)")
    p.add_argument("--sample", type=float, default=3.0, metavar="S",
                   help="seconds of frames and telemetry to measure rates over (default 3)")
    p.add_argument("--json", action="store_true", help="print the checks as JSON")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from paddypilot.companion import doctor
    from paddypilot.companion.config import Config, ConfigError, load_config
    from paddypilot.companion.run import RunConfig
    from paddypilot.guidance import GuidanceConfig
    from paddypilot.vision import DetectorConfig

    cfg = load_config(args.config) if args.config else Config(DetectorConfig(), None,
                                                              GuidanceConfig(), RunConfig())
    run = replace(cfg.run, source=args.source or cfg.run.source,
                  capture=capture_from_args(cfg.run.capture, args))
    if args.mavlink:
        try:
            run = replace(run, link=replace(run.link, connection=args.mavlink))
        except ValueError as e:
            raise ConfigError(f"--mavlink: {e}") from None
    say = (lambda _text: None) if args.json else \
        (lambda text: print(text, file=sys.stderr, flush=True))
    say(f"doctor: the camera {run.source} ({args.sample:g} s of frames) ...")
    checks, camera = doctor.check_camera(
        run.source, {"fps": run.source_fps, "capture": run.capture}, cfg.detector,
        args.sample, args.timeout)
    link = doctor.LinkFindings()
    if not args.no_link:
        say(f"doctor: the autopilot on {run.link.connection} (up to {args.timeout:g} s for "
            "a heartbeat) ...")
        found, link = doctor.check_link(run.link, args.timeout, args.sample)
        checks += found
    model = cfg.camera.model() if cfg.camera is not None else None
    checks += doctor.check_config(model, camera, link, run.output,
                                  cfg.guidance.cruise_speed_m_s)
    checks += doctor.check_field_pass(cfg.coverage, link)
    checks += doctor.check_disk(run.log_dir, run.log_max_mb)
    failed = any(c.status == "fail" for c in checks)
    if args.json:
        print(json.dumps({"ok": not failed, "checks": [c.to_json() for c in checks]}))
    else:
        print(doctor.format_table(checks))
    return 1 if failed else 0
