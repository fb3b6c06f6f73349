"""The paper's Figure-5 style picture of a detection, for people to look at.

Feature points (small grey dots), merged strip clusters (dots coloured by the row they
joined), fitted rows (coloured lines), the guidance line (thick white-outlined blue),
and a caption with the method and timing. Pure drawing: returns a new image.
"""

from __future__ import annotations

import cv2
import numpy as np

from paddypilot.vision.detector import Detection

_PALETTE = [(0, 0, 255), (0, 255, 255), (255, 0, 255), (0, 128, 255), (255, 255, 0),
            (128, 0, 255), (0, 255, 128), (255, 128, 0)]
GUIDANCE_BGR = (255, 64, 0)
SHIFT = 4


def _pt(x: float, y: float) -> tuple[int, int]:
    return round(x * (1 << SHIFT)), round(y * (1 << SHIFT))


def draw_detection(bgr: np.ndarray, det: Detection, show_mask: bool = False) -> np.ndarray:
    """A copy of ``bgr`` with the detection drawn over it.

    With ``show_mask`` (and a detection made with ``keep_debug``) the crop mask is
    tinted in, so a reader can see what the threshold kept."""
    out = bgr.copy()
    h = det.height_px
    mask = det.debug.get("mask")
    if show_mask and isinstance(mask, np.ndarray):
        tint = out.copy()
        tint[mask.astype(bool)] = (255, 255, 255)
        out = cv2.addWeighted(out, 0.6, tint, 0.4, 0)
    points = det.debug.get("points")
    if points is not None:
        for x, y in zip(points.x, points.y, strict=True):  # type: ignore[attr-defined]
            cv2.circle(out, _pt(x, y), 2 << SHIFT, (200, 200, 200), -1, cv2.LINE_AA, SHIFT)
    chains = det.debug.get("row_clusters") or []
    for i, c in enumerate(chains):  # type: ignore[union-attr]
        colour = _PALETTE[i % len(_PALETTE)]
        for x, y in zip(c.x, c.y, strict=True):
            cv2.circle(out, _pt(x, y), 4 << SHIFT, colour, -1, cv2.LINE_AA, SHIFT)
    for i, r in enumerate(det.rows):
        colour = _PALETTE[i % len(_PALETTE)]
        cv2.line(out, _pt(r.x_top, 0), _pt(r.x_bottom, h - 1), colour, 2, cv2.LINE_AA, SHIFT)
    if det.guidance is not None:
        g = det.guidance
        cv2.line(out, _pt(g.x_top, 0), _pt(g.x_bottom, h - 1), (255, 255, 255), 5,
                 cv2.LINE_AA, SHIFT)
        cv2.line(out, _pt(g.x_top, 0), _pt(g.x_bottom, h - 1), GUIDANCE_BGR, 3, cv2.LINE_AA,
                 SHIFT)
    caption = (f"{det.method}  k>{det.crop_threshold}  rows {len(det.rows)}  "
               f"{det.total_ms:.1f} ms")
    cv2.putText(out, caption, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3,
                cv2.LINE_AA)
    cv2.putText(out, caption, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1,
                cv2.LINE_AA)
    return out
