"""Pure geometry and control: detected rows -> heading / cross-track error -> command.

Sign convention: see ``guidance.camera`` (positive = the lane is to the right).
"""

from paddypilot.guidance.camera import CameraModel, pitch_from_vertical
from paddypilot.guidance.config import CameraConfig, CoverageConfig, GuidanceConfig
from paddypilot.guidance.control import (
    Controller,
    SteeringCommand,
    desired_speed,
    pure_pursuit,
    stanley,
)
from paddypilot.guidance.coverage import FieldPass
from paddypilot.guidance.filter import Estimate, GuidanceFilter, RowState
from paddypilot.guidance.follower import Guidance
from paddypilot.guidance.measurement import ImageRow, Measurement, measure, project_row
from paddypilot.guidance.types import GuidanceOutput, VehiclePose

__all__ = [
    "CameraConfig",
    "CameraModel",
    "Controller",
    "CoverageConfig",
    "Estimate",
    "FieldPass",
    "Guidance",
    "GuidanceConfig",
    "GuidanceFilter",
    "GuidanceOutput",
    "ImageRow",
    "Measurement",
    "RowState",
    "SteeringCommand",
    "VehiclePose",
    "desired_speed",
    "measure",
    "pitch_from_vertical",
    "project_row",
    "pure_pursuit",
    "stanley",
]
