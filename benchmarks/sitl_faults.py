"""Faults on the real firmware: one 80 m lane on ArduPilot Rover SITL at 0.8 m/s, with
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
  vision (or stops, if the autopilot's EKF failsafe takes it out of GUIDED);
* wrong vehicle (a copter's heartbeats, under the boat's own ids, on the companion's
  link for 3 s): advisory with the reason named, not one setpoint while it is heard;
* autopilot reboot (SITL killed and started again where the boat is: a power cut of the
  autopilot): the companion stops at once, sends nothing to the rebooted autopilot until
  the operator has armed it and engaged GUIDED again, then takes the lane in view. SITL
  needs about 30 s to accept GUIDED again (its EKF waits for the GPS), and the boat drifts
  meanwhile, so the lane after a reboot is reported, not required.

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
import threading
import time
from pathlib import Path
from typing import Any

from paddypilot.companion.gate import LinkState
from paddypilot.companion.link import LinkConfig
from paddypilot.mavlink import ROVER_HOLD, mav
from paddypilot.sim.ground_station import EARTH_RADIUS_M
from paddypilot.sim.link_tap import LinkTap
from paddypilot.sim.scenario import Fault, RunControl, Scenario, run_external
from paddypilot.sim.sitl import SitlConfig, SitlProcess, reexec_in_private_network

#: A GPS glitch of about 0.5 m to the east at the SITL home's latitude (deg of longitude).
GLITCH_EAST_DEG = 5.2e-6
#: After the reboot the run goes on to the end of the lane: it ends this long (s) after
#: the companion stopped the boat there, or this long after it commanded again.
AT_END_S = 3.0
AFTER_REBOOT_MAX_S = 60.0
#: The companion's heartbeat timeout (s): a copter heard within it keeps it advisory.
HEARTBEAT_TIMEOUT_S = LinkConfig().heartbeat_timeout_s


#: Faults the companion may meet without a word (nothing it relies on changed).
SILENT_FAULTS = frozenset({"GPS glitch"})


def copter_heartbeat() -> bytes:
    """A heartbeat of an ArduCopter, armed in GUIDED, under the boat's ids (1, 1)."""
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    m.robust_parsing = True
    return m.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                              mav.MAV_MODE_FLAG_SAFETY_ARMED
                              | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                              4, mav.MAV_STATE_ACTIVE).pack(m)  # Copter's GUIDED is 4


class FaultHook:
    """Injects the faults in turn from ``run_external``'s hook."""

    def __init__(self, tap: LinkTap, sitl: SitlProcess) -> None:
        self.tap = tap
        self.sitl = sitl
        self.faults = [Fault("operator takes over", 8.0, 3.0),
                       Fault("camera freezes", 18.0, 3.0),
                       Fault("companion link drops", 28.0, 5.0),
                       Fault("GPS glitch", 40.0, 5.0),
                       Fault("GPS lost", 52.0, 10.0),
                       Fault("wrong vehicle", 74.0, 3.0),
                       Fault("autopilot reboot", 82.0, 0.0)]
        self.t0_wall: float | None = None
        self.copter_heartbeats: list[float] = []  # when one went to the companion
        self._restart: threading.Thread | None = None
        self.commanding_again_s: float | None = None  # after the reboot, wall clock
        self._at_end_s: float | None = None  # when it stopped at the lane's end after it

    def __call__(self, c: RunControl) -> None:
        if self.t0_wall is None and c.comp.commanding_since_s is not None:
            self.t0_wall = c.comp.commanding_since_s
        self._copter(c)
        self._after_reboot(c)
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
        elif f.name == "autopilot reboot":
            c.engage = False  # the operator waits for the autopilot to come back
            v = c.operator.vehicle
            _, lat, lon = v.truth[-1]
            yaw = v.truth_attitude_deg[2] if v.truth_attitude_deg else 0.0
            home = f"{lat:.7f},{lon:.7f},5,{yaw:.1f}"  # where the boat is now
            self._restart = threading.Thread(target=self.sitl.restart, args=(home,),
                                             name="sitl-restart", daemon=True)
            self._restart.start()

    def _copter(self, c: RunControl) -> None:
        """A copter's heartbeat each second while the wrong-vehicle fault lasts."""
        f = next(f for f in self.faults if f.name == "wrong vehicle")
        due = not self.copter_heartbeats or time.monotonic() - self.copter_heartbeats[-1] >= 1.0
        if f.at_s <= c.t_s < f.at_s + f.duration_s and due:
            self.tap.to_companion(copter_heartbeat())
            self.copter_heartbeats.append(time.monotonic())

    def _after_reboot(self, c: RunControl) -> None:
        """Once SITL runs again, the operator arms and engages GUIDED (which SITL refuses
        until its EKF uses the GPS); the run ends once the companion has stopped the boat
        at the end of the lane. (The EKF's frame starts afresh at the reboot, so the
        demo's own end-of-lane check, on the EKF's position, is no use here.)"""
        if self._restart is None:
            return
        if not self._restart.is_alive():
            c.engage = True
        now = time.monotonic()
        if self.commanding_again_s is None and c.engage and \
                c.comp.link_state is LinkState.COMMANDING:
            self.commanding_again_s = now
        if self.commanding_again_s is None:
            return
        if c.comp.guidance.finished and self._at_end_s is None:
            self._at_end_s = now
        if (self._at_end_s is not None and now - self._at_end_s > AT_END_S) or \
                now - self.commanding_again_s > AFTER_REBOOT_MAX_S:
            c.stop = True

    def _end(self, f: Fault, c: RunControl) -> None:
        if f.name == "operator takes over":
            c.engage = True  # the operator engages GUIDED again
        elif f.name == "GPS glitch":
            c.operator.set_param("SIM_GPS1_GLTCH_Y", 0.0)
        elif f.name == "GPS lost":
            c.operator.set_param("SIM_GPS1_ENABLE", 1.0)


def _lane(xte_m: float, spacing: float) -> int:
    return round(xte_m / spacing)


def true_position(track: Any, truth: list[tuple[float, float, float]], placement: Any
                  ) -> Any:
    """``f(t) -> (along_m, xte_m)``: the simulator's true position (SIMSTATE) at ``t``
    in the field laid from the EKF's position, or None without truth. The two frames are
    tied where the track begins (before any fault), so an EKF that a GPS glitch fools,
    or that starts afresh after a reboot, does not hide where the boat really went."""
    if not truth or not track.t:
        return None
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

    def at(t_s: float) -> tuple[float, float]:
        n, e = ne(t_s)
        n, e = ref_n + n - n0, ref_e + e - e0
        return placement.along_m(n, e), placement.lane_xte_m(n, e)
    return at


def _fault_row(hook: FaultHook, f: Fault, nxt: float, t: list[float], xte: list[float],
               spacing: float, comp_history: list[tuple[float, str]], track: Any,
               gcs_texts: list[tuple[float, str]], truth_xte: list[float | None]
               ) -> dict[str, Any]:
    """One fault's row of the table: from its injection (``f.at_s``, s after the
    companion took control) to the next fault's (``nxt``)."""
    t0 = hook.t0_wall or 0.0
    window = [k for k, tk in enumerate(t) if f.at_s <= tk < nxt]
    before = [k for k, tk in enumerate(t) if f.at_s - 2.0 <= tk < f.at_s]
    after = [k for k, tk in enumerate(t) if nxt - 2.0 <= tk < nxt]
    reaction = next(((tt - t0 - f.at_s, text) for tt, text in comp_history
                     if f.at_s <= tt - t0 < nxt and text.startswith("PADDYPILOT")), None)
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
    row = {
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
    }
    if f.name == "wrong vehicle" and hook.copter_heartbeats:
        heard = (hook.copter_heartbeats[0] + 0.05,
                 hook.copter_heartbeats[-1] + HEARTBEAT_TIMEOUT_S)
        row["copter_heartbeats"] = len(hook.copter_heartbeats)
        row["setpoints_while_copter_heard"] = sum(
            1 for r in hook.tap.setpoints if heard[0] <= r.t_s < heard[1])
    if f.name == "autopilot reboot":
        row.update(_reboot(hook, lo, hi))
    return row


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
        nxt = hook.faults[i + 1].at_s if i + 1 < len(hook.faults) else \
            (t[-1] + 1.0 if t else f.at_s + 15.0)
        rows.append(_fault_row(hook, f, nxt, t, xte, spacing, comp_history, track,
                               gcs_texts, truth_xte))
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


def _reboot(hook: FaultHook, lo: float, hi: float) -> dict[str, Any]:
    """When the companion's setpoints stopped going out after the autopilot went away,
    and when it commanded the rebooted autopilot, against when it was told the vehicle
    was armed in GUIDED again (s after the power cut)."""
    t_cut = next((lost for lost, _ in hook.tap.upstream_outages if lo <= lost < hi), None)
    if t_cut is None:
        return {"autopilot_back_after_s": None}
    # The last reconnection in the window: the first may reach the dying process.
    back = [b for lost, b in hook.tap.upstream_outages if lo <= lost < hi][-1]
    dropped = [t for t in hook.tap.dropped if t >= t_cut]
    engaged = next((t for t, guided, armed in hook.tap.told.changes
                    if t > t_cut and guided and armed), None)
    first = next((r.t_s for r in hook.tap.setpoints if r.t_s > t_cut), None)
    return {
        "autopilot_back_after_s": None if back is None else round(back - t_cut, 2),
        "setpoints_into_the_dead_link": len(dropped),
        "last_of_them_after_s": round(dropped[-1] - t_cut, 2) if dropped else None,
        "guided_and_armed_again_after_s": None if engaged is None else
        round(engaged - t_cut, 2),
        "first_setpoint_after_s": None if first is None else round(first - t_cut, 2),
        "setpoints_before_guided_and_armed": sum(
            1 for r in hook.tap.setpoints
            if r.t_s > t_cut and (engaged is None or r.t_s < engaged)),
    }


def misses(r: dict[str, Any]) -> list[str]:
    out = []
    if "past_end_m" in r and not (r["stopped_at_end"] and -0.5 <= r["past_end_m"] <= 0.5):
        out.append(f"did not stop at the end of the lane ({r['past_end_m']} m past it)")
    if r["setpoints_while_forbidden"]:
        out.append(f"{r['setpoints_while_forbidden']} setpoints while forbidden")
    if r["log_lines_torn"]:
        out.append(f"{r['log_lines_torn']} torn log lines")
    for f in r["faults"]:
        # A GPS glitch that the EKF does not flag needs none: vision holds the lane.
        if f["first_reaction"] is None and f["fault"] not in SILENT_FAULTS:
            out.append(f"{f['fault']}: no reaction")
        worst = f["worst_true_xte_m"] if f["worst_true_xte_m"] is not None else \
            f["worst_xte_m"]
        # Out of the lane it was in before the fault (half a spacing from its centre).
        spacing = r["run"]["scenario"]["row_spacing_m"]
        lane_centre = (f["lane_before"] or 0) * spacing
        if f["fault"] == "autopilot reboot":
            # The boat drifts for the ~30 s the autopilot takes to accept GUIDED again:
            # where it ends up is the wind's; what the companion sends is checked.
            if f.get("first_setpoint_after_s") is None:
                out.append("autopilot reboot: never commanded again")
            if f.get("setpoints_before_guided_and_armed"):
                out.append(f"autopilot reboot: {f['setpoints_before_guided_and_armed']} "
                           "setpoints before it was armed in GUIDED again")
            continue
        if f["fault"] == "wrong vehicle":
            if f.get("setpoints_while_copter_heard"):
                out.append(f"wrong vehicle: {f['setpoints_while_copter_heard']} setpoints "
                           "while a copter was heard")
            if not (f["first_reaction"] or {}).get("statustext", "").startswith(
                    "PADDYPILOT ADVISORY (wrong vehicle"):
                out.append("wrong vehicle: not named")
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
    sc = Scenario(level="moderate", distance_m=80.0, start_offset_m=0.05,
                  start_heading_deg=5.0, max_time_s=220.0)
    with SitlProcess(SitlConfig()) as sitl:
        tap = LinkTap(("127.0.0.1", sitl.config.port(0))).start()
        # The operator's link too goes through a tap, which holds it open across the
        # reboot, as a radio to a ground station stays up while the autopilot restarts.
        gcs_tap = LinkTap(("127.0.0.1", sitl.config.port(1))).start()
        hook = FaultHook(tap, sitl)
        seen: dict[str, Any] = {}

        def capture(c: RunControl) -> None:
            seen["comp"], seen["track"], seen["operator"] = c.comp, c.track, c.operator
            hook(c)

        try:
            summary = run_external(sc, tap.connection, args.out,
                                   operator=gcs_tap.connection, hook=capture,
                                   on_field=lambda p: seen.__setitem__("placement", p))
        finally:
            tap.close()
            gcs_tap.close()
    gcs = seen["operator"].vehicle
    track = seen["track"]
    truth_at = true_position(track, gcs.truth, seen["placement"])
    r = report(hook, seen["comp"].announcer.history, summary, track,
               args.out / "run.jsonl", list(zip(gcs.statustext_times, gcs.statustexts,
                                                strict=True)),
               seen["comp"].guidance.position_jumps,
               [truth_at(t)[1] if truth_at else None for t in track.t])
    if truth_at is not None:
        # Where the boat really stopped, against the end of the rows.
        r["past_end_m"] = round(truth_at(gcs.truth[-1][0])[0] - sc.distance_m, 2)
        r["stopped_at_end"] = seen["comp"].guidance.finished
    r["misses"] = misses(r)
    if args.json:
        print(json.dumps(r))
    else:
        for f in r["faults"]:
            print(json.dumps(f))
        print(f"position jumps followed: {r['position_jumps_followed']}")
        print(f"setpoints {r['setpoints']}, while forbidden {r['setpoints_while_forbidden']}; "
              f"log lines {r['log_lines']}, torn {r['log_lines_torn']}; stopped "
              f"{r.get('past_end_m')} m past the end of the lane")
        print("misses:", r["misses"] or "none", file=sys.stderr)
    return 1 if r["misses"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
