"""``paddypilot report RUN.jsonl``: what an operator reviews after a run.

A summary (duration, distance, detection rate, cross-track and heading error statistics,
latency percentiles, time in each state, row-loss events with their times) and PNG
plots (errors over time on bands of the guidance state, the trajectory over the field's
rows when the pose is known, the latency histogram, confidence over time), gathered in
one self-contained ``index.html``. Headless matplotlib (the ``plot`` extra).
"""

from __future__ import annotations

import html
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from paddypilot.companion.telemetry_log import read_log

STATE_COLOURS = {"tracking": "#d8f0d8", "coasting": "#fff2c0", "lost": "#f6d0d0",
                 "searching": "#e8e8e8"}


def _pct(a: np.ndarray, q: float) -> float | None:
    return float(np.percentile(a, q)) if len(a) else None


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
    poses = [(f["pose"]["north_m"], f["pose"]["east_m"]) for f in frames if f.get("pose")]
    distance = float(np.sum(np.hypot(*np.diff(np.array(poses), axis=0).T))) \
        if len(poses) > 1 else None
    return {
        "log": str(path), "frames": len(frames), "duration_s": float(dt.sum()),
        "distance_m": distance,
        "detection_rate": len(used) / len(frames),
        "xte_m_mean": float(xte.mean()) if len(xte) else None,
        "xte_m_rms": float(np.sqrt(np.mean(xte**2))) if len(xte) else None,
        "xte_m_abs_p95": _pct(np.abs(xte), 95),
        "heading_err_deg_mean": float(hdg.mean()) if len(hdg) else None,
        "heading_err_deg_abs_p95": _pct(np.abs(hdg), 95),
        "latency_ms_p50": _pct(lat, 50), "latency_ms_p95": _pct(lat, 95),
        "latency_ms_max": float(lat.max()) if len(lat) else None,
        "commands": sum(1 for f in frames if f.get("command")),
        "time_in_state_s": {k: round(v, 3) for k, v in sorted(states.items())},
        "time_in_link_state_s": {k: round(v, 3) for k, v in sorted(links.items())},
        "rows_lost_at_s": lost_events,
        "halted_at_s": halts,
        "field": next((r["field"] for r in reversed(records) if r.get("type") == "field"),
                      header.get("field")),
    }


def _bands(ax, t: np.ndarray, states: list[str]) -> None:  # type: ignore[no-untyped-def]
    start = 0
    for i in range(1, len(states) + 1):
        if i == len(states) or states[i] != states[start]:
            ax.axvspan(t[start], t[min(i, len(t) - 1)],
                       color=STATE_COLOURS.get(states[start], "#eee"), lw=0)
            start = i


def build_report(path: str | Path, out: str | Path) -> Path:
    """Write the plots and index.html into ``out``; returns the page's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    s = summarise_log(path)
    _, records = read_log(path)
    frames = [r for r in records if r.get("type") == "frame"]
    t = np.array([f["t_capture_s"] for f in frames])
    t = t - t[0]
    states = [f["estimate"]["state"] for f in frames]
    nan = float("nan")

    def series(key: str, scale: float = 1.0) -> np.ndarray:
        return np.array([f["estimate"][key] * scale if f["estimate"][key] is not None else nan
                         for f in frames])

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    for ax, y, label in ((a1, series("xte_m", 100), "cross-track error (cm)"),
                         (a2, series("heading_err_deg"), "heading error (deg)")):
        _bands(ax, t, states)
        ax.plot(t, y, lw=1.0, color="#1f4e9a")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    a2.set_xlabel("time (s); bands: green tracking, yellow coasting, red lost, grey searching")
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 2.6))
    ax.plot(t, [f["estimate"]["confidence"] for f in frames], lw=0.8)
    ax.set_ylim(0, 1)
    ax.set_ylabel("confidence")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "confidence.png", dpi=100)
    plt.close(fig)

    lat = [f["command"]["latency_ms"] for f in frames
           if f.get("command") and "latency_ms" in f["command"]]
    fig, ax = plt.subplots(figsize=(6, 3))
    if lat:
        ax.hist(lat, bins=40)
    ax.set_xlabel("capture -> MAVLink latency (ms)")
    ax.set_ylabel("commands")
    fig.tight_layout()
    fig.savefig(out / "latency.png", dpi=100)
    plt.close(fig)

    images = ["errors.png", "confidence.png", "latency.png"]
    poses = np.array([(f["pose"]["north_m"], f["pose"]["east_m"]) for f in frames
                      if f.get("pose")])
    if len(poses):
        fig, ax = plt.subplots(figsize=(6, 8))
        if s["field"]:
            from paddypilot.sim.world import FieldPlacement

            pl = FieldPlacement(**s["field"])
            for y in pl.layout.row_y_m - pl.lane_offset_m:
                a, b = pl.to_ned(0.0, y), pl.to_ned(pl.row_length_m, y)
                ax.plot([a[1], b[1]], [a[0], b[0]], color="#3a8a3a", lw=1.5)
        ax.plot(poses[:, 1], poses[:, 0], color="#1f4e9a", lw=1.2, label="vehicle (reported)")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "trajectory.png", dpi=100)
        plt.close(fig)
        images.append("trajectory.png")

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}" if math.isfinite(v) else "-"
        if v is None:
            return "-"
        return html.escape(json.dumps(v) if isinstance(v, dict | list) else str(v))

    rows = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{fmt(v)}</td></tr>"
                     for k, v in s.items() if k != "field")
    imgs = "\n".join(f'<p><a href="{i}"><img src="{i}" alt="{i}" style="max-width:100%">'
                     "</a></p>" for i in images)
    page = out / "index.html"
    page.write_text(f"""<!doctype html>
<html><head><meta charset="utf-8"><title>paddypilot run report</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}
th{{text-align:left;padding-right:1em}}td,th{{border-bottom:1px solid #ddd}}</style></head>
<body><h1>paddypilot run report</h1><p>{html.escape(str(path))}</p>
<table>{rows}</table>{imgs}</body></html>
""")
    (out / "summary.json").write_text(json.dumps(s, indent=1))
    return page
