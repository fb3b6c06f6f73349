"""The boat's turning circle, measured: on the built-in twin and on ArduPilot Rover SITL.

    python benchmarks/turn_radius.py [--speeds 0.4,0.6] [--sitl] [--json]

In GUIDED, at each speed: run straight for a few seconds, then ask for the heading
reversed (SET_ATTITUDE_TARGET, the companion's own output) and record the track until
the heading has turned 180 deg. The diameter of the turn is how far the boat moved
across its first heading by then; the radius is half of it. ``[coverage]
turn_radius_m`` is planned from this (with a margin: the controllers lag, and a current
carries the boat through the turn). With ``--sitl`` the script re-executes itself in a
private network namespace and starts ``../shared/sitl``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

from paddypilot.companion.link import LinkConfig, MavLink

STRAIGHT_S = 6.0
TURN_TIMEOUT_S = 30.0
RATE_HZ = 10.0


def _turn(link: MavLink, advance, now, speed_m_s: float) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    """Straight, then the heading reversed; the turn's diameter across the old heading."""
    v = link.vehicle
    t0 = now()
    yaw0 = None
    while now() - t0 < STRAIGHT_S:
        link.poll()
        if yaw0 is None and v.yaw_deg is not None:
            yaw0 = v.yaw_deg
        if yaw0 is not None:
            link.send_guidance("attitude", heading_change_deg=yaw0 - v.yaw_deg,
                               yaw_rate_deg_s=0.0, speed_m_s=speed_m_s)
        advance(1.0 / RATE_HZ)
    assert yaw0 is not None and v.north_m is not None
    n0, e0 = v.north_m, v.east_m
    r0 = math.radians(yaw0)
    target = yaw0 + 180.0
    t1, turned, across, along_max = now(), 0.0, 0.0, 0.0
    last_yaw = v.yaw_deg
    while turned < 179.0 and now() - t1 < TURN_TIMEOUT_S:
        link.poll()
        turned += (v.yaw_deg - last_yaw + 180.0) % 360.0 - 180.0
        last_yaw = v.yaw_deg
        dn, de = v.north_m - n0, v.east_m - e0
        across = -dn * math.sin(r0) + de * math.cos(r0)
        along_max = max(along_max, dn * math.cos(r0) + de * math.sin(r0))
        # Always ahead of the boat's heading by at most 90 deg, to the right.
        link.send_guidance("attitude", heading_change_deg=min(90.0, target - yaw0 - turned),
                           yaw_rate_deg_s=0.0, speed_m_s=speed_m_s)
        advance(1.0 / RATE_HZ)
    return {"speed_m_s": speed_m_s, "diameter_m": round(abs(across), 3),
            "radius_m": round(abs(across) / 2, 3), "advance_m": round(along_max, 3),
            "turn_s": round(now() - t1, 2), "turned_deg": round(turned, 1)}


def on_twin(speeds: list[float]) -> list[dict[str, Any]]:
    from paddypilot.sim.autopilot import SimAutopilot
    from paddypilot.sim.boat import Boat
    from paddypilot.sim.clock import SimClock
    from paddypilot.sim.ground_station import GroundStation
    from paddypilot.sim.loopback import free_udp_port

    out = []
    for speed in speeds:
        clock = SimClock()
        port, gcs = free_udp_port(), free_udp_port()
        sim = SimAutopilot([f"udpin:127.0.0.1:{port}", f"udpin:127.0.0.1:{gcs}"], clock,
                           Boat(seed=1))
        op = GroundStation(f"udpout:127.0.0.1:{gcs}", clock.now)
        link = MavLink(LinkConfig(connection=f"udpout:127.0.0.1:{port}"), clock)

        def advance(dt: float, sim=sim, clock=clock, op=op, link=link) -> None:
            for _ in range(round(dt / 0.01)):
                sim.step(0.01)
                clock.advance(0.01)
                op.poll()
                op.engage()
                link.poll()

        link.send_heartbeat()
        while not (link.vehicle.in_guidance_mode and link.vehicle.armed
                   and link.vehicle.yaw_deg is not None and link.vehicle.north_m is not None):
            link.send_heartbeat()
            link.request_streams()
            advance(0.1)
        out.append(_turn(link, advance, clock.now, speed))
        link.close()
        op.close()
        sim.close()
    return out


def on_sitl(speeds: list[float]) -> list[dict[str, Any]]:
    from paddypilot.sim.ground_station import GroundStation
    from paddypilot.sim.sitl import SitlProcess

    out = []
    with SitlProcess() as sitl:
        link = MavLink(LinkConfig(connection=sitl.connection))
        op = GroundStation(sitl.connection_for(1))

        def advance(dt: float) -> None:
            end = time.monotonic() + dt
            while time.monotonic() < end:
                op.poll()
                op.engage()
                link.poll()
                time.sleep(0.005)

        t0 = time.monotonic()
        while not (link.vehicle.in_guidance_mode and link.vehicle.armed
                   and link.vehicle.yaw_deg is not None and link.vehicle.north_m is not None):
            link.send_heartbeat()
            link.request_streams()
            advance(0.2)
            if time.monotonic() - t0 > 120:
                raise TimeoutError("SITL never became armed in GUIDED")
        for speed in speeds:
            out.append(_turn(link, advance, time.monotonic, speed))
        link.close()
        op.close()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="0.4,0.6,0.8")
    ap.add_argument("--sitl", action="store_true", help="also on ArduPilot SITL")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    speeds = [float(s) for s in args.speeds.split(",")]
    if args.sitl:
        from paddypilot.sim.sitl import reexec_in_private_network
        reexec_in_private_network()
    result = {"twin": on_twin(speeds)}
    if args.sitl:
        result["sitl"] = on_sitl(speeds)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for name, rows in result.items():
            for r in rows:
                print(f"{name:5} {r['speed_m_s']:.2f} m/s: radius {r['radius_m']:.2f} m "
                      f"(advance {r['advance_m']:.2f} m, {r['turn_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
