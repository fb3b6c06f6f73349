"""One way to put a companion together: its run log (header and rotation) and the loop,
for ``run`` on the boat, the desk's ``demo`` and the benchmarks alike."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TextIO

from paddypilot.companion.clock import Clock
from paddypilot.companion.link import MavLink
from paddypilot.companion.run import Companion, RunConfig, header
from paddypilot.companion.run_log import RunLog
from paddypilot.companion.sources import FrameSource
from paddypilot.guidance import CameraModel, CoverageConfig, GuidanceConfig
from paddypilot.vision import DetectorConfig


def build_companion(run: RunConfig, source: FrameSource, link: MavLink, camera: CameraModel,
                    detector: DetectorConfig, guidance: GuidanceConfig,
                    coverage: CoverageConfig | None = None, *, log_path: Path | None = None,
                    header_extra: dict[str, Any] | None = None, clock: Clock | None = None,
                    status_stream: TextIO | None = None, recorder: Any = None,
                    preview: Any = None) -> Companion:
    """The loop over ``source`` and ``link``, logging to ``log_path`` (none without one)
    a header of every setting (plus ``header_extra``), rotated at ``run.log_max_mb``."""
    log = None
    if log_path is not None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log = RunLog(log_path, header(run, camera, detector, guidance, coverage)
                     | (header_extra or {}), max_bytes=int(run.log_max_mb * (1 << 20)))
    return Companion(run, source, link, camera, detector, guidance, clock=clock, log=log,
                     status_stream=status_stream, recorder=recorder, preview=preview,
                     coverage=coverage)
