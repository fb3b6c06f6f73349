"""``paddypilot run``: the companion on the boat, started from the command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from paddypilot.companion.desk.common import (
    add_capture_options,
    add_coverage_options,
    add_work_width_option,
    capture_from_args,
    coverage_from_args,
    with_detector_overrides,
)

#: How long ``run`` waits for a live camera's first frame before it goes on without
#: saying what the camera delivers.
CAMERA_FIRST_FRAME_S = 5.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS
    from paddypilot.companion.setpoints import OUTPUTS

    p = sub.add_parser(
        "run", help=SUBCOMMANDS["run"],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Detect crop rows in the camera's frames and steer the autopilot along "
        "the lane between them.\n\nGuidance messages are sent only while the autopilot is "
        "armed and in GUIDED (PX4: OFFBOARD); otherwise, and always with --dry-run, the "
        "companion runs in advisory mode (detects, logs, telemeters, sends no setpoint). "
        "When the rows are lost it commands zero speed; when the autopilot's heartbeat is "
        "lost it stops commanding. It never changes the mode and never arms: the operator "
        "does, from the ground station.\n\nSet on the autopilot (ArduPilot Rover/boat): the "
        "companion's TELEM port SERIALn_PROTOCOL = 2 (MAVLink 2) and SERIALn_BAUD to match; "
        "a rover stops (a boat station-keeps) 3 s after the last setpoint, which is the only "
        "autopilot-side "
        "guard when no ground station is connected: the GCS failsafe ignores companion "
        "heartbeats unless MAV_GCS_SYSID (SYSID_MYGCS on older firmware) names the "
        "companion's system.",
        epilog="examples:\n"
        "  paddypilot run --source 0 --mavlink /dev/ttyAMA0,921600 --config paddypilot.toml\n"
        "  paddypilot run --source field.mp4 --mavlink udpin:0.0.0.0:14550 --dry-run\n"
        "  paddypilot run --source synthetic:field.toml --mavlink udpout:127.0.0.1:14551")
    p.add_argument("--source", help="camera index, video device (/dev/video0, a udev link "
                   "such as /dev/rowcam, /dev/v4l/by-id/...), stream URL, video file, image "
                   "folder or glob, or synthetic:FIELD.toml (default 0)")
    add_capture_options(p)
    p.add_argument("--mavlink", help="pymavlink connection string: udpin:HOST:PORT, "
                   "udpout:HOST:PORT, tcp:HOST:PORT or /dev/ttyX,BAUD")
    p.add_argument("--config", type=Path, help="paddypilot.toml ([run], [camera], "
                   "[detector], [guidance]); options given here override it")
    add_work_width_option(p)
    p.add_argument("--output", choices=OUTPUTS,
                   help="guidance message kind (default attitude: SET_ATTITUDE_TARGET heading "
                   "+ thrust)")
    p.add_argument("--rate", type=float, dest="command_rate_hz", help="command rate, Hz")
    p.add_argument("--dry-run", action="store_true", default=None,
                   help="never send a guidance message")
    p.add_argument("--fps", type=float, dest="source_fps", help="replay rate of files/folders")
    p.add_argument("--loop", action="store_true", default=None, dest="loop_source",
                   help="loop a file or folder (soak runs)")
    p.add_argument("--log-dir", help="folder of the telemetry logs (default runs/)")
    p.add_argument("--tlog", action="store_true", default=None, help="also write a .tlog")
    p.add_argument("--record", action="store_true", default=None,
                   help="keep raw and annotated video beside the log ([run] record)")
    _add_run_key_options(p)
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--preview", metavar="HOST:PORT",
                   help="serve a read-only live page (annotated MJPEG stream and figures) "
                   "for setting up the camera, e.g. 127.0.0.1:8080; 0.0.0.0:8080 to reach "
                   "it from another device ([run] preview)")
    add_coverage_options(p)
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.set_defaults(func=main)


def _add_run_key_options(p: argparse.ArgumentParser) -> None:
    """The [run] keys a field engineer sets once, as options too."""
    p.add_argument("--telemetry-rate", type=float, dest="telemetry_rate_hz", metavar="HZ",
                   help="NAMED_VALUE_FLOAT rate to the ground station ([run] "
                   "telemetry_rate_hz)")
    p.add_argument("--log-max-mb", type=float, metavar="MB",
                   help="size at which the log rotates ([run] log_max_mb)")
    p.add_argument("--stop-action", choices=("zero-speed", "hold-position"),
                   help="after braking on lost rows: zero speed, heading held, or a "
                   "position target (skid-steered boats only) ([run] stop_action)")
    p.add_argument("--brake", type=float, dest="brake_s", metavar="S",
                   help="zero-speed commands for this long before holding ([run] brake_s)")


def _warn_if_the_stop_outruns_the_view(camera, guidance) -> None:  # type: ignore[no-untyped-def]
    """Tell the operator, before anything moves, when the boat cannot stop within the
    camera's view (an end of the rows comes into sight only there), and what speed can."""
    import math

    from paddypilot.guidance.rows_end import (
        speed_stopping_within_m,
        stopping_distance_m,
        view_reach_m,
    )

    stop = stopping_distance_m(guidance.cruise_speed_m_s, guidance)
    reach = view_reach_m(camera, guidance.feature_height_m)
    if stop <= reach:
        return
    fits = math.floor(speed_stopping_within_m(reach, guidance) * 10) / 10
    print(f"run: warning: at cruise_speed_m_s {guidance.cruise_speed_m_s:g} the boat needs "
          f"{stop:.1f} m to stop and the camera sees {reach:.1f} m ahead: it may run "
          f"{stop - reach:.1f} m past the rows' end. Lower [guidance] cruise_speed_m_s to "
          f"{fits:.1f} or pitch the camera up.", file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    from paddypilot.companion.build import build_companion
    from paddypilot.companion.link import MavLink
    from paddypilot.companion.run import install_signal_handlers, link_config, new_log_path
    from paddypilot.companion.sources import source_losses

    cfg, run, coverage = _settings(args)
    detector = with_detector_overrides(cfg.detector, args)
    if not _is_synthetic(run.source):  # a real camera: its model before anything opens
        _configured_camera(cfg)
    log_path = new_log_path(run.log_dir)
    link = MavLink(link_config(run, log_path))
    if not link.connected:
        # (a USB adapter plugged in later is picked up: the link retries with backoff)
        print(f"run: warning: the autopilot link {run.link.connection} does not open "
              f"({link.last_error}); retrying until it does",
              file=sys.stderr)
    source = preview = None
    try:
        source = _open_source(run, link)
        camera = source.camera or _configured_camera(cfg)
        _warn_if_the_stop_outruns_the_view(camera, cfg.guidance)
        preview = _preview(run.preview) if run.preview else None
    except BaseException:
        for part in (source, link):
            if part is not None:
                part.close()
        raise
    recorder = None
    if run.record:
        from paddypilot.companion.record import VideoRecorder

        recorder = VideoRecorder(log_path, fps=run.source_fps or run.capture.fps or 10.0)
    comp = build_companion(run, source, link, camera, detector, cfg.guidance, coverage,
                           log_path=log_path, header_extra={"source": source.describe()},
                           status_stream=None if args.quiet else sys.stderr,
                           recorder=recorder, preview=preview)
    install_signal_handlers(comp)
    print(f"paddypilot run: source {run.source}, autopilot {run.link.connection}, output "
          f"{run.output}{' (dry run)' if run.dry_run else ''}; log {log_path}", file=sys.stderr)
    status = comp.run(args.duration)
    if lost := source_losses(comp.source.stats):
        print(f"run: the source skipped or retried: {lost} (counted in the log's end "
              "record)", file=sys.stderr)
    if comp.source.exhausted:
        cut = " (it stops short of the frames it claims: cut off while recording?)" \
            if comp.source.stats["truncated"] else ""
        print(f"run: the source {run.source} ended{cut}", file=sys.stderr)
    return status


def _settings(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """(config, [run], [coverage]) from --config with the command line's options on top."""
    from dataclasses import replace

    from paddypilot.companion.config import Config, ConfigError, load_config
    from paddypilot.companion.run import RunConfig
    from paddypilot.guidance import GuidanceConfig
    from paddypilot.vision import DetectorConfig

    cfg = load_config(args.config) if args.config else Config(DetectorConfig(), None,
                                                              GuidanceConfig(), RunConfig())
    keys = ("source", "output", "command_rate_hz", "dry_run", "source_fps", "loop_source",
            "log_dir", "tlog", "record", "preview", "telemetry_rate_hz", "log_max_mb",
            "stop_action", "brake_s")
    overrides = {k: getattr(args, k) for k in keys if getattr(args, k) is not None}
    try:
        if args.mavlink is not None:
            overrides["link"] = replace(cfg.run.link, connection=args.mavlink)
        overrides["capture"] = capture_from_args(cfg.run.capture, args)
        run = replace(cfg.run, **overrides)
    except ValueError as e:
        raise ConfigError(f"[run]: {e}") from None
    try:
        coverage = coverage_from_args(cfg.coverage, args)
        coverage.check_fits(cfg.guidance.row_spacing_m)
    except ValueError as e:
        raise ConfigError(f"[coverage]: {e}") from None
    return cfg, run, coverage


def _is_synthetic(spec: str) -> bool:
    """The simulator's camera (``synthetic`` or ``synthetic:FIELD.toml``), which carries
    its own camera model."""
    return spec == "synthetic" or spec.startswith("synthetic:")


def _open_source(run, link):  # type: ignore[no-untyped-def]
    """The frame source ``run.source`` names: a camera, stream, file or folder, or the
    simulator's synthetic camera (drawn from the pose the autopilot reports), the one
    piece of ``sim`` the boat's command loads, and only when asked for."""
    from paddypilot.companion.sources import LiveCaptureSource, open_source

    spec = run.source
    try:
        if _is_synthetic(spec):
            from paddypilot.sim.camera_source import SyntheticCameraSource

            return SyntheticCameraSource(spec.partition(":")[2] or None, link.vehicle.latest,
                                         fps=run.source_fps or 30.0)
        source = open_source(spec, fps=run.source_fps, loop=run.loop_source,
                             capture=run.capture)
    except (OSError, ValueError) as e:
        raise SystemExit(f"run: {e}") from None
    if isinstance(source, LiveCaptureSource):
        _say_what_the_camera_gives(source)
    return source


def _say_what_the_camera_gives(source) -> None:  # type: ignore[no-untyped-def]
    """Wait for the camera's first frame and tell the operator what it delivers, and
    what it does not of what was asked (a camera not there yet is reopened by the
    source, with backoff: the run goes on)."""
    if not source.wait_first_frame(CAMERA_FIRST_FRAME_S):
        print(f"run: warning: no frame from {source.target} within {CAMERA_FIRST_FRAME_S:g} "
              "s; still trying", file=sys.stderr)
        return
    got = source.delivered
    print(f"run: camera {source.target}: {got.width_px}x{got.height_px} {got.fourcc or '?'} "
          f"{got.fps:g} fps ({got.backend})", file=sys.stderr)
    for mismatch in source.mismatches:
        print(f"run: warning: camera: {mismatch}", file=sys.stderr)


def _configured_camera(cfg):  # type: ignore[no-untyped-def]
    if cfg.camera is None:
        raise SystemExit("run: the camera is not configured: add a [camera] section with "
                         "its intrinsics ('paddypilot calibrate') and the measured "
                         "height_m and pitch_deg to the --config file")
    return cfg.camera.model()


def _preview(address: str):  # type: ignore[no-untyped-def]
    from paddypilot.companion.preview import Preview, parse_address

    try:
        host, port = parse_address(address)
        preview = Preview(host, port)
    except (ValueError, OSError) as e:
        raise SystemExit(f"run: --preview: {e}") from None
    print(f"paddypilot run: preview on http://{host}:{port}/", file=sys.stderr)
    return preview
