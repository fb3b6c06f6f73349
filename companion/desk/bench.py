"""``paddypilot bench``: per-stage detector timings with same-run baselines.

Speed goals are judged here, not in unit tests. Everything runs single-threaded
(``cv2.setNumThreads(1)``) on frames rendered in the same run, and the threshold search
is compared, on the same grey images, with OpenCV's two-class Otsu and with
scikit-image's ``threshold_multiotsu``: the ratios are what to compare across machines.

``--suite`` measures what the speed goals are stated in, each as a ratio to a baseline
of the same run: ``detect`` against one plain pass (``cvtColor`` to grey and
``cv2.threshold`` with Otsu) on the same frames, for every level and for each labelled
folder given, split into the method's own pixel passes (its floor) and the point stages
after them; the tail (p99 and max over the median) of each set; a 320x240 frame's
time over a 640x480 one's; the moderate set, moderate frames of the camera sizes of
:data:`CAMERA_SIZES_PX` and each folder at the working widths of
:data:`WORK_WIDTHS_PX`; detect over a sequence (a camera driven down a lane), the
vanishing point tracked from frame to frame as in ``run``, against the same frames each
alone; and the loop's own latency
(:func:`loop_latency`) on that sequence: capture to the setpoint leaving the socket in
``run``'s loop, against the detector's time on the same frames in the same loop.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from paddypilot.companion.desk.common import parse_size, sim_level
from paddypilot.companion.sources import Frame, FrameSource
from paddypilot.sim.dataset import drive_frames, synth_frames
from paddypilot.vision import CropRowDetector, DetectorConfig
from paddypilot.vision.indices import exg
from paddypilot.vision.threshold import histogram, otsu3


@dataclass(frozen=True)
class Timing:
    median_ms: float
    p95_ms: float

    @classmethod
    def of(cls, samples_ms: list[float]) -> Timing:
        a = np.asarray(samples_ms)
        return cls(float(np.median(a)), float(np.percentile(a, 95)))


def _time(fn: Callable[[], object], repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def run_bench(width_px: int = 640, height_px: int = 480, n_frames: int = 30,
              level: str = "moderate", repeats: int = 5,
              config: DetectorConfig | None = None) -> dict[str, object]:
    """Time the detector and the baselines; returns a JSON-ready dict."""
    cv2.setNumThreads(1)
    frames = [img for img, _ in synth_frames(n_frames, level, seed=2024, width_px=width_px,
                                             height_px=height_px)]
    det = CropRowDetector(config or DetectorConfig())
    stages: dict[str, list[float]] = {}
    totals: list[float] = []
    for img in frames:
        det.detect(img)  # warm-up of this frame's buffers
        for _ in range(repeats):
            r = det.detect(img)
            totals.append(r.total_ms)
            for k, v in r.timings_ms.items():
                stages.setdefault(k, []).append(v)
    greys = [exg(img) for img in frames]
    ours, hist_ms, cv_otsu, sk = [], [], [], []
    try:
        from skimage.filters import threshold_multiotsu
    except ImportError:  # scikit-image is a dev extra
        threshold_multiotsu = None
    for g in greys:
        hist = histogram(g)
        ours += _time(lambda h=hist: otsu3(h), repeats)
        hist_ms += _time(lambda g=g: histogram(g), repeats)
        cv_otsu += _time(lambda g=g: cv2.threshold(g, 0, 255, cv2.THRESH_BINARY
                                                   + cv2.THRESH_OTSU), repeats)
        if threshold_multiotsu is not None:
            sk += _time(lambda g=g: threshold_multiotsu(g, classes=3), repeats)
    search = Timing.of(ours)
    with_hist = Timing.of([a + b for a, b in zip(ours, hist_ms, strict=True)])
    out: dict[str, object] = {
        "size": [width_px, height_px], "frames": n_frames, "level": level,
        "threads": cv2.getNumThreads(),
        "detect_ms": Timing.of(totals).__dict__,
        "stages_ms": {k: Timing.of(v).__dict__ for k, v in stages.items()},
        "otsu3_search_ms": search.__dict__,
        "otsu3_with_histogram_ms": with_hist.__dict__,
        "cv2_otsu2_ms": Timing.of(cv_otsu).__dict__,
        "detect_fps": 1e3 / Timing.of(totals).median_ms,
    }
    if sk:
        out["skimage_multiotsu_ms"] = Timing.of(sk).__dict__
        out["ratio_skimage_over_otsu3_search"] = Timing.of(sk).median_ms / search.median_ms
        out["ratio_skimage_over_otsu3_with_histogram"] = (Timing.of(sk).median_ms
                                                         / with_hist.median_ms)
    out["ratio_otsu3_with_histogram_over_cv2_otsu2"] = (with_hist.median_ms
                                                       / Timing.of(cv_otsu).median_ms)
    return out


#: Working widths (``DetectorConfig.work_width_px``) the suite times, the paper's first,
#: on frames of these common camera sizes besides 640x480.
WORK_WIDTHS_PX = (640, 480, 320)
CAMERA_SIZES_PX = ((1280, 720), (1920, 1080))

#: The detector's stages that pass over the pixels (``Detection.timings_ms`` keys): the
#: method's own floor, since no detector of it can skip them. The rest of a detection,
#: from the strips' points to the guidance line, is its point stages.
PIXEL_STAGES = ("resize", "index", "threshold", "islands", "features")


def _grey_otsu(img: np.ndarray) -> None:
    """The baseline pass: grey and a two-class Otsu threshold, in OpenCV."""
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    cv2.threshold(grey, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)


def time_set(frames: list[np.ndarray], repeats: int = 3,
             config: DetectorConfig | None = None) -> dict[str, float]:
    """Detect time of a set (median, p95, p99, max; ms) and of the grey+Otsu pass on the
    same frames, interleaved frame by frame so that both meet the same machine load.

    The tail is given twice: over every run (``ratio_p99_over_median``,
    ``ratio_max_over_median``: what the machine did, its other processes included) and
    over each frame's best of ``repeats`` runs (``ratio_frame_p99_over_median``,
    ``ratio_frame_max_over_median``: what the frame costs the detector, the slow frames
    of the data, with a busy machine's pauses taken out as ``timeit`` does).

    Each detection is also split, from its own stage timings, into its pixel passes
    (:data:`PIXEL_STAGES`, the floor) and the point stages after them, each as a ratio
    to the grey+Otsu pass."""
    det = CropRowDetector(config or DetectorConfig())
    detect, base, pixel = [], [], []
    for img in frames:
        det.detect(img)  # warm-up of this frame's buffers
        _grey_otsu(img)
        for _ in range(repeats):
            t0 = time.perf_counter()
            found = det.detect(img)
            detect.append((time.perf_counter() - t0) * 1e3)
            pixel.append(sum(found.timings_ms.get(k, 0.0) for k in PIXEL_STAGES))
            base += _time(lambda img=img: _grey_otsu(img), 1)
    d = np.asarray(detect)
    per_frame = d.reshape(len(frames), repeats).min(axis=1)
    median = float(np.median(d))
    frame_median = float(np.median(per_frame))
    base_ms = float(np.median(base))
    pixel_ms = float(np.median(pixel))
    points_ms = float(np.median(d - np.asarray(pixel)))
    return {"frames": len(frames), "detect_median_ms": median,
            "pixel_passes_median_ms": pixel_ms, "point_stages_median_ms": points_ms,
            "ratio_pixel_passes_over_grey_otsu": pixel_ms / base_ms,
            "ratio_point_stages_over_grey_otsu": points_ms / base_ms,
            "detect_p95_ms": float(np.percentile(d, 95)),
            "detect_p99_ms": float(np.percentile(d, 99)), "detect_max_ms": float(d.max()),
            "grey_otsu_median_ms": base_ms,
            "ratio_detect_over_grey_otsu": median / base_ms,
            "ratio_p99_over_median": float(np.percentile(d, 99)) / median,
            "ratio_max_over_median": float(d.max()) / median,
            "frame_best_median_ms": frame_median, "frame_best_max_ms": float(per_frame.max()),
            "ratio_frame_p99_over_median": float(np.percentile(per_frame, 99)) / frame_median,
            "ratio_frame_max_over_median": float(per_frame.max()) / frame_median}


def time_sequence(frames: list[np.ndarray], repeats: int = 3,
                  config: DetectorConfig | None = None) -> dict[str, float]:
    """Detect time over a sequence (a camera driven down a lane) as ``run`` sees it, each
    frame's vanishing point searched near the last one's, against each frame detected
    on its own; interleaved frame by frame, and the grey+Otsu pass beside them."""
    det = CropRowDetector(config or DetectorConfig())
    tracked, alone, base = [], [], []
    for _ in range(repeats):
        previous = None
        for img in frames:
            t0 = time.perf_counter()
            previous = det.detect(img, previous)
            tracked.append((time.perf_counter() - t0) * 1e3)
            alone += _time(lambda img=img: det.detect(img), 1)
            base += _time(lambda img=img: _grey_otsu(img), 1)
    t_med, a_med, b_med = (float(np.median(v)) for v in (tracked, alone, base))
    return {"frames": len(frames), "tracked_median_ms": t_med, "alone_median_ms": a_med,
            "grey_otsu_median_ms": b_med, "ratio_tracked_over_alone": t_med / a_med,
            "ratio_tracked_over_grey_otsu": t_med / b_med}


def _at_work_widths(frames: list[np.ndarray], repeats: int) -> dict[str, float]:
    """Detect's median ms on ``frames`` at each of :data:`WORK_WIDTHS_PX` (frames no
    wider than a width are detected at their own size)."""
    return {str(w): time_set(frames, repeats, DetectorConfig(work_width_px=w))
            ["detect_median_ms"] for w in WORK_WIDTHS_PX}


def run_suite(n_frames: int = 20, repeats: int = 3,
              datasets: tuple[str, ...] = ()) -> dict[str, object]:
    """The speed goals' ratios: every level at 640x480, the labelled folders given, and
    320x240 against 640x480 (moderate, the same poses)."""
    from paddypilot.sim.labels import dataset_items
    from paddypilot.sim.levels import LEVELS

    cv2.setNumThreads(1)
    sets: dict[str, dict[str, float]] = {}
    rendered: dict[str, list[np.ndarray]] = {}
    for level in LEVELS:
        rendered[level] = [img for img, _ in synth_frames(n_frames, level, seed=2024)]
        sets[level] = time_set(rendered[level], repeats)
    widths: dict[str, dict[str, float]] = {"moderate": _at_work_widths(rendered["moderate"],
                                                                        repeats)}
    for w, h in CAMERA_SIZES_PX:
        frames = [img for img, _ in synth_frames(n_frames, "moderate", seed=2024, width_px=w,
                                                 height_px=h)]
        widths[f"moderate, {w}x{h}"] = _at_work_widths(frames, repeats)
    for root in datasets:
        frames = [img for path, _ in dataset_items(root)
                  if (img := cv2.imread(str(path), cv2.IMREAD_COLOR)) is not None]
        sets[str(root)] = time_set(frames, repeats)
        widths[str(root)] = _at_work_widths(frames, repeats)
    small = [img for img, _ in synth_frames(n_frames, "moderate", seed=2024, width_px=320,
                                            height_px=240)]
    # The same poses at 640x480 are the moderate set, timed again beside the small one.
    t_small, t_large = time_set(small, repeats), time_set(rendered["moderate"], repeats)
    sequence = [img for img, _ in drive_frames("moderate", 2 * n_frames, seed=2024)]
    return {"threads": cv2.getNumThreads(), "sets": sets, "work_widths_ms": widths,
            "sequence": time_sequence(sequence, repeats),
            "ratio_320x240_over_640x480": (t_small["detect_median_ms"]
                                           / t_large["detect_median_ms"]),
            "detect_320x240_median_ms": t_small["detect_median_ms"],
            "detect_640x480_median_ms": t_large["detect_median_ms"],
            "loop": loop_latency(sequence, n_commands=min(100, 10 * n_frames))}


class _ExposedFrames(FrameSource):
    """Frames handed to the loop as a camera would: each counts as exposed the moment it
    is read (age 0), at ``fps``, round and round."""

    def __init__(self, frames: list[np.ndarray], fps: float) -> None:
        super().__init__()
        self.frames, self.period_s = frames, 1.0 / fps
        self._next = time.perf_counter()

    def read(self, timeout_s: float = 0.0) -> Frame | None:
        now = time.perf_counter()
        if now < self._next:
            time.sleep(min(timeout_s, self._next - now))
            if time.perf_counter() < self._next:
                return None
        self._next += self.period_s
        return self._frame(self.frames[self._seq % len(self.frames)], "bench")


def loop_latency(frames: list[np.ndarray], n_commands: int = 100, fps: float = 10.0,
                 timeout_s: float = 60.0) -> dict[str, float]:
    """Capture -> MAVLink latency of ``run``'s loop (``Companion``) on ``frames``, each
    read the moment it is exposed, against the simulated autopilot in a process of its
    own (``paddypilot sim --engage`` on loopback UDP); and the detector's time on the
    same frames in the same loop. Latency p50 over detect p50 says what the loop adds."""
    import subprocess
    import sys

    from paddypilot.companion.build import build_companion
    from paddypilot.companion.link import LinkConfig, MavLink
    from paddypilot.companion.run import LinkState, RunConfig
    from paddypilot.guidance import GuidanceConfig
    from paddypilot.sim.loopback import free_udp_port
    from paddypilot.sim.world import synthetic_camera

    port = free_udp_port()
    # Calm water: the frames were rendered from a level hull, and the attitude the
    # autopilot reports places the horizon, so a wave-pitched hull would hide the rows.
    sim = subprocess.Popen([sys.executable, "-m", "paddypilot", "sim", "--engage", "--calm",
                            "--mavlink", f"udpin:127.0.0.1:{port}",
                            "--duration", str(timeout_s + 30)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        link_cfg = LinkConfig(connection=f"udpout:127.0.0.1:{port}")
        h, w = frames[0].shape[:2]
        comp = build_companion(RunConfig(link=link_cfg), _ExposedFrames(frames, fps),
                               MavLink(link_cfg), synthetic_camera(w, h), DetectorConfig(),
                               GuidanceConfig())
        detect_ms: list[float] = []
        seen = 0
        end = time.perf_counter() + timeout_s
        while time.perf_counter() < end:
            comp.step(frame_timeout_s=0.002)
            if comp.frames != seen:
                seen = comp.frames
                if comp.link_state is LinkState.COMMANDING and comp.last_detection:
                    detect_ms.append(comp.last_detection.total_ms)
            if len(comp.counters.latency_ms) >= n_commands:
                break
        lat = np.asarray(comp.counters.latency_ms)
        comp.shutdown()
    finally:
        sim.terminate()
        sim.wait(10)
    if len(lat) == 0:
        raise RuntimeError("the loop never commanded the simulated autopilot")
    det = float(np.median(detect_ms)) if detect_ms else float("nan")
    return {"commands": len(lat), "latency_p50_ms": float(np.median(lat)),
            "latency_p95_ms": float(np.percentile(lat, 95)), "detect_median_ms": det,
            "latency_p50_minus_detect_ms": float(np.median(lat)) - det,
            "ratio_latency_p95_over_detect": float(np.percentile(lat, 95)) / det}


def format_suite(r: dict[str, object]) -> str:
    lines = [f"detect against one grey+Otsu pass on the same frames, {r['threads']} thread(s)",
             "  (tail: p99 and max over the median, of every run / of each frame's best run)",
             "  (pixel: its passes over the pixels, index to strips, the method's floor;"
             " points: the stages after them; both as ratios to grey+Otsu)",
             f"  {'set':<36} {'frames':>6} {'detect ms':>9} {'grey+otsu':>9} {'ratio':>6} "
             f"{'pixel':>6} {'points':>6} {'p99/med':>13} {'max/med':>13}"]
    for name, v in r["sets"].items():  # type: ignore[union-attr]
        p99 = f"{v['ratio_p99_over_median']:5.2f}x/{v['ratio_frame_p99_over_median']:4.2f}x"
        top = f"{v['ratio_max_over_median']:5.2f}x/{v['ratio_frame_max_over_median']:4.2f}x"
        lines.append(f"  {name[-36:]:<36} {v['frames']:>6} {v['detect_median_ms']:9.2f} "
                     f"{v['grey_otsu_median_ms']:9.3f} {v['ratio_detect_over_grey_otsu']:5.1f}x"
                     f" {v['ratio_pixel_passes_over_grey_otsu']:5.1f}x"
                     f" {v['ratio_point_stages_over_grey_otsu']:5.1f}x {p99} {top}")
    lines.append(f"  320x240 over 640x480 (moderate): {r['ratio_320x240_over_640x480']:.2f}x "
                 f"({r['detect_320x240_median_ms']:.2f} / {r['detect_640x480_median_ms']:.2f}"
                 " ms)")
    for name, by_width in r.get("work_widths_ms", {}).items():  # type: ignore[union-attr]
        at = [f"{w} px {ms:.2f} ms ({ms / by_width[str(WORK_WIDTHS_PX[0])]:.2f}x)"
              for w, ms in by_width.items()]
        lines.append(f"  working width, {name[-36:]}: {', '.join(at)}")
    seq = r.get("sequence")
    if isinstance(seq, dict):
        lines.append(f"  a sequence of {seq['frames']} moderate frames, VP tracked: "
                     f"{seq['tracked_median_ms']:.2f} ms = {seq['ratio_tracked_over_alone']:.2f}x"
                     f" each frame alone ({seq['alone_median_ms']:.2f} ms), "
                     f"{seq['ratio_tracked_over_grey_otsu']:.1f}x grey+Otsu")
    loop = r.get("loop")
    if isinstance(loop, dict):
        lines.append(f"  run's loop, capture -> MAVLink over {loop['commands']} commands: p50 "
                     f"{loop['latency_p50_ms']:.2f} ms = detect {loop['detect_median_ms']:.2f} "
                     f"+ {loop['latency_p50_minus_detect_ms']:.2f} ms; p95 "
                     f"{loop['latency_p95_ms']:.2f} ms = "
                     f"{loop['ratio_latency_p95_over_detect']:.2f}x detect")
    return "\n".join(lines)


def format_bench(r: dict[str, object]) -> str:
    lines = [f"detector on {r['frames']} {r['level']} frames of {r['size'][0]}x{r['size'][1]}"  # type: ignore[index]
             f", {r['threads']} thread(s); median / p95 ms"]
    for k, v in r["stages_ms"].items():  # type: ignore[union-attr]
        lines.append(f"  {k:<12} {v['median_ms']:7.3f} / {v['p95_ms']:7.3f}")
    d = r["detect_ms"]
    lines.append(f"  {'detect':<12} {d['median_ms']:7.3f} / {d['p95_ms']:7.3f}"  # type: ignore[index]
                 f"   ({r['detect_fps']:.0f} fps)")
    lines.append("threshold search on the same grey frames:")
    for key, name in (("otsu3_search_ms", "3-class Otsu search (ours)"),
                      ("otsu3_with_histogram_ms", "  + its histogram"),
                      ("cv2_otsu2_ms", "cv2 2-class Otsu (baseline)"),
                      ("skimage_multiotsu_ms", "skimage threshold_multiotsu (baseline)")):
        if key in r:
            lines.append(f"  {name:<40} {r[key]['median_ms']:7.3f} ms")  # type: ignore[index]
    for key in ("ratio_skimage_over_otsu3_search", "ratio_skimage_over_otsu3_with_histogram",
                "ratio_otsu3_with_histogram_over_cv2_otsu2"):
        if key in r:
            lines.append(f"  {key:<40} {r[key]:7.2f}x")
    return "\n".join(lines)


# -- the subcommand ------------------------------------------------------------
def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser(
        "bench", help=SUBCOMMANDS["bench"],
        description="Single-threaded per-stage median and p95 times of the detector on "
        "rendered frames, and the 3-class threshold search against OpenCV's Otsu and "
        "scikit-image's threshold_multiotsu on the same images, as ratios.")
    p.add_argument("--size", type=parse_size, default=(640, 480), help="WxH (default 640x480)")
    p.add_argument("--frames", type=int, default=30, help="frames (default 30)")
    p.add_argument("--level", type=sim_level, metavar="LEVEL", default="moderate",
                   help="interference of the synthetic frames timed (default moderate)")
    p.add_argument("--suite", action="store_true",
                   help="also the speed goals' ratios: detect over a grey+Otsu pass for "
                   "every level (and each --dataset), the tail, 320x240 over 640x480")
    p.add_argument("--dataset", action="append", default=[], type=Path, metavar="DIR",
                   help="a labelled folder for --suite (e.g. crdld-train); repeatable")
    p.add_argument("--json", action="store_true", help="print the timings as JSON")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import json

    from paddypilot.companion.desk.bench import format_bench, format_suite, run_bench, run_suite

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
