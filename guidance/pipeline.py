"""Guidance for one frame: rows -> measurement -> filtered estimate -> steering command."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from guidance.camera import CameraModel
from guidance.config import GuidanceConfig
from guidance.control import Controller, SteeringCommand
from guidance.errors import Measurement, RowLike, measure
from guidance.filter import Estimate, GuidanceFilter


@dataclass(frozen=True)
class GuidanceOutput:
    measurement: Measurement | None
    estimate: Estimate
    command: SteeringCommand  # zero speed whenever the estimate is not valid


class Guidance:
    """Stateful guidance: call :meth:`update` once per processed frame, in time order."""

    def __init__(self, camera: CameraModel, config: GuidanceConfig | None = None) -> None:
        self.camera = camera
        self.config = config or GuidanceConfig()
        self.filter = GuidanceFilter(self.config)
        self.controller = Controller(self.config)
        self._sized: dict[tuple[int, int], CameraModel] = {}

    def camera_for(self, width_px: int, height_px: int) -> CameraModel:
        """The camera model scaled to a frame size (cached)."""
        key = (width_px, height_px)
        if key not in self._sized:
            same = (width_px, height_px) == (self.camera.width_px, self.camera.height_px)
            self._sized[key] = self.camera if same else self.camera.with_size(*key)
        return self._sized[key]

    def measure(self, rows: Sequence[RowLike], pair: tuple[int, int] | None,
                width_px: int, height_px: int) -> Measurement | None:
        """The raw measurement of one frame, or None without a lane."""
        if pair is None:
            return None
        c = self.config
        return measure(rows[pair[0]], rows[pair[1]], self.camera_for(width_px, height_px),
                       row_spacing_m=c.row_spacing_m, spacing_tolerance=c.row_spacing_tolerance,
                       plane_height_m=c.feature_height_m)

    def update(self, t_s: float, rows: Sequence[RowLike], pair: tuple[int, int] | None,
               width_px: int, height_px: int) -> GuidanceOutput:
        m = self.measure(rows, pair, width_px, height_px)
        est = self.filter.step(t_s, m)
        if not est.valid or est.heading_err_deg is None or est.xte_m is None:
            self.controller.reset()
            return GuidanceOutput(m, est, Controller.stop())
        cmd = self.controller.command(t_s, est.heading_err_deg, est.xte_m,
                                      est.confidence if est.accepted else
                                      self.config.min_confidence)
        return GuidanceOutput(m, est, cmd)
