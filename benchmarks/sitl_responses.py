"""Record ArduPilot Rover SITL's open-loop responses into ``tests/data/sitl/``.

    python benchmarks/sitl_responses.py [--out tests/data/sitl] [--tide 0.15] [--turns]

Starts the firmware from ``../shared/sitl`` (or ``$PADDYPILOT_SITL``) in a private network
namespace (it re-executes itself under ``unshare -n``), waits for the EKF, arms and
engages GUIDED from a ground-station link as an operator would, records the drift before
GUIDED, then runs :func:`paddypilot.sim.responses.default_protocol` (heading steps of 5,
20 and 45 deg at 0.4, 0.8 and 1.2 m/s, speed steps, turn rates, station keeping) and
writes the trace as CSV. About 5 minutes at SITL speed-up 1. ``--turns`` runs
:func:`paddypilot.sim.responses.turn_protocol` instead (U-turns either way, 1.5 minutes),
written as ``turns_tide0.1.csv`` with ``--tide 0.1``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from paddypilot.sim.ground_station import GroundStation
from paddypilot.sim.responses import (
    ResponseRecorder,
    Segment,
    default_protocol,
    turn_protocol,
    write_samples,
)
from paddypilot.sim.sitl import (
    SitlConfig,
    SitlProcess,
    parse_sim_params,
    reexec_in_private_network,
)

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "tests" / "data" / "sitl")
    ap.add_argument("--tide", type=float, default=0.0, help="water current, m/s (SIM_TIDE)")
    ap.add_argument("--tide-dir", type=float, default=90.0,
                    help="where the current comes from, compass deg (SIM_TIDE_DIR)")
    ap.add_argument("--quick", action="store_true", help="0.8 m/s heading steps only")
    ap.add_argument("--turns", action="store_true",
                    help="U-turns at 0.6 m/s instead (sim.responses.turn_protocol): with "
                    "--tide, how far a turning boat is carried")
    ap.add_argument("--sitl-param", action="append", default=[], metavar="SIM_NAME=VALUE",
                    help="a simulator parameter of the world (e.g. SIM_WIND_SPD=0); "
                    "repeat for more")
    args = ap.parse_args()
    params = {"SIM_TIDE_SPEED": args.tide, "SIM_TIDE_DIR": args.tide_dir} if args.tide else {}
    try:
        params |= parse_sim_params(args.sitl_param)
    except ValueError as e:
        ap.error(str(e))
    reexec_in_private_network()
    with SitlProcess(SitlConfig(params=params)) as sitl:
        gs = GroundStation(sitl.connection, stream_hz=20.0)
        t0 = time.monotonic()
        rec = ResponseRecorder(gs, time.sleep, wp_speed_m_s=5.0)
        drift = Segment("drift", "drift", 0.0, 0.0, None)
        # The operator's routine: arm as soon as the checks pass, GUIDED once the EKF
        # takes it; the boat drifts meanwhile.
        while not gs.engage():
            gs.poll()
            if gs.vehicle.armed:
                rec._record(drift, float("nan"))
            time.sleep(0.05)
            if time.monotonic() - t0 > 120:
                print("SITL never accepted GUIDED:", gs.vehicle.statustexts[-5:],
                      file=sys.stderr)
                return 1
        print(f"GUIDED and armed after {time.monotonic() - t0:.1f} s", file=sys.stderr)
        protocol = turn_protocol() if args.turns else \
            default_protocol((0.8,)) if args.quick else default_protocol()
        rec.run(protocol, progress=lambda name: print(f"  {name}", file=sys.stderr))
        name = ("turns" if args.turns else "responses") + \
            (f"_tide{args.tide:g}.csv" if args.tide else ".csv")
        write_samples(args.out / name, rec.samples,
                      comment=f"ArduPilot Rover SITL ({sitl.binary}), motorboat, rover.parm + "
                      f"motorboat.parm, extra {params}; recorded by "
                      "benchmarks/sitl_responses.py")
        print(f"wrote {args.out / name} ({len(rec.samples)} samples)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
