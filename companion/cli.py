"""The ``paddypilot`` command line. Each sub-command lives in one ``_cmd_*`` function."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from sim.levels import LEVELS


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480, got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"size must be at least 16x16, got {text!r}")
    return w, h


def _progress(iterable, total: int, desc: str, quiet: bool = False):  # type: ignore[no-untyped-def]
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit="frame", disable=quiet, file=sys.stderr)


# -- synth ---------------------------------------------------------------------------------
def _add_synth(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "synth", help="render a labelled synthetic paddy dataset",
        description="Render synthetic paddy frames with exact ground truth (label format v1): "
        "NNNN.jpg + NNNN.json per frame and an index.json. Deterministic for a seed.",
        epilog="example: paddypilot synth out/strong --n 100 --level strong --seed 7 --overlay")
    p.add_argument("outdir", type=Path, help="folder to write (created if missing)")
    p.add_argument("--n", type=int, default=100, help="number of frames (default 100)")
    p.add_argument("--level", choices=LEVELS, default="moderate",
                   help="interference level, as in the paper (default moderate)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--size", type=parse_size, default=(640, 480), help="WxH (default 640x480)")
    p.add_argument("--hfov", type=float, default=60.0, help="horizontal field of view, deg")
    p.add_argument("--camera-height", type=float, default=1.5, help="metres above the water")
    p.add_argument("--pitch", type=float, default=60.0,
                   help="camera depression below horizontal, deg (90 = straight down)")
    p.add_argument("--overlay", action="store_true",
                   help="also write overlay/NNNN.png with the truth drawn")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_synth)


def _cmd_synth(args: argparse.Namespace) -> int:
    from sim.dataset import SynthCamera, synth_dataset

    if args.n < 1:
        raise SystemExit("synth: --n must be >= 1")
    cam = SynthCamera(hfov_deg=args.hfov, height_m=args.camera_height, pitch_deg=args.pitch)
    w, h = args.size
    paths = synth_dataset(args.outdir, args.n, args.level, args.seed, w, h, args.overlay, cam)
    for _ in _progress(paths, args.n, f"synth {args.level}", args.quiet):
        pass
    print(f"wrote {args.n} frames ({args.level}, {w}x{h}, seed {args.seed}) to {args.outdir}")
    return 0


# -- demo ----------------------------------------------------------------------------------
def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the first thing to run: a synthetic dataset per level",
                       description="Render a small synthetic dataset of each interference "
                       "level with truth overlays and print where it went.")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument("--n", type=int, default=8, help="frames per level (default 8)")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    from sim.dataset import synth_dataset

    for level in LEVELS:
        out = args.out / level
        for _ in _progress(synth_dataset(out, args.n, level, seed=1, overlay=True), args.n,
                           f"demo {level}"):
            pass
        print(f"{level:>9}: {args.n} frames in {out}/, truth drawn in {out}/overlay/")
    return 0


# -----------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="paddypilot",
        description="Steer a boat along rice-paddy crop rows: detect rows in camera frames "
        "(Yu et al., Remote Sens. 2021, 13, 901) and guide an ArduPilot/PX4 autopilot over "
        "MAVLink.",
        epilog="Run 'paddypilot COMMAND --help' for the options of a command.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_add_synth, _add_demo):
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
