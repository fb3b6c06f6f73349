"""``paddypilot calibrate``: camera intrinsics from chessboard photos, as a [camera] section.

Take 10-20 photos of a printed chessboard with the camera that will steer (same
resolution, same focus), the board flat, seen from different angles and filling
different parts of the frame. The intrinsics and distortion come from OpenCV's
``calibrateCamera``; the mounting cannot come from photos and must be measured on the
vehicle with a tape measure and an inclinometer (phone apps do):

* ``height_m``: optical centre (the lens) above the water line with the vehicle
  loaded as it works;
* ``pitch_deg``: tilt of the camera below the horizontal (the paper uses 60 deg);
* ``forward_offset_m`` / ``lateral_offset_m``: lens position ahead of / right of the
  point the autopilot steers (the boat's centre, or its GPS antenna);
* ``roll_deg`` / ``yaw_deg``: any twist of the mount (ideally 0).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from paddypilot.companion.desk.common import add_renamed, image_paths, parse_size, progress


@dataclass(frozen=True)
class Calibration:
    width_px: int
    height_px: int
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    rms_px: float
    images_used: int
    images_rejected: list[str]


def board_points(cols: int, rows: int, square_m: float) -> np.ndarray:
    """Inner-corner coordinates of the board in its own plane, (cols*rows, 3)."""
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32)
    return np.column_stack((g * square_m, np.zeros(len(g), np.float32)))


def calibrate(paths: Sequence[Path], cols: int, rows: int, square_m: float) -> Calibration:
    """Find the board in every image and calibrate. Raises ValueError when fewer than
    three images show it, or the images differ in size."""
    obj = board_points(cols, rows, square_m)
    obj_pts, img_pts, rejected = [], [], []
    size: tuple[int, int] | None = None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    for p in paths:
        grey = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            rejected.append(f"{p}: unreadable")
            continue
        if size is None:
            size = (grey.shape[1], grey.shape[0])
        elif size != (grey.shape[1], grey.shape[0]):
            raise ValueError(f"{p}: size {grey.shape[1]}x{grey.shape[0]} differs from the "
                             f"first image's {size[0]}x{size[1]}; calibrate one resolution")
        found, corners = cv2.findChessboardCorners(grey, (cols, rows))
        if not found:
            rejected.append(f"{p}: no {cols}x{rows} board found")
            continue
        corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), criteria)
        obj_pts.append(obj)
        img_pts.append(corners)
    if len(obj_pts) < 3 or size is None:
        raise ValueError(f"the board was found in {len(obj_pts)} image(s); at least 3 are "
                         f"needed ({'; '.join(rejected) or 'no images'})")
    rms, k, d, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    return Calibration(size[0], size[1], k, d.ravel()[:5], float(rms), len(obj_pts), rejected)


def camera_section(c: Calibration) -> str:
    """The [camera] TOML text: intrinsics filled in, mounting left for the user."""
    k, d = c.camera_matrix, c.dist_coeffs
    dist = ", ".join(f"{v:.6g}" for v in d)
    return f"""# Written by 'paddypilot calibrate' from {c.images_used} images
# (RMS reprojection error {c.rms_px:.3f} px; above ~1 px, retake the photos).
[camera]
width_px = {c.width_px}
height_px = {c.height_px}
fx_px = {k[0, 0]:.3f}
fy_px = {k[1, 1]:.3f}
cx_px = {k[0, 2]:.3f}
cy_px = {k[1, 2]:.3f}
dist_coeffs = [{dist}]
# Measure these on the vehicle and uncomment them: they are required.
# height_m = 1.5         # lens above the water line, metres
# pitch_deg = 60.0       # camera tilt below the horizontal, degrees
# forward_offset_m = 0.0 # lens ahead of the steering point, metres
# lateral_offset_m = 0.0 # lens right of the steering point, metres
# roll_deg = 0.0
# yaw_deg = 0.0
"""


# -- the subcommand ------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk import calibrate, footage_calibration
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "calibrate", help=SUBCOMMANDS["calibrate"],
        description="Calibrate the camera from photos of a printed chessboard and write a "
        "[camera] section for paddypilot.toml. " + (calibrate.__doc__ or "").split("\n\n", 1)[1]
        + "\nOr, with --from-footage, the mounting: "
        + (footage_calibration.__doc__ or "").split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  paddypilot calibrate shots/*.jpg --board 9x6 --square-mm 25 "
        "--write camera.toml\n  paddypilot calibrate --from-footage lane.mp4 --height 0.9 "
        "--intrinsics camera.toml --write paddypilot.toml")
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
    p.add_argument("--write", type=Path, metavar="FILE",
                   help="write the section(s) to FILE (default: print them)")
    add_renamed(p, out="--write")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from paddypilot.companion.desk.calibrate import calibrate, camera_section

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
    if args.write:
        args.write.write_text(text)
        print(f"wrote {args.write} (RMS {c.rms_px:.3f} px from {c.images_used} images); "
              "now measure and fill in height_m and pitch_deg")
    else:
        print(text, end="")
    return 0


def _calibrate_from_footage(args: argparse.Namespace) -> int:
    from paddypilot.companion.desk.footage_calibration import (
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
                bar = progress(None, total or None, "calibrate", args.quiet)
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
    if (tol := result.spacing_tolerance()) is not None:
        summary += (f"; the spacing spreads {100 * m.spacing_sd_frac:.0f} % frame to frame: "
                    f"spacing check tolerance {tol:.2f}")
    if args.write:
        args.write.write_text(text)
        print(f"wrote {args.write}: {summary}")
    else:
        print(text, end="")
        print(f"calibrate: {summary}", file=sys.stderr)
    off = result.loop_disagreement()
    if off is not None:
        print(f"calibrate: warning: on these frames the loop measures the lane "
              f"{100 * off:+.0f} % off the row spacing written ({result.loop_width_m:.3f} m "
              f"against {m.row_spacing_m:.3f} m), and replay and run will doubt the "
              "spacing: give --feature-height (the plants' height above the water), or "
              "measure the rows' spacing once and give --row-spacing", file=sys.stderr)
    return 0
