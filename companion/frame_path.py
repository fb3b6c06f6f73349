"""One frame from image to guidance output, the same for ``run``, ``replay`` and
``evaluate``: detect the rows, measure the lane around the vehicle (through the camera
at the hull's attitude of the frame), lock it to the lane followed, filter, command."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from paddypilot.guidance import Guidance, GuidanceOutput, VehiclePose
from paddypilot.vision import CropRowDetector, Detection


@dataclass(frozen=True)
class FrameResult:
    """What one frame gave; ``error`` names a detector fault (then no detection)."""

    detection: Detection | None
    output: GuidanceOutput
    error: str | None = None


def process_frame(detector: CropRowDetector, guidance: Guidance, image: np.ndarray,
                  t_capture_s: float, pose: VehiclePose | None = None,
                  previous: Detection | None = None) -> FrameResult:
    """Detect and guide one frame taken at ``t_capture_s`` with the vehicle at ``pose``;
    ``previous`` is the last frame's detection of the same camera (its vanishing point
    is searched near first, see ``DetectorConfig.vp_full_search_frames``).

    A detector fault on one frame must not stop guidance: it is reported in the result
    and the frame counts as one without rows."""
    h, w = image.shape[:2]
    try:
        det = detector.detect(image, previous)
    except Exception as e:  # any fault of one frame is reported, not raised
        return FrameResult(None, guidance.step(t_capture_s, None, pose),
                           f"{type(e).__name__}: {e}")
    return FrameResult(det, guidance.update_from_rows(t_capture_s, det.lane_rows, det.lane,
                                                      w, h, pose))
