"""Guidance for one frame: rows -> measurement -> filtered estimate -> steering command."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, replace

from guidance.camera import CameraModel
from guidance.config import GuidanceConfig
from guidance.control import Controller, SteeringCommand
from guidance.errors import GroundLine, Measurement, RowLike, measure, project_row
from guidance.filter import Estimate, GuidanceFilter

#: A measurement within this fraction of a row spacing of a whole lane away from the
#: tracked one is taken for the neighbouring lane (see :meth:`Guidance.lock_lane`).
LANE_LOCK_TOLERANCE = 0.3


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
        self.lane_shifts = 0

    def camera_for(self, width_px: int, height_px: int) -> CameraModel:
        """The camera model scaled to a frame size (cached)."""
        key = (width_px, height_px)
        if key not in self._sized:
            same = (width_px, height_px) == (self.camera.width_px, self.camera.height_px)
            self._sized[key] = self.camera if same else self.camera.with_size(*key)
        return self._sized[key]

    def measure(self, lane: tuple[RowLike, RowLike] | None, width_px: int, height_px: int,
                ground: tuple[GroundLine, GroundLine] | None = None) -> Measurement | None:
        """The raw measurement of one frame, or None without a lane."""
        if lane is None:
            return None
        c = self.config
        return measure(lane[0], lane[1], self.camera_for(width_px, height_px),
                       row_spacing_m=c.row_spacing_m, spacing_tolerance=c.row_spacing_tolerance,
                       plane_height_m=c.feature_height_m, ground=ground)

    def choose_lane(self, rows: Sequence[RowLike], width_px: int, height_px: int
                    ) -> tuple[tuple[RowLike, RowLike], tuple[GroundLine, GroundLine]] | None:
        """The two rows left and right of the vehicle's control point, on the ground,
        and their projections.

        The image's central line uses the rows around the bottom-centre pixel, which sees
        the water some way ahead of the boat (and, with the boat turned, to one side):
        near a row it can fall in the neighbouring lane. Guidance steers along the lane
        the boat is in: rows are projected to the water and the pair whose lines pass
        either side of the control point, about a row spacing apart, is chosen."""
        cam = self.camera_for(width_px, height_px)
        projected = []
        for r in rows:
            g = project_row(r, cam, height_px, self.config.feature_height_m)
            if g is not None:
                projected.append((g.lateral_offset_m(), r, g))
        projected.sort(key=lambda p: p[0])
        s = self.config.row_spacing_m
        for (off_l, left, gl), (off_r, right, gr) in itertools.pairwise(projected):
            if off_l < 0.0 <= off_r and 0.5 * s <= off_r - off_l <= 1.6 * s:
                return (left, right), (gl, gr)
        return None

    def lock_lane(self, m: Measurement | None) -> Measurement | None:
        """Keep following the lane being tracked.

        Near a row, the bottom-centre pixel can fall into the neighbouring lane, whose
        centre is one row spacing away: a measurement that differs from the tracked
        cross-track error by a whole number of spacings (within ``LANE_LOCK_TOLERANCE``
        of one) is the neighbour's, and is moved back by that many spacings."""
        current = self.filter.current_xte_m()
        if m is None or current is None:
            return m
        s = self.config.row_spacing_m
        k = round((m.xte_m - current) / s)
        if k == 0 or abs(m.xte_m - current - k * s) > LANE_LOCK_TOLERANCE * s:
            return m
        self.lane_shifts += 1
        return replace(m, xte_m=m.xte_m - k * s)

    def update_from_rows(self, t_s: float, rows: Sequence[RowLike],
                         fallback: tuple[RowLike, RowLike] | None, width_px: int,
                         height_px: int) -> GuidanceOutput:
        """:meth:`update` with the lane around the control point among ``rows``
        (:meth:`choose_lane`), else ``fallback`` (the image's central pair)."""
        chosen = self.choose_lane(rows, width_px, height_px)
        if chosen is None:
            return self.update(t_s, fallback, width_px, height_px)
        return self.update(t_s, chosen[0], width_px, height_px, ground=chosen[1])

    def update(self, t_s: float, lane: tuple[RowLike, RowLike] | None, width_px: int,
               height_px: int, ground: tuple[GroundLine, GroundLine] | None = None
               ) -> GuidanceOutput:
        m = self.lock_lane(self.measure(lane, width_px, height_px, ground))
        est = self.filter.step(t_s, m)
        if not est.valid or est.heading_err_deg is None or est.xte_m is None:
            self.controller.reset()
            return GuidanceOutput(m, est, Controller.stop())
        cmd = self.controller.command(t_s, est.heading_err_deg, est.xte_m,
                                      est.confidence if est.accepted else
                                      self.config.min_confidence)
        return GuidanceOutput(m, est, cmd)
