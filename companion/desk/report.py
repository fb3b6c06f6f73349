"""``paddypilot report RUN.jsonl``: what an operator reviews after a run.

A summary (duration, distance, detection rate, cross-track and heading error statistics,
latency percentiles, time in each state, row-loss events with their times; for a field
pass each lane's cross-track figures and each headland turn) and PNG plots (errors over
time on bands of the guidance state, the trajectory over the field's rows with the lane
numbers when the pose is known, the latency histogram, confidence over time), gathered in
one self-contained ``index.html``. Headless matplotlib (the ``plot`` extra).
"""

from __future__ import annotations

import argparse
import html
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np

from paddypilot.companion.run_log import read_log
from paddypilot.companion.sources import source_losses
from paddypilot.guidance.track_figures import percentile, track_figures
from paddypilot.guidance.types import PATH_PHASES

STATE_COLOURS = {"tracking": "#d8f0d8", "coasting": "#fff2c0", "lost": "#f6d0d0",
                 "searching": "#e8e8e8"}


def summarise_log(path: str | Path) -> dict[str, Any]:
    """The run's figures, computed from its log alone."""
    header, records = read_log(path)
    frames = [r for r in records if r.get("type") == "frame"]
    if not frames:
        raise ValueError(f"{path}: no frame records")
    t = np.array([f["t_capture_s"] for f in frames])
    dt = np.clip(np.diff(t, append=t[-1]), 0.0, None)  # a clock step back counts as 0
    min_conf = float(header.get("guidance", {}).get("min_confidence", 0.25))
    used = [f for f in frames if f["measurement"] and
            f["measurement"]["confidence"] >= min_conf]
    est = [f["estimate"] for f in frames]
    xte = np.array([e["xte_m"] for e in est if e["xte_m"] is not None])
    hdg = np.array([e["heading_err_deg"] for e in est if e["heading_err_deg"] is not None])
    lat = np.array([f["command"]["latency_ms"] for f in frames
                    if f.get("command") and "latency_ms" in f["command"]])
    states: dict[str, float] = {}
    links: dict[str, float] = {}
    for f, d in zip(frames, dt, strict=True):
        states[f["estimate"]["state"]] = states.get(f["estimate"]["state"], 0.0) + float(d)
        if "link" in f:
            links[f["link"]] = links.get(f["link"], 0.0) + float(d)
    lost_events = [round(float(f["t_capture_s"] - t[0]), 3)
                   for p, f in itertools.pairwise(frames)
                   if f["estimate"]["state"] == "lost" and p["estimate"]["state"] != "lost"]
    # When the companion stopped the vehicle, and why ("end of rows", "rows lost", ...).
    halts = [[round(float(f["t_capture_s"] - t[0]), 3), f["estimate"]["halted"]]
             for p, f in itertools.pairwise(frames)
             if f["estimate"].get("halted") and
             f["estimate"]["halted"] != p["estimate"].get("halted")]
    lanes, turns = _lanes_and_turns(frames, t[0])
    end = next((r for r in reversed(records) if r.get("type") == "end"), None)
    poses = [(f["pose"]["north_m"], f["pose"]["east_m"]) for f in frames if f.get("pose")]
    distance = float(np.sum(np.hypot(*np.diff(np.array(poses), axis=0).T))) \
        if len(poses) > 1 else None
    return {
        "log": str(path), "frames": len(frames), "duration_s": float(dt.sum()),
        "distance_m": distance,
        "detection_rate": len(used) / len(frames),
        "xte_m_mean": float(xte.mean()) if len(xte) else None,
        "xte_m_rms": track_figures(xte).rms_m,
        "xte_m_abs_p95": percentile(np.abs(xte), 95),
        "heading_err_deg_mean": float(hdg.mean()) if len(hdg) else None,
        "heading_err_deg_abs_p95": percentile(np.abs(hdg), 95),
        "latency_ms_p50": percentile(lat, 50), "latency_ms_p95": percentile(lat, 95),
        "latency_ms_max": float(lat.max()) if len(lat) else None,
        "commands": sum(1 for f in frames if f.get("command")),
        "time_in_state_s": {k: round(v, 3) for k, v in sorted(states.items())},
        "time_in_link_state_s": {k: round(v, 3) for k, v in sorted(links.items())},
        "rows_lost_at_s": lost_events,
        "halted_at_s": halts,
        "lanes": lanes,
        "turns": turns,
        "field": next((r["field"] for r in reversed(records) if r.get("type") == "field"),
                      header.get("field")),
        # A log without its end record is one whose run did not shut down: a crash, a
        # power cut, or a run still going.
        "ended": end is not None,
        "source_losses": source_losses(end.get("source_stats", {})) if end else None,
    }


def _lanes_and_turns(frames: list[dict[str, Any]], t0: float
                     ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Each lane's estimated cross-track figures while following it, and each headland
    turn (from leaving a lane's rows to vision's hand-over in the next, or the hold)."""
    lanes: dict[int, list[float]] = {}
    turns: list[dict[str, Any]] = []
    for p, f in itertools.pairwise([None, *frames]):
        lane, phase = f.get("lane", 0), f.get("phase", "following")
        xte = f["estimate"]["xte_m"]
        if phase == "following" and xte is not None:
            lanes.setdefault(lane, []).append(xte)
        was = p.get("phase", "following") if p else "following"
        t = round(float(f["t_capture_s"] - t0), 3)
        if phase == "headland" and was != "headland":
            turns.append({"from_lane": lane + 1, "started_s": t, "ended_s": None,
                          "outcome": None})
        elif turns and turns[-1]["outcome"] is None and was in PATH_PHASES \
                and phase not in PATH_PHASES:
            turns[-1] |= {"ended_s": t, "outcome": "entered lane " + str(lane + 1)
                          if phase == "following" else phase}
    figures = [{"lane": k + 1, "frames": f.samples, "xte_m_rms": f.rms_m,
                "xte_m_abs_max": f.max_m}
               for k, f in ((k, track_figures(v)) for k, v in sorted(lanes.items()))]
    for tr in turns:
        tr["duration_s"] = None if tr["ended_s"] is None else \
            round(tr["ended_s"] - tr["started_s"], 2)
    return figures, turns


def _cm(v: float | None) -> str:
    return "-" if v is None else f"{v * 100:.1f} cm"


def _s(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f} s"


def summary_rows(s: dict[str, Any]) -> list[tuple[str, str]]:
    """The summary as (what, value with its unit) rows for people."""
    def ms(v: float | None) -> str:
        return "-" if v is None else f"{v:.0f} ms"

    def shares(d: dict[str, float]) -> str:
        total = sum(d.values()) or 1.0
        return ", ".join(f"{k} {v:.1f} s ({100 * v / total:.0f} %)" for k, v in d.items()) \
            or "-"

    hdg = s["heading_err_deg_mean"]
    rows = [
        ("Duration", _s(s["duration_s"])),
        ("Distance (reported position)", "-" if s["distance_m"] is None
         else f"{s['distance_m']:.1f} m"),
        ("Frames", f"{s['frames']}, rows found in {100 * s['detection_rate']:.1f} %"),
        ("Cross-track error (estimate)", f"mean {_cm(s['xte_m_mean'])}, RMS "
         f"{_cm(s['xte_m_rms'])}, 95 % within {_cm(s['xte_m_abs_p95'])}"),
        ("Heading error (estimate)", "-" if hdg is None else
         f"mean {hdg:+.1f} deg, 95 % within {s['heading_err_deg_abs_p95']:.1f} deg"),
        ("Latency capture to MAVLink", f"p50 {ms(s['latency_ms_p50'])}, p95 "
         f"{ms(s['latency_ms_p95'])}, max {ms(s['latency_ms_max'])}"),
        ("Commands sent", str(s["commands"])),
        ("Time in each row state", shares(s["time_in_state_s"])),
        ("Time in each link state", shares(s["time_in_link_state_s"])),
        ("Rows lost at", ", ".join(_s(v) for v in s["rows_lost_at_s"]) or "never"),
        ("Stopped by the companion at", ", ".join(f"{_s(t)} ({why})" for t, why in
                                                   s["halted_at_s"]) or "never"),
        ("Frames the source lost", "- (the log has no end record: the run did not shut "
         "down, or is still going)" if not s["ended"] else s["source_losses"] or "none"),
    ]
    return rows


def pass_rows(s: dict[str, Any]) -> tuple[list[list[str]], list[list[str]]]:
    """A field pass's lane rows (lane, frames, RMS, max) and turn rows (from lane,
    started, took, outcome), formatted."""
    lanes = [[str(la["lane"]), str(la["frames"]), _cm(la["xte_m_rms"]),
              _cm(la["xte_m_abs_max"])] for la in s["lanes"]]
    turns = [[str(tr["from_lane"]), _s(tr["started_s"]), _s(tr["duration_s"]),
              tr["outcome"] or "unfinished"] for tr in s["turns"]]
    return lanes, turns


LANE_HEAD = ["lane", "frames", "cross-track RMS", "max"]
TURN_HEAD = ["turn from lane", "started", "took", "outcome"]


def format_text(s: dict[str, Any]) -> str:
    """The summary for the console."""
    lines = [f"  {k:<30} {v}" for k, v in summary_rows(s)]
    if len(s["lanes"]) > 1 or s["turns"]:
        lanes, turns = pass_rows(s)
        for head, rows in ((LANE_HEAD, lanes), (TURN_HEAD, turns)):
            width = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
            for r in [head, *rows]:
                lines.append("    " + "  ".join(c.ljust(w) for c, w in zip(r, width,
                                                                        strict=True)))
    return "\n".join(lines)


def _table(head: list[str], rows: list[list[str]]) -> str:
    cells = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f"<table><tr>{cells}</tr>{body}</table>"


def _bands(ax, t: np.ndarray, states: list[str]) -> None:  # type: ignore[no-untyped-def]
    start = 0
    for i in range(1, len(states) + 1):
        if i == len(states) or states[i] != states[start]:
            ax.axvspan(t[start], t[min(i, len(t) - 1)],
                       color=STATE_COLOURS.get(states[start], "#eee"), lw=0)
            start = i


LANE_COLOURS = ("#1f4e9a", "#c0392b", "#7d3c98", "#d68910", "#117a65", "#2e4053")


def _trajectory(ax, frames: list[dict[str, Any]]) -> None:  # type: ignore[no-untyped-def]
    """The reported track, a colour per lane followed (its number at its start) and the
    headland manoeuvres dashed grey."""
    pieces: list[tuple[int, str, list[tuple[float, float]]]] = []
    for f in frames:
        if not f.get("pose"):
            continue
        key = (f.get("lane", 0),
               "turn" if f.get("phase", "following") in PATH_PHASES else "lane")
        point = (f["pose"]["east_m"], f["pose"]["north_m"])
        if not pieces or (pieces[-1][0], pieces[-1][1]) != key:
            if pieces:
                pieces[-1][2].append(point)  # joined up
            pieces.append((key[0], key[1], []))
        pieces[-1][2].append(point)
    labelled: set[int] = set()
    for lane, kind, pts in pieces:
        xy = np.array(pts)
        if kind == "turn":
            ax.plot(xy[:, 0], xy[:, 1], color="0.45", lw=1.0, ls="--",
                    label=None if -1 in labelled else "headland turn")
            labelled.add(-1)
            continue
        colour = LANE_COLOURS[lane % len(LANE_COLOURS)]
        ax.plot(xy[:, 0], xy[:, 1], color=colour, lw=1.3,
                label=None if lane in labelled else f"lane {lane + 1}")
        if lane not in labelled:
            ax.annotate(str(lane + 1), xy[0], textcoords="offset points", xytext=(4, 4),
                        color=colour, fontsize=11, fontweight="bold")
        labelled.add(lane)


def build_report(path: str | Path, out: str | Path) -> Path:
    """Write the plots and index.html into ``out``; returns the page's path."""
    import matplotlib

    matplotlib.use("Agg")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    s = summarise_log(path)
    _, records = read_log(path)
    frames = [r for r in records if r.get("type") == "frame"]
    images = [_plot_errors(out, frames), _plot_confidence(out, frames),
              _plot_latency(out, frames)]
    trajectory = _plot_trajectory(out, frames, s["field"])
    if trajectory:
        images.append(trajectory)
    page = _write_page(out, path, s, images)
    (out / "summary.json").write_text(json.dumps(s, indent=1))
    return page


def _times(frames: list[dict[str, Any]]) -> np.ndarray:
    t = np.array([f["t_capture_s"] for f in frames])
    return t - t[0]


def _save(fig, out: Path, name: str) -> str:  # type: ignore[no-untyped-def]
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out / name, dpi=100)
    plt.close(fig)
    return name


def _plot_errors(out: Path, frames: list[dict[str, Any]]) -> str:
    """The estimated errors over time, on bands of guidance's state."""
    import matplotlib.pyplot as plt

    t, states = _times(frames), [f["estimate"]["state"] for f in frames]

    def series(key: str, scale: float = 1.0) -> np.ndarray:
        return np.array([f["estimate"][key] * scale if f["estimate"][key] is not None
                         else float("nan") for f in frames])

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, y, label in ((a1, series("xte_m", 100), "cross-track error (cm)"),
                         (a2, series("heading_err_deg"), "heading error (deg)")):
        _bands(ax, t, states)
        ax.plot(t, y, lw=1.0, color="#1f4e9a")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    a2.set_xlabel("time (s); bands: green tracking, yellow coasting, red lost, grey searching")
    return _save(fig, out, "errors.png")


def _plot_confidence(out: Path, frames: list[dict[str, Any]]) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 2.6))
    ax.plot(_times(frames), [f["estimate"]["confidence"] for f in frames], lw=0.8)
    ax.set_ylim(0, 1)
    ax.set_ylabel("confidence")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    return _save(fig, out, "confidence.png")


def _plot_latency(out: Path, frames: list[dict[str, Any]]) -> str:
    import matplotlib.pyplot as plt

    lat = [f["command"]["latency_ms"] for f in frames
           if f.get("command") and "latency_ms" in f["command"]]
    fig, ax = plt.subplots(figsize=(6, 3))
    if lat:
        ax.hist(lat, bins=40)
    ax.set_xlabel("capture -> MAVLink latency (ms)")
    ax.set_ylabel("commands")
    return _save(fig, out, "latency.png")


def _plot_trajectory(out: Path, frames: list[dict[str, Any]], field: dict[str, Any] | None
                     ) -> str | None:
    """The track over the field's rows (a simulated field's, when the log has one)."""
    import matplotlib.pyplot as plt

    if not any(f.get("pose") for f in frames):
        return None
    fig, ax = plt.subplots(figsize=(6, 8))
    if field:
        from paddypilot.sim.world import FieldPlacement

        pl = FieldPlacement(**field)
        for y in pl.layout.row_y_m - pl.lane_offset_m:
            a, b = pl.to_ned(0.0, y), pl.to_ned(pl.row_length_m, y)
            ax.plot([a[1], b[1]], [a[0], b[0]], color="#3a8a3a", lw=1.5)
    _trajectory(ax, frames)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    return _save(fig, out, "trajectory.png")


def _write_page(out: Path, log: str | Path, s: dict[str, Any], images: list[str]) -> Path:
    rows = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>"
                     for k, v in summary_rows(s))
    if len(s["lanes"]) > 1 or s["turns"]:
        lanes, turns = pass_rows(s)
        rows += "</table><h2>Field pass</h2>" + _table(LANE_HEAD, lanes) + \
            _table(TURN_HEAD, turns) + "<table>"
    imgs = "\n".join(f'<p><a href="{i}"><img src="{i}" alt="{i}" style="max-width:100%">'
                     "</a></p>" for i in images)
    page = out / "index.html"
    page.write_text(f"""<!doctype html>
<html><head><meta charset="utf-8"><title>paddypilot run report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}
th{{text-align:left;padding-right:1em}}td,th{{border-bottom:1px solid #ddd}}</style></head>
<body><h1>paddypilot run report</h1><p>{html.escape(str(log))}</p>
<table>{rows}</table>{imgs}</body></html>
""")
    return page


# -- the subcommand ------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "report", help=SUBCOMMANDS["report"],
        description="Read a telemetry log (run, replay or demo) and write PNG plots (errors "
        "over time with the guidance state, trajectory over the rows, latency histogram, "
        "confidence), summary.json and a self-contained index.html.",
        epilog="example: paddypilot report runs/run-20261212-101500.jsonl --out report/")
    p.add_argument("log", type=Path, metavar="RUN.jsonl",
                   help="a run's telemetry log (run, demo or replay wrote it)")
    p.add_argument("--out", type=Path, help="folder (default: RUN.report/ beside the log)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import json

    from paddypilot.companion.desk.report import build_report, format_text, summarise_log

    out = args.out or args.log.with_suffix(".report")
    try:
        page = build_report(args.log, out)
        s = summarise_log(args.log)
    except (OSError, ValueError) as e:
        raise SystemExit(f"report: {e}") from None
    except ImportError:
        raise SystemExit("report: needs matplotlib: pip install 'paddypilot[plot]'") from None
    if args.json:
        print(json.dumps(s))
    else:
        print(format_text(s))
        print(f"report: {page}")
    return 0
