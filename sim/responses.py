"""Open-loop response experiments: the same setpoints to ArduPilot SITL and to the twin.

A *protocol* is a list of :class:`Segment` s, each a setpoint held for a while (heading
steps at three speeds, speed steps, turn-rate commands, station keeping). The
:class:`ResponseRecorder` sends them over MAVLink from a ground-station link and records
the vehicle's reported state at 20 Hz, in the autopilot's own time
(``ATTITUDE.time_boot_ms``). :func:`heading_step_metrics` and friends reduce a record to
the figures the twin must reproduce (rise time, overshoot, lag).

``benchmarks/sitl_responses.py`` records SITL into ``tests/data/sitl/``; the tests run the
same protocol on the twin and compare.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from paddypilot.mavlink import MASK_ATTITUDE_THRUST, MASK_POSITION, MASK_YAW_RATE_THRUST, mav
from paddypilot.sim.boat import Boat
from paddypilot.sim.ground_station import GroundStation

#: Setpoints go out at this rate (ArduPilot stops 3 s after the last one).
SETPOINT_HZ = 10.0
#: Samples are kept at this rate (the streams are asked at the same).
SAMPLE_HZ = 20.0


@dataclass(frozen=True)
class Segment:
    """One setpoint held for ``duration_s``.

    ``heading_offset_deg`` is relative to the heading when the protocol's current block
    began (``block`` names it); ``yaw_rate_deg_s`` asks for a turn rate instead; ``hold``
    a position target on the spot where the segment begins (station keeping)."""

    name: str
    block: str
    duration_s: float
    speed_m_s: float = 0.0
    heading_offset_deg: float | None = 0.0
    yaw_rate_deg_s: float | None = None
    hold: bool = False


def default_protocol(speeds_m_s: Sequence[float] = (0.4, 0.8, 1.2),
                     steps_deg: Sequence[float] = (5.0, 20.0, 45.0)) -> list[Segment]:
    """Heading steps right and back at each speed, speed steps, turn rates, a hold."""
    segs: list[Segment] = []
    for v in speeds_m_s:
        block = f"heading@{v:g}"
        segs.append(Segment(f"settle@{v:g}", block, 8.0, v, 0.0))
        for step in steps_deg:
            segs.append(Segment(f"step+{step:g}@{v:g}", block, 7.0, v, step))
            segs.append(Segment(f"back-{step:g}@{v:g}", block, 7.0, v, 0.0))
    block = "speed"
    segs += [Segment("speed->0.4", block, 8.0, 0.4, 0.0),
             Segment("speed->1.2", block, 8.0, 1.2, 0.0),
             Segment("speed->0.8", block, 8.0, 0.8, 0.0)]
    block = "rate@0.8"
    segs += [Segment("rate+10@0.8", block, 6.0, 0.8, None, 10.0),
             Segment("rate-20@0.8", block, 6.0, 0.8, None, -20.0),
             Segment("rate0@0.8", block, 4.0, 0.8, None, 0.0),
             Segment("speed->0", block, 8.0, 0.0, None, 0.0)]
    segs.append(Segment("hold", "hold", 20.0, 0.0, None, None, hold=True))
    return segs


def turn_protocol(speed_m_s: float = 0.6, rate_deg_s: float = 25.0,
                  turn_s: float = 12.0) -> list[Segment]:
    """U-turns right, then left, at a field pass's turn speed: each from a settled
    straight run and into a short one that holds the heading the turn ended on (about
    190 deg: a rudder boat meets some 60 % of the rate asked at 0.6 m/s). Recorded in a
    current (``benchmarks/sitl_responses.py --turns --tide``): how far the water and
    the turn's own dynamics carry a turning boat (:func:`turn_carry`)."""
    segs: list[Segment] = []
    for sign, side in ((1.0, "right"), (-1.0, "left")):
        at = f"{side}@{speed_m_s:g}"
        segs += [Segment(f"settle-{at}", f"uturn-{at}", 8.0, speed_m_s, 0.0),
                 Segment(f"uturn-{at}", f"uturn-{at}", turn_s, speed_m_s, None,
                         sign * rate_deg_s),
                 Segment(f"out-{at}", f"out-{at}", 3.0, speed_m_s, 0.0)]
    return segs


@dataclass
class Sample:
    """The vehicle's reported state at autopilot time ``t_s``, under segment ``segment``."""

    t_s: float
    segment: str
    cmd_speed_m_s: float
    cmd_heading_deg: float
    cmd_yaw_rate_deg_s: float
    yaw_deg: float
    yaw_rate_deg_s: float
    roll_deg: float
    pitch_deg: float
    north_m: float
    east_m: float
    vn_m_s: float
    ve_m_s: float


class ResponseRecorder:
    """Sends a protocol from a ground-station link and records the response.

    ``advance(dt)`` lets the world run for ``dt`` seconds: ``time.sleep`` for SITL, or
    one lock step of the built-in simulator (``sim.step(dt); clock.advance(dt)``)."""

    def __init__(self, station: GroundStation, advance: Callable[[float], None],
                 wp_speed_m_s: float) -> None:
        self.gs = station
        self.advance = advance
        self.wp_speed_m_s = wp_speed_m_s
        self.samples: list[Sample] = []
        self._last_boot_ms: int | None = None

    def _send(self, seg: Segment, base_heading_deg: float,
              hold_point: tuple[float, float] | None) -> None:
        conn = self.gs.conn.mav
        v = self.gs.vehicle
        thrust = max(-1.0, min(1.0, seg.speed_m_s / self.wp_speed_m_s))
        if seg.hold and hold_point is not None:
            conn.set_position_target_local_ned_send(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, MASK_POSITION, hold_point[0], hold_point[1], 0.0,
                0, 0, 0, 0, 0, 0, 0, 0)
        elif seg.yaw_rate_deg_s is not None:
            conn.set_attitude_target_send(0, 1, 1, MASK_YAW_RATE_THRUST, [1.0, 0, 0, 0], 0, 0,
                                          math.radians(seg.yaw_rate_deg_s), thrust)
        else:
            yaw = math.radians(base_heading_deg + (seg.heading_offset_deg or 0.0))
            conn.set_attitude_target_send(0, 1, 1, MASK_ATTITUDE_THRUST, [math.cos(yaw / 2), 0, 0,
                                                          math.sin(yaw / 2)], 0, 0, 0, thrust)
        del v

    def run(self, segments: Iterable[Segment],
            progress: Callable[[str], None] | None = None) -> list[Sample]:
        """Run every segment in turn; returns (and keeps) the samples."""
        dt = 1.0 / SAMPLE_HZ
        per_setpoint = max(1, round(SAMPLE_HZ / SETPOINT_HZ))
        block, base = None, 0.0
        for seg in segments:
            v = self.gs.vehicle
            if progress:
                progress(seg.name)
            if seg.block != block:
                block, base = seg.block, v.yaw_deg or 0.0
            hold = (v.north_m, v.east_m) if seg.hold and v.north_m is not None else None
            cmd_heading = base + (seg.heading_offset_deg or 0.0)
            for i in range(round(seg.duration_s * SAMPLE_HZ)):
                if i % per_setpoint == 0:
                    self._send(seg, base, hold)
                self.advance(dt)
                self.gs.poll()
                self._record(seg, cmd_heading)
        return self.samples

    def _record(self, seg: Segment, cmd_heading_deg: float) -> None:
        v = self.gs.vehicle
        if v.boot_ms is None or v.yaw_deg is None or v.north_m is None or \
                v.boot_ms == self._last_boot_ms:
            return
        self._last_boot_ms = v.boot_ms
        self.samples.append(Sample(
            v.boot_ms / 1000.0, seg.name, seg.speed_m_s,
            cmd_heading_deg % 360.0 if seg.yaw_rate_deg_s is None and not seg.hold else math.nan,
            seg.yaw_rate_deg_s if seg.yaw_rate_deg_s is not None else math.nan,
            v.yaw_deg, v.yaw_rate_deg_s, v.roll_deg, v.pitch_deg, v.north_m, v.east_m,
            v.vn_m_s, v.ve_m_s))


# -- files ------------------------------------------------------------------------------------
COLUMNS = [f.name for f in fields(Sample)]


def write_samples(path: Path, samples: Sequence[Sample], comment: str = "") -> None:
    """CSV with a header row; floats to 4 significant decimals (the traces stay small)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        if comment:
            for line in comment.splitlines():
                f.write(f"# {line}\n")
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for s in samples:
            w.writerow([v if isinstance(v, str) else f"{v:.4g}" if abs(v) < 1 else f"{v:.4f}"
                        for v in asdict(s).values()])


def read_samples(path: Path) -> list[Sample]:
    with open(path) as f:
        rows = csv.reader(line for line in f if not line.startswith("#"))
        header = next(rows)
        if header != COLUMNS:
            raise ValueError(f"{path}: columns {header}, expected {COLUMNS}")
        return [Sample(float(r[0]), r[1], *(float(x) for x in r[2:])) for r in rows]


# -- reductions -----------------------------------------------------------------------------
@dataclass(frozen=True)
class StepMetrics:
    """Response to a step of size ``step``: 10-90 % rise time, time to 50 % (the lag, s),
    overshoot (fraction of the step) and the final value as a fraction of the step."""

    step: float
    rise_s: float
    lag_s: float
    overshoot: float
    settled: float


def step_metrics(t: np.ndarray, y: np.ndarray, t0: float, y0: float, y1: float
                 ) -> StepMetrics:
    """Metrics of a response ``y(t)`` to a step from ``y0`` to ``y1`` at ``t0``."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    after = t >= t0
    t, y = t[after] - t0, y[after]
    size = y1 - y0
    frac = (y - y0) / size

    def first(level: float) -> float:
        hit = np.flatnonzero(frac >= level)
        if not len(hit):
            return math.nan
        i = hit[0]
        if i == 0:
            return float(t[0])
        # interpolate between the samples either side of the crossing
        f0, f1 = frac[i - 1], frac[i]
        return float(t[i - 1] + (level - f0) / (f1 - f0) * (t[i] - t[i - 1]))

    tail = frac[t >= t[-1] - 1.0] if len(t) else frac
    return StepMetrics(size, first(0.9) - first(0.1), first(0.5),
                       float(max(frac.max() - 1.0, 0.0)) if len(frac) else math.nan,
                       float(np.mean(tail)) if len(tail) else math.nan)


def _segment(samples: Sequence[Sample], name: str) -> dict[str, np.ndarray]:
    """Columns of one segment's samples, by name."""
    sel = [s for s in samples if s.segment == name]
    if not sel:
        raise KeyError(f"no samples of segment {name!r}")
    return {c: np.array([getattr(s, c) for s in sel]) for c in COLUMNS if c != "segment"}


def _start(samples: Sequence[Sample], name: str) -> tuple[float, Sample]:
    """When the segment began (midway between its first sample and the one before) and
    the sample before it."""
    i = next(k for k, s in enumerate(samples) if s.segment == name)
    if i == 0:
        raise KeyError(f"segment {name!r} has no sample before it")
    return 0.5 * (samples[i - 1].t_s + samples[i].t_s), samples[i - 1]


def heading_step_metrics(samples: Sequence[Sample], name: str) -> StepMetrics:
    """The heading response of a step segment (``step+20@0.8``) from its commanded change."""
    t0, before = _start(samples, name)
    c = _segment(samples, name)
    ref = before.cmd_heading_deg  # relative to the previous command, unwrapped
    rel = np.degrees(np.unwrap(np.radians(c["yaw_deg"] - ref)))
    rel -= 360.0 * np.round((rel[0] - (before.yaw_deg - ref)) / 360.0)
    start = (before.yaw_deg - ref + 180) % 360 - 180
    target = (c["cmd_heading_deg"][0] - ref + 180) % 360 - 180
    return step_metrics(c["t_s"], rel, t0, start, target)


def speed_step_metrics(samples: Sequence[Sample], name: str) -> StepMetrics:
    """Ground-speed response of a speed segment (``speed->1.2``)."""
    t0, before = _start(samples, name)
    c = _segment(samples, name)
    speed = np.hypot(c["vn_m_s"], c["ve_m_s"])
    return step_metrics(c["t_s"], speed, t0, math.hypot(before.vn_m_s, before.ve_m_s),
                        float(c["cmd_speed_m_s"][0]))


def turn_rate_metrics(samples: Sequence[Sample], name: str) -> tuple[float, float]:
    """(mean yaw rate over the segment's last 3 s, deg/s; time to 63 % of it, s)."""
    t0, _ = _start(samples, name)
    c = _segment(samples, name)
    t = c["t_s"]
    rate = np.gradient(np.degrees(np.unwrap(np.radians(c["yaw_deg"]))), t)
    steady = float(np.mean(rate[t >= t[-1] - 3.0]))
    hit = np.flatnonzero(np.abs(rate) >= 0.63 * abs(steady))
    return steady, float(t[hit[0]] - t0) if len(hit) else math.nan


def station_keeping(samples: Sequence[Sample], name: str = "hold") -> tuple[float, float]:
    """(RMS, max) distance in metres from where the hold segment began."""
    c = _segment(samples, name)
    d = np.hypot(c["north_m"] - c["north_m"][0], c["east_m"] - c["east_m"][0])
    return float(np.sqrt(np.mean(d**2))), float(d.max())


@dataclass(frozen=True)
class TurnCarry:
    """Where a turn (and the straight run out of it) took the boat, in the frame of the
    heading it began on: ``along_m`` ahead, ``across_m`` to the right; ``swept_deg``
    the heading turned (positive: right)."""

    along_m: float
    across_m: float
    swept_deg: float


def turn_carry(samples: Sequence[Sample], turn: str, out: str) -> TurnCarry:
    """:class:`TurnCarry` from the start of segment ``turn`` to the end of ``out``."""
    _, before = _start(samples, turn)
    a, b = _segment(samples, turn), _segment(samples, out)
    dn, de = b["north_m"][-1] - before.north_m, b["east_m"][-1] - before.east_m
    yaw = math.radians(before.yaw_deg)
    headings = np.concatenate(([before.yaw_deg], a["yaw_deg"], b["yaw_deg"]))
    swept = np.degrees(np.unwrap(np.radians(headings)))
    return TurnCarry(float(dn * math.cos(yaw) + de * math.sin(yaw)),
                     float(-dn * math.sin(yaw) + de * math.cos(yaw)),
                     float(swept[-1] - swept[0]))


def run_on_twin(segments: Iterable[Segment], boat: Boat | None = None,
                physics_hz: float = 100.0, wp_speed_m_s: float = 5.0) -> list[Sample]:
    """The protocol on the built-in autopilot, in lock step on a simulated clock, over a
    real MAVLink socket (the same ground-station link SITL is driven through)."""
    from paddypilot.sim.autopilot import SimAutopilot
    from paddypilot.sim.clock import SimClock
    from paddypilot.sim.loopback import free_udp_port

    port = free_udp_port()
    clock = SimClock()
    sim = SimAutopilot(f"udpin:127.0.0.1:{port}", clock, boat)
    sim.params.values["WP_SPEED"] = wp_speed_m_s
    gs = GroundStation(f"udpout:127.0.0.1:{port}", clock.now, stream_hz=SAMPLE_HZ)
    dt = 1.0 / physics_hz

    def advance(seconds: float) -> None:
        for _ in range(max(1, round(seconds / dt))):
            sim.step(dt)
            clock.advance(dt)

    try:
        while not gs.engage():
            gs.poll()
            advance(0.05)
            if clock.now() > 30.0:
                raise RuntimeError("the built-in autopilot never took GUIDED")
        advance(0.5)
        gs.poll()
        return ResponseRecorder(gs, advance, wp_speed_m_s).run(segments)
    finally:
        gs.close()
        sim.close()
