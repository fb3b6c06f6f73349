"""Where the lane's rows end: seen ahead frame by frame, kept in the local frame, and
the distance the vehicle needs to stop before it.

Each frame whose lane was tracked tells how far ahead its rows went: to where they were
seen to end, or out of the image (the view's reach, rows going on past it). The rows'
end is the median of the last frames' sightings (one frame's stray far point, a weed
past the end, does not carry the boat on), and only an end seen stops the vehicle: at
1.5 m/s the stop takes as long as a 1.7 m view reaches, and a view's reach taken for the
end turned the boat into the headland 2 m into a lane on SITL.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from paddypilot.guidance.camera import CameraModel
from paddypilot.guidance.config import GuidanceConfig
from paddypilot.guidance.types import VehiclePose

#: Where the rows end is the median of what the frames of the last
#: ``ROWS_END_WINDOW_S`` saw (at least the last ``ROWS_END_MIN_FRAMES``): a count of
#: frames alone would span seconds at a few frames a second, and the end comes into a
#: 1.7 m view only two seconds before the boat is on it (on PX4's rover at 1.2 m/s a
#: 1.0 s window saw it too late and stopped 0.75 m past it). Near the end at strong
#: interference, though, a weed in line with a row can carry it up to the top of the
#: image ("the rows go on") in a few frames running: on SITL two frames were the median
#: of three, on the twin three frames were half of the window, and each time the boat
#: coasted 1.2-1.3 m past the end on them and lost the rows. A weed beyond the end can
#: also end a row there: on the twin (0.3 m, strong) one such frame among two that saw
#: the rows go on made the short window's median end 1.1 m off where the last nine had
#: put it 0.43 m off, and the boat stopped 0.76 m past the end. So an end that most of
#: the last ``ROWS_END_FRAMES`` saw stands until they say otherwise, against frames that
#: see no end and against an end further on: a few frames since do not undo it, and a
#: nearer end is believed as soon as the short window says so.
ROWS_END_FRAMES = 9
ROWS_END_MIN_FRAMES = 5
ROWS_END_WINDOW_S = 0.6


def stopping_distance_m(speed_m_s: float, config: GuidanceConfig) -> float:
    """How far the vehicle runs on once told to stop: ``v t + v^2 / (2 a)`` for the
    latency ``t`` and braking ``a`` of ``config`` (``stop_latency_s``,
    ``stop_decel_m_s2``)."""
    return speed_m_s * config.stop_latency_s + speed_m_s ** 2 / (2.0 * config.stop_decel_m_s2)


def speed_stopping_within_m(distance_m: float, config: GuidanceConfig) -> float:
    """The speed whose :func:`stopping_distance_m` is ``distance_m``: the root of
    ``v t + v^2 / (2 a) = d``, ``v = -a t + sqrt((a t)^2 + 2 a d)``."""
    at = config.stop_decel_m_s2 * config.stop_latency_s
    return -at + math.sqrt(at * at + 2.0 * config.stop_decel_m_s2 * distance_m)


def view_reach_m(cam: CameraModel, plane_height_m: float = 0.0) -> float:
    """How far ahead of the control point the camera sees the water (the image's top
    centre), m; infinite when that pixel looks above the horizon. Only an end of the
    rows seen stops the vehicle, and an end comes into view here."""
    ground, ok = cam.pixels_to_ground(np.array([[(cam.width_px - 1) / 2.0, 0.0]]),
                                      plane_height_m)
    return float(ground[0, 0]) if ok[0] else math.inf


class RowsAhead(NamedTuple):
    """How far along the lane the rows go on past the vehicle, m, and whether that is
    where they were seen to end (False: the view's reach, rows going on past it)."""

    distance_m: float
    end_seen: bool


class RowsSighting(NamedTuple):
    """One frame's sight of the lane's rows ahead (at ``t_s``): their farthest point in
    the local frame, and, where they ran out of the image there (``open_ahead_m``, how
    far ahead that was), no end at all: the rows go on past the view."""

    t_s: float
    north_m: float
    east_m: float
    open_ahead_m: float | None


class RowsEndTracker:
    """The last frames' sightings of the lane's rows ahead, in the local frame."""

    def __init__(self, coast_s: float) -> None:
        self.coast_s = coast_s  # sightings older than this are no news
        self._seen: deque[RowsSighting] = deque(maxlen=ROWS_END_FRAMES)
        self._direction_deg = 0.0

    def note(self, t_s: float, pose: VehiclePose, heading_err_deg: float, ahead_m: float,
             leave_view: bool) -> None:
        """A frame at ``pose`` saw the lane (at this heading error) go on ``ahead_m``,
        out of the image there when ``leave_view``."""
        if not math.isfinite(ahead_m):
            return
        yaw = pose.yaw_deg + heading_err_deg
        r = math.radians(yaw)
        if self._seen and t_s - self._seen[-1].t_s > self.coast_s:
            self._seen.clear()  # seen long ago, from somewhere else: start afresh
        self._seen.append(RowsSighting(t_s, pose.north_m + ahead_m * math.cos(r),
                                       pose.east_m + ahead_m * math.sin(r),
                                       ahead_m if leave_view else None))
        self._direction_deg = yaw

    def clear(self) -> None:
        self._seen.clear()

    def translate(self, dn_m: float, de_m: float) -> None:
        """Move every sighting with the local frame (an EKF position reset)."""
        self._seen = deque((s._replace(north_m=s.north_m + dn_m, east_m=s.east_m + de_m)
                            for s in self._seen), maxlen=ROWS_END_FRAMES)

    def newest_ahead_m(self, pose: VehiclePose) -> float:
        """Distance along the rows from ``pose`` to the newest sighting's far point."""
        return self._along_to(self._seen[-1], pose) if self._seen else -math.inf

    def ahead(self, t_s: float, pose: VehiclePose | None) -> RowsAhead | None:
        """How far along the lane the rows go on past the vehicle, and whether that is
        where they were seen to end: the median of the last frames' sightings. A frame
        whose rows ran out of the image saw no end: it counts with the view's reach
        ahead of the vehicle, not as a point left behind (a median of such points trails
        the boat by half the window's travel, and at a few frames a second stopped it
        mid-lane on SITL), and, as the median, says the end is not in sight. An end
        that most of the last ``ROWS_END_FRAMES`` saw stands against a short window
        that puts it further on or sees none (see ``ROWS_END_FRAMES``). Unknown once
        no frame has shown the rows for longer than the line may coast (the boat may
        have gone on blind, over a dropped link: where the rows were seen to end is then
        no news)."""
        if not self._seen or pose is None:
            return None
        newest = self._seen[-1].t_s
        if t_s - newest > self.coast_s:
            return None
        recent = [s for s in self._seen if newest - s.t_s <= ROWS_END_WINDOW_S]
        if len(recent) < ROWS_END_MIN_FRAMES:
            recent = list(self._seen)[-ROWS_END_MIN_FRAMES:]
        short = self._median(recent, pose)
        kept = self._median(list(self._seen), pose)
        if kept.end_seen and (not short.end_seen or kept.distance_m < short.distance_m):
            return kept
        return short

    def _median(self, sightings: list[RowsSighting], pose: VehiclePose) -> RowsAhead:
        along = sorted(RowsAhead(s.open_ahead_m, False) if s.open_ahead_m is not None
                       else RowsAhead(self._along_to(s, pose), True) for s in sightings)
        return along[len(along) // 2]

    def _along_to(self, s: RowsSighting, pose: VehiclePose) -> float:
        r = math.radians(self._direction_deg)
        return (s.north_m - pose.north_m) * math.cos(r) + (s.east_m - pose.east_m) * math.sin(r)
