"""``paddypilot sim``: the simulated autopilot alone, on a socket."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "sim", help=SUBCOMMANDS["sim"],
        description="Run the simulated boat and autopilot in real time (or --speedup x), "
        "speaking MAVLink 2 like ArduPilot Rover. Steer it with 'paddypilot run --source "
        "synthetic:FIELD.toml --mavlink ...' from another terminal; it starts at the lane "
        "entrance of the field, disarmed in MANUAL.",
        epilog="example: paddypilot sim --field field.toml --mavlink udpin:127.0.0.1:14551")
    p.add_argument("--field", type=Path, help="field TOML: [field] and [disturbances] "
                   "(wind, waves, current) of paddypilot.sim.world")
    p.add_argument("--mavlink", default="udpin:127.0.0.1:14551",
                   help="where to listen (default udpin:127.0.0.1:14551)")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="simulated seconds per wall second (default 1: real time)")
    p.add_argument("--start-offset", type=float, default=0.10, metavar="M",
                   help="start this far right of the lane centre, m (default 0.10)")
    p.add_argument("--start-heading", type=float, default=8.0, metavar="DEG",
                   help="start turned this far right of the rows, deg (default 8)")
    p.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    p.add_argument("--engage", action="store_true",
                   help="a simulated operator arms the boat and engages GUIDED, from a ground "
                   "station on a link of its own (otherwise do it from yours)")
    p.add_argument("--gcs", metavar="CONNECTION",
                   help="a second link for a ground station (e.g. udpin:127.0.0.1:14552)")
    p.add_argument("--calm", action="store_true", help="no wind and no waves")
    p.add_argument("--current", type=float, default=0.0, metavar="M_S",
                   help="a water current across the rows from their right, m/s")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import math
    import signal
    import time
    from dataclasses import replace

    from paddypilot.sim.autopilot import SimAutopilot
    from paddypilot.sim.boat import Boat, BoatState
    from paddypilot.sim.clock import SimClock
    from paddypilot.sim.ground_station import GroundStation
    from paddypilot.sim.loopback import free_udp_port
    from paddypilot.sim.world import load_disturbances, load_field

    try:
        placement = load_field(args.field)
        env = load_disturbances(args.field)
    except (OSError, ValueError) as e:
        raise SystemExit(f"sim: {e}") from None
    n0, e0 = placement.to_ned(0.3, args.start_offset)
    state = BoatState(n0, e0, math.radians(placement.row_heading_deg + args.start_heading))
    clock = SimClock()
    if args.calm:
        env = replace(env, wind_m_s=0.0, wave_amplitude_m=0.0)
    if args.current:
        env = replace(env, current_m_s=args.current,
                      current_from_deg=(placement.row_heading_deg + 90.0) % 360.0)
    links = [args.mavlink] + ([args.gcs] if args.gcs else [])
    operator = None
    if args.engage:
        port = free_udp_port()
        links.append(f"udpin:127.0.0.1:{port}")
        operator = GroundStation(f"udpout:127.0.0.1:{port}", clock.now)
    ap = SimAutopilot(links, clock, Boat(state=state, seed=placement.seed, disturbances=env))
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    dt = 0.01
    wall0 = time.perf_counter()
    print(f"sim: boat at the lane entrance, listening on {args.mavlink}", file=sys.stderr)
    while not stop and (args.duration is None or clock.now() < args.duration):
        ap.step(dt)
        clock.advance(dt)
        if operator is not None:
            operator.poll()
            operator.engage()
        ahead = clock.now() / args.speedup - (time.perf_counter() - wall0)
        if ahead > 0:
            time.sleep(ahead)
    ap.close()
    if operator is not None:
        operator.close()
    return 0
