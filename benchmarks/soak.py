"""Soak: a long accelerated closed-loop run at strong interference with injected faults.

    .venv/bin/python benchmarks/soak.py --minutes 30

The boat runs laps of a 40 m field (once it has stopped at the end of the rows for 3 s
the operator, a ground station on a link of its own, puts it in HOLD, lifts it back to
the start and engages GUIDED again: the companion acquires the rows again). Lane
keeping is counted while the companion guides. Every minute of simulated time one
fault is injected in turn: a burst of garbage bytes on the link, a camera stall (2 s
without frames), an autopilot silence (2 s), a flood of unrelated messages. Reports
resident memory (RSS) at the start and end, lane keeping and counts; exits non-zero if
the boat ever left the lane.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np

from paddypilot.mavlink import ROVER_HOLD
from paddypilot.sim.scenario import BuiltinWorld, Scenario


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


FAULTS = ("garbage", "camera_stall", "autopilot_silence", "flood")


def inject_fault(world: BuiltinWorld, kind: str, fault_no: int, now_s: float,
                 silent_until_s: float) -> float:
    """Inject one fault of ``kind``; returns until when the autopilot stays silent."""
    link = world.sim.links[0]
    if kind == "garbage":
        rng = np.random.default_rng(fault_no)
        for _ in range(100):
            link.write(rng.integers(0, 256, 120).astype(np.uint8).tobytes())
    elif kind == "camera_stall":
        world.camera.stall(2.0)
    elif kind == "autopilot_silence":
        return now_s + 2.0
    else:
        for _ in range(3000):
            link.mav.debug_send(0, 1, 0.0)
    return silent_until_s


def restart_lap(world: BuiltinWorld) -> None:
    """The operator puts the boat in HOLD and takes it back to the start of the lane."""
    world.operator.set_mode(ROVER_HOLD)
    world.hold_at_start()
    world.sim.target = type(world.sim.target)()
    world.sim.hold_point = None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="simulated minutes")
    ap.add_argument("--level", default="strong")
    ap.add_argument("--out", type=Path, default=Path("out/soak"))
    args = ap.parse_args()
    sc = Scenario(level=args.level, distance_m=40.0, seed=4)
    world = BuiltinWorld(sc, args.out)
    sim, comp, clock, placement = world.sim, world.comp, world.clock, world.placement
    end_s = args.minutes * 60.0
    rss0 = rss_mb()
    rss_after_warmup = None
    wall0 = time.perf_counter()
    worst, out_of_lane, laps, faults = 0.0, 0, 0, []
    next_fault, fault_no = 60.0, 0
    parked_since: float | None = None
    silent_until = -1.0
    while clock.now() < end_s:
        now = clock.now()
        if now >= next_fault:
            kind = FAULTS[fault_no % len(FAULTS)]
            faults.append((round(now, 1), kind))
            silent_until = inject_fault(world, kind, fault_no, now, silent_until)
            fault_no += 1
            next_fault += 60.0
        if comp.link_state.value != "commanding" and laps == 0 and comp.counters.commands == 0:
            world.hold_at_start()  # held at the start until the companion has control
        world.tick(silent=now < silent_until)  # silent: the autopilot process hangs
        s = sim.boat.s
        along = placement.along_m(s.north_m, s.east_m)
        guiding = comp.last_output is not None and comp.last_output.estimate.valid
        if 0.0 <= along <= placement.row_length_m and guiding:
            xte = abs(placement.lane_xte_m(s.north_m, s.east_m))
            worst = max(worst, xte)
            out_of_lane += xte >= placement.row_spacing_m / 2
        parked = along > placement.row_length_m - 1.0 and abs(s.speed_m_s) < 0.05 and \
            (comp.row_state.value == "lost" or comp.halted)
        parked_since = (parked_since or now) if parked else None
        if parked_since is not None and now - parked_since > 3.0:
            parked_since = None
            laps += 1
            restart_lap(world)
        if rss_after_warmup is None and now > 120.0:
            rss_after_warmup = rss_mb()
    wall = time.perf_counter() - wall0
    world.close()
    result = {"simulated_min": args.minutes, "wall_min": round(wall / 60, 2),
              "realtime_factor": round(end_s / wall, 2), "laps": laps,
              "rss_mb_start": round(rss0, 1), "rss_mb_after_2min": rss_after_warmup and
              round(rss_after_warmup, 1), "rss_mb_end": round(rss_mb(), 1),
              "max_xte_m": round(worst, 4), "samples_out_of_lane": out_of_lane,
              "faults": faults, "frames": comp.counters.frames,
              "commands": comp.counters.commands, "stops": comp.counters.stops,
              "lane_shifts": comp.guidance.lane_shifts,
              "lane_restores": comp.guidance.lane_restores,
              "link_stats": {k: v for k, v in comp.link.stats.items()
                             if k in ("bad_data", "bad_data_msgs", "rx_DEBUG")}}
    print(json.dumps(result))
    return 1 if out_of_lane else 0


if __name__ == "__main__":
    raise SystemExit(main())
