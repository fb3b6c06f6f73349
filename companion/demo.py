"""``paddypilot demo``: the whole loop on a laptop, and its summary.

Built-in (default): the simulated autopilot of ``sim/`` and the companion run in one
process on one simulated clock (``sim.clock.SimClock``), in lock step: each tick the
simulator reads its socket, moves the boat and sends its telemetry, the clock advances,
and the companion takes its turn. They talk real MAVLink over a loopback UDP socket, and
the synthetic camera draws every frame from the pose the autopilot *reports*, never from
the simulator's memory; only the summary's "true" cross-track error reads the true pose.
Because rates, timeouts and physics all run on the simulated clock, the results do not
depend on ``--speedup`` (which only caps how fast simulated time may run).

With ``--autopilot CONNECTION`` the same scenario runs against an external autopilot
(ArduPilot Rover SITL with ``--model motorboat``, or ``paddypilot sim`` in another
terminal) in real time: the field is laid along the vehicle's current heading at its
current position, and the cross-track figures come from its reported position.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from paddypilot.companion.clock import RealClock
from paddypilot.companion.link import ARDUPILOT_ROVER_GUIDED, LinkConfig, MavLink
from paddypilot.companion.run import Companion, RunConfig, header
from paddypilot.companion.synthetic import SyntheticCameraSource
from paddypilot.companion.telemetry_log import TelemetryLog
from paddypilot.guidance import GuidanceConfig
from paddypilot.sim.clock import SimClock
from paddypilot.sim.world import FieldPlacement
from paddypilot.vision import DetectorConfig

#: Errors before this much travel are the acquisition transient, not tracking (issue 6).
SETTLE_DISTANCE_M = 3.0


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run (every field a ``paddypilot demo`` option)."""

    level: str = "moderate"
    distance_m: float = 40.0
    speed_m_s: float = 0.8
    start_offset_m: float = 0.10
    start_heading_deg: float = 8.0
    seed: int = 1
    speedup: float | None = None  # None: as fast as the machine goes
    camera_fps: float = 10.0
    physics_hz: float = 100.0
    row_spacing_m: float = 0.30
    max_time_s: float | None = None

    def __post_init__(self) -> None:
        if self.distance_m < 2.0:
            raise ValueError("distance_m must be at least 2 m of rows")
        if not 0.1 <= self.speed_m_s <= 2.0:
            raise ValueError("speed_m_s must be in [0.1, 2.0]")
        if abs(self.start_offset_m) >= self.row_spacing_m / 2:
            raise ValueError("start_offset_m must start the boat inside the lane "
                             f"(|offset| < {self.row_spacing_m / 2} m)")
        if self.speedup is not None and self.speedup <= 0:
            raise ValueError("speedup must be > 0")

    @property
    def time_limit_s(self) -> float:
        return self.max_time_s or (self.distance_m / self.speed_m_s) * 2.0 + 20.0


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


@dataclass
class Track:
    """Samples of the true (or reported) track for the summary."""

    along: list[float]
    xte: list[float]
    speed: list[float]


def summarise(track: Track, comp: Companion, placement: FieldPlacement, sc: Scenario,
              wall_s: float, sim_s: float) -> dict[str, Any]:
    along, xte = np.asarray(track.along), np.asarray(track.xte)
    start = along[0] if len(along) else 0.0
    in_rows = (along >= 0) & (along <= placement.row_length_m)
    settled = in_rows & (along - start >= SETTLE_DISTANCE_M)
    half_lane = placement.row_spacing_m / 2
    lat = np.asarray(comp.counters.latency_ms)
    c = comp.counters
    frames = max(c.frames, 1)
    end_speed = track.speed[-1] if track.speed else 0.0
    max_along = float(along.max()) if len(along) else 0.0
    return {
        "scenario": asdict(sc),
        "rms_xte_m": float(np.sqrt(np.mean(xte[settled] ** 2))) if settled.any() else None,
        "max_xte_m": float(np.abs(xte[settled]).max()) if settled.any() else None,
        "max_xte_all_m": float(np.abs(xte[in_rows]).max()) if in_rows.any() else None,
        "in_lane_fraction": float(np.mean(np.abs(xte[in_rows]) < half_lane))
        if in_rows.any() else 0.0,
        "detection_rate": comp.frames_with_lane / frames,
        "latency_ms_p50": float(np.percentile(lat, 50)) if len(lat) else None,
        "latency_ms_p95": float(np.percentile(lat, 95)) if len(lat) else None,
        "command_rate_hz": (c.commands + c.stops) / max(comp.commanding_s, 1e-9),
        "frames": c.frames,
        "reached_end": max_along >= placement.row_length_m - 1.0,
        "stopped_at_end": abs(end_speed) < 0.05 and max_along < placement.row_length_m + 3.0
        and max_along >= placement.row_length_m - 1.0,
        "distance_m": max_along - float(start),
        "sim_time_s": sim_s,
        "wall_time_s": wall_s,
        "realtime_factor": sim_s / wall_s if wall_s > 0 else None,
    }


class _Pacer:
    """Keeps simulated time at most ``speedup`` x wall time."""

    def __init__(self, speedup: float | None, clock: SimClock) -> None:
        self.speedup, self.clock = speedup, clock
        self.wall0, self.sim0 = time.perf_counter(), clock.now()

    def wait(self) -> None:
        if self.speedup is None:
            return
        ahead = (self.clock.now() - self.sim0) / self.speedup - (time.perf_counter() - self.wall0)
        if ahead > 0:
            time.sleep(ahead)


def _companion(sc: Scenario, placement: FieldPlacement, mavlink: str, clock, out: Path,  # type: ignore[no-untyped-def]
               detector: DetectorConfig, status) -> Companion:
    run = RunConfig(source="synthetic:", mavlink=mavlink, allow_mode_change=True,
                    log_dir=str(out))
    link = MavLink(LinkConfig(connection=mavlink), clock)
    source = SyntheticCameraSource(placement, link.vehicle.latest, fps=sc.camera_fps, clock=clock,
                                   seed=sc.seed)
    guidance = GuidanceConfig(row_spacing_m=placement.row_spacing_m,
                              cruise_speed_m_s=sc.speed_m_s)
    out.mkdir(parents=True, exist_ok=True)
    log = TelemetryLog(out / "run.jsonl", header(run, source.camera, detector, guidance) |
                       {"scenario": asdict(sc), "field": asdict(placement)})
    return Companion(run, source, link, source.camera, detector, guidance, clock=clock, log=log,
                     status_stream=status)


def run_builtin(sc: Scenario, out: Path, detector: DetectorConfig | None = None,
                status=None) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    """The scenario against the built-in simulated autopilot (lock step, simulated time)."""
    from paddypilot.sim.autopilot import SimAutopilot
    from paddypilot.sim.boat import Boat, BoatState

    detector = detector or DetectorConfig()
    placement = FieldPlacement(row_spacing_m=sc.row_spacing_m, row_length_m=sc.distance_m,
                               level=sc.level, seed=sc.seed)
    clock = SimClock()
    x0 = 0.3
    n0, e0 = placement.to_ned(x0, sc.start_offset_m)
    state = BoatState(n0, e0, math.radians(placement.row_heading_deg + sc.start_heading_deg))
    port = free_udp_port()
    sim = SimAutopilot(f"udpin:127.0.0.1:{port}", clock, Boat(state=state, seed=sc.seed))
    comp = _companion(sc, placement, f"udpout:127.0.0.1:{port}", clock, out, detector, status)
    dt = 1.0 / sc.physics_hz
    track = Track([], [], [])
    pacer = _Pacer(sc.speedup, clock)
    wall0 = time.perf_counter()
    stopped_since: float | None = None
    try:
        while clock.now() < sc.time_limit_s:
            if comp.link_state.value != "commanding":
                # The operator holds the boat at the start of the lane until the companion
                # has control, so that the scenario starts where it says it does.
                sim.boat.s = replace(state)
            sim.step(dt)
            clock.advance(dt)
            comp.step(frame_timeout_s=0.0)
            s = sim.boat.s
            track.along.append(placement.along_m(s.north_m, s.east_m))
            track.xte.append(placement.lane_xte_m(s.north_m, s.east_m))
            track.speed.append(s.speed_m_s)
            # Done once the boat has run out of rows and come to rest.
            if track.along[-1] > placement.row_length_m - 2.0 and abs(s.speed_m_s) < 0.02 \
                    and comp.counters.stops > 0:
                stopped_since = stopped_since if stopped_since is not None else clock.now()
                if clock.now() - stopped_since > 1.0:
                    break
            else:
                stopped_since = None
            pacer.wait()
    finally:
        wall = time.perf_counter() - wall0
        comp.shutdown()
        sim.close()
    summary = summarise(track, comp, placement, sc, wall, clock.now())
    summary["autopilot"] = "built-in"
    _plot(track, placement, out / "demo.png")
    return summary


def run_external(sc: Scenario, connection: str, out: Path, detector: DetectorConfig | None = None,
                 status=None, wait_s: float = 30.0) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    """The scenario against an external autopilot, in real time; the field is laid along
    its current heading at its current position."""
    detector = detector or DetectorConfig()
    clock = RealClock()
    probe = MavLink(LinkConfig(connection=connection), clock)
    end = clock.now() + wait_s
    next_request = 0.0
    # Act as the operator first (GUIDED, arm), then lay the field where the vehicle is:
    # a boat waiting disarmed drifts, and the scenario must start where it says.
    while clock.now() < end:
        probe.poll()
        v = probe.vehicle
        if clock.now() >= next_request:
            probe.send_heartbeat()
            probe.request_streams()
            if v.last_heartbeat_s is not None and not v.in_guidance_mode:
                probe.set_mode(ARDUPILOT_ROVER_GUIDED)
            elif v.last_heartbeat_s is not None and not v.armed:
                probe.arm(True)
            next_request = clock.now() + 0.5
        if v.pose() is not None and v.in_guidance_mode and v.armed:
            break
        time.sleep(0.02)
    pose = probe.vehicle.pose()
    ready = probe.vehicle.in_guidance_mode and probe.vehicle.armed
    probe.close()
    if pose is None or not ready:
        raise TimeoutError(f"{connection}: no armed GUIDED vehicle with attitude and local "
                           f"position within {wait_s:.0f} s")
    n, e, yaw = pose
    heading = yaw - sc.start_heading_deg
    base = FieldPlacement(row_heading_deg=heading, row_spacing_m=sc.row_spacing_m,
                          row_length_m=sc.distance_m, level=sc.level, seed=sc.seed)
    # Place the origin so that the vehicle sits start_offset off the lane centre, 0.3 m in.
    on, oe = base.to_ned(-0.3, -sc.start_offset_m)
    placement = replace(base, origin_north_m=n + on - base.origin_north_m,
                        origin_east_m=e + oe - base.origin_east_m)
    comp = _companion(sc, placement, connection, clock, out, detector, status)
    track = Track([], [], [])
    wall0 = time.perf_counter()
    stopped_since = None
    try:
        while clock.now() - wall0 < sc.time_limit_s:
            comp.step(frame_timeout_s=0.005)
            p = comp.link.vehicle.pose()
            if p is None:
                continue
            track.along.append(placement.along_m(p[0], p[1]))
            track.xte.append(placement.lane_xte_m(p[0], p[1]))
            speed = comp.link.vehicle.groundspeed_m_s or 0.0
            track.speed.append(speed)
            if track.along[-1] > placement.row_length_m - 2.0 and speed < 0.05 and \
                    comp.counters.stops > 0:
                stopped_since = stopped_since or clock.now()
                if clock.now() - stopped_since > 1.0:
                    break
            else:
                stopped_since = None
    finally:
        wall = time.perf_counter() - wall0
        comp.shutdown()
    summary = summarise(track, comp, placement, sc, wall, wall)
    summary["autopilot"] = connection
    _plot(track, placement, out / "demo.png")
    return summary


def _plot(track: Track, placement: FieldPlacement, path: Path) -> None:
    """Cross-track error along the rows, if matplotlib (the ``plot`` extra) is there."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(9, 3.5))
    along = np.asarray(track.along)
    ax.plot(along, np.asarray(track.xte) * 100, lw=1.2, label="true cross-track error")
    half = placement.row_spacing_m / 2 * 100
    ax.axhspan(-half, half, color="0.92", zorder=0, label="lane (between the rows)")
    ax.axvline(placement.row_length_m, color="k", ls="--", lw=0.8, label="end of the rows")
    ax.axvline(along[0] + SETTLE_DISTANCE_M if len(along) else 0, color="0.5", ls=":", lw=0.8)
    ax.set_xlabel("distance along the rows (m)")
    ax.set_ylabel("cross-track error (cm)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_summary(s: dict[str, Any]) -> str:
    def cm(v: float | None) -> str:
        return "-" if v is None else f"{v * 100:.1f} cm"

    def ms(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f} ms"

    sc = s["scenario"]
    return "\n".join([
        f"closed loop, {sc['level']} interference, {sc['distance_m']:.0f} m of rows at "
        f"{sc['speed_m_s']} m/s, start {sc['start_offset_m'] * 100:.0f} cm / "
        f"{sc['start_heading_deg']:.0f} deg off ({s['autopilot']} autopilot)",
        f"  true cross-track error after {SETTLE_DISTANCE_M:.0f} m: RMS {cm(s['rms_xte_m'])}, "
        f"max {cm(s['max_xte_m'])} (max over the whole run {cm(s['max_xte_all_m'])})",
        f"  in lane {100 * s['in_lane_fraction']:.1f} % of the time, detection rate "
        f"{100 * s['detection_rate']:.1f} % of {s['frames']} frames",
        f"  latency capture->MAVLink p50 {ms(s['latency_ms_p50'])}, p95 "
        f"{ms(s['latency_ms_p95'])}; command rate {s['command_rate_hz']:.1f} Hz",
        f"  reached the end of the rows: {s['reached_end']}, stopped there: "
        f"{s['stopped_at_end']}; travelled {s['distance_m']:.1f} m",
        f"  {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.1f} s "
        f"({s['realtime_factor']:.1f}x real time)" if s.get("realtime_factor") else "",
    ])
