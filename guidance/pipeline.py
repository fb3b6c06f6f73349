"""Guidance for one frame: rows -> measurement -> filtered estimate -> steering command."""

from __future__ import annotations

import itertools
import math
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


#: (north_m, east_m, yaw_deg) of the vehicle in the autopilot's local frame.
Pose = tuple[float, float, float]


@dataclass(frozen=True)
class LaneLine:
    """The tracked lane's centre line in the autopilot's local NED frame.

    ``north_m``, ``east_m``: its point abeam the vehicle when it was stored;
    ``yaw_deg``: its direction (clockwise from north); ``t_s``: when it was stored."""

    north_m: float
    east_m: float
    yaw_deg: float
    t_s: float

    @classmethod
    def from_estimate(cls, pose: Pose, heading_err_deg: float, xte_m: float,
                      t_s: float) -> LaneLine:
        """The line a vehicle at ``pose`` sees at these errors: the lane runs at yaw +
        heading error (positive = to the right), its centre ``xte_m`` to the right."""
        n, e, yaw = pose
        lane_yaw = yaw + heading_err_deg
        r = math.radians(lane_yaw)
        return cls(n - xte_m * math.sin(r), e + xte_m * math.cos(r), lane_yaw, t_s)

    def along_from(self, pose: Pose) -> float:
        """How far along the lane a vehicle at ``pose`` is from the stored point, m."""
        r = math.radians(self.yaw_deg)
        return (pose[0] - self.north_m) * math.cos(r) + (pose[1] - self.east_m) * math.sin(r)

    def xte_from(self, pose: Pose) -> float:
        """Cross-track error of a vehicle at ``pose`` to this line (positive = the line
        lies to the right, the sign convention of ``guidance.errors``)."""
        r = math.radians(self.yaw_deg)
        return (self.north_m - pose[0]) * -math.sin(r) + (self.east_m - pose[1]) * math.cos(r)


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
        self.lane_restores = 0  # lanes re-identified from the remembered lane line
        self.lane: LaneLine | None = None  # where the tracked lane was last seen

    def camera_for(self, width_px: int, height_px: int) -> CameraModel:
        """The camera model scaled to a frame size (cached)."""
        key = (width_px, height_px)
        if key not in self._sized:
            same = (width_px, height_px) == (self.camera.width_px, self.camera.height_px)
            self._sized[key] = self.camera if same else self.camera.with_size(*key)
        return self._sized[key]

    def measure(self, lane: tuple[RowLike, RowLike] | None, width_px: int, height_px: int,
                ground: tuple[GroundLine, GroundLine] | None = None,
                others: Sequence[GroundLine] = ()) -> Measurement | None:
        """The raw measurement of one frame, or None without a lane."""
        if lane is None:
            return None
        c = self.config
        return measure(lane[0], lane[1], self.camera_for(width_px, height_px),
                       row_spacing_m=c.row_spacing_m, spacing_tolerance=c.row_spacing_tolerance,
                       plane_height_m=c.feature_height_m, ground=ground, others=others)

    def choose_lane(self, rows: Sequence[RowLike], width_px: int, height_px: int
                    ) -> tuple[tuple[RowLike, RowLike], tuple[GroundLine, GroundLine],
                               list[GroundLine]] | None:
        """The two rows left and right of the vehicle's control point, their
        projections, and the projections of the other detected (not inferred) rows.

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
                others = [g for _, r, g in projected if r is not left and r is not right
                          and not getattr(r, "inferred", False)]
                return (left, right), (gl, gr), others
        return None

    def lock_lane(self, m: Measurement | None, t_s: float | None = None,
                  pose: Pose | None = None) -> Measurement | None:
        """Keep following the lane being tracked.

        Near a row, the bottom-centre pixel can fall into the neighbouring lane, whose
        centre is one row spacing away: a measurement that differs from the tracked
        cross-track error by a whole number of spacings (within ``LANE_LOCK_TOLERANCE``
        of one) is the neighbour's, and is moved back by that many spacings.

        While nothing is tracked (the rows were lost), the reference is the remembered
        lane line seen from the vehicle's ``pose``, for ``lane_memory_s`` and within
        ``lane_memory_m`` of where it was seen: a vehicle that drifted over a row while
        stopped finds its own lane again, not the next."""
        if m is None:
            return None
        current = self.filter.current_xte_m()
        restoring = False
        if current is None:
            c = self.config
            if pose is None or self.lane is None or t_s is None or \
                    t_s - self.lane.t_s > c.lane_memory_s or \
                    abs(self.lane.along_from(pose)) > c.lane_memory_m:
                return m
            current, restoring = self.lane.xte_from(pose), True
        s = self.config.row_spacing_m
        k = round((m.xte_m - current) / s)
        if k == 0 or abs(m.xte_m - current - k * s) > LANE_LOCK_TOLERANCE * s:
            return m
        if restoring:
            self.lane_restores += 1
        else:
            self.lane_shifts += 1
        return replace(m, xte_m=m.xte_m - k * s)

    def forget_lane(self) -> None:
        """Drop the remembered lane (the operator took over: the next lane is theirs)."""
        self.lane = None

    def measure_rows(self, rows: Sequence[RowLike], fallback: tuple[RowLike, RowLike] | None,
                     width_px: int, height_px: int) -> Measurement | None:
        """The measurement of the lane around the control point among ``rows``
        (:meth:`choose_lane`), checked against the other rows; else of ``fallback`` (the
        image's central pair)."""
        chosen = self.choose_lane(rows, width_px, height_px)
        if chosen is None:
            return self.measure(fallback, width_px, height_px)
        return self.measure(chosen[0], width_px, height_px, chosen[1], chosen[2])

    def update_from_rows(self, t_s: float, rows: Sequence[RowLike],
                         fallback: tuple[RowLike, RowLike] | None, width_px: int,
                         height_px: int, pose: Pose | None = None) -> GuidanceOutput:
        """One frame from its detected rows: :meth:`measure_rows`, then as :meth:`update`."""
        return self.step(t_s, self.measure_rows(rows, fallback, width_px, height_px), pose)

    def update(self, t_s: float, lane: tuple[RowLike, RowLike] | None, width_px: int,
               height_px: int, pose: Pose | None = None) -> GuidanceOutput:
        """One frame from a given lane (None: no rows): measure, then :meth:`step`."""
        return self.step(t_s, self.measure(lane, width_px, height_px), pose)

    def step(self, t_s: float, m: Measurement | None, pose: Pose | None = None
             ) -> GuidanceOutput:
        """Lock the measurement to the tracked lane, filter it, command.

        ``pose``: the vehicle's (north_m, east_m, yaw_deg) at capture, when known; it
        lets the lane be recognised again after the rows were lost (:meth:`lock_lane`)."""
        m = self.lock_lane(m, t_s, pose)
        est = self.filter.step(t_s, m)
        if not est.valid or est.heading_err_deg is None or est.xte_m is None:
            self.controller.reset()
            return GuidanceOutput(m, est, Controller.stop())
        if est.accepted and pose is not None and self.config.lane_memory_s > 0:
            self.lane = LaneLine.from_estimate(pose, est.heading_err_deg, est.xte_m, t_s)
        cmd = self.controller.command(t_s, est.heading_err_deg, est.xte_m,
                                      est.confidence if est.accepted else
                                      self.config.min_confidence)
        return GuidanceOutput(m, est, cmd)
