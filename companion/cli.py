"""The ``paddypilot`` command line. Each sub-command lives in one ``_cmd_*`` function."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from paddypilot.sim.levels import LEVELS

if TYPE_CHECKING:
    from paddypilot.vision import DetectorConfig


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480, got {text!r}") from None
    if w < 2 or h < 2:
        raise argparse.ArgumentTypeError(f"size must be at least 2x2, got {text!r}")
    return w, h


def _progress(iterable, total: int, desc: str, quiet: bool = False,  # type: ignore[no-untyped-def]
              unit: str = "frame"):
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=quiet, file=sys.stderr)


def _add_parallel_options(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help=f"processes over the {what} (default: this machine's cores; 1 = "
                   "in this process); results identical and in the same order")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask distributed cluster instead (tcp://HOST:8786; "
                   "needs paddypilot[cluster] on this machine and every worker)")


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
    _add_parallel_options(p, "frames")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_synth)


def _cmd_synth(args: argparse.Namespace) -> int:
    from functools import partial

    from paddypilot.companion.parallel import ordered_map
    from paddypilot.sim.dataset import SynthCamera, synth_dataset

    if args.n < 1:
        raise SystemExit("synth: --n must be >= 1")
    cam = SynthCamera(hfov_deg=args.hfov, height_m=args.camera_height, pitch_deg=args.pitch)
    w, h = args.size
    try:
        paths = synth_dataset(args.outdir, args.n, args.level, args.seed, w, h, args.overlay,
                              cam, partial(ordered_map, workers=args.workers,
                                           scheduler=args.scheduler))
        for _ in _progress(paths, args.n, f"synth {args.level}", args.quiet):
            pass
    except ValueError as e:
        raise SystemExit(f"synth: {e}") from None
    print(f"wrote {args.n} frames ({args.level}, {w}x{h}, seed {args.seed}) to {args.outdir}")
    return 0


# -- detect --------------------------------------------------------------------------------
def image_paths(inputs: Sequence[Path]) -> list[Path]:
    """Files as given, and the images inside folders (sorted); missing paths kept so
    that they are reported as unreadable, not silently dropped."""
    from paddypilot.companion.sources import IMAGE_SUFFIXES

    out: list[Path] = []
    for p in inputs:
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        else:
            out.append(p)
    return out


def _add_detector_options(p: argparse.ArgumentParser, many_methods: bool = False) -> None:
    from paddypilot.vision import METHODS
    from paddypilot.vision.detector import CLUSTERINGS
    from paddypilot.vision.indices import INDICES

    if many_methods:
        p.add_argument("--method", action="append", choices=METHODS, dest="methods",
                       help="threshold method; repeat to compare (default: otsu3 and otsu2)")
    else:
        p.add_argument("--method", choices=METHODS, default=None,
                       help="auto (default): 3 classes when green distractors are present, "
                       "else 2; otsu3: the paper's treble-classification Otsu; otsu2: "
                       "the paper's 'traditional' typical Otsu")
    p.add_argument("--index", choices=INDICES, default=None,
                   help="grey-level index (default exg, as in the paper)")
    p.add_argument("--clustering", choices=CLUSTERINGS, default=None,
                   help="pencil (default): rows as lines through one vanishing point all "
                   "feature points vote for; paper: the paper's vertical clustering")
    p.add_argument("--config", type=Path, default=None,
                   help="TOML file whose [detector] section sets any DetectorConfig field")


def detector_config(args: argparse.Namespace, method: str | None = None):  # type: ignore[no-untyped-def]
    """DetectorConfig from --config, then --method / --index / --clustering on top."""
    from dataclasses import replace

    from paddypilot.companion.config import load_config

    cfg = load_config(args.config).detector if args.config else None
    from paddypilot.vision import DetectorConfig

    cfg = cfg or DetectorConfig()
    overrides = {}
    m = method or getattr(args, "method", None)
    if m:
        overrides["method"] = m
    if args.index:
        overrides["index"] = args.index
    if getattr(args, "clustering", None):
        overrides["clustering"] = args.clustering
    return replace(cfg, **overrides)


def _add_detect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "detect", help="detect crop rows in images",
        description="Run the crop-row detector on images or folders of images. Prints a "
        "summary line per image, or with --json one JSON object per image per line: "
        '{"image", "width", "height", "ms", "rows": [{"x_top", "x_bottom", "points"}], '
        '"guidance": {"x_top", "x_bottom"} or null}; x_top is x at y = 0, x_bottom at '
        "y = H - 1. Unreadable files are reported and skipped; the exit code is 1 if any.",
        epilog="example: paddypilot detect field/*.jpg --json --overlay out/overlay")
    p.add_argument("inputs", nargs="+", type=Path, metavar="IMAGE_OR_DIR")
    _add_detector_options(p)
    p.add_argument("--json", action="store_true", help="JSON Lines on stdout")
    p.add_argument("--overlay", type=Path, metavar="OUTDIR",
                   help="write NAME.png per image with points, clusters, rows and guidance")
    _add_parallel_options(p, "images")
    p.set_defaults(func=_cmd_detect)


@dataclass(frozen=True)
class DetectImage:
    """The work of one image of ``detect``: its JSON record or summary line (None if
    unreadable), and its overlay written where asked."""

    config: DetectorConfig
    as_json: bool
    overlay_dir: Path | None

    def __call__(self, path: Path) -> str | None:
        import json

        import cv2

        from paddypilot.companion.evaluate import detector_for
        from paddypilot.vision.overlay import draw_detection

        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            return None
        r = detector_for(self.config).detect(img)
        if self.overlay_dir is not None:
            cv2.imwrite(str(self.overlay_dir / (path.stem + ".png")),
                        draw_detection(img, r, True))
        if self.as_json:
            return json.dumps({
                "image": str(path), "width": r.width_px, "height": r.height_px,
                "ms": round(r.total_ms, 3), "rows": [row.as_dict() for row in r.rows],
                "guidance": r.guidance.as_dict() if r.guidance else None})
        g = (f"guidance x {r.guidance.x_bottom:.1f} px at the bottom" if r.guidance
             else "no guidance line")
        return f"{path}: {len(r.rows)} rows, {g}, {r.method}, {r.total_ms:.1f} ms"


def _cmd_detect(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from paddypilot.companion.parallel import ordered_map

    cfg = detector_config(args)
    if args.overlay:
        cfg = replace(cfg, keep_debug=True)
        args.overlay.mkdir(parents=True, exist_ok=True)
    paths = image_paths(args.inputs)
    task = DetectImage(cfg, args.json, args.overlay)
    failed = 0
    try:
        lines = ordered_map(task, paths, args.workers, args.scheduler)
        for path, line in zip(paths, lines, strict=True):
            if line is None:
                failed += 1
                print(f"detect: cannot read {path} (missing, not an image, or corrupt); "
                      "skipped", file=sys.stderr)
                continue
            print(line, flush=True)
    except ValueError as e:
        raise SystemExit(f"detect: {e}") from None
    return 1 if failed else 0


# -- evaluate ------------------------------------------------------------------------------
def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate", help="accuracy on a labelled dataset (the paper's Tables 2-4)",
        description="Per condition and method: mean theta (Eq. 28, deg) and d-bar (Eq. "
        "29-31, px) over matched rows, row recall and precision (a detection matches a "
        "true row when its d-bar is under 0.3 x the local row spacing), and the share of "
        "frames whose guidance line is within that tolerance.",
        epilog="example: paddypilot evaluate out/strong --method otsu3 --method otsu2")
    p.add_argument("dataset", type=Path, help="folder of images + label JSONs")
    _add_detector_options(p, many_methods=True)
    _add_parallel_options(p, "frames")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    import json

    from paddypilot.companion.evaluate import evaluate, format_table

    methods = args.methods or ["otsu3", "otsu2"]
    try:
        run = evaluate(args.dataset, methods, detector_config(args, methods[0]),
                       args.workers, args.scheduler)
        first = next(run)
        tallies = first[2]  # updated in place by every later step of the run
        for _ in _progress(run, first[1], "evaluate", args.quiet or args.json):
            pass
    except ValueError as e:
        raise SystemExit(f"evaluate: {e}") from None
    if args.json:
        print(json.dumps({f"{c}/{m}": t.summary() for (c, m), t in sorted(tallies.items())},
                         indent=1))
    else:
        print(format_table(tallies))
    unreadable = sum(t.unreadable for t in tallies.values())
    return 1 if unreadable else 0


# -- bench ---------------------------------------------------------------------------------
def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench", help="detector speed per stage, with same-run baselines",
        description="Single-threaded per-stage median and p95 times of the detector on "
        "rendered frames, and the 3-class threshold search against OpenCV's Otsu and "
        "scikit-image's threshold_multiotsu on the same images, as ratios.")
    p.add_argument("--size", type=parse_size, default=(640, 480), help="WxH (default 640x480)")
    p.add_argument("--frames", type=int, default=30, help="frames (default 30)")
    p.add_argument("--level", choices=LEVELS, default="moderate")
    p.add_argument("--suite", action="store_true",
                   help="also the speed goals' ratios: detect over a grey+Otsu pass for "
                   "every level (and each --dataset), the tail, 320x240 over 640x480")
    p.add_argument("--dataset", action="append", default=[], type=Path, metavar="DIR",
                   help="a labelled folder for --suite (e.g. crdld-train); repeatable")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_cmd_bench)


def _cmd_bench(args: argparse.Namespace) -> int:
    import json

    from paddypilot.companion.bench import format_bench, format_suite, run_bench, run_suite

    for d in args.dataset:
        if not d.is_dir():
            raise SystemExit(f"bench: --dataset {d}: no such folder")
    r = run_bench(args.size[0], args.size[1], args.frames, args.level)
    suite = run_suite(args.frames, datasets=tuple(map(str, args.dataset))) if args.suite \
        else None
    if args.json:
        print(json.dumps(r | ({"suite": suite} if suite else {}), indent=1))
    else:
        print(format_bench(r))
        if suite:
            print(format_suite(suite))
    return 0


# -- calibrate -----------------------------------------------------------------------------
def _add_calibrate(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion import calibrate, footage_calibration

    p = sub.add_parser(
        "calibrate", help="camera intrinsics from chessboard photos, or its mounting from "
        "footage of the rows -> [camera] TOML",
        description="Calibrate the camera from photos of a printed chessboard and write a "
        "[camera] section for paddypilot.toml. " + (calibrate.__doc__ or "").split("\n\n", 1)[1]
        + "\nOr, with --from-footage, the mounting: "
        + (footage_calibration.__doc__ or "").split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  paddypilot calibrate shots/*.jpg --board 9x6 --square-mm 25 "
        "--out camera.toml\n  paddypilot calibrate --from-footage lane.mp4 --height 0.9 "
        "--intrinsics camera.toml --out paddypilot.toml")
    p.add_argument("images", nargs="*", type=Path, metavar="IMAGE_OR_DIR",
                   help="chessboard photos")
    p.add_argument("--board", type=parse_size, default=(9, 6), metavar="COLSxROWS",
                   help="inner corners of the chessboard (default 9x6)")
    p.add_argument("--square-mm", type=float, default=25.0, help="square size (default 25)")
    p.add_argument("--from-footage", type=Path, metavar="VIDEO_OR_DIR",
                   help="estimate pitch, roll and row spacing (or height) from a recording "
                   "of the rows, taken with the camera mounted")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--height", type=float, metavar="M",
                        help="lens height above the water, m (gives the row spacing)")
    length.add_argument("--row-spacing", type=float, metavar="M",
                        help="distance between the rows, m (gives the height)")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--intrinsics", type=Path, metavar="TOML",
                        help="a [camera] section with fx_px... ('calibrate' from a "
                        "chessboard) or hfov_deg")
    source.add_argument("--hfov", type=float, metavar="DEG",
                        help="horizontal field of view, when there is no calibration")
    p.add_argument("--feature-height", type=float, default=0.0, metavar="M",
                   help="height of the crop's foliage above the water, m: what the rows "
                   "are seen at (default 0)")
    p.add_argument("--out", type=Path, help="write the section here (default: print it)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_calibrate)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from paddypilot.companion.calibrate import calibrate, camera_section

    if args.from_footage is not None:
        return _calibrate_from_footage(args)
    if not args.images:
        raise SystemExit("calibrate: give chessboard photos, or --from-footage VIDEO_OR_DIR")
    try:
        c = calibrate(image_paths(args.images), args.board[0], args.board[1],
                      args.square_mm / 1000.0)
    except ValueError as e:
        raise SystemExit(f"calibrate: {e}") from None
    for r in c.images_rejected:
        print(f"calibrate: skipped {r}", file=sys.stderr)
    text = camera_section(c)
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out} (RMS {c.rms_px:.3f} px from {c.images_used} images); "
              "now measure and fill in height_m and pitch_deg")
    else:
        print(text, end="")
    return 0


def _calibrate_from_footage(args: argparse.Namespace) -> int:
    from paddypilot.companion.footage_calibration import (
        FootageCalibration,
        calibrate_from_footage,
        intrinsics_from_hfov,
        intrinsics_from_toml,
    )

    if args.images:
        raise SystemExit("calibrate: --from-footage takes no chessboard photos")
    if args.height is None and args.row_spacing is None:
        raise SystemExit("calibrate --from-footage: give --height M (the lens above the "
                         "water) or --row-spacing M (the rows' spacing), the one you know")
    if args.intrinsics is None and args.hfov is None:
        raise SystemExit("calibrate --from-footage: give --intrinsics camera.toml (from "
                         "'paddypilot calibrate' with a chessboard) or --hfov DEG")
    for name in ("height", "row_spacing", "hfov"):
        v = getattr(args, name)
        if v is not None and v <= 0:
            raise SystemExit(f"calibrate: --{name.replace('_', '-')} must be > 0, got {v}")
    try:
        intrinsics = intrinsics_from_toml(args.intrinsics) if args.intrinsics else \
            intrinsics_from_hfov(args.hfov)
        result = FootageCalibration(args.from_footage, intrinsics)
        run = calibrate_from_footage(args.from_footage, intrinsics, height_m=args.height,
                                     row_spacing_m=args.row_spacing,
                                     plane_height_m=args.feature_height, result=result)
        bar = None
        for done, total in run:
            if bar is None:
                bar = _progress(None, total or None, "calibrate", args.quiet)
            bar.update(done - bar.n)
        if bar is not None:
            bar.close()
    except ValueError as e:
        raise SystemExit(f"calibrate: {e}") from None
    text = result.section(args.feature_height)
    m = result.mount
    assert m is not None
    summary = (f"pitch {m.pitch_deg:.2f} +- {m.pitch_sd_deg:.2f} deg, roll {m.roll_deg:.2f} "
               f"+- {m.roll_sd_deg:.2f} deg, row spacing {m.row_spacing_m:.3f} m, height "
               f"{m.height_m:.3f} m, from {m.frames} of {result.frames_read} frames")
    if args.out:
        args.out.write_text(text)
        print(f"wrote {args.out}: {summary}")
    else:
        print(text, end="")
        print(f"calibrate: {summary}", file=sys.stderr)
    return 0


# -- run ------------------------------------------------------------------------------------
def _add_run(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.link import OUTPUTS

    p = sub.add_parser(
        "run", help="the companion: camera in, MAVLink guidance out",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Detect crop rows in the camera's frames and steer the autopilot along "
        "the lane between them.\n\nGuidance messages are sent only while the autopilot is "
        "armed and in GUIDED (PX4: OFFBOARD); otherwise, and always with --dry-run, the "
        "companion runs in advisory mode (detects, logs, telemeters, sends no setpoint). "
        "When the rows are lost it commands zero speed; when the autopilot's heartbeat is "
        "lost it stops commanding. It never changes the mode and never arms: the operator "
        "does, from the ground station.\n\nSet on the autopilot (ArduPilot Rover/boat): the "
        "companion's TELEM port SERIALn_PROTOCOL = 2 (MAVLink 2) and SERIALn_BAUD to match; "
        "a rover stops (a boat station-keeps) 3 s after the last setpoint, which is the only "
        "autopilot-side "
        "guard when no ground station is connected: the GCS failsafe ignores companion "
        "heartbeats unless MAV_GCS_SYSID (SYSID_MYGCS on older firmware) names the "
        "companion's system.",
        epilog="examples:\n"
        "  paddypilot run --source 0 --mavlink /dev/ttyAMA0,921600 --config paddypilot.toml\n"
        "  paddypilot run --source field.mp4 --mavlink udpin:0.0.0.0:14550 --dry-run\n"
        "  paddypilot run --source synthetic:field.toml --mavlink udpout:127.0.0.1:14551")
    p.add_argument("--source", help="camera index, /dev/videoN, stream URL, video file, image "
                   "folder or glob, or synthetic:FIELD.toml (default 0)")
    p.add_argument("--mavlink", help="pymavlink connection string: udpin:HOST:PORT, "
                   "udpout:HOST:PORT, tcp:HOST:PORT or /dev/ttyX,BAUD")
    p.add_argument("--config", type=Path, help="paddypilot.toml ([run], [camera], "
                   "[detector], [guidance]); options given here override it")
    p.add_argument("--output", choices=OUTPUTS,
                   help="guidance message kind (default attitude: SET_ATTITUDE_TARGET heading "
                   "+ thrust)")
    p.add_argument("--rate", type=float, dest="command_rate_hz", help="command rate, Hz")
    p.add_argument("--dry-run", action="store_true", default=None,
                   help="never send a guidance message")
    p.add_argument("--fps", type=float, dest="source_fps", help="replay rate of files/folders")
    p.add_argument("--loop", action="store_true", default=None, dest="loop_source",
                   help="loop a file or folder (soak runs)")
    p.add_argument("--log-dir", help="folder of the telemetry logs (default runs/)")
    p.add_argument("--tlog", action="store_true", default=None, help="also write a .tlog")
    p.add_argument("--record", action="store_true", default=None,
                   help="keep raw and annotated video beside the log")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--preview", metavar="HOST:PORT",
                   help="serve a read-only live page (annotated MJPEG stream and figures) "
                   "for setting up the camera, e.g. 127.0.0.1:8080; 0.0.0.0:8080 to reach "
                   "it from another device")
    _add_coverage_options(p)
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.set_defaults(func=_cmd_run)


def _add_coverage_options(p: argparse.ArgumentParser, demo: bool = False) -> None:
    """The [coverage] options: a pass over the field, lane after lane."""
    g = p.add_argument_group(
        "field pass ([coverage])",
        "At the end of a lane's rows, run into the headland, turn into the next lane, find "
        "its rows and follow it; after the last lane stop and hold. The turn is a U-turn "
        "when lane-step x row spacing is at least twice the turn radius, else a bulb turn "
        "(it needs --headland metres past the rows' end).")
    g.add_argument("--lanes", type=int, default=None,
                   help="lanes to follow (default 1: stop at the end of the first)")
    g.add_argument("--lane-step", type=int, default=None,
                   help="lanes from one followed lane to the next (default 1)")
    g.add_argument("--first-turn", choices=("right", "left"), default=None,
                   help="side of the first turn; the turns alternate (default right)")
    g.add_argument("--headland", type=float, dest="headland_m", default=None,
                   help="room past the rows' end for the turn, m (default 5)")
    g.add_argument("--turn-radius", type=float, dest="turn_radius_m", default=None,
                   help="radius the turn is planned with, m (default 1.3: the twin's and "
                   "SITL motorboat's tightest 0.97 m with a margin)")
    if not demo:
        g.add_argument("--start-lane", type=int, default=None,
                       help="resume an interrupted pass in this lane (1 = the first; put the "
                       "boat in it, headed the way it is followed)")


def _coverage(base, args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """[coverage] from the config with the command line's options on top."""
    from dataclasses import replace

    keys = {"lanes": "lanes", "lane_step": "lane_step", "first_turn": "first_turn",
            "headland_m": "headland_m", "turn_radius_m": "turn_radius_m"}
    over = {k: getattr(args, a) for k, a in keys.items() if getattr(args, a, None) is not None}
    if getattr(args, "start_lane", None) is not None:
        lanes = over.get("lanes", base.lanes)
        if not 1 <= args.start_lane <= lanes:
            raise ValueError(f"--start-lane must be a lane of the pass, 1 to {lanes}, got "
                             f"{args.start_lane}")
        over["start_lane"] = args.start_lane - 1
    return replace(base, **over)


def _warn_if_the_stop_outruns_the_view(camera, guidance) -> None:  # type: ignore[no-untyped-def]
    """Tell the operator, before anything moves, when the boat cannot stop within the
    camera's view (an end of the rows comes into sight only there), and what speed can."""
    import math

    from paddypilot.guidance.pipeline import (
        speed_stopping_within_m,
        stopping_distance_m,
        view_reach_m,
    )

    stop = stopping_distance_m(guidance.cruise_speed_m_s, guidance)
    reach = view_reach_m(camera, guidance.feature_height_m)
    if stop <= reach:
        return
    fits = math.floor(speed_stopping_within_m(reach, guidance) * 10) / 10
    print(f"run: warning: at cruise_speed_m_s {guidance.cruise_speed_m_s:g} the boat needs "
          f"{stop:.1f} m to stop and the camera sees {reach:.1f} m ahead: it may run "
          f"{stop - reach:.1f} m past the rows' end. Lower [guidance] cruise_speed_m_s to "
          f"{fits:.1f} or pitch the camera up.", file=sys.stderr)


def _cmd_run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from paddypilot.companion.config import Config, ConfigError, load_config
    from paddypilot.companion.link import MavLink
    from paddypilot.companion.run import (
        Companion,
        RunConfig,
        header,
        install_signal_handlers,
        link_config,
        new_log_path,
    )
    from paddypilot.companion.sources import open_source
    from paddypilot.companion.telemetry_log import TelemetryLog
    from paddypilot.guidance import GuidanceConfig
    from paddypilot.vision import DetectorConfig

    cfg = load_config(args.config) if args.config else Config(DetectorConfig(), None,
                                                              GuidanceConfig(), RunConfig())
    keys = ("source", "output", "command_rate_hz", "dry_run", "source_fps",
            "loop_source", "log_dir", "tlog")
    overrides = {k: getattr(args, k) for k in keys if getattr(args, k) is not None}
    try:
        if args.mavlink is not None:
            overrides["link"] = replace(cfg.run.link, connection=args.mavlink)
        run = replace(cfg.run, **overrides)
    except ValueError as e:
        raise ConfigError(f"[run]: {e}") from None
    try:
        coverage = _coverage(cfg.coverage, args)
        coverage.check_fits(cfg.guidance.row_spacing_m)
    except ValueError as e:
        raise ConfigError(f"[coverage]: {e}") from None
    log_path = new_log_path(run.log_dir)
    link = MavLink(link_config(run, log_path))
    try:
        source = open_source(run.source, fps=run.source_fps, loop=run.loop_source,
                             pose_provider=link.vehicle.latest)
    except ValueError as e:
        link.close()
        raise SystemExit(f"run: {e}") from None
    camera = source.camera
    if camera is None:
        if cfg.camera is None:
            link.close()
            raise SystemExit("run: the camera is not configured: add a [camera] section with "
                             "its intrinsics ('paddypilot calibrate') and the measured "
                             "height_m and pitch_deg to the --config file")
        camera = cfg.camera.model()
    _warn_if_the_stop_outruns_the_view(camera, cfg.guidance)
    preview = None
    if args.preview:
        from paddypilot.companion.preview import Preview, parse_address

        try:
            host, port = parse_address(args.preview)
            preview = Preview(host, port)
        except (ValueError, OSError) as e:
            source.close()
            link.close()
            raise SystemExit(f"run: --preview: {e}") from None
        print(f"paddypilot run: preview on http://{host}:{port}/", file=sys.stderr)
    recorder = None
    if args.record or run.record:
        from paddypilot.companion.record import VideoRecorder

        recorder = VideoRecorder(log_path, fps=run.source_fps or 10.0)
    log = TelemetryLog(log_path, header(run, camera, cfg.detector, cfg.guidance, coverage),
                       max_bytes=int(run.log_max_mb * (1 << 20)))
    comp = Companion(run, source, link, camera, cfg.detector, cfg.guidance, log=log,
                     status_stream=None if args.quiet else sys.stderr, recorder=recorder,
                     preview=preview, coverage=coverage)
    install_signal_handlers(comp)
    print(f"paddypilot run: source {run.source}, autopilot {run.link.connection}, output "
          f"{run.output}{' (dry run)' if run.dry_run else ''}; log {log_path}", file=sys.stderr)
    return comp.run(args.duration)


# -- config ----------------------------------------------------------------------------------
def _add_config(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="write a commented paddypilot.toml, or check one",
                       description="--init writes every option with its default and a "
                       "comment; --check validates a file (unknown keys, wrong types, "
                       "impossible values) and says what is wrong.",
                       epilog="examples: paddypilot config --init paddypilot.toml; "
                       "paddypilot config --check paddypilot.toml")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--init", type=Path, metavar="FILE", help="write the template ('-': print)")
    g.add_argument("--check", type=Path, metavar="FILE", help="validate a configuration file")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=_cmd_config)


def _cmd_config(args: argparse.Namespace) -> int:
    from paddypilot.companion.config import load_config
    from paddypilot.companion.config_template import template

    if args.init is not None:
        if str(args.init) == "-":
            print(template(), end="")
            return 0
        if args.init.exists() and not args.force:
            raise SystemExit(f"config: {args.init} exists; use --force to overwrite it")
        args.init.write_text(template())
        print(f"wrote {args.init}: set [camera] height_m and pitch_deg before a real run")
        return 0
    cfg = load_config(args.check)  # raises ConfigError with the key and the value
    note = "" if cfg.camera is not None else " (no [camera] yet: needed for 'run' on a vehicle)"
    print(f"{args.check}: valid{note}")
    return 0


# -- replay ------------------------------------------------------------------------------------
def _add_replay(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion import replay

    p = sub.add_parser(
        "replay", help="detection and guidance offline on a recorded video or frame folder",
        description=(replay.__doc__ or "").split("\n\n", 1)[1].replace("\n", " "),
        epilog="example: paddypilot replay field.mp4 --config paddypilot.toml "
        "--overlay out/annotated.mp4")
    p.add_argument("recording", type=Path, nargs="+", metavar="VIDEO_OR_DIR",
                   help="one recording, or many (each replayed on its own, in parallel)")
    p.add_argument("--config", type=Path, help="paddypilot.toml ([camera], [detector], "
                   "[guidance])")
    p.add_argument("--synthetic-camera", action="store_true",
                   help="use the synthetic camera of sim/ (for recordings of the simulator)")
    p.add_argument("--fps", type=float, help="frame rate of a folder (default 10) or "
                   "override of a video's")
    p.add_argument("--log", type=Path, help="telemetry log to write (default: beside the "
                   "recording, NAME.replay.jsonl)")
    p.add_argument("--overlay", type=Path, metavar="OUT.mp4", help="annotated video")
    _add_parallel_options(p, "recordings")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_replay)


def _cmd_replay(args: argparse.Namespace) -> int:
    from paddypilot.companion.config import load_config
    from paddypilot.companion.parallel import ordered_map
    from paddypilot.companion.replay import (
        ReplayFile,
        TrackingStats,
        recorded_frames,
        replay,
        replay_log_path,
    )
    from paddypilot.guidance import GuidanceConfig
    from paddypilot.vision import DetectorConfig

    cfg = load_config(args.config) if args.config else None
    if args.synthetic_camera:
        from paddypilot.sim.world import synthetic_camera

        camera = synthetic_camera()
    elif cfg is not None and cfg.camera is not None:
        camera = cfg.camera.model()
    else:
        raise SystemExit("replay: give --config with a [camera] section (or "
                         "--synthetic-camera for recordings of the simulator)")
    detector = cfg.detector if cfg else DetectorConfig()
    guidance = cfg.guidance if cfg else GuidanceConfig()
    recordings: list[Path] = args.recording
    if len(recordings) > 1:
        if args.log or args.overlay:
            raise SystemExit("replay: --log and --overlay name one output: give one "
                             "recording (with many, each log goes beside its recording)")
        task = ReplayFile(camera, detector, guidance, args.fps)
        try:
            counts = ordered_map(task, recordings, args.workers, args.scheduler)
            done = sum(_progress(counts, len(recordings), "replay", args.quiet, "recording"))
        except ValueError as e:
            raise SystemExit(f"replay: {e}") from None
        print(f"replayed {done} frames of {len(recordings)} recordings; logs beside them "
              f"(NAME.replay.jsonl)")
        return 0
    recording = recordings[0]
    log = args.log or replay_log_path(recording)
    stats = TrackingStats()
    try:
        _, _, total = recorded_frames(recording, args.fps)
        run = replay(recording, camera, log, args.overlay, detector, guidance, args.fps,
                     stats)
        done = 0
        for count in _progress(run, total, "replay", args.quiet):
            done = count
    except ValueError as e:
        raise SystemExit(f"replay: {e}") from None
    video = f", video {args.overlay}" if args.overlay else ""
    print(f"replayed {done} frames; log {log}{video}")
    print(stats.describe())
    return 0


# -- report ------------------------------------------------------------------------------------
def _add_report(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report", help="summary, plots and an HTML page of a run's telemetry log",
        description="Read a telemetry log (run, replay or demo) and write PNG plots (errors "
        "over time with the guidance state, trajectory over the rows, latency histogram, "
        "confidence), summary.json and a self-contained index.html.",
        epilog="example: paddypilot report runs/run-20261212-101500.jsonl --out report/")
    p.add_argument("log", type=Path, metavar="RUN.jsonl")
    p.add_argument("--out", type=Path, help="folder (default: RUN.report/ beside the log)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args: argparse.Namespace) -> int:
    import json

    from paddypilot.companion.report import build_report, format_text, summarise_log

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


# -- demo ------------------------------------------------------------------------------------
def _add_demo(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion import demo

    p = sub.add_parser(
        "demo", help="the whole loop on a laptop: simulated boat, camera and autopilot",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run a closed-loop scenario: GUIDED, arm, follow the lane to the end of "
        "the rows, stop, and print a summary (true cross-track error, time in lane, "
        "detection rate, latency, command rate); writes the telemetry log and a plot.\n\n"
        + (demo.__doc__ or "").split("\n\n", 1)[1],
        epilog="examples:\n  paddypilot demo\n  paddypilot demo --level strong --distance 20 "
        "--json\n  paddypilot demo --autopilot sitl --current 0.15   # starts ArduPilot SITL\n"
        "  paddypilot demo --autopilot tcp:127.0.0.1:5760 --operator tcp:127.0.0.1:5762\n"
        "                                    # an autopilot started by hand")
    p.add_argument("--level", choices=LEVELS, default="moderate")
    p.add_argument("--distance", type=float, default=40.0, help="metres of rows (default 40)")
    p.add_argument("--speed", type=float, default=0.8, help="cruise speed, m/s (default 0.8)")
    p.add_argument("--row-spacing", type=float, default=None, metavar="M",
                   help="distance between the field's crop rows, m (default: --config's "
                   "[guidance] row_spacing_m, else 0.30)")
    p.add_argument("--start-offset", type=float, default=None,
                   help="start this far right of the lane centre, m (default: a third of "
                   "the row spacing, 0.10 at 0.30)")
    p.add_argument("--start-heading", type=float, default=8.0,
                   help="start turned this far right of the rows, deg (default 8)")
    p.add_argument("--speedup", type=float, default=None,
                   help="cap simulated time at this many times real time (default: as fast "
                   "as the machine goes; results do not depend on it)")
    p.add_argument("--camera-fps", type=float, default=10.0, help="synthetic camera rate")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--current", type=float, default=0.0, metavar="M_S",
                   help="a water current, m/s (default 0); across the rows unless "
                   "--current-from says otherwise")
    p.add_argument("--current-from", choices=("right", "left", "ahead", "behind"),
                   default="right", help="where the current comes from, seen from the boat "
                   "in the first lane: a side (across the rows), or ahead / behind (along "
                   "them; the lanes of a pass then alternate head and following current); "
                   "default right")
    p.add_argument("--calm", action="store_true",
                   help="no wind and no waves (default: motorboat.parm's wind 3 m/s and "
                   "waves, on the twin as on SITL)")
    p.add_argument("--autopilot", metavar="CONNECTION",
                   help="run against an external autopilot instead, in real time: a "
                   "pymavlink connection string, or 'sitl' to start ArduPilot Rover SITL "
                   "(../shared/sitl or $PADDYPILOT_SITL) in a private network namespace")
    p.add_argument("--sitl-param", action="append", default=[], metavar="SIM_NAME=VALUE",
                   help="with --autopilot sitl: a simulator parameter of the world (SIM_*, "
                   "e.g. SIM_GPS1_NOISE=0.5, SIM_WIND_DIR=90); repeat for more")
    p.add_argument("--operator", metavar="CONNECTION",
                   help="with --autopilot CONNECTION: a second link of the autopilot (e.g. "
                   "SITL's SERIAL1, tcp:127.0.0.1:5762) on which a simulated operator arms "
                   "and engages GUIDED; without it, engage GUIDED from your ground station "
                   "(the companion never does)")
    p.add_argument("--config", type=Path, help="paddypilot.toml whose [detector] and "
                   "[guidance] the companion uses (the scenario's row spacing and speed go "
                   "on top)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="log and plot folder")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    _add_coverage_options(p, demo=True)
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    import json
    from dataclasses import replace

    from paddypilot.companion.config import load_config
    from paddypilot.companion.demo import Scenario, format_summary, run_builtin, run_external
    from paddypilot.guidance import CoverageConfig

    cfg = load_config(args.config) if args.config else None
    spacing = args.row_spacing if args.row_spacing is not None else \
        cfg.guidance.row_spacing_m if cfg else Scenario.row_spacing_m
    try:
        sc = Scenario(level=args.level, distance_m=args.distance, speed_m_s=args.speed,
                      row_spacing_m=spacing, start_offset_m=args.start_offset,
                      start_heading_deg=args.start_heading,
                      seed=args.seed, speedup=args.speedup, camera_fps=args.camera_fps,
                      current_m_s=args.current, current_from=args.current_from,
                      calm=args.calm, **{k: v for k, v in (
                          ("lanes", args.lanes), ("lane_step", args.lane_step),
                          ("first_turn", args.first_turn), ("headland_m", args.headland_m))
                          if v is not None})
    except ValueError as e:
        raise SystemExit(f"demo: {e}") from None
    if not args.json:
        print(f"demo: {sc.level}, {sc.distance_m:.0f} m of rows {sc.row_spacing_m:.2f} m "
              "apart; building the field...", file=sys.stderr)
    coverage = cfg.coverage if cfg else None
    if args.turn_radius_m is not None:
        coverage = replace(coverage or CoverageConfig(), turn_radius_m=args.turn_radius_m)
    settings = {"detector": cfg.detector if cfg else None,
                "guidance": cfg.guidance if cfg else None, "coverage": coverage}
    try:
        if args.autopilot == "sitl":
            summary = _demo_on_sitl(sc, args, settings)
        elif args.autopilot:
            summary = run_external(sc, args.autopilot, args.out, operator=args.operator,
                                   **settings)
        else:
            summary = run_builtin(sc, args.out, **settings)
    except (TimeoutError, RuntimeError) as e:
        raise SystemExit(f"demo: {e}") from None
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary))
        print(f"  log {args.out / 'run.jsonl'}, plot {args.out / 'demo.png'}")
    return 0


def _demo_on_sitl(sc, args: argparse.Namespace, settings: dict) -> dict:  # type: ignore[no-untyped-def]
    """Start ArduPilot SITL in a private network namespace, run the scenario, stop it."""
    from paddypilot.companion.demo import run_external
    from paddypilot.sim.sitl import SitlConfig, SitlProcess, reexec_in_private_network

    params = sc.sitl_params(-sc.start_heading_deg)
    for item in args.sitl_param:
        name, _, value = item.partition("=")
        if not name.startswith("SIM_") or not value:
            raise SystemExit(f"demo: --sitl-param takes SIM_NAME=VALUE (the simulated world, "
                             f"never the vehicle's settings), got {item!r}")
        try:
            params[name] = float(value)
        except ValueError:
            raise SystemExit(f"demo: --sitl-param {item!r}: not a number") from None
    reexec_in_private_network()  # returns inside the namespace (or re-executes into it)
    # The current is on from the start, across the rows the boat will be laid on (it
    # boots facing north); the demo aims it exactly once the field is laid.
    with SitlProcess(SitlConfig(params=params)) as sitl:
        if not args.json:
            print(f"demo: ArduPilot SITL {sitl.binary} on {sitl.connection}; waiting for "
                  "its EKF (about 45 s)...", file=sys.stderr)
        summary = run_external(sc, sitl.connection, args.out,
                               operator=sitl.connection_for(1), **settings)
    summary["autopilot"] = "sitl"
    return summary


# -- sim ---------------------------------------------------------------------------------------
def _add_sim(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim", help="the simulated autopilot (ArduPilot Rover, boat frame) on a socket",
        description="Run the simulated boat and autopilot in real time (or --speedup x), "
        "speaking MAVLink 2 like ArduPilot Rover. Steer it with 'paddypilot run --source "
        "synthetic:FIELD.toml --mavlink ...' from another terminal; it starts at the lane "
        "entrance of the field, disarmed in MANUAL.",
        epilog="example: paddypilot sim --field field.toml --mavlink udpin:127.0.0.1:14551")
    p.add_argument("--field", type=Path, help="field TOML: [field] and [disturbances] "
                   "(wind, waves, current) of paddypilot.sim.world")
    p.add_argument("--mavlink", default="udpin:127.0.0.1:14551",
                   help="where to listen (default udpin:127.0.0.1:14551)")
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--start-offset", type=float, default=0.10)
    p.add_argument("--start-heading", type=float, default=8.0)
    p.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    p.add_argument("--engage", action="store_true",
                   help="a simulated operator arms the boat and engages GUIDED, from a ground "
                   "station on a link of its own (otherwise do it from yours)")
    p.add_argument("--gcs", metavar="CONNECTION",
                   help="a second link for a ground station (e.g. udpin:127.0.0.1:14552)")
    p.add_argument("--calm", action="store_true", help="no wind and no waves")
    p.add_argument("--current", type=float, default=0.0, metavar="M_S",
                   help="a water current across the rows from their right, m/s")
    p.set_defaults(func=_cmd_sim)


def _cmd_sim(args: argparse.Namespace) -> int:
    import math
    import signal
    import time
    from dataclasses import replace

    from paddypilot.sim.autopilot import SimAutopilot
    from paddypilot.sim.boat import Boat, BoatState
    from paddypilot.sim.clock import SimClock
    from paddypilot.sim.ground_station import GroundStation
    from paddypilot.sim.loopback import free_udp_port
    from paddypilot.sim.world import load_disturbances, load_field

    try:
        placement = load_field(args.field)
        env = load_disturbances(args.field)
    except (OSError, ValueError) as e:
        raise SystemExit(f"sim: {e}") from None
    n0, e0 = placement.to_ned(0.3, args.start_offset)
    state = BoatState(n0, e0, math.radians(placement.row_heading_deg + args.start_heading))
    clock = SimClock()
    if args.calm:
        env = replace(env, wind_m_s=0.0, wave_amplitude_m=0.0)
    if args.current:
        env = replace(env, current_m_s=args.current,
                      current_from_deg=(placement.row_heading_deg + 90.0) % 360.0)
    links = [args.mavlink] + ([args.gcs] if args.gcs else [])
    operator = None
    if args.engage:
        port = free_udp_port()
        links.append(f"udpin:127.0.0.1:{port}")
        operator = GroundStation(f"udpout:127.0.0.1:{port}", clock.now)
    ap = SimAutopilot(links, clock, Boat(state=state, seed=placement.seed, disturbances=env))
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    dt = 0.01
    wall0 = time.perf_counter()
    print(f"sim: boat at the lane entrance, listening on {args.mavlink}", file=sys.stderr)
    while not stop and (args.duration is None or clock.now() < args.duration):
        ap.step(dt)
        clock.advance(dt)
        if operator is not None:
            operator.poll()
            operator.engage()
        ahead = clock.now() / args.speedup - (time.perf_counter() - wall0)
        if ahead > 0:
            time.sleep(ahead)
    ap.close()
    if operator is not None:
        operator.close()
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
    for add in (_add_demo, _add_run, _add_sim, _add_synth, _add_detect, _add_evaluate,
                _add_replay, _add_report, _add_bench, _add_calibrate, _add_config):
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from paddypilot.companion.config import ConfigError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as e:
        print(f"paddypilot: configuration error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
