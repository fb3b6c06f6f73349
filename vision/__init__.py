"""Pure image -> crop rows: the detector of Yu et al., Remote Sens. 2021, 13, 901."""

from paddypilot.vision.config import METHODS, DetectorConfig
from paddypilot.vision.detector import CropRowDetector, Detection
from paddypilot.vision.rows import CentreLine, RowLine, central_line
from paddypilot.vision.threshold import choose_classes

__all__ = [
    "METHODS",
    "CentreLine",
    "CropRowDetector",
    "Detection",
    "DetectorConfig",
    "RowLine",
    "central_line",
    "choose_classes",
]
