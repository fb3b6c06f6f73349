"""``paddypilot replay``: detection and guidance offline on recorded video or frames.

No MAVLink: every frame of the recording is processed in order (none dropped), on the
recording's own clock (frame index / fps), and the run is written as a telemetry log of
the same format as ``paddypilot run`` writes, plus an annotated video. This is how a
user tunes the detector and the guidance on their own field footage.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from paddypilot.companion.desk.common import (
    add_parallel_options,
    add_work_width_option,
    progress,
    with_detector_overrides,
)
from paddypilot.companion.frame_path import process_frame
from paddypilot.companion.record import annotate, log_of_recording
from paddypilot.companion.run_log import RunLog, read_log
from paddypilot.companion.sinks import frame_record, pose_from_record
from paddypilot.companion.sources import (
    Frame,
    ImageFolderSource,
    VideoFileSource,
    is_glob,
)
from paddypilot.guidance import (
    CameraModel,
    Guidance,
    GuidanceConfig,
    GuidanceOutput,
    RowState,
    VehiclePose,
)
from paddypilot.guidance.track_figures import median_and_spread, percentile
from paddypilot.sim.clock import SimClock
from paddypilot.vision import CropRowDetector, Detection, DetectorConfig
from paddypilot.vision.indices import has_colour
from paddypilot.vision.metrics import d_bar


def recorded_frames(path: Path, fps: float | None
                    ) -> tuple[Iterator[Frame], float, int, Counter[str]]:
    """(frames, fps, count, the source's tallies) of a video file or an image
    folder/glob, on a clock that advances one frame interval per frame. The tallies
    (``FrameSource.stats``) count, as the frames are read, those skipped by reason
    (``corrupt``: a file that is no image)."""
    clock = SimClock()
    if path.is_dir() or is_glob(path):
        src = ImageFolderSource(path, fps=0, clock=clock)
        rate, total = fps or 10.0, len(src.paths)
    else:
        if not path.exists():
            raise ValueError(f"{path}: no such file")
        src = VideoFileSource(path, fps=0, clock=clock)  # unpaced: every frame in turn
        cap = cv2.VideoCapture(str(path))
        total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        native = cap.get(cv2.CAP_PROP_FPS)  # the recording's clock (fps=0 above unpaces)
        cap.release()
        rate = fps or (native if native and math.isfinite(native) and native > 0 else 30.0)

    def frames() -> Iterator[Frame]:
        while not src.exhausted:
            f = src.read()
            if f is not None:
                yield f
            clock.advance(1.0 / rate)
        src.close()

    return frames(), rate, total, src.stats


#: Tallies of a source that count what happened to it, not frames it skipped.
SOURCE_EVENTS = frozenset({"frames", "opened", "loops"})

#: What the first this many seconds of a recording are left out of its tracking figures
#: for: the detector's first full search and the filter's acquisition.
SETTLE_S = 1.0
#: Lanes measured on the median within this fraction of the row spacing doubted by the
#: spacing check are told apart by their spread, not their width: the camera's height
#: and pitch are right, its attitude frame to frame unknown.
LANE_WIDTH_ON_SPACING_FRAC = 0.05


def why_not_tracking(detection: Detection | None, output: GuidanceOutput,
                     min_confidence: float) -> str | None:
    """Why guidance did not track the rows in this frame, None when it did: what a user
    changes on their own footage depends on it (the detector for frames without rows or
    lane, the camera or the spacing for a lane measured at the wrong width, ...)."""
    if output.estimate.state is RowState.TRACKING:
        return None
    m = output.measurement
    if m is None:
        if detection is None or not detection.rows:
            return "no rows"
        if detection.lane is None:
            return "no lane (no row on one side)"
        return "lane not on the water (the camera model)"
    if m.confidence < min_confidence:
        return f"low confidence: {min(m.factors, key=m.factors.__getitem__)}"
    if output.estimate.outlier:
        return "outlier (a jump from the tracked line)"
    return "other"


@dataclass
class TrackingStats:
    """How steadily a recording was tracked after its first ``settle_s``: the share of
    frames in which guidance was tracking the rows, why it did not in the others, the
    lane widths it measured (against ``row_spacing_m``), and the frame-to-frame jitter of
    the image's guidance line (d-bar between consecutive lines, Eq. 29-31, pixels, over
    the ground the camera sees: below the horizon and the band where rows merge)."""

    settle_s: float = SETTLE_S
    row_spacing_m: float | None = None  # the configured spacing, for the width hint
    width_px: int = 0
    frames: int = 0
    tracking: int = 0
    not_tracking: Counter[str] = field(default_factory=Counter)  # frames, by reason
    lane_width_m: list[float] = field(default_factory=list)  # each measured frame's
    jitter_px: list[float] = field(default_factory=list)
    colourless: int = 0  # frames without colour (``vision.indices.has_colour``)
    skipped: dict[str, int] = field(default_factory=dict)  # by the source, by reason
    _t0: float | None = None
    _last: tuple[float, float] | None = None

    def add(self, t_s: float, state: str, line: tuple[float, float] | None,
            width_px: int, height_px: int, reason: str | None = None,
            lane_width_m: float | None = None, ground_top_px: float = 0.0) -> None:
        """One frame at ``t_s``: guidance's row state, the image guidance line (x at the
        top and bottom rows; None without one), why it was not tracking
        (:func:`why_not_tracking`), the lane width it measured, if any, and the image
        row the ground starts at (the line's jitter is measured below it: a rover's
        camera that sees the horizon put 40 % of its guidance line's jitter in the
        sky, where the line is an extrapolation of rows seen below)."""
        self._t0 = t_s if self._t0 is None else self._t0
        self.width_px = width_px
        if line is not None and self._last is not None:
            jump = d_bar(line[0], line[1], self._last[0], self._last[1], height_px,
                         ground_top_px)
            if t_s - self._t0 >= self.settle_s:
                self.jitter_px.append(jump)
        self._last = line
        if t_s - self._t0 < self.settle_s:
            return
        self.frames += 1
        self.tracking += state == RowState.TRACKING.value
        if state != RowState.TRACKING.value:
            self.not_tracking[reason or "other"] += 1
        if lane_width_m is not None and math.isfinite(lane_width_m):
            self.lane_width_m.append(lane_width_m)

    def summary(self) -> dict[str, float | int | None]:
        j = np.asarray(self.jitter_px)
        median = float(np.median(j)) if len(j) else None
        width, spread = median_and_spread(self.lane_width_m) if self.lane_width_m else \
            (None, None)
        return {"settle_s": self.settle_s, "frames": self.frames,
                "tracking_frac": self.tracking / self.frames if self.frames else None,
                "not_tracking": dict(self.not_tracking.most_common()),
                "lane_width_m_median": width,
                "lane_width_spread_frac": spread / width if width else None,
                "row_spacing_m": self.row_spacing_m,
                "jitter_px_median": median,
                "jitter_px_p90": percentile(j, 90),
                "jitter_width_frac_median": median / self.width_px
                if median is not None and self.width_px else None}

    def describe(self) -> str:
        s = self.summary()
        if not s["frames"]:
            return f"no frames after the first {self.settle_s:.0f} s"
        jitter = "no guidance line twice in a row" if s["jitter_px_median"] is None else (
            f"guidance line jitter median {s['jitter_px_median']:.1f} px "
            f"({100 * s['jitter_width_frac_median']:.2f} % of the width), "
            f"p90 {s['jitter_px_p90']:.1f} px")
        lines = [f"tracking in {100 * s['tracking_frac']:.1f} % of {s['frames']} frames "
                 f"after the first {self.settle_s:.0f} s; {jitter}"]
        if self.not_tracking:
            why = ", ".join(f"{reason} {100 * n / self.frames:.1f} %"
                            for reason, n in self.not_tracking.most_common())
            lines.append(f"not tracking: {why}")
        width, spacing = s["lane_width_m_median"], self.row_spacing_m
        if width is not None and spacing:
            lines.append(f"lane width measured: median {width:.3f} m against row_spacing_m "
                         f"{spacing:.3f} ({100 * (width / spacing - 1):+.0f} %)")
            commonest = self.not_tracking.most_common(1)
            spread = s["lane_width_spread_frac"]
            if commonest and commonest[0][0] == "low confidence: spacing":
                if abs(width / spacing - 1) <= LANE_WIDTH_ON_SPACING_FRAC and spread:
                    lines.append(f"  the lane is measured at the rows' spacing on the median, "
                                 f"but its width spreads {100 * spread:.0f} % from frame to "
                                 "frame (the camera's attitude, which replay knows only "
                                 "with --poses): 'calibrate --from-footage' sets [guidance] "
                                 "row_spacing_tolerance to allow the spread it measures")
                else:
                    lines.append("  the lane is measured at another width than the rows' "
                                 "spacing: check [camera] height_m and pitch_deg (or let "
                                 "'calibrate --from-footage' measure them) and "
                                 "[guidance] row_spacing_m")
        return "\n".join(lines)


#: A frame's capture time (s, the run's clock) and the autopilot's pose then (None: none
#: known), as a run's log has them.
RecordedPose = tuple[float, VehiclePose | None]


def recorded_poses(log_path: Path) -> list[RecordedPose]:
    """Capture time and pose of each frame a run recorded (``run --record``): its
    ``RUN.raw.mp4`` holds the frames the detector processed, in the order of the log's
    frame records (a frame whose detection failed is logged, not recorded)."""
    if not log_path.is_file():
        raise ValueError(f"--poses {log_path}: no such log")
    _, records = read_log(log_path)
    frames = [r for r in records if r.get("type") == "frame" and "error" not in r]
    if not frames:
        raise ValueError(f"--poses {log_path}: no frame records (not a run's telemetry log?)")
    if not any(r.get("pose") for r in frames):
        raise ValueError(f"--poses {log_path}: no frame has a pose (the run had no "
                         "autopilot position); replay without --poses")
    return [(float(r["t_capture_s"]), pose_from_record(r.get("pose"))) for r in frames]


def replay(path: Path, camera: CameraModel, log_path: Path, overlay: Path | None = None,
           detector: DetectorConfig | None = None, guidance: GuidanceConfig | None = None,
           fps: float | None = None, stats: TrackingStats | None = None,
           poses: list[RecordedPose] | None = None) -> Iterator[int]:
    """Process the recording; yields the frame count as it goes (for a progress bar).
    ``stats``, when given, is filled with the tracking figures, which also end the
    log (its ``end`` record's ``tracking``). With ``poses`` (:func:`recorded_poses`),
    frame i is processed at the i-th capture time and pose, as the run processed it
    (the horizon, the VP band and the ground geometry follow the hull's attitude);
    frames past the last pose are left out."""
    detector = detector or DetectorConfig()
    guidance = guidance or GuidanceConfig()
    stats = stats if stats is not None else TrackingStats()
    stats.row_spacing_m = guidance.row_spacing_m
    frames, rate, _, source_stats = recorded_frames(path, fps)
    det = CropRowDetector(detector)
    gd = Guidance(camera, guidance)
    log = RunLog(log_path, {"mode": "replay", "recording": str(path), "fps": rate,
                                  "camera": camera.to_dict(), "detector": asdict(detector),
                                  "guidance": asdict(guidance),
                                  "poses": len(poses) if poses is not None else None})
    writer = None
    n = 0
    d = None
    try:
        for frame in frames:
            pose = None
            if poses is not None:
                if n >= len(poses):
                    break
                t_s, pose = poses[n]
                frame = replace(frame, t_capture_s=t_s)
            t0 = time.perf_counter()
            result = process_frame(det, gd, frame.image, frame.t_capture_s, pose, d)
            d, out = result.detection, result.output
            h, w = frame.image.shape[:2]
            record = frame_record(frame, d, out, (time.perf_counter() - t0) * 1e3,
                                  frame.t_capture_s)
            if result.error:
                record["error"] = result.error
            log.write(record)
            line = (d.guidance.x_top, d.guidance.x_bottom) if d and d.guidance else None
            ground = gd.ground_top_px(w, h, pose)
            stats.add(frame.t_capture_s, out.estimate.state.value, line, w, h,
                      why_not_tracking(d, out, guidance.min_confidence),
                      out.measurement.row_spacing_m if out.measurement else None,
                      0.5 * (ground[0] + ground[1]) if ground is not None else 0.0)
            stats.colourless += not has_colour(frame.image)
            if overlay is not None and d is not None:
                if writer is None:
                    writer = cv2.VideoWriter(str(overlay), cv2.VideoWriter_fourcc(*"mp4v"),
                                             rate, (w, h))
                writer.write(annotate(frame.image, d, out, "replay"))
            n += 1
            yield n
    finally:
        stats.skipped = {k: v for k, v in source_stats.items() if k not in SOURCE_EVENTS}
        log.write({"type": "end", "frames": n, "lane_shifts": gd.lane_shifts,
                   "skipped": stats.skipped, "colourless_frames": stats.colourless,
                   "tracking": stats.summary()})
        log.close()
        if writer is not None:
            writer.release()


@dataclass(frozen=True)
class ReplayFile:
    """The work of one recording of a batch replay: its log beside it
    (``NAME.replay.jsonl``); returns the frames replayed."""

    camera: CameraModel
    detector: DetectorConfig
    guidance: GuidanceConfig
    fps: float | None = None

    def __call__(self, path: Path) -> int:
        counts = replay(path, self.camera, replay_log_path(path), None, self.detector,
                        self.guidance, self.fps)
        return max(counts, default=0)  # the running count: its last is its largest


def replay_log_path(recording: Path) -> Path:
    """Where the log of a replayed recording goes by default: beside it."""
    return recording.with_suffix(".replay.jsonl")


# -- the subcommand ------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk import replay
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "replay", help=SUBCOMMANDS["replay"],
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
    p.add_argument("--poses", type=Path, metavar="RUN.jsonl",
                   help="replay a run's own recording (run --record writes RUN.raw.mp4 "
                   "beside its log RUN.jsonl) with each frame's capture time and the "
                   "autopilot's pose as the run had them: the hull's roll and pitch move "
                   "the horizon and the ground under the camera. Without it every frame "
                   "is taken from a level hull, on the recording's own clock")
    add_work_width_option(p)
    add_parallel_options(p, "recordings")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from paddypilot.companion.config import load_config
    from paddypilot.companion.desk.parallel import ordered_map
    from paddypilot.companion.desk.replay import (
        ReplayFile,
        TrackingStats,
        recorded_frames,
        recorded_poses,
        replay,
        replay_log_path,
    )
    from paddypilot.guidance import GuidanceConfig
    from paddypilot.vision import DetectorConfig

    missing = [str(r) for r in args.recording if not (r.exists() or is_glob(r))]
    if missing:
        raise SystemExit(f"replay: no such recording: {', '.join(missing)}")
    cfg = load_config(args.config) if args.config else None
    if args.synthetic_camera:
        from paddypilot.sim.world import synthetic_camera

        camera = synthetic_camera()
    elif cfg is not None and cfg.camera is not None:
        camera = cfg.camera.model()
    else:
        first = args.recording[0]
        raise SystemExit(
            "replay: the guidance needs the camera's mounting: give --config with a "
            "[camera] section (--synthetic-camera for recordings of the simulator). "
            "Without one, estimate it from this footage: 'paddypilot calibrate "
            f"--from-footage {first} --row-spacing M --hfov DEG --write cam.toml' "
            f"(or --height M), then 'paddypilot replay {first} --config cam.toml'")
    detector = with_detector_overrides(cfg.detector if cfg else DetectorConfig(), args)
    guidance = cfg.guidance if cfg else GuidanceConfig()
    recordings: list[Path] = args.recording
    if len(recordings) > 1:
        if args.log or args.overlay or args.poses:
            raise SystemExit("replay: --log, --overlay and --poses belong to one recording: "
                             "give one (with many, each log goes beside its recording)")
        task = ReplayFile(camera, detector, guidance, args.fps)
        try:
            counts = ordered_map(task, recordings, args.workers, args.scheduler)
            done = sum(progress(counts, len(recordings), "replay", args.quiet, "recording"))
        except ValueError as e:
            raise SystemExit(f"replay: {e}") from None
        print(f"replayed {done} frames of {len(recordings)} recordings; logs beside them "
              f"(NAME.replay.jsonl)")
        return 0
    recording = recordings[0]
    beside = log_of_recording(recording)
    if args.poses is None and beside is not None and beside.is_file():
        print(f"replay: {recording.name} is a run's recording: '--poses {beside}' replays "
              "it at the capture times and hull attitude the run had (without it, from a "
              "level hull)", file=sys.stderr)
    log = args.log or replay_log_path(recording)
    stats = TrackingStats()
    try:
        poses = recorded_poses(args.poses) if args.poses else None
        _, _, total, _ = recorded_frames(recording, args.fps)
        run = replay(recording, camera, log, args.overlay, detector, guidance, args.fps,
                     stats, poses)
        done = 0
        for count in progress(run, total, "replay", args.quiet):
            done = count
    except ValueError as e:
        raise SystemExit(f"replay: {e}") from None
    video = f", video {args.overlay}" if args.overlay else ""
    print(f"replayed {done} frames; log {log}{video}")
    if poses is not None and total != len(poses):
        print(f"replay: {args.poses} has {len(poses)} recorded frames and {recording} "
              f"{total}: matched in order from the first, {done} replayed (the log of "
              "another run, or of one that was rotated or cut short?)", file=sys.stderr)
    skipped = dict(stats.skipped)
    if skipped.pop("truncated", 0):
        # (the reads that failed before the source gave up are attempts, not frames)
        skipped.pop("read_failed", None)
        print(f"replay: {recording} stops after frame {done} of the {total} it claims "
              "(cut short while recording?); replayed up to there", file=sys.stderr)
    for reason, count in sorted(skipped.items()):
        print(f"replay: skipped {count} frame(s): {reason}", file=sys.stderr)
    if stats.colourless:
        print(f"replay: {stats.colourless} of {done} frames have no colour (a monochrome "
              "camera?): a colour index sees no plant in them", file=sys.stderr)
    print(stats.describe())
    return 0
