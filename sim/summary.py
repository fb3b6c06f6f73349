"""What a scenario's run is judged by: the track (the truth where the simulator tells it)
and its summary (the figures ``demo`` prints and its ``--json``), and the plot."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from paddypilot.companion.run import Companion
from paddypilot.guidance.track_figures import percentile, track_figures
from paddypilot.guidance.turns import lane_offsets_m
from paddypilot.sim.world import FieldPlacement

if TYPE_CHECKING:
    from paddypilot.sim.scenario import Scenario

#: Errors before this much travel are the acquisition transient, not tracking.
SETTLE_DISTANCE_M = 3.0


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
    first_lane = (np.asarray(track.lane) == comp.field_pass.config.start_index) & \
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
    ends = _stop_figures(track, placement, stopped)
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
        "zero_motion_setpoints": c.zero_motion,
        **ends,
        "distance_m": ends["guided_until_m"] - float(start),
        "lane_shifts": comp.guidance.lane_shifts,
        **_estimate_figures(track),
        "sim_time_s": sim_s,
        "wall_time_s": wall_s,
        "realtime_factor": sim_s / wall_s if wall_s > 0 else None,
    } | pass_figures(track, comp, placement, sc, lane)


def _stop_figures(track: Track, placement: FieldPlacement, stopped: np.ndarray
                  ) -> dict[str, Any]:
    """How far guidance took the boat along the rows (to the first sample ``stopped``
    where it no longer guided), and where the boat came to rest against their end."""
    along, t, speed = np.asarray(track.along), np.asarray(track.t), np.asarray(track.speed)
    # Where the boat first came to rest once guidance had stopped it (a stopped boat in a
    # current drifts on slowly: that is not how far it ran).
    rest = np.flatnonzero((t >= t[stopped[0]]) & (np.abs(speed) < 0.05)) \
        if len(stopped) else []
    rest_along = float(along[rest[0]]) if len(rest) else None
    guided_until = float(along[stopped[0]]) if len(stopped) else \
        (float(along[-1]) if len(along) else 0.0)
    # At the end: guided, or come to rest, within a metre of it (a vehicle that brakes
    # hard is stopped further from the end than a boat that coasts).
    reached = max(guided_until, rest_along if rest_along is not None else guided_until) \
        >= placement.row_length_m - 1.0
    return {"guided_until_m": guided_until,
            "reached_end": reached,
            "stopped_at_end": reached and rest_along is not None
            and rest_along <= placement.row_length_m + 0.5,
            "stopped_past_end_m": rest_along - placement.row_length_m
            if reached and rest_along is not None else None}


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
    along, t = np.asarray(track.along), np.asarray(track.t)
    acquired = comp.acquired_at_s if comp.acquired_at_s is not None else math.inf
    in_rows = (along >= 0) & (along <= placement.row_length_m)
    per_lane = [lane for i in range(fp.config.start_index, sc.lanes)
                if (lane := _lane_figures(track, i, offsets[i] - first_lane_followed * spacing,
                                          spacing, in_rows & (t >= acquired),
                                          first=i == fp.config.start_index)) is not None]
    wrong = sum(lane.wrong_lane for lane in per_lane if lane.lane > 1)
    t0 = comp.commanding_since_s or 0.0  # times from when the companion took control
    turns = [asdict(tr) | {"started_s": round(tr.started_s - t0, 2),
                           "ended_s": None if tr.ended_s is None else round(tr.ended_s - t0, 2)}
             for tr in fp.turns]
    figures: dict[str, Any] = {
        "lanes_planned": sc.lanes - fp.config.start_index,
        "lanes_completed": fp.lanes_completed,
        "wrong_lane_entries": wrong,
        "turns": sum(tr["outcome"] == "entered" for tr in turns),
        "turn_time_s": [round(tr["ended_s"] - tr["started_s"], 2) for tr in turns
                        if tr["ended_s"] is not None],
        "turn_log": turns,
        "pass_phase": fp.phase.value,
        "pass_reason": fp.reason,
        "lanes": [lane.to_json() for lane in per_lane],
    }
    if sc.lanes > 1:
        settled = np.concatenate([lane.settled_xte_m for lane in per_lane] or [np.zeros(0)])
        inside = np.concatenate([lane.xte_m for lane in per_lane] or [np.zeros(0)])
        figures |= {
            "rms_xte_m": track_figures(settled).rms_m,
            "max_xte_m": track_figures(settled).max_m,
            "in_lane_fraction": track_figures(inside, spacing).in_lane_fraction
            if inside.size else 0.0}
        figures |= _last_lane_end(track, placement, sc, fp.lane)
    return figures


@dataclass(frozen=True)
class LaneFigures:
    """One lane of a field pass: the cross-track errors against the lane planned (m,
    in order; ``settled_xte_m`` after ``SETTLE_DISTANCE_M`` of it) and where vision
    took over from the turn (``entry_xte_m``, None for the first lane)."""

    lane: int                   # 1-based
    followed_m: float           # how much of the lane's rows it followed
    xte_m: np.ndarray
    settled_xte_m: np.ndarray
    entry_xte_m: float | None
    spacing_m: float

    @property
    def wrong_lane(self) -> bool:
        """Settled in a neighbour of the lane planned."""
        return bool(self.settled_xte_m.size) and \
            round(float(np.median(self.settled_xte_m)) / self.spacing_m) != 0

    def to_json(self) -> dict[str, Any]:
        settled = track_figures(self.settled_xte_m)
        return {"lane": self.lane, "followed_m": self.followed_m,
                "rms_xte_m": settled.rms_m, "max_xte_m": settled.max_m,
                "in_lane_fraction": track_figures(self.xte_m, self.spacing_m)
                .in_lane_fraction,
                "entry_xte_m": self.entry_xte_m}


def _lane_figures(track: Track, lane: int, planned_offset_m: float, spacing_m: float,
                  eligible: np.ndarray, first: bool) -> LaneFigures | None:
    """Lane ``lane``'s figures while the pass followed it (samples ``eligible``: in the
    rows, after the acquisition), or None if it never did. The pass plans its lanes
    from the one it followed first; a boat at the lane's centre, ``planned_offset_m``
    to the right of that, has xte = -planned_offset_m (``lane_xte_m``)."""
    along, xte = np.asarray(track.along), np.asarray(track.xte)
    following = (np.asarray(track.lane, int) == lane) & (np.asarray(track.phase) == "following")
    window = following & eligible
    if not window.any():
        return None
    e = xte[window] + planned_offset_m
    handed = np.flatnonzero(following)  # where vision took over from the turn
    entry = None if first or not len(handed) else float(xte[handed[0]] + planned_offset_m)
    travelled = np.abs(along[window] - along[window][0])
    return LaneFigures(lane=lane + 1, followed_m=float(np.ptp(along[window])), xte_m=e,
                       settled_xte_m=e[travelled >= SETTLE_DISTANCE_M], entry_xte_m=entry,
                       spacing_m=spacing_m)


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


def write_track(track: Track, path: Path) -> None:
    """The track the summary's figures come from, one sample a row (CSV): time (s),
    position along the rows and across the first lane's centre (m, right positive),
    speed along the rows (m/s), whether the companion guided, the pass's lane (from 0)
    and phase, and the reported position's error from the truth (m, empty without it)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "along_m", "xte_m", "speed_m_s", "guiding", "lane", "phase",
                    "estimate_error_m"])
        for row in zip(track.t, track.along, track.xte, track.speed, track.guiding,
                       track.lane, track.phase, track.estimate_error, strict=True):
            t, along, xte, speed, guiding, lane, phase, err = row
            w.writerow([f"{t:.3f}", f"{along:.4f}", f"{xte:.4f}", f"{speed:.3f}",
                        int(guiding), lane, phase, "" if math.isnan(err) else f"{err:.4f}"])


def plot_track(track: Track, placement: FieldPlacement, path: Path) -> None:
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
