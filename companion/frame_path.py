"""One frame from image to guidance output, the same for ``run`` and ``replay``: detect
the rows below the horizon the camera sees, measure the lane around the vehicle (through
the camera at the hull's attitude of the frame), lock it to the lane followed, filter,
command."""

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
    # Above the horizon and the band under it where rows merge, the camera sees no rows:
    # the detector leaves it out (sky, trees, the far headland). A frame whose size the
    # camera model cannot take raises here, as it does in guidance: not a frame's fault.
    ground_top = guidance.ground_top_px(w, h, pose)
    try:
        det = detector.detect(image, previous, ground_top, guidance.vp_band_px(w, h, pose))
    except Exception as e:  # any fault of one frame is reported, not raised
        return FrameResult(None, guidance.step(t_capture_s, None, pose),
                           f"{type(e).__name__}: {e}")
    return FrameResult(det, guidance.update_from_rows(t_capture_s, det.lane_rows, det.lane,
                                                      w, h, pose))
