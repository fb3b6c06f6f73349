"""Pure image -> crop rows: the detector of Yu et al., Remote Sens. 2021, 13, 901."""

from paddypilot.vision.detector import (
    METHODS,
    CropRowDetector,
    Detection,
    DetectorConfig,
    choose_classes,
)
from paddypilot.vision.rows import GuidanceLine, RowLine, central_line

__all__ = [
    "METHODS",
    "CropRowDetector",
    "Detection",
    "DetectorConfig",
    "GuidanceLine",
    "RowLine",
    "central_line",
    "choose_classes",
]
