"""The paper's Figure-5 style picture of a detection, for people to look at.

Feature points (small grey dots), merged strip clusters (dots coloured by the row they
joined), fitted rows (coloured lines), the guidance line (thick white-outlined blue),
and a caption with the method and timing. Pure drawing: returns a new image.
"""

from __future__ import annotations

import cv2
import numpy as np

from paddypilot.vision.detector import Detection
from paddypilot.vision.rows import scaled_px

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
    # The debug images and points are in the working size's pixels
    # (DetectorConfig.work_width_px), the rows in the frame's: scale the former up.
    sx = sy = 1.0
    if isinstance(mask, np.ndarray) and mask.shape[:2] != out.shape[:2]:
        sx, sy = out.shape[1] / mask.shape[1], out.shape[0] / mask.shape[0]
        mask = cv2.resize(mask, (out.shape[1], out.shape[0]),
                          interpolation=cv2.INTER_NEAREST)

    def at(x: float, y: float) -> tuple[int, int]:
        return _pt(scaled_px(x, sx), scaled_px(y, sy))

    if show_mask and isinstance(mask, np.ndarray):
        tint = out.copy()
        tint[mask.astype(bool)] = (255, 255, 255)
        out = cv2.addWeighted(out, 0.6, tint, 0.4, 0)
    points = det.debug.get("points")
    if points is not None:
        for x, y in zip(points.x, points.y, strict=True):  # type: ignore[attr-defined]
            cv2.circle(out, at(x, y), 2 << SHIFT, (200, 200, 200), -1, cv2.LINE_AA, SHIFT)
    chains = det.debug.get("row_clusters") or []
    for i, c in enumerate(chains):  # type: ignore[union-attr]
        colour = _PALETTE[i % len(_PALETTE)]
        for x, y in zip(c.x, c.y, strict=True):
            cv2.circle(out, at(x, y), 4 << SHIFT, colour, -1, cv2.LINE_AA, SHIFT)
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
    draw_text_panel(out, [caption], "top")
    return out


#: Text of the overlay's panels: font, scale per 480 px of image height, line spacing.
FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE_PER_480_PX = 0.55
PANEL_ALPHA = 0.65


def draw_text_panel(img: np.ndarray, lines: list[str], where: str = "bottom") -> None:
    """Write ``lines`` in place at the image's top or bottom edge, white on a dark
    translucent band the width of the image: every line on its own row, legible over
    bright crops and dark water alike (no outlined copy under it). Scales with the
    image's height."""
    h, w = img.shape[:2]
    scale = FONT_SCALE_PER_480_PX * h / 480.0
    margin = max(6, round(8 * scale))
    widest = max(cv2.getTextSize(t, FONT, scale, 1)[0][0] for t in lines)
    scale *= min(1.0, (w - 2 * margin) / max(widest, 1))  # a long line fits, smaller
    thick = max(1, round(scale * 2))
    (_, th), base = cv2.getTextSize("Ag", FONT, scale, thick)
    step = th + base + max(4, round(6 * scale))
    band_h = step * len(lines) + max(4, round(4 * scale))
    y0 = 0 if where == "top" else h - band_h
    roi = img[y0:y0 + band_h]
    roi[:] = (roi.astype(np.float32) * (1 - PANEL_ALPHA)).astype(np.uint8)
    for i, text in enumerate(lines):
        y = y0 + (i + 1) * step - base
        cv2.putText(img, text, (margin, y), FONT, scale, (255, 255, 255),
                    thick, cv2.LINE_AA)
