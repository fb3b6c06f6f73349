"""``paddypilot demo``: the closed loop on a laptop (the twin or SITL)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from paddypilot.companion.desk.common import add_coverage_options, add_renamed, sim_level


def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS
    from paddypilot.sim import scenario as demo

    p = sub.add_parser(
        "demo", help=SUBCOMMANDS["demo"],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run a closed-loop scenario: GUIDED, arm, follow the lane to the end of "
        "the rows, stop, and print a summary (true cross-track error, time in lane, "
        "detection rate, latency, command rate); writes the telemetry log and a plot.\n\n"
        + (demo.__doc__ or "").split("\n\n", 1)[1],
        epilog="examples:\n  paddypilot demo\n  paddypilot demo --level strong --distance 20 "
        "--json\n  paddypilot demo --mavlink sitl --current 0.15   # starts ArduPilot SITL\n"
        "  paddypilot demo --mavlink tcp:127.0.0.1:5760 --gcs tcp:127.0.0.1:5762\n"
        "                                    # an autopilot started by hand")
    p.add_argument("--level", type=sim_level, metavar="LEVEL", default="moderate",
                   help="interference of the synthetic paddy: weak, moderate or strong "
                   "(default moderate)")
    p.add_argument("--distance", type=float, default=40.0, help="metres of rows (default 40)")
    p.add_argument("--speed", type=float, default=None,
                   help="cruise speed, m/s (default 0.8; 1.2 on PX4's SIH rover, which does "
                   "not move below about 0.75)")
    p.add_argument("--row-spacing", type=float, default=None, metavar="M",
                   help="distance between the field's crop rows, m (default: --config's "
                   "[guidance] row_spacing_m, else 0.30)")
    p.add_argument("--start-offset", type=float, default=None,
                   help="start this far right of the lane centre, m (default: a third of "
                   "the row spacing, 0.10 at 0.30)")
    p.add_argument("--start-heading", type=float, default=8.0,
                   help="start turned this far right of the rows, deg (default 8)")
    p.add_argument("--speedup", type=float, default=None,
                   help="cap simulated time at this many times real time (default: as fast "
                   "as the machine goes; results do not depend on it)")
    p.add_argument("--camera-fps", type=float, default=10.0, help="synthetic camera rate")
    p.add_argument("--seed", type=int, default=1,
                   help="seed of the field, the camera's noise and the waves (default 1)")
    p.add_argument("--current", type=float, default=0.0, metavar="M_S",
                   help="a water current, m/s (default 0); across the rows unless "
                   "--current-from says otherwise")
    p.add_argument("--current-from", choices=("right", "left", "ahead", "behind"),
                   default="right", help="where the current comes from, seen from the boat "
                   "in the first lane: a side (across the rows), or ahead / behind (along "
                   "them; the lanes of a pass then alternate head and following current); "
                   "default right")
    p.add_argument("--calm", action="store_true",
                   help="no wind and no waves (default: motorboat.parm's wind 3 m/s and "
                   "waves, on the twin as on SITL)")
    _add_autopilot_options(p)
    p.add_argument("--config", type=Path, help="paddypilot.toml whose [detector] and "
                   "[guidance] the companion uses (the scenario's row spacing and speed go "
                   "on top)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="log and plot folder")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_coverage_options(p, demo=True)
    p.set_defaults(func=main)


def _add_autopilot_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mavlink", metavar="CONNECTION",
                   help="run against an external autopilot instead, in real time: a "
                   "pymavlink connection string, 'sitl' to start ArduPilot Rover SITL "
                   "(../shared/sitl or $PADDYPILOT_SITL), or 'px4-sitl' for PX4 SITL's SIH "
                   "rover (../shared/px4-sitl or $PADDYPILOT_PX4_SITL), each in a private "
                   "network namespace")
    p.add_argument("--sitl-param", action="append", default=[], metavar="SIM_NAME=VALUE",
                   help="with --mavlink sitl: a simulator parameter of the world (SIM_*, "
                   "e.g. SIM_GPS1_NOISE=0.5, SIM_WIND_DIR=90); repeat for more")
    p.add_argument("--sitl-serial", type=int, metavar="BAUD",
                   help="with --mavlink sitl: the companion's link is a serial line at "
                   "BAUD (a pseudo-terminal pair paced at that rate, on SITL's SERIAL0) "
                   "instead of TCP, as a UART or USB adapter on the boat")
    p.add_argument("--gcs", metavar="CONNECTION",
                   help="with --mavlink CONNECTION: a second link of the autopilot (e.g. "
                   "SITL's SERIAL1, tcp:127.0.0.1:5762) on which a simulated operator arms "
                   "and engages GUIDED; without it, engage GUIDED from your ground station "
                   "(the companion never does)")
    add_renamed(p, autopilot="--mavlink", operator="--gcs")


def main(args: argparse.Namespace) -> int:
    import json
    from dataclasses import replace

    from paddypilot.companion.config import load_config
    from paddypilot.guidance import CoverageConfig
    from paddypilot.sim.px4_sitl import SIH_ROVER_SPEED_M_S
    from paddypilot.sim.scenario import Scenario, run_builtin, run_external
    from paddypilot.sim.summary import format_summary

    cfg = load_config(args.config) if args.config else None
    spacing = args.row_spacing if args.row_spacing is not None else \
        cfg.guidance.row_spacing_m if cfg else Scenario.row_spacing_m
    try:
        speed = args.speed if args.speed is not None else \
            SIH_ROVER_SPEED_M_S if args.mavlink == "px4-sitl" else Scenario.speed_m_s
        sc = Scenario(level=args.level, distance_m=args.distance, speed_m_s=speed,
                      row_spacing_m=spacing, start_offset_m=args.start_offset,
                      start_heading_deg=args.start_heading,
                      seed=args.seed, speedup=args.speedup, camera_fps=args.camera_fps,
                      current_m_s=args.current, current_from=args.current_from,
                      calm=args.calm, **{k: v for k, v in (
                          ("lanes", args.lanes), ("lane_step", args.lane_step),
                          ("first_turn", args.first_turn), ("headland_m", args.headland_m))
                          if v is not None})
    except ValueError as e:
        raise SystemExit(f"demo: {e}") from None
    if not args.json:
        print(f"demo: {sc.level}, {sc.distance_m:.0f} m of rows {sc.row_spacing_m:.2f} m "
              "apart; building the field...", file=sys.stderr)
    coverage = cfg.coverage if cfg else None
    if args.turn_radius_m is not None:
        coverage = replace(coverage or CoverageConfig(), turn_radius_m=args.turn_radius_m)
    settings = {"detector": cfg.detector if cfg else None,
                "guidance": cfg.guidance if cfg else None, "coverage": coverage}
    try:
        if args.mavlink == "sitl":
            summary = _demo_on_sitl(sc, args, settings)
        elif args.mavlink == "px4-sitl":
            summary = _demo_on_px4_sitl(sc, args, settings)
        elif args.mavlink:
            summary = run_external(sc, args.mavlink, args.out, operator=args.gcs, **settings)
        else:
            summary = run_builtin(sc, args.out, **settings)
    except (TimeoutError, RuntimeError) as e:
        raise SystemExit(f"demo: {e}") from None
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary))
        print(f"  log {args.out / 'run.jsonl'}, track {args.out / 'track.csv'}, "
              f"plot {args.out / 'demo.png'}")
    return 0


def _demo_on_px4_sitl(sc, args: argparse.Namespace, settings: dict) -> dict:  # type: ignore[no-untyped-def]
    """Start PX4 SITL's SIH rover in a private network namespace (its first free
    instance), run the scenario with a simulated operator on its ground-station link
    (arm, then OFFBOARD once the companion's zero-motion setpoints stream), stop it."""
    from paddypilot.guidance import CoverageConfig, GuidanceConfig
    from paddypilot.sim.px4_sitl import Px4Sitl, sih_rover_coverage, sih_rover_guidance
    from paddypilot.sim.scenario import run_external
    from paddypilot.sim.sitl import reexec_in_private_network

    if sc.current_m_s or args.sitl_param or args.sitl_serial:
        raise SystemExit("demo: --current, --sitl-param and --sitl-serial are ArduPilot "
                         "SITL's; PX4's SIH rover drives on land")
    settings = settings | {
        "guidance": sih_rover_guidance(settings["guidance"] or GuidanceConfig()),
        "coverage": sih_rover_coverage(settings["coverage"] or CoverageConfig())}
    reexec_in_private_network()
    with Px4Sitl() as px4:
        if not args.json:
            print(f"demo: PX4 SITL (SIH rover, instance {px4.instance}) on {px4.connection}, "
                  f"operator on {px4.gcs}; waiting for its estimator...", file=sys.stderr)
        summary = run_external(sc, px4.connection, args.out, operator=px4.gcs, **settings)
    summary["autopilot"] = "px4-sitl"
    return summary


def _demo_on_sitl(sc, args: argparse.Namespace, settings: dict) -> dict:  # type: ignore[no-untyped-def]
    """Start ArduPilot SITL in a private network namespace, run the scenario, stop it."""
    from contextlib import ExitStack

    from paddypilot.sim.scenario import run_external
    from paddypilot.sim.serial_pair import SerialPair
    from paddypilot.sim.sitl import (
        SitlConfig,
        SitlProcess,
        parse_sim_params,
        reexec_in_private_network,
    )

    try:
        params = sc.sitl_params(-sc.start_heading_deg) | parse_sim_params(args.sitl_param)
    except ValueError as e:
        raise SystemExit(f"demo: {e}") from None
    reexec_in_private_network()  # returns inside the namespace (or re-executes into it)
    with ExitStack() as stack:
        serial0 = None
        if args.sitl_serial is not None:
            line = stack.enter_context(SerialPair(args.sitl_serial))
            serial0 = f"uart:{line.autopilot_path}:{args.sitl_serial}"
        # The current is on from the start, across the rows the boat will be laid on (it
        # boots facing north); the demo aims it exactly once the field is laid.
        sitl = stack.enter_context(SitlProcess(SitlConfig(params=params, serial0=serial0)))
        connection = sitl.connection if serial0 is None else \
            f"{line.companion_path},{args.sitl_serial}"
        if not args.json:
            print(f"demo: ArduPilot SITL {sitl.binary}, the companion on {connection}; "
                  "waiting for its EKF (about 45 s)...", file=sys.stderr)
        summary = run_external(sc, connection, args.out, operator=sitl.connection_for(1),
                               **settings)
    summary["autopilot"] = "sitl"
    if serial0 is not None:
        summary["link"] = {"serial_baud": args.sitl_serial, **line.bytes_relayed}
    return summary
