"""Faults on the real PX4 firmware: one 40 m lane on PX4 SITL's SIH rover, with faults
injected mid-lane, and what the companion sent.

    python benchmarks/px4_faults.py [--json] [--out out/px4_faults]

PX4 is started in a private network namespace (the script re-executes itself under
``unshare -n``). The companion reaches PX4's offboard link through a tap
(``sim.udp_tap``) that sees every setpoint, whether it asks for motion, and what PX4 had
last told the companion; a simulated operator works from the ground-station link.

* operator leaves OFFBOARD (Hold, AUTO LOITER, from the ground station for 3 s, then
  OFFBOARD again): not one motion setpoint while not in OFFBOARD (zero-motion ones go
  on, so that OFFBOARD can be engaged again); on return it commands again;
* companion link drops (every datagram dropped both ways for 3 s): PX4's offboard-loss
  failsafe takes the rover out of OFFBOARD (``COM_OF_LOSS_T``, then ``COM_OBL_RC_ACT``);
  the companion, its link back, sends motion only after a fresh OFFBOARD + armed
  heartbeat, which the operator gives;
* PX4 restarts (killed and started again, same ports: a power cut of the autopilot; it
  boots disarmed at its home): nothing into the silence, no motion until the operator
  has armed it and engaged OFFBOARD again, then the companion steers again.

Per fault: when it was injected (s after the companion took control), PX4's mode after
it, what the companion said from then on (s after the fault, STATUSTEXT), motion
setpoints while forbidden, and when the companion commanded again. Exit 1 on a miss.

The run ends 8 s after the companion commands again after the restart.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path
from typing import Any

from paddypilot.companion.gate import LinkState
from paddypilot.sim.px4_sitl import OFFBOARD_PORT, SIH_ROVER_SPEED_M_S, Px4Sitl, sih_rover_guidance
from paddypilot.sim.scenario import Fault, RunControl, Scenario, run_external
from paddypilot.sim.sitl import reexec_in_private_network
from paddypilot.sim.udp_tap import UdpTap

#: PX4's main mode AUTO and its sub mode LOITER: a rover's Hold.
PX4_MAIN_MODE_AUTO = 4
PX4_AUTO_LOITER = 3
#: After the restart, once commanding again, the run goes on this long (s).
AFTER_RESTART_S = 8.0
#: What the companion said from a fault's start to this long (s) after its end.
SAID_WINDOW_S = 10.0


class FaultHook:
    """Injects the faults in turn from ``run_external``'s hook."""

    def __init__(self, tap: UdpTap, px4: Px4Sitl) -> None:
        self.tap = tap
        self.px4 = px4
        self.faults = [Fault("operator leaves OFFBOARD", 4.0, 3.0),
                       Fault("companion link drops", 12.0, 3.0),
                       Fault("PX4 restarts", 20.0, 0.0)]
        self._restart: threading.Thread | None = None

    def __call__(self, c: RunControl) -> None:
        restarting = self._restart is not None and self._restart.is_alive()
        for f in self.faults:
            if not f.started and c.t_s >= f.at_s:
                f.started = True
                f.result["at_s"] = round(c.t_s, 2)
                c.engage = False  # the operator waits
                if f.name == "operator leaves OFFBOARD":
                    c.operator.set_mode(PX4_MAIN_MODE_AUTO, PX4_AUTO_LOITER)
                elif f.name == "companion link drops":
                    self.tap.cut(f.duration_s)
                else:
                    self._restart = threading.Thread(target=self.px4.restart,
                                                     name="px4-restart", daemon=True)
                    self._restart.start()
            elif f.started and not f.ended and c.t_s >= f.at_s + f.duration_s and \
                    not restarting:
                f.ended = True
                v = c.operator.vehicle
                if f.name == "companion link drops":  # (what PX4's failsafe did)
                    f.result["px4_mode_main_after"] = None if v.custom_mode is None \
                        else (v.custom_mode >> 16) & 0xFF
                c.engage = True  # the operator engages OFFBOARD again
            elif f.ended and "commanding_again_s" not in f.result and \
                    c.comp.link_state is LinkState.COMMANDING:
                f.result["commanding_again_s"] = round(c.t_s - f.at_s - f.duration_s, 2)
                f.result["commanding_again_t"] = c.t_s
        last = self.faults[-1].result.get("commanding_again_t")
        if last is not None and c.t_s > last + AFTER_RESTART_S:
            c.stop = True


def report(hook: FaultHook, tap: UdpTap, history: list[tuple[float, str]],
           t0: float, summary: dict[str, Any]) -> dict[str, Any]:
    """Per fault what happened; the whole run's setpoints; the misses."""
    forbidden = tap.forbidden()
    faults = []
    for f in hook.faults:
        start = t0 + f.result.get("at_s", 0.0)
        said = [(round(t - start, 2), text) for t, text in history
                if start <= t <= start + f.duration_s + SAID_WINDOW_S]
        f.result.pop("commanding_again_t", None)
        faults.append({"fault": f.name, **f.result,
                       "said": said,
                       "motion_while_forbidden": sum(
                           start <= s.t_s < start + f.duration_s + 30 for s in forbidden)})
    r = {"faults": faults,
         "setpoints": len(tap.setpoints),
         "motion_setpoints": sum(s.motion for s in tap.setpoints),
         "zero_motion_setpoints": sum(not s.motion for s in tap.setpoints),
         "motion_while_forbidden": len(forbidden),
         "in_lane_fraction": summary["in_lane_fraction"],
         "rms_xte_m": summary["rms_xte_m"], "max_xte_m": summary["max_xte_m"]}
    r["misses"] = misses(r)
    return r


def misses(r: dict[str, Any]) -> list[str]:
    out = []
    if r["motion_while_forbidden"]:
        out.append(f"{r['motion_while_forbidden']} motion setpoints while not armed in "
                   "OFFBOARD")
    for f in r["faults"]:
        if "commanding_again_s" not in f:
            out.append(f"{f['fault']}: never commanded again")
        if f.get("px4_mode_main_after") == 6:
            out.append(f"{f['fault']}: PX4 stayed in OFFBOARD")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/px4_faults"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    reexec_in_private_network()
    from paddypilot.guidance import GuidanceConfig

    sc = Scenario(level="moderate", distance_m=40.0, speed_m_s=SIH_ROVER_SPEED_M_S,
                  max_time_s=120.0)
    guidance = sih_rover_guidance(GuidanceConfig())
    seen: dict[str, Any] = {}
    with Px4Sitl() as px4:
        tap = UdpTap(OFFBOARD_PORT + (px4.instance or 0)).start()
        hook = FaultHook(tap, px4)

        def capture(c: RunControl) -> None:
            seen["comp"] = c.comp
            hook(c)

        try:
            summary = run_external(sc, tap.connection, args.out, operator=px4.gcs,
                                   hook=capture, guidance=guidance)
        finally:
            tap.close()
    comp = seen["comp"]
    r = report(hook, tap, comp.announcer.history, comp.commanding_since_s, summary)
    r["autopilot_reboots_seen"] = comp.link.stats.get("autopilot_rebooted", 0)
    if args.json:
        print(json.dumps(r))
    else:
        for f in r["faults"]:
            print(json.dumps(f))
        print(f"setpoints {r['setpoints']} (motion {r['motion_setpoints']}, zero motion "
              f"{r['zero_motion_setpoints']}), motion while forbidden "
              f"{r['motion_while_forbidden']}")
        print("misses:", r["misses"] or "none", file=sys.stderr)
    return 1 if r["misses"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
