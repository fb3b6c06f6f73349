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

With ``--mavlink CONNECTION`` the same scenario runs against an external autopilot in
real time (ArduPilot Rover SITL ``--model motorboat``, or ``paddypilot sim``); with
``--mavlink sitl`` the demo starts ArduPilot SITL itself (``../shared/sitl`` or
``$PADDYPILOT_SITL``) inside a private network namespace and stops it afterwards, with
``--mavlink px4-sitl`` PX4 SITL's SIH rover (``../shared/px4-sitl``). A simulated
operator on a ground-station link of its own (SITL's SERIAL1, PX4's GCS port) arms the
vehicle and engages GUIDED (PX4: OFFBOARD) once the autopilot allows it; until then
the boat drifts with the wind and current. The field is laid where the boat is when
the companion takes control: the boat sits ``start_offset`` right of the lane centre,
turned ``start_heading`` to the right of the rows; its cross-track figures come from
the true position where the simulator tells it (SITL's SIMSTATE), else from the
reported one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from paddypilot.companion.build import build_companion
from paddypilot.companion.clock import RealClock
from paddypilot.companion.link import LinkConfig, MavLink
from paddypilot.companion.run import Companion, LinkState, RunConfig
from paddypilot.guidance import CoverageConfig, GuidanceConfig
from paddypilot.sim.boat import Disturbances
from paddypilot.sim.camera_source import SyntheticCameraSource
from paddypilot.sim.clock import SimClock
from paddypilot.sim.loopback import free_udp_port
from paddypilot.sim.summary import Track, plot_track, summarise, write_track
from paddypilot.sim.world import FieldPlacement
from paddypilot.vision import DetectorConfig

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
    return _summary(track, comp, placement, sc, wall, clock.now(), "built-in", out)


def _summary(track: Track, comp: Companion, placement: FieldPlacement, sc: Scenario,
             wall_s: float, sim_s: float, autopilot: str, out: Path,
             ground_station: dict[str, Any] | None = None) -> dict[str, Any]:
    """The run's figures (:func:`summarise`), which autopilot it was against and what
    the ground station saw of the telemetry; the track (``track.csv``) and its plot go
    to ``out``."""
    summary = summarise(track, comp, placement, sc, wall_s, sim_s)
    summary["autopilot"] = autopilot
    if ground_station is not None:
        summary["ground_station"] = ground_station
    write_track(track, out / "track.csv")
    plot_track(track, placement, out / "demo.png")
    return summary


@dataclass
class Fault:
    """A fault a hook of :func:`run_external` injects: its name, when (s after the
    companion took control) and for how long; whether it has started and ended, and
    what was seen of it."""

    name: str
    at_s: float
    duration_s: float
    started: bool = False
    ended: bool = False
    result: dict[str, Any] = field(default_factory=dict)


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
                placement = _lay_field(sc, comp, source, gs, on_field)
                if placement is None and clock.now() - wall0 > wait_s:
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
            _record(track, clock.now(), placement, comp, pose, gs)
            if _run_over(sc, comp, track, placement, done, clock.now()):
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
    return _summary(track, comp, placement, sc, wall, wall, connection, out, telemetry)


def _run_over(sc: Scenario, comp: Companion, track: Track, placement: FieldPlacement,
              rest_since: list[float], now_s: float) -> bool:
    """Over: guidance stopped the boat and it came to rest past the end (or where it
    halted), or the scenario's time is up."""
    if track.at_rest_past_end(placement, rest_since, comp.halted) and comp.counters.stops > 0:
        return True
    return comp.commanding_since_s is not None and \
        now_s - comp.commanding_since_s > sc.time_limit_s


def _lay_field(sc: Scenario, comp: Companion, source: SyntheticCameraSource, gs: Any,
               on_field: Callable[[FieldPlacement], None] | None) -> FieldPlacement | None:
    """The field laid where the vehicle is once the companion commands it (None before):
    the camera sees it, the log and ``on_field`` are told, and the simulator's current
    is aimed across (or along) it."""
    pose = comp.link.vehicle.latest()
    if comp.link_state is not LinkState.COMMANDING or pose is None:
        return None
    placement = field_at(sc, pose.north_m, pose.east_m, pose.yaw_deg)
    source.placement = placement
    comp.log_field(asdict(placement))
    if on_field is not None:
        on_field(placement)
    if gs is not None and sc.current_m_s > 0:
        gs.set_param("SIM_TIDE_DIR", sc.current_from_deg(placement.row_heading_deg))
    return placement


def _record(track: Track, t_s: float, placement: FieldPlacement, comp: Companion, pose: Any,
            gs: Any) -> None:
    """One sample of the track: the reported pose, and the truth where the simulator
    tells it (SIMSTATE)."""
    truth = gs.truth_pose() if gs is not None else None
    track.add(t_s, placement, pose.north_m, pose.east_m, pose.vn_m_s, pose.ve_m_s,
              comp.guiding, comp.field_pass.lane, comp.field_pass.phase.value,
              None if truth is None else (truth.north_m, truth.east_m))


def _telemetry_seen(gs) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    """What the ground station received of the companion through the autopilot."""
    v = gs.vehicle
    return {"companion_heartbeat": any(t == 18 for t in v.heartbeats_from.values()),
            "named_values": sorted(v.named_values),
            "statustexts": [t for t in v.statustexts if t.startswith("PADDYPILOT")][:50]}


