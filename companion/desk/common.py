"""What the desk subcommands share: argument types and options, the progress bar."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480, got {text!r}") from None
    if w < 2 or h < 2:
        raise argparse.ArgumentTypeError(f"size must be at least 2x2, got {text!r}")
    return w, h


class _Renamed(argparse.Action):
    """An option's old name: refused, naming the new one."""

    def __init__(self, option_strings, dest, new: str, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(option_strings, dest, nargs="?", help=argparse.SUPPRESS, **kwargs)
        self.new = new

    def __call__(self, parser, namespace, values, option_string=None) -> None:  # type: ignore[no-untyped-def]
        parser.error(f"{option_string} is now {self.new}")


def add_renamed(p: argparse.ArgumentParser, **renamed: str) -> None:
    """Refuse each old option name (``old_name="--new-name"``), saying the new one: one
    name per concept across the subcommands, and an old script fails loudly."""
    for old, new in renamed.items():
        p.add_argument("--" + old.replace("_", "-"), action=_Renamed, new=new,
                       dest=f"renamed_{old}", default=None)


def exposure(text: str) -> str | float:
    """``"auto"`` or a manual exposure (a number, the driver's units)."""
    if text == "auto":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected auto or a number") from None


def add_capture_options(p: argparse.ArgumentParser) -> None:
    """What a live camera is asked for: ``[run.capture]`` (companion.capture)."""
    p.add_argument("--capture-size", type=parse_size, metavar="WxH",
                   help="ask the camera for this frame size, e.g. 1280x720 ([run.capture] "
                   "width_px, height_px; default the driver's)")
    p.add_argument("--capture-fps", type=float, metavar="FPS",
                   help="ask the camera for this frame rate ([run.capture] fps)")
    p.add_argument("--capture-fourcc", metavar="CODE",
                   help="ask the camera for this pixel format: MJPG (full size at 30 fps "
                   "over USB 2) or YUYV ([run.capture] fourcc)")
    p.add_argument("--capture-exposure", metavar="auto|VALUE", type=exposure,
                   help="auto exposure, or a manual one in the driver's units "
                   "([run.capture] exposure)")


def capture_from_args(base, args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """``base`` (a CaptureConfig) with the --capture-* options given on top."""
    from dataclasses import replace

    given = {k: v for k, v in (("fps", args.capture_fps), ("fourcc", args.capture_fourcc),
                               ("exposure", args.capture_exposure)) if v is not None}
    if args.capture_size is not None:
        given["width_px"], given["height_px"] = args.capture_size
    return replace(base, **given)


def sim_level(text: str) -> str:
    """An interference level of the synthetic paddy (``sim.levels``), checked when one is
    given: the boat's ``paddypilot run`` builds its parser without loading ``sim``."""
    from paddypilot.sim.levels import LEVELS

    if text not in LEVELS:
        raise argparse.ArgumentTypeError(f"invalid level {text!r}: choose from "
                                         f"{', '.join(LEVELS)}")
    return text


def progress(iterable, total: int, desc: str, quiet: bool = False,  # type: ignore[no-untyped-def]
              unit: str = "frame"):
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=quiet, file=sys.stderr)


def add_parallel_options(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help=f"processes over the {what} (default: this machine's cores; 1 = "
                   "in this process); results identical and in the same order")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask distributed cluster instead (tcp://HOST:8786; "
                   "needs paddypilot[cluster] on this machine and every worker)")



def image_paths(inputs: Sequence[Path]) -> list[Path]:
    """Files as given, and the images inside folders (sorted); missing paths kept so
    that they are reported as unreadable, not silently dropped.

    Raises
    ------
    ValueError
        For a folder without an image in it (a wrong folder, or frames one level down),
        which would otherwise give nothing and say nothing."""
    from paddypilot.companion.sources import IMAGE_SUFFIXES

    out: list[Path] = []
    for p in inputs:
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise ValueError(f"{p}: no images in this folder (looked for "
                                 f"{', '.join(IMAGE_SUFFIXES)}; not in its subfolders)")
            out += found
        else:
            out.append(p)
    return out


def add_detector_options(p: argparse.ArgumentParser, many_methods: bool = False) -> None:
    from paddypilot.vision import METHODS
    from paddypilot.vision.config import CLUSTERINGS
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
    add_work_width_option(p)
    p.add_argument("--config", type=Path, default=None,
                   help="TOML file whose [detector] section sets any DetectorConfig field")


def add_work_width_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--work-width", type=int, default=None, metavar="PX", dest="work_width_px",
                   help="detect frames wider than this on a copy shrunk to it, the aspect "
                   "kept, and give the rows in the frame's own pixels ([detector] "
                   "work_width_px; default 640, the paper's; 0 = at the frame's own size). "
                   "A slow board trades accuracy for time here: see docs/detector.md, Speed")


def detector_config(args: argparse.Namespace, method: str | None = None):  # type: ignore[no-untyped-def]
    """DetectorConfig from --config, then --method / --index / --clustering /
    --work-width on top."""
    from paddypilot.companion.config import load_config
    from paddypilot.vision import DetectorConfig

    cfg = load_config(args.config).detector if args.config else DetectorConfig()
    overrides = {}
    m = method or getattr(args, "method", None)
    if m:
        overrides["method"] = m
    if args.index:
        overrides["index"] = args.index
    if getattr(args, "clustering", None):
        overrides["clustering"] = args.clustering
    return with_detector_overrides(cfg, args, **overrides)


def with_detector_overrides(cfg, args: argparse.Namespace, **overrides: object):  # type: ignore[no-untyped-def]
    """``cfg`` (a DetectorConfig) with ``overrides`` and --work-width, where given, on
    top; a value the detector refuses is a ConfigError naming its key."""
    from dataclasses import replace

    from paddypilot.companion.config import ConfigError

    if getattr(args, "work_width_px", None) is not None:
        overrides["work_width_px"] = args.work_width_px
    if not overrides:
        return cfg
    try:
        return replace(cfg, **overrides)
    except ValueError as e:
        raise ConfigError(f"[detector] {e}") from None


def add_coverage_options(p: argparse.ArgumentParser, demo: bool = False) -> None:
    """The [coverage] options: a pass over the field, lane after lane."""
    g = p.add_argument_group(
        "field pass ([coverage])",
        "At the end of a lane's rows, run into the headland, turn into the next lane, find "
        "its rows and follow it; after the last lane stop and hold. The turn is a U-turn "
        "when lane-step x row spacing is at least twice the turn radius, else a bulb turn "
        "(it needs --headland metres past the rows' end).")
    from paddypilot.guidance import CoverageConfig

    d = CoverageConfig()  # the defaults the help quotes: [coverage]'s own
    g.add_argument("--lanes", type=int, default=None,
                   help=f"lanes to follow (default {d.lanes}: stop at the end of the first)")
    g.add_argument("--lane-step", type=int, default=None,
                   help=f"lanes from one followed lane to the next (default {d.lane_step})")
    g.add_argument("--first-turn", choices=("right", "left"), default=None,
                   help=f"side of the first turn; the turns alternate (default {d.first_turn})")
    g.add_argument("--headland", type=float, dest="headland_m", default=None,
                   help=f"room past the rows' end for the turn, m (default {d.headland_m:g})")
    g.add_argument("--turn-radius", type=float, dest="turn_radius_m", default=None,
                   help=f"radius the turn is planned with, m (default {d.turn_radius_m:g}: "
                   "the twin's and SITL motorboat's tightest 0.97 m with a margin)")
    if not demo:
        g.add_argument("--start-lane", type=int, default=None,
                       help="resume an interrupted pass in this lane (1 = the first; put the "
                       "boat in it, headed the way it is followed; [coverage] start_lane)")


def coverage_from_args(base, args: argparse.Namespace):  # type: ignore[no-untyped-def]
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
        over["start_lane"] = args.start_lane
    return replace(base, **over)


