"""``paddypilot demo``: the whole loop on a laptop, and its summary.

Built-in (default): the simulated autopilot of ``sim/`` and the companion run in one
process on one simulated clock (``sim.clock.SimClock``), in lock step: each tick the
simulator reads its sockets, moves the boat and sends its telemetry, the clock advances,
and the companion takes its turn. They talk real MAVLink over loopback UDP sockets. The
synthetic camera draws every frame from the boat's true pose (roll and pitch included),
which the twin, like ArduPilot SITL, tells a ground-station link in SIMSTATE; the
position the autopilot *reports* to the companion is its EKF's, off the truth by a few
centimetres, slowly wandering, as SITL's is (``sim.boat.SensorParams``). The summary's
cross-track figures are the truth's. Because rates, timeouts and physics all run on
the simulated clock, the results do not depend on ``--speedup`` (which only caps how
fast simulated time may run). The twin has the wind and waves of ArduPilot's
``motorboat.parm`` (``--calm`` for none) and ``--current``.

With ``--autopilot CONNECTION`` the same scenario runs against an external autopilot in
real time (ArduPilot Rover SITL ``--model motorboat``, or ``paddypilot sim``); with
``--autopilot sitl`` the demo starts ArduPilot SITL itself (``../shared/sitl`` or
``$PADDYPILOT_SITL``) inside a private network namespace and stops it afterwards. A
simulated operator on a ground-station link of its own (SITL's SERIAL1) arms the boat
and engages GUIDED once the EKF allows it; until then the boat drifts with the wind and
current. The field is laid where the boat is when the companion takes control: the
boat sits ``start_offset`` right of the lane centre, turned ``start_heading`` to the
right of the rows; its cross-track figures come from the true position where the
simulator tells it (SITL's SIMSTATE), else from the reported one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from paddypilot.companion.build import build_companion
from paddypilot.companion.clock import RealClock
from paddypilot.companion.link import LinkConfig, MavLink
from paddypilot.companion.run import Companion, LinkState, RunConfig
from paddypilot.guidance import CoverageConfig, GuidanceConfig
from paddypilot.guidance.coverage import lane_offsets_m
from paddypilot.guidance.track_figures import percentile, track_figures
from paddypilot.sim.boat import Disturbances
from paddypilot.sim.camera_source import SyntheticCameraSource
from paddypilot.sim.clock import SimClock
from paddypilot.sim.loopback import free_udp_port
from paddypilot.sim.world import FieldPlacement
from paddypilot.vision import DetectorConfig

#: Errors before this much travel are the acquisition transient, not tracking (issue 6).
SETTLE_DISTANCE_M = 3.0
#: Where a scenario's current comes from, degrees to the right of the first lane's rows.
CURRENT_SIDES_DEG = {"right": 90.0, "left": -90.0, "ahead": 0.0, "behind": 180.0}
#: Where the boat starts along the lane, m past the start of the rows.
START_ALONG_M = 0.3
#: Simulated time allowed for each headland turn of a field pass, s.
TURN_ALLOWANCE_S = 90.0
#: Rows of a one-lane field (more are added for a field pass).
FIELD_ROWS = 13


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run (every field a ``paddypilot demo`` option).

    ``current_m_s`` flows across the rows, from the ``current_from`` side of the boat's
    direction of travel in the first lane (``ahead`` / ``behind``: along the rows);
    ``calm`` takes away the wind and the waves."""

    level: str = "moderate"
    distance_m: float = 40.0
    speed_m_s: float = 0.8
    start_offset_m: float | None = None  # None: a third of the row spacing
    start_heading_deg: float = 8.0
    seed: int = 1
    speedup: float | None = None  # None: as fast as the machine goes
    camera_fps: float = 10.0
    physics_hz: float = 100.0
    row_spacing_m: float = 0.30
    max_time_s: float | None = None
    #: On the simulated clock: from a frame's exposure to the companion having it (the
    #: camera pipeline and the rendering; ~40 ms measured against SITL in real time).
    camera_latency_s: float = 0.04
    current_m_s: float = 0.0
    current_from: Literal["left", "right", "ahead", "behind"] = "right"
    calm: bool = False
    #: A field pass (``guidance.coverage``): lanes, the step between them, the side of
    #: the first turn and the headland the field has for it.
    lanes: int = 1
    lane_step: int = 1
    first_turn: Literal["left", "right"] = "right"
    headland_m: float = 5.0

    def __post_init__(self) -> None:
        if self.distance_m < 2.0:
            raise ValueError("distance_m must be at least 2 m of rows")
        if not 0.1 <= self.speed_m_s <= 2.0:
            raise ValueError("speed_m_s must be in [0.1, 2.0]")
        if not 0.1 <= self.row_spacing_m <= 1.5:
            raise ValueError("row_spacing_m must be in [0.1, 1.5] m")
        if self.start_offset_m is None:  # (frozen: set once, here)
            object.__setattr__(self, "start_offset_m", self.row_spacing_m / 3)
        if abs(self.start_offset_m) >= self.row_spacing_m / 2:
            raise ValueError("start_offset_m must start the boat inside the lane "
                             f"(|offset| < {self.row_spacing_m / 2} m)")
        if self.speedup is not None and self.speedup <= 0:
            raise ValueError("speedup must be > 0")
        if not 0.0 <= self.current_m_s < self.speed_m_s:
            raise ValueError("current_m_s must be in [0, speed_m_s): a boat cannot hold a "
                             "lane across a current faster than itself")
        if self.current_from not in CURRENT_SIDES_DEG:
            raise ValueError(f"current_from must be one of {', '.join(CURRENT_SIDES_DEG)}")
        self.coverage().check_fits(self.row_spacing_m)

    def coverage(self, base: CoverageConfig | None = None) -> CoverageConfig:
        """The companion's [coverage] for this scenario (``base``: the rest of it)."""
        return replace(base or CoverageConfig(), lanes=self.lanes, lane_step=self.lane_step,
                       first_turn=self.first_turn, headland_m=self.headland_m)

    @property
    def time_limit_s(self) -> float:
        lane_s = (self.distance_m / self.speed_m_s) * 2.0 + 20.0
        return self.max_time_s or lane_s * self.lanes + TURN_ALLOWANCE_S * (self.lanes - 1)

    def current_from_deg(self, row_heading_deg: float) -> float:
        """Compass direction the current comes from, for rows running this way."""
        return (row_heading_deg + CURRENT_SIDES_DEG[self.current_from]) % 360.0

    def disturbances(self, row_heading_deg: float) -> Disturbances:
        """The twin's water and weather: motorboat.parm's wind and waves, the current."""
        base = Disturbances.calm() if self.calm else Disturbances()
        return replace(base, current_m_s=self.current_m_s,
                       current_from_deg=self.current_from_deg(row_heading_deg))

    def sitl_params(self, row_heading_deg: float) -> dict[str, float]:
        """The same on ArduPilot SITL (its SIM_TIDE_DIR is where the water comes from)."""
        p = {"SIM_TIDE_SPEED": self.current_m_s,
             "SIM_TIDE_DIR": self.current_from_deg(row_heading_deg)}
        if self.calm:
            p |= {"SIM_WIND_SPD": 0.0, "SIM_WAVE_ENABLE": 0.0}
        return p


@dataclass
class Track:
    """Samples of the true (or reported) track for the summary, from guidance start:
    position along the rows and across the lane, and the speed along the rows (a boat
    stopped in a current still drifts across them).

    Where the simulator tells the true position (SITL's SIMSTATE), the track is the
    true one and ``estimate_error`` the autopilot's horizontal position error, m: the
    camera sees from the truth, the EKF drifts from it, and a figure from the EKF would
    count that drift as steering error. Elsewhere the reported position is the track
    and ``estimate_error`` is NaN."""

    along: list[float] = field(default_factory=list)
    xte: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    guiding: list[bool] = field(default_factory=list)
    lane: list[int] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    estimate_error: list[float] = field(default_factory=list)

    def add(self, t: float, placement: FieldPlacement, north_m: float, east_m: float,
            vn_m_s: float, ve_m_s: float, guiding: bool, lane: int = 0,
            phase: str = "following", truth_ne_m: tuple[float, float] | None = None
            ) -> None:
        self.t.append(t)
        self.guiding.append(guiding)
        self.lane.append(lane)
        self.phase.append(phase)
        if truth_ne_m is None:
            self.estimate_error.append(math.nan)
        else:
            self.estimate_error.append(math.hypot(north_m - truth_ne_m[0],
                                                  east_m - truth_ne_m[1]))
            north_m, east_m = truth_ne_m
        self.along.append(placement.along_m(north_m, east_m))
        self.xte.append(placement.lane_xte_m(north_m, east_m))
        h = math.radians(placement.row_heading_deg)
        self.speed.append(vn_m_s * math.cos(h) + ve_m_s * math.sin(h))

    def at_rest_past_end(self, placement: FieldPlacement, since: list[float],
                         halted: bool = False) -> bool:
        """Done: in the last 2 m of rows or past them (or wherever guidance halted the
        boat for good), stopped along them for a second."""
        if not self.t or (self.along[-1] < placement.row_length_m - 2.0 and not halted) or \
                abs(self.speed[-1]) >= 0.05:
            since.clear()
            return False
        if not since:
            since.append(self.t[-1])
        return self.t[-1] - since[0] > 1.0


def summarise(track: Track, comp: Companion, placement: FieldPlacement, sc: Scenario,
              wall_s: float, sim_s: float) -> dict[str, Any]:
    """The run's figures, from the rows' acquisition until guidance first stops the
    boat (at the end of the rows, or where it lost them: then the boat has not reached
    the end); RMS and max after ``SETTLE_DISTANCE_M`` of that.

    Lane keeping is judged against the lane the boat followed (where it was once
    settled): a boat that drifted over a row before it had steerage keeps the lane it
    is in then (see ``Guidance.lock_lane``). ``lane_at_acquisition`` and
    ``lane_followed`` say how many lanes from the one it started in; a boat carried over
    a row and back during the acquisition shows in ``in_lane_fraction``."""
    along, xte, t = np.asarray(track.along), np.asarray(track.xte), np.asarray(track.t)
    guiding = np.asarray(track.guiding, bool)
    spacing = placement.row_spacing_m
    acquired = comp.acquired_at_s
    after = t >= acquired if acquired is not None else np.zeros(len(t), bool)
    stopped = np.flatnonzero(after & ~guiding)
    until = t[stopped[0]] if len(stopped) else math.inf
    # (a field pass: the first lane only; pass_figures has the others)
    first_lane = (np.asarray(track.lane) == comp.field_pass.config.start_lane) & \
        (np.asarray(track.phase) == "following")
    window = after & (t < until) & (along >= 0) & (along <= placement.row_length_m) & \
        first_lane
    start = along[window][0] if window.any() else 0.0
    settled = window & (along - start >= SETTLE_DISTANCE_M)
    lane_acquired = round(float(xte[after][0]) / spacing) if after.any() else 0
    lane = round(float(np.median(xte[settled])) / spacing) if settled.any() \
        else lane_acquired
    xte = xte - lane * spacing
    half_lane = placement.row_spacing_m / 2
    lat = np.asarray(comp.counters.latency_ms)
    c = comp.counters
    frames = max(c.frames, 1)
    speed = np.asarray(track.speed)
    # Where the boat first came to rest once guidance had stopped it (a stopped boat in a
    # current drifts on slowly: that is not how far it ran).
    rest = np.flatnonzero((t >= until) & (np.abs(speed) < 0.05)) if len(stopped) else []
    rest_along = float(along[rest[0]]) if len(rest) else None
    guided_until = float(along[stopped[0]]) if len(stopped) else \
        (float(along[-1]) if len(along) else 0.0)
    reached = guided_until >= placement.row_length_m - 1.0
    after, whole = track_figures(xte[settled]), track_figures(xte[window], 2 * half_lane)
    return {
        "scenario": asdict(sc),
        "rms_xte_m": after.rms_m,
        "max_xte_m": after.max_m,
        "max_xte_all_m": whole.max_m,
        "in_lane_fraction": whole.in_lane_fraction or 0.0,
        "acquisition_s": None if acquired is None or comp.commanding_since_s is None
        else acquired - comp.commanding_since_s,
        "lane_at_acquisition": lane_acquired,
        "lane_followed": lane,
        "detection_rate": comp.frames_with_lane / frames,
        "latency_ms_p50": percentile(lat, 50),
        "latency_ms_p95": percentile(lat, 95),
        "command_rate_hz": (c.commands + c.stops) / max(comp.commanding_s, 1e-9),
        "frames": c.frames,
        "guided_until_m": guided_until,
        "reached_end": reached,
        "stopped_at_end": reached and rest_along is not None
        and rest_along <= placement.row_length_m + 0.5,
        "stopped_past_end_m": rest_along - placement.row_length_m
        if reached and rest_along is not None else None,
        "distance_m": guided_until - float(start),
        "lane_shifts": comp.guidance.lane_shifts,
        **_estimate_figures(track),
        "sim_time_s": sim_s,
        "wall_time_s": wall_s,
        "realtime_factor": sim_s / wall_s if wall_s > 0 else None,
    } | pass_figures(track, comp, placement, sc, lane)


def _estimate_figures(track: Track) -> dict[str, Any]:
    """What the track was measured from, and how far the autopilot's position estimate
    was from the truth (p95 and max, m) where the simulator told it."""
    err = np.asarray(track.estimate_error, float)
    err = err[np.isfinite(err)]
    if not err.size:
        return {"track_source": "reported position", "estimate_error_m": None}
    return {"track_source": "simulator truth",
            "estimate_error_m": {"p95": float(np.percentile(err, 95)),
                                 "max": float(err.max())}}


def pass_figures(track: Track, comp: Companion, placement: FieldPlacement, sc: Scenario,
                 first_lane_followed: int) -> dict[str, Any]:
    """A field pass's figures: per lane (while following it, after
    ``SETTLE_DISTANCE_M`` of it) against the lane planned from the first lane followed
    (which is judged as a single lane is), the turns, and, for more than one lane, the
    overall cross-track figures over the time inside lanes only, and where the boat
    stopped against the end of the last lane (whichever way it ran)."""
    fp = comp.field_pass
    spacing = placement.row_spacing_m
    offsets = lane_offsets_m(sc.lanes, sc.lane_step, spacing, sc.first_turn)
    along, xte, t = np.asarray(track.along), np.asarray(track.xte), np.asarray(track.t)
    lanes_seen, phase = np.asarray(track.lane, int), np.asarray(track.phase)
    acquired = comp.acquired_at_s if comp.acquired_at_s is not None else math.inf
    in_rows = (along >= 0) & (along <= placement.row_length_m)
    per_lane, wrong, settled_all, window_all = [], 0, [], []
    for i in range(fp.config.start_lane, sc.lanes):
        window = (lanes_seen == i) & (phase == "following") & in_rows & (t >= acquired)
        if not window.any():
            continue
        # The pass plans its lanes from the one it followed first; a boat at lane i's
        # centre (offsets[i] to the right) has xte = -offsets[i] (``lane_xte_m``).
        e = xte[window] + offsets[i] - first_lane_followed * spacing
        # Where the boat was against the lane planned when vision took over from the turn.
        handed = np.flatnonzero((lanes_seen == i) & (phase == "following"))
        entry = float(xte[handed[0]] + offsets[i] - first_lane_followed * spacing) \
            if i > fp.config.start_lane and len(handed) else None
        travelled = np.abs(along[window] - along[window][0])
        settled = e[travelled >= SETTLE_DISTANCE_M]
        if i > 0 and settled.size and round(float(np.median(settled)) / spacing) != 0:
            wrong += 1  # settled in a neighbour of the lane planned
        settled_all.append(settled)
        window_all.append(e)
        per_lane.append({
            "lane": i + 1,
            # How much of the lane's rows it followed (a lane cut short shows here).
            "followed_m": float(np.ptp(along[window])),
            "rms_xte_m": track_figures(settled).rms_m,
            "max_xte_m": track_figures(settled).max_m,
            "in_lane_fraction": track_figures(e, spacing).in_lane_fraction,
            "entry_xte_m": entry})
    t0 = comp.commanding_since_s or 0.0  # times from when the companion took control
    turns = [asdict(tr) | {"started_s": round(tr.started_s - t0, 2),
                           "ended_s": None if tr.ended_s is None else round(tr.ended_s - t0, 2)}
             for tr in fp.turns]
    figures: dict[str, Any] = {
        "lanes_planned": sc.lanes - fp.config.start_lane,
        "lanes_completed": fp.lanes_completed,
        "wrong_lane_entries": wrong,
        "turns": sum(tr["outcome"] == "entered" for tr in turns),
        "turn_time_s": [round(tr["ended_s"] - tr["started_s"], 2) for tr in turns
                        if tr["ended_s"] is not None],
        "turn_log": turns,
        "pass_phase": fp.phase.value,
        "pass_reason": fp.reason,
        "lanes": per_lane,
    }
    if sc.lanes > 1:
        settled = np.concatenate(settled_all) if settled_all else np.zeros(0)
        inside = np.concatenate(window_all) if window_all else np.zeros(0)
        figures |= {
            "rms_xte_m": track_figures(settled).rms_m,
            "max_xte_m": track_figures(settled).max_m,
            "in_lane_fraction": track_figures(inside, spacing).in_lane_fraction
            if inside.size else 0.0}
        figures |= _last_lane_end(track, placement, sc, fp.lane)
    return figures


def _last_lane_end(track: Track, placement: FieldPlacement, sc: Scenario, last: int
                   ) -> dict[str, Any]:
    """Whether the boat reached the end of the last lane it followed and stopped there
    (the lanes alternate direction: an odd lane ends where the first began)."""
    along, speed = np.asarray(track.along), np.asarray(track.speed)
    backwards = last % 2 == 1
    past = -along if backwards else along - placement.row_length_m  # m past that end
    in_last = np.asarray(track.lane) == last
    if not in_last.any():
        return {"reached_end": False, "stopped_at_end": False, "stopped_past_end_m": None}
    reached = bool((past[in_last] >= -1.0).any())
    guiding = np.asarray(track.guiding, bool)
    stopped = np.flatnonzero(in_last & ~guiding)
    rest = [i for i in stopped if abs(speed[i]) < 0.05]
    past_end = float(past[rest[0]]) if reached and rest else None
    return {"reached_end": reached,
            "stopped_at_end": past_end is not None and past_end <= 0.5,
            "stopped_past_end_m": past_end}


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
               detector: DetectorConfig, status,
               guidance: GuidanceConfig | None = None, simulated: bool = False,
               coverage: CoverageConfig | None = None) -> Companion:
    """The companion of a scenario, as ``paddypilot run`` builds it; ``guidance``: its
    settings (the scenario's row spacing and speed go on top); ``simulated``: on the
    simulated clock, where the camera's latency must be put in (in real time it is
    the real one)."""
    run = RunConfig(source="synthetic:", link=LinkConfig(connection=mavlink), log_dir=str(out))
    link = MavLink(run.link, clock)
    source = SyntheticCameraSource(placement, link.vehicle.latest, fps=sc.camera_fps,
                                   clock=clock, seed=sc.seed,
                                   latency_s=sc.camera_latency_s if simulated else 0.0)
    guidance = replace(guidance or GuidanceConfig(), row_spacing_m=placement.row_spacing_m,
                       cruise_speed_m_s=sc.speed_m_s)
    return build_companion(run, source, link, source.camera, detector, guidance,
                           sc.coverage(coverage), log_path=out / "run.jsonl",
                           header_extra={"scenario": asdict(sc), "field": asdict(placement)},
                           clock=clock, status_stream=status)


def field_at(sc: Scenario, north_m: float, east_m: float, yaw_deg: float) -> FieldPlacement:
    """The scenario's field laid so that a boat at this pose starts it as planned:
    ``start_offset`` right of the lane centre, ``START_ALONG_M`` in, turned
    ``start_heading`` to the right of the rows."""
    # A field pass needs lanes x step more rows to one side (the field is kept
    # symmetric about the first lane, for either first turn).
    base = FieldPlacement(row_heading_deg=(yaw_deg - sc.start_heading_deg) % 360.0,
                          row_spacing_m=sc.row_spacing_m, row_length_m=sc.distance_m,
                          level=sc.level, seed=sc.seed,
                          n_rows=FIELD_ROWS + 2 * (sc.lanes - 1) * sc.lane_step,
                          headland_m=max(3.0, sc.headland_m + 2.0))
    on, oe = base.to_ned(-START_ALONG_M, -sc.start_offset_m)
    return replace(base, origin_north_m=north_m + on - base.origin_north_m,
                   origin_east_m=east_m + oe - base.origin_east_m)


class BuiltinWorld:
    """The built-in twin, its simulated operator (a ground station on a link of its own)
    and the companion, in lock step on one simulated clock: what ``run_builtin`` and the
    soak both drive. :meth:`tick` is one physics step of every part; ``silent`` stops
    the autopilot's I/O for that step (a hung autopilot process), and the camera is
    stalled with ``camera.stall``."""

    def __init__(self, sc: Scenario, out: Path, detector: DetectorConfig | None = None,
                 status: Any = None, guidance: GuidanceConfig | None = None,
                 coverage: CoverageConfig | None = None) -> None:
        from paddypilot.sim.autopilot import SimAutopilot
        from paddypilot.sim.boat import Boat, BoatState
        from paddypilot.sim.ground_station import GroundStation

        self.sc = sc
        self.placement = field_at(sc, 0.0, 0.0, sc.start_heading_deg)
        self.clock = SimClock()
        n0, e0 = self.placement.to_ned(START_ALONG_M, sc.start_offset_m)
        self.start = BoatState(n0, e0, math.radians(self.placement.row_heading_deg
                                                    + sc.start_heading_deg))
        port, gcs_port = free_udp_port(), free_udp_port()
        self.sim = SimAutopilot([f"udpin:127.0.0.1:{port}", f"udpin:127.0.0.1:{gcs_port}"],
                                self.clock, Boat(state=replace(self.start), seed=sc.seed,
                                                 disturbances=sc.disturbances(
                                                     self.placement.row_heading_deg)))
        self.operator = GroundStation(f"udpout:127.0.0.1:{gcs_port}", self.clock.now)
        self.engage = True  # the operator keeps the boat armed in GUIDED
        self.comp = _companion(sc, self.placement, f"udpout:127.0.0.1:{port}", self.clock,
                               out, detector or DetectorConfig(), status, guidance=guidance,
                               simulated=True, coverage=coverage)
        self.camera = self.comp.source
        self.dt = 1.0 / sc.physics_hz

    def hold_at_start(self) -> None:
        """The operator holds the boat at the start of the lane."""
        self.sim.boat.s = replace(self.start)

    def tick(self, silent: bool = False) -> None:
        if silent:
            self.sim.boat.step(self.dt, 0.0, 0.0)
        else:
            self.sim.step(self.dt)
        self.clock.advance(self.dt)
        self.operator.poll()
        if self.engage:
            self.operator.engage()
        self.comp.step(frame_timeout_s=0.0)

    def close(self) -> None:
        self.comp.shutdown()
        self.operator.close()
        self.sim.close()


def _see_from_truth(camera: SyntheticCameraSource, gs: Any) -> None:
    """Once the simulator tells where the boat really is (SIMSTATE: SITL and the twin
    alike), the camera sees from there, whatever the EKF reports."""
    # (==, not is: each attribute access makes a new bound method.)
    if camera.pose_provider != gs.truth_pose and gs.truth_pose() is not None:
        camera.pose_provider = gs.truth_pose


def run_builtin(sc: Scenario, out: Path, detector: DetectorConfig | None = None,
                status=None, guidance: GuidanceConfig | None = None,  # type: ignore[no-untyped-def]
                coverage: CoverageConfig | None = None) -> dict[str, Any]:
    """The scenario against the built-in simulated autopilot (lock step, simulated time)."""
    world = BuiltinWorld(sc, out, detector, status, guidance, coverage)
    comp, clock, placement = world.comp, world.clock, world.placement
    track = Track()
    pacer = _Pacer(sc.speedup, clock)
    wall0 = time.perf_counter()
    done: list[float] = []
    try:
        while clock.now() < sc.time_limit_s:
            if comp.link_state is not LinkState.COMMANDING:
                # The operator holds the boat at the start of the lane until the companion
                # has control, so that the scenario starts where it says it does.
                world.hold_at_start()
            world.tick()
            _see_from_truth(world.camera, world.operator)
            if comp.commanding_since_s is not None:
                boat = world.sim.boat
                north, east = boat.reported_ne
                vn, ve = boat.velocity_ne
                track.add(clock.now(), placement, north, east, float(vn), float(ve),
                          comp.guiding, comp.field_pass.lane, comp.field_pass.phase.value,
                          (boat.s.north_m, boat.s.east_m))
                if track.at_rest_past_end(placement, done, comp.halted) and \
                        comp.counters.stops > 0:
                    break
            pacer.wait()
    finally:
        wall = time.perf_counter() - wall0
        world.close()
    summary = summarise(track, comp, placement, sc, wall, clock.now())
    summary["autopilot"] = "built-in"
    _plot(track, placement, out / "demo.png")
    return summary


@dataclass
class RunControl:
    """What a fault hook of :func:`run_external` sees at each turn, and may change:
    ``t_s`` since the companion took control, the companion, the operator's ground
    station, whether the operator keeps the vehicle armed in GUIDED (``engage``), and
    whether the run is over (``stop``)."""

    t_s: float
    comp: Companion
    operator: Any
    track: Track
    engage: bool = True
    stop: bool = False


def run_external(sc: Scenario, connection: str, out: Path, detector: DetectorConfig | None = None,
                 status=None, wait_s: float = 120.0, operator: str | None = None,  # type: ignore[no-untyped-def]
                 on_field: Callable[[FieldPlacement], None] | None = None,
                 guidance: GuidanceConfig | None = None,
                 hook: Callable[[RunControl], None] | None = None,
                 coverage: CoverageConfig | None = None) -> dict[str, Any]:
    """The scenario against an external autopilot, in real time.

    ``operator``: a second link of the autopilot (SITL's SERIAL1) on which a simulated
    operator arms and engages GUIDED, as a person at a ground station would; without it
    somebody else must (a person at a ground station, or ``paddypilot sim --engage``):
    the companion never does. The field is laid
    where the vehicle is when the companion takes control (:func:`field_at`), and the
    synthetic camera draws from the simulator's true pose where it reports one (SITL's
    SIMSTATE), else from the reported pose;
    ``on_field`` is told, e.g. to set a simulator's current across it; ``hook`` is
    called at every turn once the field is laid (to inject faults)."""
    from paddypilot.sim.ground_station import GroundStation

    detector = detector or DetectorConfig()
    clock = RealClock()
    planned = field_at(sc, 0.0, 0.0, sc.start_heading_deg)
    comp = _companion(sc, planned, connection, clock, out, detector, status,
                      guidance=guidance, coverage=coverage)
    source = comp.source
    assert isinstance(source, SyntheticCameraSource)
    source.placement = None  # nothing to see until the field is laid
    gs = GroundStation(operator, clock.now) if operator else None
    placement: FieldPlacement | None = None
    track = Track()
    control = RunControl(0.0, comp, gs, track)
    wall0 = time.perf_counter()
    done: list[float] = []
    try:
        while clock.now() - wall0 < wait_s + sc.time_limit_s:
            comp.step(frame_timeout_s=0.005)
            if gs is not None:
                gs.poll()
                if control.engage:
                    gs.engage()
            pose = comp.link.vehicle.latest()
            if placement is None:
                if comp.link_state is LinkState.COMMANDING and pose is not None:
                    placement = field_at(sc, pose.north_m, pose.east_m, pose.yaw_deg)
                    source.placement = placement
                    comp.log_field(asdict(placement))
                    if on_field is not None:
                        on_field(placement)
                    if gs is not None and sc.current_m_s > 0:
                        gs.set_param("SIM_TIDE_DIR", sc.current_from_deg(
                            placement.row_heading_deg))
                elif clock.now() - wall0 > wait_s:
                    raise TimeoutError(f"{connection}: no armed GUIDED vehicle with attitude "
                                       f"and local position within {wait_s:.0f} s")
                continue
            if hook is not None and comp.commanding_since_s is not None:
                control.t_s = clock.now() - comp.commanding_since_s
                hook(control)
                if control.stop:
                    break
            if gs is not None:
                _see_from_truth(source, gs)
            if pose is None:
                continue
            truth = gs.truth_pose() if gs is not None else None
            track.add(clock.now(), placement, pose.north_m, pose.east_m, pose.vn_m_s,
                      pose.ve_m_s, comp.guiding, comp.field_pass.lane,
                      comp.field_pass.phase.value,
                      None if truth is None else (truth.north_m, truth.east_m))
            if track.at_rest_past_end(placement, done, comp.halted) and \
                    comp.counters.stops > 0:
                break
            if comp.commanding_since_s is not None and \
                    clock.now() - comp.commanding_since_s > sc.time_limit_s:
                break
    finally:
        wall = time.perf_counter() - wall0
        comp.shutdown()
        telemetry = None
        if gs is not None:
            telemetry = _telemetry_seen(gs)
            gs.close()
    if placement is None:
        raise TimeoutError(f"{connection}: guidance never started")
    summary = summarise(track, comp, placement, sc, wall, wall)
    summary["autopilot"] = connection
    if telemetry is not None:
        summary["ground_station"] = telemetry
    _plot(track, placement, out / "demo.png")
    return summary


def _telemetry_seen(gs) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    """What the ground station received of the companion through the autopilot."""
    v = gs.vehicle
    return {"companion_heartbeat": any(t == 18 for t in v.heartbeats_from.values()),
            "named_values": sorted(v.named_values),
            "statustexts": [t for t in v.statustexts if t.startswith("PADDYPILOT")][:50]}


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


def _pass_lines(s: dict[str, Any], cm: Callable[[float | None], str]) -> list[str]:
    """A field pass's lines of the summary: lanes, turns, a row per lane."""
    if s.get("lanes_planned", 1) < 2:
        return []
    turns = ", ".join(f"{t:.0f} s" for t in s["turn_time_s"]) or "none"
    lines = [f"  field pass: {s['lanes_completed']} of {s['lanes_planned']} lanes, "
             f"{s['wrong_lane_entries']} wrong-lane entries, {s['turns']} turns ({turns})"
             + (f"; {s['pass_phase']}: {s['pass_reason']}" if s.get("pass_reason") else ""),
             "    lane   followed  RMS       max       in lane"]
    lines += [f"    {lane['lane']:<6} {lane['followed_m']:<5.1f} m   {cm(lane['rms_xte_m']):<9} "
              f"{cm(lane['max_xte_m']):<9} {100 * lane['in_lane_fraction']:.1f} %"
              for lane in s["lanes"]]
    return lines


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
        f"  track from the {s.get('track_source', 'reported position')}" + (
            "" if not s.get("estimate_error_m") else
            f"; the autopilot's position estimate was off it by p95 "
            f"{cm(s['estimate_error_m']['p95'])}, max {cm(s['estimate_error_m']['max'])}"),
        f"  in lane {100 * s['in_lane_fraction']:.1f} % of the time, detection rate "
        f"{100 * s['detection_rate']:.1f} % of {s['frames']} frames",
        f"  latency capture->MAVLink p50 {ms(s['latency_ms_p50'])}, p95 "
        f"{ms(s['latency_ms_p95'])}; command rate {s['command_rate_hz']:.1f} Hz",
        *_pass_lines(s, cm),
        f"  reached the end of the rows: {s['reached_end']}, stopped there: "
        f"{s['stopped_at_end']}" + ("" if s.get("lanes_planned", 1) > 1 else
                                   f"; travelled {s['distance_m']:.1f} m"),
        f"  {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.1f} s "
        f"({s['realtime_factor']:.1f}x real time)" if s.get("realtime_factor") else "",
    ])
