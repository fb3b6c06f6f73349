"""Closed-loop benchmark: 40 m of rows, every level and current, repeated, on SITL or the twin.

    python benchmarks/closed_loop.py --autopilot sitl --jobs 2      # ArduPilot SITL
    python benchmarks/closed_loop.py --autopilot builtin            # the built-in twin

Each case (level x current) runs ``--repeats`` times from the corners of the start box
(offset +-0.1 m and heading +-10 deg, either side, then one inside), each a separate
``paddypilot demo --json`` process (SITL in its own private network namespace, so
several can run at once). Prints the worst of the repeats per case against the targets
of the real-firmware issue (in lane 100 % after acquisition, RMS <= 5 cm, max <= 10 cm,
reaches the end and stops within 0.5 m past it) and writes every summary to
``OUT/results.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

#: (start offset m, start heading deg): the corners of the start box, then one inside.
STARTS = [(0.10, 10.0), (-0.10, -10.0), (0.10, -10.0), (-0.10, 10.0), (0.05, 5.0)]
TARGETS = {"rms_xte_m": 0.05, "max_xte_m": 0.10}


def run_case(autopilot: str, level: str, current: float, repeat: int, out: Path,
             distance_m: float, config: Path | None = None, extra: list[str] | None = None,
             speed_m_s: float = 0.8) -> dict:
    offset, heading = STARTS[repeat % len(STARTS)]
    folder = out / f"{autopilot}-{level}-current{current:+g}-{repeat}"
    cmd = [sys.executable, "-m", "paddypilot", "demo", "--json", "--level", level,
           "--distance", f"{distance_m:g}", "--start-offset", f"{offset:g}",
           "--start-heading", f"{heading:g}", "--seed", str(repeat + 1),
           "--current", f"{abs(current):g}",
           "--current-from", "right" if current >= 0 else "left", "--out", str(folder)]
    if autopilot == "sitl":
        cmd += ["--mavlink", "sitl"]
    if config is not None:
        cmd += ["--config", str(config)]
    cmd += ["--speed", f"{speed_m_s:g}", *(extra or [])]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        return {"error": r.stderr.strip()[-500:], "level": level, "current": current,
                "repeat": repeat}
    s = json.loads(r.stdout.strip().splitlines()[-1])
    s |= {"level": level, "current": current, "repeat": repeat}
    return s


def verdict(s: dict) -> list[str]:
    """The targets this run misses."""
    if "error" in s:
        return ["error"]
    miss = [k for k, lim in TARGETS.items() if s.get(k) is None or s[k] > lim]
    if s["in_lane_fraction"] < 1.0:
        miss.append("in_lane")
    if not s["reached_end"]:
        miss.append("reached_end")
    past = s.get("stopped_past_end_m")
    if not s["stopped_at_end"] or past is None or past > 0.5:
        miss.append("stop")
    return miss


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--autopilot", choices=("sitl", "builtin"), default="builtin")
    ap.add_argument("--levels", nargs="+", default=["weak", "moderate", "strong"])
    ap.add_argument("--currents", nargs="+", type=float, default=[0.0, 0.15, -0.15],
                    help="m/s across the rows; negative = from the left")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--distance", type=float, default=40.0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--config", type=Path, help="paddypilot.toml for the companion")
    ap.add_argument("--speed", type=float, default=0.8, help="cruise speed, m/s")
    ap.add_argument("--sitl-param", action="append", default=[],
                    help="SIM_NAME=VALUE for SITL's world (repeat)")
    ap.add_argument("--out", type=Path, default=Path("out/closed_loop"))
    ap.add_argument("--from-results", type=Path, metavar="RESULTS_JSON",
                    help="print the table of an earlier run's results.json, run nothing")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    cases = [(lv, c, r) for lv in args.levels for c in args.currents
             for r in range(args.repeats)]
    if args.from_results is not None:
        results = json.loads(args.from_results.read_text())
    else:
        with ThreadPoolExecutor(args.jobs) as pool:
            extra = [f"--sitl-param={p}" for p in args.sitl_param]
            results = list(pool.map(lambda k: run_case(args.autopilot, *k, args.out,
                                                       args.distance, args.config, extra,
                                                       args.speed), cases))
        (args.out / "results.json").write_text(json.dumps(results, indent=1))
    return 1 if print_table(results, args.autopilot, args.repeats) else 0


def print_table(results: list[dict], autopilot: str, repeats: int) -> int:
    """The worst of the repeats per case; returns how many cases missed a target."""
    print(f"{autopilot}: worst of {repeats} per case")
    print("level     current  rms cm  max cm  in lane  past end m  lanes  misses")
    failed = 0
    levels = list(dict.fromkeys(s["level"] for s in results))
    currents = list(dict.fromkeys(s["current"] for s in results))
    for lv in levels:
        for c in currents:
            runs = [s for s in results if s["level"] == lv and s["current"] == c]
            ok = [s for s in runs if "error" not in s]
            misses = sorted({m for s in runs for m in verdict(s)})
            failed += bool(misses)

            def worst(key: str, runs: list[dict] = ok) -> float:
                vals = [s[key] for s in runs if s.get(key) is not None]
                return max(vals) if vals else float("nan")

            lane = min((s["in_lane_fraction"] for s in ok), default=float("nan"))
            # The lanes followed, from the one it started in (a boat carried over a row
            # before it had steerage keeps the lane it is in then).
            lanes = ",".join(f"{k:+d}" for k in sorted({s.get("lane_followed", 0) for s in ok}))
            print(f"{lv:<9} {c:+5.2f}  {100 * worst('rms_xte_m'):6.1f}  "
                  f"{100 * worst('max_xte_m'):6.1f}  {100 * lane:6.1f} %  "
                  f"{worst('stopped_past_end_m'):9.2f}  {lanes:>5}  {','.join(misses) or '-'}")
    return failed

if __name__ == "__main__":
    raise SystemExit(main())
