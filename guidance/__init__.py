"""Pure geometry and control: detected rows -> heading / cross-track error -> command.

Sign convention: see ``guidance.camera`` (positive = the lane is to the right).
"""

from guidance.camera import CameraModel, pitch_from_vertical
from guidance.config import CameraConfig, GuidanceConfig
from guidance.control import Controller, SteeringCommand, desired_speed, pure_pursuit, stanley
from guidance.errors import ImageRow, Measurement, measure, project_row
from guidance.filter import Estimate, GuidanceFilter, RowState
from guidance.pipeline import Guidance, GuidanceOutput

__all__ = [
    "CameraConfig",
    "CameraModel",
    "Controller",
    "Estimate",
    "Guidance",
    "GuidanceConfig",
    "GuidanceFilter",
    "GuidanceOutput",
    "ImageRow",
    "Measurement",
    "RowState",
    "SteeringCommand",
    "desired_speed",
    "measure",
    "pitch_from_vertical",
    "project_row",
    "pure_pursuit",
    "stanley",
]
