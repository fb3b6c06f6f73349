"""Small-island filter (paper 2.1.3): drop 8-connected white components below an area."""

from __future__ import annotations

import cv2
import numpy as np


def remove_small_islands(mask: np.ndarray, min_area_px: int) -> np.ndarray:
    """Binary mask (H, W) uint8 {0, 1} without the 8-connected components smaller than
    ``min_area_px`` pixels (paper: 30 px at 640x480)."""
    if min_area_px <= 1 or not mask.any():
        return mask
    # BBDT (Grana et al. 2010) labels 8-connected components about twice as fast as
    # OpenCV's default choice on these sparse masks, with the same result. Only the
    # areas are needed: a histogram of 16-bit labels costs less than OpenCV's full
    # statistics (boxes and centroids too): the filter 1.25 -> 1.13 ms at 640x480,
    # 0.94 -> 0.72 ms at 512x512.
    try:
        n, labels = cv2.connectedComponentsWithAlgorithm(mask, 8, cv2.CV_16U, cv2.CCL_BBDT)
        area = cv2.calcHist([labels], [0], None, [n], [0, n]).ravel()
    except cv2.error:  # more components than 16-bit labels hold (a mask of speckle)
        n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
            mask, 8, cv2.CV_32S, cv2.CCL_BBDT)
        area = stats[:, cv2.CC_STAT_AREA]
    keep = (area >= min_area_px).astype(np.uint8)
    keep[0] = 0  # background
    if keep[1:].all():
        return mask
    if n <= 256:  # the usual case: an 8-bit table lookup, 4x faster than take
        return cv2.LUT(labels.astype(np.uint8), np.pad(keep, (0, 256 - n)))
    return np.take(keep, labels)
