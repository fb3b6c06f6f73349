"""``paddypilot evaluate``: the paper's Tables 2-4 on a labelled dataset, and more.

Per interference condition and method: mean theta (Eq. 28, deg) and mean d-bar
(Eq. 29-31, px) over matched rows, as the paper reports them; and what the paper leaves
out: row recall, row precision, and the share of frames whose guidance line is within
tolerance (d-bar below 0.3 x the local row spacing, as for rows).
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from paddypilot.companion.desk.common import (
    add_detector_options,
    add_parallel_options,
    detector_config,
    progress,
)
from paddypilot.companion.desk.parallel import ordered_map
from paddypilot.guidance.track_figures import percentile
from paddypilot.sim.labels import Label, dataset_items
from paddypilot.vision import CropRowDetector, DetectorConfig, central_line
from paddypilot.vision.metrics import d_bar, match_rows


@dataclass
class Tally:
    """Running totals for one (condition, method)."""

    frames: int = 0
    theta: list[float] = field(default_factory=list)
    dbar: list[float] = field(default_factory=list)
    n_true: int = 0
    n_detected: int = 0
    n_false_positive: int = 0
    guidance_frames: int = 0
    guidance_ok: int = 0
    ms: list[float] = field(default_factory=list)
    unreadable: int = 0
    pose_frames: int = 0
    heading_abs_err: list[float] = field(default_factory=list)
    xte_abs_err: list[float] = field(default_factory=list)
    # Where it fails (see FrameScore)
    guidance_none: int = 0
    guidance_wrong: int = 0
    wrong_row_under_camera: int = 0
    missed_outermost: int = 0
    false_positives_beyond: int = 0

    def summary(self) -> dict[str, float | int | None]:
        def mean(v: list[float]) -> float | None:
            return float(np.mean(v)) if v else None

        matched = len(self.theta)
        return {
            "frames": self.frames,
            "theta_deg": mean(self.theta),
            "d_bar_px": mean(self.dbar),
            "recall": matched / self.n_true if self.n_true else None,
            "precision": ((self.n_detected - self.n_false_positive) / self.n_detected
                          if self.n_detected else None),
            "guidance_ok": (self.guidance_ok / self.guidance_frames
                            if self.guidance_frames else None),
            "true_rows": self.n_true,
            "detected_rows": self.n_detected,
            "false_positives": self.n_false_positive,
            "ms_median": float(np.median(self.ms)) if self.ms else None,
            "unreadable": self.unreadable,
            "guidance_none": self.guidance_none,
            "guidance_wrong": self.guidance_wrong,
            "guidance_wrong_row_under_camera": self.wrong_row_under_camera,
            "missed_outermost": self.missed_outermost,
            "false_positives_beyond_outermost": self.false_positives_beyond,
        } | self.pose_summary()

    def pose_summary(self) -> dict[str, float | int | None]:
        """Guidance accuracy against the true pose (labels with truth and camera only):
        frames with no lane count as misses."""
        if not self.pose_frames:
            return {}
        h, x = np.asarray(self.heading_abs_err), np.asarray(self.xte_abs_err)
        ok = int(np.sum((h <= POSE_HEADING_TOL_DEG) & (x <= POSE_XTE_TOL_M)))

        return {"pose_frames": self.pose_frames, "pose_within_tol": ok / self.pose_frames,
                "heading_err_deg_p50": percentile(h, 50), "heading_err_deg_p95": percentile(h, 95),
                "xte_err_m_p50": percentile(x, 50), "xte_err_m_p95": percentile(x, 95)}


#: A true row this close to the bottom-centre pixel (in the frame's row spacings, the unit
#: of the match tolerance) is "under the camera": the lane on either side of it is the
#: camera's, and a detected row end off by that much on the other side gives the other
#: lane, a whole spacing from the true line. A real field robot driven along its crop
#: rows (crdld-v2-test) is often there; counting these frames tells that cap apart from
#: the detector's misses.
ROW_UNDER_CAMERA_SPACINGS = 0.1

#: A frame's guidance is "within tolerance" of the true pose at these errors (issue 4).
POSE_HEADING_TOL_DEG = 1.0
POSE_XTE_TOL_M = 0.03


def true_guidance(label: Label) -> tuple[float, float] | None:
    """(x_top, x_bottom) of the label's guidance line, derived from its rows if absent."""
    h = label.height
    if label.guidance is not None:
        g = label.guidance
        return float(g.x_at(0.0)), float(g.x_at(h - 1.0))
    xt = np.array([r.x_at(0.0) for r in label.rows])
    xb = np.array([r.x_at(h - 1.0) for r in label.rows])
    line = central_line(xt, xb, label.width, h, max_gap_ratio=math.inf)
    return None if line is None else (line.x_top, line.x_bottom)


@dataclass(frozen=True)
class FrameScore:
    """What one frame's detection adds to a :class:`Tally` (computed where the frame
    was detected, added up where the tallies are)."""

    theta: tuple[float, ...]
    dbar: tuple[float, ...]
    n_true: int
    n_detected: int
    n_false_positive: int
    ms: float
    guidance: bool | None  # within tolerance; None: the label has no guidance line
    has_pose: bool  # the label has a true pose (synthetic sets)
    pose_err: tuple[float, float] | None  # (|heading err| deg, |xte err| m); None: a miss
    #: d-bar of the guidance line from the true one (px); None: no line, or no truth.
    guidance_err_px: float | None = None
    #: The nearest true row's distance from the bottom-centre pixel at the image's
    #: bottom, in the frame's row spacings (None: no true row).
    row_under_camera_spacings: float | None = None
    #: True rows missed that are the outermost labelled row on their side of the image.
    missed_outermost: int = 0
    #: False positives beyond the outermost labelled row (at the image's bottom).
    false_positives_beyond: int = 0

    @property
    def guidance_outcome(self) -> str | None:
        """"ok", "wrong" (a line out of tolerance), "none" (no line); None: the label
        has no guidance line."""
        if self.guidance is None:
            return None
        return "ok" if self.guidance else "none" if self.guidance_err_px is None else "wrong"

    @property
    def row_under_camera(self) -> bool:
        return self.row_under_camera_spacings is not None and \
            self.row_under_camera_spacings <= ROW_UNDER_CAMERA_SPACINGS

    def record(self) -> dict[str, object]:
        """The frame's figures, for ``evaluate --frames`` (JSON-ready)."""
        return {"true_rows": self.n_true, "detected_rows": self.n_detected,
                "matched_rows": len(self.dbar), "false_positives": self.n_false_positive,
                "false_positives_beyond_outermost": self.false_positives_beyond,
                "missed_outermost": self.missed_outermost,
                "d_bar_px": [round(v, 2) for v in self.dbar],
                "guidance": self.guidance_outcome,
                "guidance_err_px": None if self.guidance_err_px is None
                else round(self.guidance_err_px, 2),
                "row_under_camera_spacings": None if self.row_under_camera_spacings is None
                else round(self.row_under_camera_spacings, 3),
                "ms": round(self.ms, 2)}


def frame_score(det, label: Label) -> FrameScore:  # type: ignore[no-untyped-def]
    """Score one frame's detection against its label."""
    h, w = label.height, label.width

    def ends(lines) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
        return (np.array([float(r.x_at(0.0)) for r in lines]),
                np.array([float(r.x_at(h - 1.0)) for r in lines]))

    txt, txb = ends(label.rows)
    pxt, pxb = ends(label.rows_partial)
    dxt, dxb = ends(det.rows)
    m = match_rows(dxt, dxb, txt, txb, h, w, pxt, pxb)
    truth = true_guidance(label)
    guidance, err_px = None, None
    if truth is not None:
        if det.guidance is not None:
            err_px = d_bar(det.guidance.x_top, det.guidance.x_bottom, truth[0], truth[1], h)
        guidance = err_px is not None and bool(err_px < m.tolerance_px)
    has_pose = label.truth.get("xte_m") is not None and bool(label.camera)
    under, missed_outer, beyond = None, 0, 0
    if len(txb):
        under = float(np.min(np.abs(txb - (w - 1) / 2.0))) / m.spacing_px
        missed_outer = len({int(np.argmin(txb)), int(np.argmax(txb))} -
                           {j for _, j in m.pairs})
        beyond = sum(1 for i in m.false_positive_ids
                     if not txb.min() <= dxb[i] <= txb.max())
    return FrameScore(tuple(m.theta_deg), tuple(m.d_bar_px), m.n_true, len(det.rows),
                      m.n_false_positive, det.total_ms, guidance, has_pose,
                      pose_error(det, label) if has_pose else None, err_px, under,
                      missed_outer, beyond)


def add_score(tally: Tally, score: FrameScore | None) -> None:
    """Add a frame's score to the tally; None is an unreadable frame."""
    if score is None:
        tally.unreadable += 1
        return
    tally.frames += 1
    tally.theta += score.theta
    tally.dbar += score.dbar
    tally.n_true += score.n_true
    tally.n_detected += score.n_detected
    tally.n_false_positive += score.n_false_positive
    tally.ms.append(score.ms)
    if score.has_pose:
        tally.pose_frames += 1
        if score.pose_err is not None:
            tally.heading_abs_err.append(score.pose_err[0])
            tally.xte_abs_err.append(score.pose_err[1])
    if score.guidance is not None:
        tally.guidance_frames += 1
        tally.guidance_ok += score.guidance
        wrong = score.guidance_outcome == "wrong"
        tally.guidance_wrong += wrong
        tally.guidance_none += score.guidance_outcome == "none"
        tally.wrong_row_under_camera += wrong and score.row_under_camera
    tally.missed_outermost += score.missed_outermost
    tally.false_positives_beyond += score.false_positives_beyond


def pose_error(det, label: Label) -> tuple[float, float] | None:  # type: ignore[no-untyped-def]
    """Heading and cross-track error (absolute) of the frame's measurement against the
    true pose of a label that carries one (synthetic sets): the measurement the loop
    makes, of the lane around the vehicle among the detected rows
    (``Guidance.measure_rows``). None when nothing was measured."""
    truth, cam = label.truth, label.camera
    from paddypilot.guidance import CameraModel, Guidance, GuidanceConfig

    camera = CameraModel.from_dict(cam)
    spacing = float(truth.get("row_spacing_m", 0.3))
    g = Guidance(camera, GuidanceConfig(row_spacing_m=spacing))
    m = g.measure_rows(det.lane_rows, det.lane, camera.width_px, camera.height_px)
    if m is None:
        return None
    # The label's error is to the lane of the image's bottom-centre pixel; the boat's
    # own lane is the one whose centre is nearest.
    own = truth["xte_m"] - spacing * round(truth["xte_m"] / spacing)
    return (abs(m.heading_err_deg - truth["heading_err_deg"]), abs(m.xte_m - own))


@lru_cache(maxsize=16)
def detector_for(config: DetectorConfig) -> CropRowDetector:
    """One detector per configuration per process (a worker builds it once)."""
    return CropRowDetector(config)


@dataclass(frozen=True)
class ScoreFrame:
    """The work of one labelled frame: read it, detect with every method, score each."""

    configs: tuple[DetectorConfig, ...]

    def __call__(self, item: tuple[Path, Label]) -> list[FrameScore | None]:
        path, label = item
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            return [None] * len(self.configs)
        return [frame_score(detector_for(c).detect(img), label) for c in self.configs]


#: What :func:`evaluate` hands each frame's scores to: the image, its label, the method
#: and the score (None: the image could not be read).
FrameSink = Callable[[Path, Label, str, "FrameScore | None"], None]


def evaluate(root: str | Path, methods: list[str], base: DetectorConfig | None = None,
             workers: int | None = 1, scheduler: str | None = None,
             on_frame: FrameSink | None = None,
             ) -> Iterator[tuple[int, int, dict[tuple[str, str], Tally]]]:
    """Evaluate every method on every frame of a labelled folder.

    Yields ``(done, total, tallies)`` after each frame, keyed by (condition, method),
    and, for a set of several conditions, by (``ALL_CONDITIONS``, method) for all its
    frames, so that a caller can show progress; the last yield holds the final numbers. With
    ``workers`` > 1 (or a Dask ``scheduler``) the frames are scored in parallel and
    added up in order: the same numbers as one worker (but the timings). ``on_frame``
    is given every frame's score per method, in the set's order."""
    from dataclasses import replace

    items = dataset_items(root)
    base = base or DetectorConfig()
    task = ScoreFrame(tuple(replace(base, method=m) for m in methods))
    tallies: dict[tuple[str, str], Tally] = defaultdict(Tally)
    yield 0, len(items), tallies
    conditions = {label.condition for _, label in items}
    scores = ordered_map(task, items, workers, scheduler)
    for n, ((path, label), per_method) in enumerate(zip(items, scores, strict=True), 1):
        for m, score in zip(methods, per_method, strict=True):
            if on_frame is not None:
                on_frame(path, label, m, score)
            add_score(tallies[(label.condition, m)], score)
            if len(conditions) > 1:
                add_score(tallies[(ALL_CONDITIONS, m)], score)
        yield n, len(items), tallies


#: The condition under which a set of several conditions is also tallied as a whole.
ALL_CONDITIONS = "(all)"


def _all_last(item: tuple[tuple[str, str], Tally]) -> tuple[bool, str, str]:
    (cond, method), _ = item
    return cond == ALL_CONDITIONS, cond, method


def format_table(tallies: dict[tuple[str, str], Tally]) -> str:
    """A text table, one line per (condition, method)."""
    head = (f"{'condition':<14} {'method':<6} {'frames':>6} {'theta':>7} {'d-bar':>7} "
            f"{'recall':>7} {'prec':>7} {'guide':>7} {'ms':>6}")
    lines = [head, "-" * len(head)]

    def f(v: float | int | None, fmt: str) -> str:
        return format(v, fmt) if v is not None else "-"

    for (cond, method), t in sorted(tallies.items(), key=_all_last):
        s = t.summary()
        lines.append(
            f"{cond:<14} {method:<6} {s['frames']:>6} {f(s['theta_deg'], '7.3f')} "
            f"{f(s['d_bar_px'], '7.2f')} {f(s['recall'], '7.3f')} {f(s['precision'], '7.3f')} "
            f"{f(s['guidance_ok'], '7.3f')} {f(s['ms_median'], '6.2f')}")
    lines.append("theta: mean angle to the true row (deg, Eq. 28); d-bar: mean distance "
                 "(px, Eq. 29-31); guide: share of frames with the guidance line in tolerance")
    lines += failure_lines(tallies)
    pose = [(k, t.pose_summary()) for k, t in sorted(tallies.items(), key=_all_last)
            if t.pose_frames]
    if pose:
        lines.append("")
        lines.append(f"{'condition':<14} {'method':<6} {'pose ok':>8} {'hdg p50':>8} "
                     f"{'hdg p95':>8} {'xte p50':>8} {'xte p95':>8}")
        def g(p: dict[str, float | int | None], key: str, scale: float = 1.0) -> str:
            v = p[key]
            return f"{v * scale:8.2f}" if v is not None else f"{'-':>8}"

        for (cond, method), p in pose:
            lines.append(f"{cond:<14} {method:<6} {p['pose_within_tol']:8.3f} "
                         f"{g(p, 'heading_err_deg_p50')} {g(p, 'heading_err_deg_p95')} "
                         f"{g(p, 'xte_err_m_p50', 100)} {g(p, 'xte_err_m_p95', 100)}")
        lines.append(f"pose ok: share of frames with heading within {POSE_HEADING_TOL_DEG} deg "
                     f"and cross-track within {100 * POSE_XTE_TOL_M:.0f} cm of the truth "
                     "(single frames, unfiltered); hdg in deg, xte in cm")
    return "\n".join(lines)


def failure_lines(tallies: dict[tuple[str, str], Tally]) -> list[str]:
    """Where each method fails on the whole set (its every frame): the guidance misses
    with no line and with the wrong one (and how many of those had a true row under the
    camera, ``ROW_UNDER_CAMERA_SPACINGS``), the rows missed that were the outermost
    labelled ones, the false positives beyond them."""
    whole = [k for k in tallies if k[0] == ALL_CONDITIONS] or list(tallies)
    lines = []
    for cond, method in sorted(whole, key=lambda k: k[1]):
        t = tallies[(cond, method)]
        missed = t.n_true - len(t.theta)
        lines.append(
            f"{method}: guidance missed in {t.guidance_none + t.guidance_wrong} of "
            f"{t.guidance_frames} frames: {t.guidance_none} no line, {t.guidance_wrong} "
            f"the wrong one ({t.wrong_row_under_camera} with a true row under the camera); "
            f"rows missed {missed} ({t.missed_outermost} the outermost labelled); false "
            f"positives {t.n_false_positive} ({t.false_positives_beyond} beyond the "
            "outermost labelled row)")
    if lines:
        lines.insert(0, "")
        lines.append(f"under the camera: within {ROW_UNDER_CAMERA_SPACINGS} row spacings of "
                     "the bottom-centre pixel, where a row end that far off picks the "
                     "lane on its other side; evaluate --frames FILE lists every frame")
    return lines


#: Frames named per line of :func:`compare_frames`'s changes.
CHANGED_FRAMES_SHOWN = 10


def compare_frames(before: list[dict], after: list[dict]) -> list[str]:
    """What changed between two runs' ``--frames`` records, per method: the frames
    whose guidance line became right (fixed) or stopped being right (broken), and the
    rows matched, gained and lost; frames only one run has are counted apart."""
    def key(r: dict) -> tuple[str, str]:
        return r["image"], r["method"]

    old = {key(r): r for r in before if not r.get("unreadable")}
    lines = []
    for method in sorted({r["method"] for r in after}):
        new = {key(r): r for r in after if r["method"] == method and not r.get("unreadable")}
        both = [k for k in new if k in old]
        fixed = sorted(k[0] for k in both if new[k]["guidance"] == "ok" != old[k]["guidance"])
        broken = sorted(k[0] for k in both if old[k]["guidance"] == "ok" != new[k]["guidance"])
        gained = sum(max(new[k]["matched_rows"] - old[k]["matched_rows"], 0) for k in both)
        lost = sum(max(old[k]["matched_rows"] - new[k]["matched_rows"], 0) for k in both)
        lines.append(f"{method}: {len(both)} frames in both runs ({len(new) - len(both)} "
                     f"in this one only); guidance fixed in {len(fixed)}, broken in "
                     f"{len(broken)}; "
                     f"rows matched +{gained} -{lost}")
        for what, names in (("fixed", fixed), ("broken", broken)):
            if names:
                more = len(names) - CHANGED_FRAMES_SHOWN
                lines.append(f"  {what}: {', '.join(names[:CHANGED_FRAMES_SHOWN])}"
                             + (f" and {more} more" if more > 0 else ""))
    return lines


def read_frames(path: Path) -> list[dict]:
    """The records an earlier ``evaluate --frames`` wrote (a clear error for a file
    that is not one)."""
    import json

    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise SystemExit(f"evaluate: cannot read --against {path}: {e.strerror}") from None
    records = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            needs = {"image", "method"} | (set() if rec.get("unreadable")
                                           else {"guidance", "matched_rows"})
            if not needs <= rec.keys():
                raise ValueError(f"no {', '.join(sorted(needs - rec.keys()))}")
        except (ValueError, AttributeError) as e:
            raise SystemExit(f"evaluate: --against {path} line {n} is not a record of "
                             f"evaluate --frames ({e})") from None
        records.append(rec)
    if not records:
        raise SystemExit(f"evaluate: --against {path} holds no frames")
    return records


# -- the subcommand ------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "evaluate", help=SUBCOMMANDS["evaluate"],
        description="Per condition and method: mean theta (Eq. 28, deg) and d-bar (Eq. "
        "29-31, px) over matched rows, row recall and precision (a detection matches a "
        "true row when its d-bar is under 0.3 x the local row spacing), and the share of "
        "frames whose guidance line is within that tolerance.",
        epilog="example: paddypilot evaluate out/strong --method otsu3 --method otsu2")
    p.add_argument("dataset", type=Path, help="folder of images + label JSONs")
    add_detector_options(p, many_methods=True)
    add_parallel_options(p, "frames")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--frames", type=Path, metavar="FILE",
                   help="also write every frame's figures, a JSON object per frame and "
                   "method per line: image, condition, method, true/detected/matched rows, "
                   "false positives, d-bar per matched row, guidance (ok, wrong, none) "
                   "and its error in px, the true row nearest the bottom centre in row "
                   "spacings; to find the frames a change fixed or broke")
    p.add_argument("--against", type=Path, metavar="FILE",
                   help="an earlier run's --frames file: also print, per method, the "
                   "frames whose guidance line this run fixed or broke and the rows "
                   "matched gained and lost (judge a detector change on every frame, "
                   "not on the averages)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import json
    import sys

    from paddypilot.companion.desk.evaluate import ALL_CONDITIONS, evaluate, format_table

    methods = args.methods or ["otsu3", "otsu2"]
    before = read_frames(args.against) if args.against is not None else None
    records: list[dict] = []
    frames_file = None
    if args.frames is not None:
        try:
            frames_file = open(args.frames, "w", encoding="utf-8")
        except OSError as e:
            raise SystemExit(f"evaluate: cannot write --frames {args.frames}: "
                             f"{e.strerror}") from None

    def keep_frame(path: Path, label: Label, method: str, score: FrameScore | None) -> None:
        rec = {"image": path.name, "condition": label.condition, "method": method}
        rec |= {"unreadable": True} if score is None else score.record()
        if frames_file is not None:
            frames_file.write(json.dumps(rec) + "\n")
        if before is not None:
            records.append(rec)

    per_frame = frames_file is not None or before is not None
    try:
        run = evaluate(args.dataset, methods, detector_config(args, methods[0]),
                       args.workers, args.scheduler,
                       on_frame=keep_frame if per_frame else None)
        first = next(run)
        tallies = first[2]  # updated in place by every later step of the run
        for _ in progress(run, first[1], "evaluate", args.quiet or args.json):
            pass
    except ValueError as e:
        raise SystemExit(f"evaluate: {e}") from None
    finally:
        if frames_file is not None:
            frames_file.close()
    if args.json:
        print(json.dumps({f"{c}/{m}": t.summary() for (c, m), t in sorted(tallies.items())},
                         indent=1))
    else:
        print(format_table(tallies))
    if before is not None:
        changes = compare_frames(before, records)
        if args.json:
            print(json.dumps({"against": str(args.against), "changes": changes}))
        else:
            print(f"\nagainst {args.against}:")
            print("\n".join(changes))
    # (counted once: under the first method, in each condition but the whole set's)
    unreadable = sum(t.unreadable for (cond, m), t in tallies.items()
                     if m == methods[0] and cond != ALL_CONDITIONS)
    if unreadable:
        print(f"evaluate: {unreadable} image(s) could not be read (not an image, or "
              "corrupt): left out of the figures above", file=sys.stderr)
    return 1 if unreadable else 0
