"""A field placed in the autopilot's local NED frame, shared by the simulated vehicle and
the synthetic camera: both see the same rows from the same pose.

``field.toml``::

    [field]
    origin_north_m = 0.0     # start of the middle row's centre lane
    origin_east_m = 0.0
    row_heading_deg = 0.0    # direction of the rows, clockwise from north
    row_spacing_m = 0.30
    hill_spacing_m = 0.15
    n_rows = 13
    row_length_m = 40.0
    level = "moderate"       # weak | moderate | strong
    seed = 1

    [disturbances]           # sim.boat.Disturbances: directions the water/air come from
    current_m_s = 0.15
    current_from_deg = 90.0
    wind_m_s = 3.0           # the defaults are ArduPilot's motorboat.parm
    wind_from_deg = 0.0
    wave_amplitude_m = 0.5

The field frame has x along the rows from their start and y to their right; the lane
whose centre passes through the origin is the one between the two middle rows (with an
even row count) or just right of the middle row (odd count).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path

from paddypilot.guidance.camera import CameraModel
from paddypilot.sim.boat import Disturbances
from paddypilot.sim.field import FieldLayout, PaddyField, generate_field
from paddypilot.sim.levels import LEVELS, appearance_for
from paddypilot.sim.render import FieldPose


@dataclass(frozen=True)
class FieldPlacement:
    """Where the field lies in local NED, and what it is."""

    origin_north_m: float = 0.0
    origin_east_m: float = 0.0
    row_heading_deg: float = 0.0
    row_spacing_m: float = 0.30
    hill_spacing_m: float = 0.15
    n_rows: int = 13
    row_length_m: float = 40.0
    plant_height_m: float = 0.18
    level: str = "moderate"
    seed: int = 1
    headland_m: float = 3.0  # water past each end of the rows

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"level must be one of {LEVELS}, got {self.level!r}")
        if self.n_rows < 2:
            raise ValueError("n_rows must be >= 2 (a lane needs two rows)")
        if self.headland_m < 0:
            raise ValueError(f"headland_m must be >= 0, got {self.headland_m}")

    @property
    def layout(self) -> FieldLayout:
        return FieldLayout(row_spacing_m=self.row_spacing_m, hill_spacing_m=self.hill_spacing_m,
                           n_rows=self.n_rows, row_length_m=self.row_length_m,
                           plant_height_m=self.plant_height_m, headland_m=self.headland_m,
                           side_margin_m=3.0)

    @property
    def centre_lane(self) -> int:
        return (self.n_rows - 1) // 2 if self.n_rows % 2 == 0 else self.n_rows // 2

    @property
    def lane_offset_m(self) -> float:
        """Field y of the centre lane's centre (the origin lies on it)."""
        return self.layout.lane_centre_y_m(self.centre_lane)

    def build(self) -> PaddyField:
        return generate_field(self.layout, appearance_for(self.level), self.seed)

    def to_field(self, north_m: float, east_m: float, yaw_deg: float) -> FieldPose:
        """Vehicle pose in NED (yaw clockwise from north) -> pose in the field frame."""
        h = math.radians(self.row_heading_deg)
        dn, de = north_m - self.origin_north_m, east_m - self.origin_east_m
        x = dn * math.cos(h) + de * math.sin(h)
        y = -dn * math.sin(h) + de * math.cos(h)
        yaw = (yaw_deg - self.row_heading_deg + 180.0) % 360.0 - 180.0
        return FieldPose(x, y + self.lane_offset_m, yaw)

    def to_ned(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Field (x along the rows, y across, relative to the centre lane) -> (N, E)."""
        h = math.radians(self.row_heading_deg)
        return (self.origin_north_m + x_m * math.cos(h) - y_m * math.sin(h),
                self.origin_east_m + x_m * math.sin(h) + y_m * math.cos(h))

    def lane_xte_m(self, north_m: float, east_m: float) -> float:
        """True signed distance from the centre lane's centre line (positive = the lane is
        to the right of the vehicle, i.e. the vehicle is left of it)."""
        p = self.to_field(north_m, east_m, self.row_heading_deg)
        return self.lane_offset_m - p.y_m

    def along_m(self, north_m: float, east_m: float) -> float:
        return self.to_field(north_m, east_m, self.row_heading_deg).x_m


def _table(path: str | Path, name: str, cls: type, default: object) -> object:
    data = tomllib.loads(Path(path).read_text())
    table = data.get(name, data if name == "field" and "disturbances" not in data else {})
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ValueError(f"{path}: unknown [{name}] key(s) {unknown}; known: {sorted(known)}")
    return replace(default, **table)  # type: ignore[type-var]


def load_field(path: str | Path | None) -> FieldPlacement:
    """FieldPlacement from a TOML file's [field] table (defaults when ``path`` is None)."""
    if path is None:
        return FieldPlacement()
    return _table(path, "field", FieldPlacement, FieldPlacement())  # type: ignore[return-value]


def load_disturbances(path: str | Path | None) -> Disturbances:
    """The [disturbances] table of a field file (motorboat.parm's wind and waves, no
    current, when absent)."""
    if path is None:
        return Disturbances()
    return _table(path, "disturbances", Disturbances, Disturbances())  # type: ignore[return-value]


def synthetic_camera(width_px: int = 640, height_px: int = 480) -> CameraModel:
    """The synthetic camera: the paper's mounting (1.5 m, 60 deg below horizontal)."""
    from paddypilot.sim.dataset import SynthCamera

    return SynthCamera().model(width_px, height_px)
