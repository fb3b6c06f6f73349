"""The headland turn between two lanes of a field pass: planned as a path, pure functions.

A turn of lateral step d with a tightest radius R (``turn_radius_m``) is

* a **U-turn** when d >= 2R: a quarter circle, a straight of d - 2R across the
  headland, a quarter circle;
* a **bulb turn** when d < 2R: a circle of radius R away from the next lane by beta,
  round the other way by pi + 2 beta, away again by beta, with
  cos(beta) = (d/2 + R) / (2R) (the three circles touch; Ahmadi et al. 2020 and the
  agricultural "omega turn"), reaching 2R sin(beta) + R past where it starts.

Both start and end on a straight run-out (the rest of ``headland_m``), so the boat is
lined up before the rows come into view. Coordinates of a path: x along the finished
lane from the rows' end, y to its right (m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

#: Points of a planned path per metre.
PATH_POINTS_PER_M = 20


def turn_side(lane: int, first_turn: str) -> int:
    """Side of the turn at the end of ``lane`` (+1 right, -1 left of its direction of
    travel): the turns alternate, so that the lanes march to one side of the field."""
    first = 1 if first_turn == "right" else -1
    return first if lane % 2 == 0 else -first


def lane_offsets_m(lanes: int, lane_step: int, row_spacing_m: float, first_turn: str
                   ) -> list[float]:
    """Each lane's centre, m to the right of the first lane's (seen along the first
    lane's direction)."""
    side = 1 if first_turn == "right" else -1
    return [side * i * lane_step * row_spacing_m for i in range(lanes)]


def turn_depth_m(step_m: float, radius_m: float) -> float:
    """How far past its start a turn of lateral step ``step_m`` reaches (m)."""
    if step_m >= 2 * radius_m:
        return radius_m
    beta = bulb_angle_rad(step_m, radius_m)
    return 2 * radius_m * math.sin(beta) + radius_m


def turn_kind(step_m: float, radius_m: float) -> str:
    """"u" when a U-turn fits between the lanes (step >= 2R), else "bulb"."""
    return "u" if step_m >= 2 * radius_m else "bulb"


def bulb_angle_rad(step_m: float, radius_m: float) -> float:
    """beta of a bulb turn: cos(beta) = (d/2 + R) / (2R)."""
    return math.acos(min(1.0, (step_m / 2 + radius_m) / (2 * radius_m)))


def _segments(step_m: float, radius_m: float, side: int) -> list[tuple[float, float]]:
    """The turn as (length m, curvature 1/m, positive = right) pieces."""
    k = side / radius_m
    if step_m >= 2 * radius_m:
        quarter = radius_m * math.pi / 2
        return [(quarter, k), (step_m - 2 * radius_m, 0.0), (quarter, k)]
    beta = bulb_angle_rad(step_m, radius_m)
    return [(radius_m * beta, -k), (radius_m * (math.pi + 2 * beta), k),
            (radius_m * beta, -k)]


def integrate(start: tuple[float, float, float], pieces: list[tuple[float, float]]
              ) -> np.ndarray:
    """Points (x, y) along pieces of constant curvature from ``start`` = (x, y, heading
    rad; heading from +x towards +y), every 1/PATH_POINTS_PER_M m; shape (n, 2). Exact
    arcs: theta(s) = theta0 + k s."""
    x, y, th = start
    pts = [(x, y)]
    for length, k in pieces:
        if length <= 1e-9:
            continue  # (a U-turn of exactly 2R has no straight across)
        n = max(1, math.ceil(length * PATH_POINTS_PER_M))
        s = np.linspace(0.0, length, n + 1)[1:]
        if abs(k) < 1e-9:
            px, py = x + s * math.cos(th), y + s * math.sin(th)
            th_end = th
        else:
            px = x + (np.sin(th + k * s) - math.sin(th)) / k
            py = y - (np.cos(th + k * s) - math.cos(th)) / k
            th_end = th + k * length
        pts.extend(zip(px.tolist(), py.tolist(), strict=True))
        x, y, th = float(px[-1]), float(py[-1]), th_end
    return np.asarray(pts)


@dataclass(frozen=True)
class TurnPlan:
    """A headland manoeuvre in lane coordinates (x along the finished lane from the
    rows' end, y to its right): ``points`` (n, 2); ``turn_from_m``, ``turn_to_m``: where
    along the path the turn begins and ends (before: run-out, after: entry);
    ``entry_x_m``: the x at which the new lane's rows begin (0)."""

    points: np.ndarray
    turn_from_m: float
    turn_to_m: float
    kind: str
    step_m: float
    side: int

    @property
    def length_m(self) -> float:
        return float(self.arc_m[-1])

    @cached_property
    def arc_m(self) -> np.ndarray:
        """Distance along the path at each of its points, m (computed once)."""
        d = np.hypot(*np.diff(self.points, axis=0).T)
        return np.concatenate(([0.0], np.cumsum(d)))


def plan_turn(step_m: float, side: int, radius_m: float, headland_m: float,
              entry_search_m: float, start_x_m: float = 0.0) -> TurnPlan:
    """The path from ``start_x_m`` on the finished lane (its rows end at x = 0) to
    ``entry_search_m`` into the next lane: run-out, the turn, straight entry."""
    depth = turn_depth_m(step_m, radius_m)
    runout = headland_m - depth
    if runout <= 0:
        raise ValueError(f"the turn needs {depth:.1f} m of headland; it has {headland_m} m")
    first = max(runout - start_x_m, 0.0)
    pieces = _segments(step_m, radius_m, side)
    turn_len = sum(length for length, _ in pieces)
    # The entry straight runs back from x = runout to x = -entry_search_m.
    all_pieces = [(first, 0.0), *pieces, (runout + entry_search_m, 0.0)]
    pts = integrate((start_x_m, 0.0, 0.0), all_pieces)
    kind = turn_kind(step_m, radius_m)
    return TurnPlan(pts, first, first + turn_len, kind, step_m, side)
