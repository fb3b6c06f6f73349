"""``paddypilot detect``: rows in images, a line (or JSON object) per image."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from paddypilot.companion.desk.common import (
    add_detector_options,
    add_parallel_options,
    detector_config,
    image_paths,
)

if TYPE_CHECKING:
    from paddypilot.vision import DetectorConfig


def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "detect", help=SUBCOMMANDS["detect"],
        description="Run the crop-row detector on images or folders of images. Prints a "
        "summary line per image, or with --json one JSON object per image per line: "
        '{"image", "width", "height", "ms", "rows": [{"x_top", "x_bottom", "points"}], '
        '"guidance": {"x_top", "x_bottom"} or null}; x_top is x at y = 0, x_bottom at '
        "y = H - 1. Unreadable files are reported and skipped; the exit code is 1 if any.",
        epilog="example: paddypilot detect field/*.jpg --json --overlay out/overlay")
    p.add_argument("inputs", nargs="+", type=Path, metavar="IMAGE_OR_DIR",
                   help="images, or folders of them")
    add_detector_options(p)
    p.add_argument("--json", action="store_true", help="JSON Lines on stdout")
    p.add_argument("--overlay", type=Path, metavar="OUTDIR",
                   help="write NAME.png per image with points, clusters, rows and guidance")
    add_parallel_options(p, "images")
    p.set_defaults(func=main)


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

        from paddypilot.companion.desk.evaluate import detector_for
        from paddypilot.vision.indices import has_colour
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
        grey = "" if has_colour(img) else \
            " (the image has no colour: a colour index sees no plant in a grey image)"
        return f"{path}: {len(r.rows)} rows, {g}, {r.method}, {r.total_ms:.1f} ms{grey}"


def main(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from paddypilot.companion.desk.parallel import ordered_map

    cfg = detector_config(args)
    if args.overlay:
        cfg = replace(cfg, keep_debug=True)
        args.overlay.mkdir(parents=True, exist_ok=True)
    task = DetectImage(cfg, args.json, args.overlay)
    failed = 0
    try:
        paths = image_paths(args.inputs)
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
