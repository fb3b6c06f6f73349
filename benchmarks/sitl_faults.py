"""Faults on the real firmware: one 60 m lane on ArduPilot Rover SITL at 0.8 m/s, with
faults injected one after another mid-lane, and what the boat did.

    python benchmarks/sitl_faults.py [--json] [--out out/sitl_faults]

SITL is started in a private network namespace (the script re-executes itself under
``unshare -n``). The companion reaches SITL's SERIAL0 through a tap
(``sim.link_tap``) that sees every setpoint and what the autopilot had last told the
companion, and can cut the link; a simulated operator works from SERIAL1.

* operator takes over (HOLD from the ground station for 3 s, then GUIDED): not one
  setpoint while not in GUIDED; on return the lane in view is taken;
* camera freezes (no frames for 3 s): the boat stops, at rest within seconds, and
  resumes in its lane;
* companion link drops (its TCP link cut for 5 s): the autopilot's 3 s timeout stops
  the boat (it says so; a boat then loiters and coasts); the companion reconnects and
  commands only after a fresh GUIDED + armed heartbeat;
* GPS glitch (SITL's GPS jumps 0.5 m across the rows for 5 s): no lane change, no dash
  across the rows;
* GPS lost (SITL's GPS off for 10 s): the EKF dead-reckons; the boat keeps its lane by
  vision (or stops, if the autopilot's EKF failsafe takes it out of GUIDED).

Per fault: when it was injected (s after the companion took control), the companion's
first reaction (its STATUSTEXT and how long after), the worst cross-track error and the
speed then (the autopilot's reported state), setpoints sent while forbidden, the lane
before and after. Then the log lines that do not parse (must be 0). Exit 1 on a miss.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from paddypilot.companion.demo import RunControl, Scenario, run_external
from paddypilot.mavlink import ROVER_HOLD
from paddypilot.sim.link_tap import LinkTap
from paddypilot.sim.sitl import SitlConfig, SitlProcess, reexec_in_private_network

#: A GPS glitch of about 0.5 m to the east at the SITL home's latitude (deg of longitude).
GLITCH_EAST_DEG = 5.2e-6
EARTH_RADIUS_M = 6378137.0


@dataclass
class Fault:
    name: str
    at_s: float
    duration_s: float
    started: bool = False
    ended: bool = False
    result: dict[str, Any] = field(default_factory=dict)


class FaultHook:
    """Injects the faults in turn from ``run_external``'s hook."""

    def __init__(self, tap: LinkTap) -> None:
        self.tap = tap
        self.faults = [Fault("operator takes over", 8.0, 3.0),
                       Fault("camera freezes", 18.0, 3.0),
                       Fault("companion link drops", 28.0, 5.0),
                       Fault("GPS glitch", 40.0, 5.0),
                       Fault("GPS lost", 52.0, 10.0)]
        self.t0_wall: float | None = None

    def __call__(self, c: RunControl) -> None:
        if self.t0_wall is None and c.comp.commanding_since_s is not None:
            self.t0_wall = c.comp.commanding_since_s
        for f in self.faults:
            if not f.started and c.t_s >= f.at_s:
                f.started = True
                self._start(f, c)
            elif f.started and not f.ended and c.t_s >= f.at_s + f.duration_s:
                f.ended = True
                self._end(f, c)

    def _start(self, f: Fault, c: RunControl) -> None:
        if f.name == "operator takes over":
            c.engage = False
            c.operator.set_mode(ROVER_HOLD)
        elif f.name == "camera freezes":
            c.comp.source.stall(f.duration_s)
        elif f.name == "companion link drops":
            self.tap.cut(f.duration_s)
        elif f.name == "GPS glitch":
            c.operator.set_param("SIM_GPS1_GLTCH_Y", GLITCH_EAST_DEG)
        elif f.name == "GPS lost":
            c.operator.set_param("SIM_GPS1_ENABLE", 0.0)

    def _end(self, f: Fault, c: RunControl) -> None:
        if f.name == "operator takes over":
            c.engage = True  # the operator engages GUIDED again
        elif f.name == "GPS glitch":
            c.operator.set_param("SIM_GPS1_GLTCH_Y", 0.0)
        elif f.name == "GPS lost":
            c.operator.set_param("SIM_GPS1_ENABLE", 1.0)


def _lane(xte_m: float, spacing: float) -> int:
    return round(xte_m / spacing)


def true_xte(track: Any, truth: list[tuple[float, float, float]], placement: Any
             ) -> list[float | None]:
    """Cross-track error of the simulator's true position (SIMSTATE) at each sample of
    the track, in the field laid from the EKF's position: the two frames are tied where
    the track begins (before any fault), so an EKF that a GPS glitch fools does not hide
    where the boat really went."""
    if not truth or not track.t:
        return [None] * len(track.t)
    lat0, lon0 = truth[0][1], truth[0][2]
    k_n = math.radians(1.0) * EARTH_RADIUS_M
    k_e = k_n * math.cos(math.radians(lat0))
    times = [x[0] for x in truth]

    def ne(t_s: float) -> tuple[float, float]:
        i = min(bisect.bisect_left(times, t_s), len(truth) - 1)
        return (truth[i][1] - lat0) * k_n, (truth[i][2] - lon0) * k_e

    n0, e0 = ne(track.t[0])
    # The first sample's true position is its EKF position (no fault yet).
    ref_n, ref_e = placement.to_ned(track.along[0], -track.xte[0])
    out: list[float | None] = []
    for t_s in track.t:
        n, e = ne(t_s)
        out.append(placement.lane_xte_m(ref_n + n - n0, ref_e + e - e0))
    return out


def report(hook: FaultHook, comp_history: list[tuple[float, str]], summary: dict[str, Any],
           track: Any, log_path: Path, gcs_texts: list[tuple[float, str]],
           jumps: int, truth_xte: list[float | None]) -> dict[str, Any]:
    """The table of the module docstring, from the run's records."""
    t0 = hook.t0_wall or 0.0
    spacing = summary["scenario"]["row_spacing_m"]
    t = [x - t0 for x in track.t]
    # Where the boat really was (SIMSTATE) decides its lane; the EKF's view where not.
    xte = [tx if tx is not None else ex for tx, ex in zip(truth_xte, track.xte, strict=True)]
    rows = []
    for i, f in enumerate(hook.faults):
        nxt = hook.faults[i + 1].at_s if i + 1 < len(hook.faults) else f.at_s + 15.0
        window = [k for k, tk in enumerate(t) if f.at_s <= tk < nxt]
        before = [k for k, tk in enumerate(t) if f.at_s - 2.0 <= tk < f.at_s]
        after = [k for k, tk in enumerate(t) if nxt - 2.0 <= tk < nxt]
        reaction = next(((tt - t0 - f.at_s, text) for tt, text in comp_history
                         if tt - t0 >= f.at_s and text.startswith("PADDYPILOT")), None)
        worst = max(window, key=lambda k: abs(track.xte[k])) if window else None
        at_rest = next((t[k] - f.at_s for k in window if abs(track.speed[k]) < 0.1), None)
        speeds = {f"+{d}s": round(track.speed[k], 2) for d in (1, 2, 3, 4, 6, 8)
                  for k in [next((k for k in window if t[k] >= f.at_s + d), None)]
                  if k is not None}
        lo, hi = t0 + f.at_s, t0 + nxt
        forbidden = [r for r in hook.tap.forbidden() if lo <= r.t_s < hi]
        sent_while_not_guided = [r for r in hook.tap.setpoints
                                 if lo <= r.t_s < hi and not (r.guided and r.armed)]
        autopilot = [(round(tt - t0 - f.at_s, 2), text) for tt, text in gcs_texts
                     if lo <= tt < hi and not text.startswith("PADDYPILOT")]
        rows.append({
            "fault": f.name, "injected_at_s": f.at_s, "lasted_s": f.duration_s,
            "first_reaction": None if reaction is None else
            {"after_s": round(reaction[0], 2), "statustext": reaction[1]},
            "autopilot_said": autopilot[:4],
            "worst_xte_m": None if worst is None else round(track.xte[worst], 3),
            "worst_true_xte_m": max((round(truth_xte[k], 3) for k in window
                                     if truth_xte[k] is not None), key=abs, default=None),
            "speed_then_m_s": None if worst is None else round(track.speed[worst], 2),
            "at_rest_after_s": None if at_rest is None else round(at_rest, 2),
            "speed_along_m_s": speeds,
            "setpoints_while_forbidden": len(forbidden),
            "setpoints_in_the_news_window": len(sent_while_not_guided) - len(forbidden),
            "lane_before": _lane(sum(xte[k] for k in before) / len(before), spacing)
            if before else None,
            "lane_after": _lane(sum(xte[k] for k in after) / len(after), spacing)
            if after else None,
        })
    lines = log_path.read_text().splitlines()
    torn = 0
    for line in lines:
        try:
            json.loads(line)
        except json.JSONDecodeError:
            torn += 1
    return {"faults": rows, "log_lines": len(lines), "log_lines_torn": torn,
            "position_jumps_followed": jumps,
            "setpoints_while_forbidden": len(hook.tap.forbidden()),
            "setpoints": len(hook.tap.setpoints), "run": summary}


def misses(r: dict[str, Any]) -> list[str]:
    out = []
    if r["setpoints_while_forbidden"]:
        out.append(f"{r['setpoints_while_forbidden']} setpoints while forbidden")
    if r["log_lines_torn"]:
        out.append(f"{r['log_lines_torn']} torn log lines")
    for f in r["faults"]:
        if f["first_reaction"] is None:
            out.append(f"{f['fault']}: no reaction")
        worst = f["worst_true_xte_m"] if f["worst_true_xte_m"] is not None else \
            f["worst_xte_m"]
        # Out of the lane it was in before the fault (half a spacing from its centre).
        spacing = r["run"]["scenario"]["row_spacing_m"]
        lane_centre = (f["lane_before"] or 0) * spacing
        if worst is not None and abs(worst - lane_centre) >= 0.5 * spacing:
            out.append(f"{f['fault']}: out of the lane ({worst} m)")
        if f["lane_before"] != f["lane_after"]:
            out.append(f"{f['fault']}: lane {f['lane_before']} -> {f['lane_after']}")
        if f["fault"] == "camera freezes" and \
                (f["at_rest_after_s"] is None or f["at_rest_after_s"] > 5.0):
            out.append(f"{f['fault']}: not at rest within 5 s")
        if f["fault"] == "companion link drops" and not any(
                "target not received" in text and t < 3.5 for t, text in f["autopilot_said"]):
            out.append(f"{f['fault']}: the autopilot's 3 s timeout did not stop the boat")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/sitl_faults"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    reexec_in_private_network()
    sc = Scenario(level="moderate", distance_m=60.0, start_offset_m=0.05,
                  start_heading_deg=5.0, max_time_s=110.0)
    with SitlProcess(SitlConfig()) as sitl:
        tap = LinkTap(("127.0.0.1", sitl.config.port(0))).start()
        hook = FaultHook(tap)
        seen: dict[str, Any] = {}

        def capture(c: RunControl) -> None:
            seen["comp"], seen["track"], seen["operator"] = c.comp, c.track, c.operator
            hook(c)

        try:
            summary = run_external(sc, tap.connection, args.out,
                                   operator=sitl.connection_for(1), hook=capture,
                                   on_field=lambda p: seen.__setitem__("placement", p))
        finally:
            tap.close()
    gcs = seen["operator"].vehicle
    r = report(hook, seen["comp"].telemetry.history, summary, seen["track"],
               args.out / "run.jsonl", list(zip(gcs.statustext_times, gcs.statustexts,
                                                strict=True)),
               seen["comp"].guidance.position_jumps,
               true_xte(seen["track"], gcs.truth, seen["placement"]))
    r["misses"] = misses(r)
    if args.json:
        print(json.dumps(r))
    else:
        for f in r["faults"]:
            print(json.dumps(f))
        print(f"position jumps followed: {r['position_jumps_followed']}")
        print(f"setpoints {r['setpoints']}, while forbidden {r['setpoints_while_forbidden']}; "
              f"log lines {r['log_lines']}, torn {r['log_lines_torn']}")
        print("misses:", r["misses"] or "none", file=sys.stderr)
    return 1 if r["misses"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
