"""``paddypilot synth``: a labelled synthetic paddy dataset."""

from __future__ import annotations

import argparse
from pathlib import Path

from paddypilot.companion.desk.common import (
    add_parallel_options,
    add_renamed,
    parse_size,
    progress,
    sim_level,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "synth", help=SUBCOMMANDS["synth"],
        description="Render synthetic paddy frames with exact ground truth (label format v1): "
        "NNNN.jpg + NNNN.json per frame and an index.json. Deterministic for a seed.",
        epilog="example: paddypilot synth out/strong --frames 100 --level strong --seed 7 "
        "--overlay out/strong-truth")
    p.add_argument("outdir", type=Path, help="folder to write (created if missing)")
    p.add_argument("--frames", type=int, default=100, help="number of frames (default 100)")
    p.add_argument("--level", type=sim_level, metavar="LEVEL", default="moderate",
                   help="interference level, as in the paper (default moderate)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--size", type=parse_size, default=(640, 480), help="WxH (default 640x480)")
    p.add_argument("--hfov", type=float, default=60.0, help="horizontal field of view, deg")
    p.add_argument("--camera-height", type=float, default=1.5, help="metres above the water")
    p.add_argument("--pitch", type=float, default=60.0,
                   help="camera depression below horizontal, deg (90 = straight down)")
    p.add_argument("--overlay", type=Path, metavar="OUTDIR",
                   help="also write OUTDIR/NNNN.png per frame with the truth drawn")
    add_renamed(p, n="--frames")
    add_parallel_options(p, "frames")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from functools import partial

    from paddypilot.companion.desk.parallel import ordered_map
    from paddypilot.sim.dataset import SynthCamera, synth_dataset

    if args.frames < 1:
        raise SystemExit("synth: --frames must be >= 1")
    cam = SynthCamera(hfov_deg=args.hfov, height_m=args.camera_height, pitch_deg=args.pitch)
    w, h = args.size
    try:
        paths = synth_dataset(args.outdir, args.frames, args.level, args.seed, w, h, args.overlay,
                              cam, partial(ordered_map, workers=args.workers,
                                           scheduler=args.scheduler))
        for _ in progress(paths, args.frames, f"synth {args.level}", args.quiet):
            pass
    except ValueError as e:
        raise SystemExit(f"synth: {e}") from None
    print(f"wrote {args.frames} frames ({args.level}, {w}x{h}, seed {args.seed}) to {args.outdir}")
    return 0
