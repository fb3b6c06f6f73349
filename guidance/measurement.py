"""From detected image rows to heading error, cross-track error and a confidence.

The two rows that enclose the lane are projected onto the water (inverse perspective
mapping through :class:`guidance.camera.CameraModel`); the lane centre is their midline
on the ground, which does not depend on the camera having no roll.

Sign convention (defined in ``guidance.camera``): ``heading_err_deg > 0`` when the rows
point to the right of the bow, ``xte_m > 0`` when the lane centre lies to the right of
the control point. Both positive mean "steer right".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from paddypilot.guidance.camera import CameraModel


class RowLike(Protocol):
    """What guidance needs of a detected row (``vision.RowLine`` has all of it)."""

    x_top: float
    x_bottom: float
    y_min_px: float
    y_max_px: float
    points: int
    residual_px: float


@dataclass(frozen=True)
class ImageRow:
    """A row as the detector reports it: x at y = 0 and y = H - 1 of an image H tall,
    the image rows it is supported over, its support and residual."""

    x_top: float
    x_bottom: float
    y_min_px: float
    y_max_px: float
    points: int = 6
    residual_px: float = 0.0


@dataclass(frozen=True)
class GroundLine:
    """A line on the water in the vehicle frame: a point on it and its unit direction
    (pointing forward), metres; ``length_m`` of it ahead of the point is supported by
    what the detector saw (0 for a line without support).

    Points and directions are pairs of floats (forward, right); a frame's lines are a
    handful of 2-vectors, where plain float arithmetic costs a fraction of NumPy's
    per-call overhead (measured in ``run``'s loop)."""

    point_m: tuple[float, float]
    direction: tuple[float, float]
    length_m: float = 0.0

    @property
    def far_point_m(self) -> tuple[float, float]:
        """The farthest supported point."""
        (x, y), (dx, dy) = self.point_m, self.direction
        return (x + self.length_m * dx, y + self.length_m * dy)

    @property
    def heading_deg(self) -> float:
        """Angle of the line to the bow, positive to the right."""
        return math.degrees(math.atan2(self.direction[1], self.direction[0]))

    def lateral_offset_m(self) -> float:
        """Signed distance of the control point (origin) from the line, positive when
        the line lies to the right: the point along the right normal (-dy, dx)."""
        (x, y), (dx, dy) = self.point_m, self.direction
        return float(y * dx - x * dy)


@dataclass(frozen=True)
class Measurement:
    """One frame's guidance measurement.

    ``seen_ahead_m``: how far ahead of the control point, along the lane, the lane's rows
    were seen (where a row ends, this stops growing as the vehicle comes on);
    ``rows_leave_view``: a lane row was seen up to the far edge of the image, so the
    rows go on past what the camera sees and ``seen_ahead_m`` is the view's reach, not
    where they end."""

    heading_err_deg: float
    xte_m: float
    row_spacing_m: float
    confidence: float
    factors: dict[str, float]
    seen_ahead_m: float = math.inf
    rows_leave_view: bool = False


def project_row(row: RowLike, cam: CameraModel, image_height_px: int,
                plane_height_m: float = 0.0) -> GroundLine | None:
    """Project a detected image row onto the water; None when its support does not see
    the water (above the horizon). The image must have the camera's size."""
    return project_rows([row], cam, image_height_px, plane_height_m)[0]


def project_rows(rows: Sequence[RowLike], cam: CameraModel, image_height_px: int,
                 plane_height_m: float = 0.0) -> list[GroundLine | None]:
    """:func:`project_row` of every row, through one projection of all their end points
    (a frame's half-dozen rows cost one call of the camera, not six); the rest is float
    arithmetic on each row's two ends."""
    if not rows:
        return []
    h = image_height_px - 1.0
    ends: list[tuple[float, float]] = []  # (u, v) of each row's far end, then its near one
    for r in rows:
        y0, y1 = max(r.y_min_px, 0.0), min(r.y_max_px, h)
        if y1 - y0 < 1.0:  # support too short to give a direction: the lower half
            y0, y1 = 0.5 * h, h
        dx = r.x_bottom - r.x_top
        ends += [(r.x_top + dx * y0 / h, y0), (r.x_top + dx * y1 / h, y1)]
    ground = cam.ground_points(ends, plane_height_m)
    out: list[GroundLine | None] = []
    for far, near in zip(ground[0::2], ground[1::2], strict=True):
        if far is None or near is None:
            out.append(None)
            continue
        (fx, fy), (nx, ny) = far, near
        length = math.hypot(fx - nx, fy - ny)
        if length < 1e-9:
            out.append(None)
            continue
        ux, uy = (fx - nx) / length, (fy - ny) / length  # far minus near: forward
        # The image row's far end may be nearer: then the line points back.
        out.append(GroundLine(far, (-ux, -uy), length) if ux < 0
                   else GroundLine(near, (ux, uy), length))
    return out


#: A row supported this close to the top of the image (fraction of its height: about
#: two of the paper's 20 px strips of a 480 px frame) runs out of the view there.
VIEW_EDGE_FRAC = 0.08
#: Angle between the two lane rows on the ground at which that factor is exp(-1).
PARALLEL_TOLERANCE_DEG = 5.0
#: RMS distance of the rows from their lattice, in row spacings, at which the lattice
#: factor is exp(-1).
LATTICE_TOLERANCE = 0.2
#: Rows within this many spacings of the lane centre are checked against the lattice.
LATTICE_REACH_SPACINGS = 2.5
#: Other rows it takes to fit the lattice's spacing to all the rows rather than take the
#: lane's own width: with two, the rows over-determine it.
LATTICE_FIT_MIN_OTHERS = 2
#: The spacing check allows lane widths that spread s (robust relative sd) from frame
#: to frame with a tolerance of this many times s (:func:`spacing_tolerance_for`).
SPACING_TOLERANCE_SPREADS = 2.0
#: Points at which a row seen down the whole frame has the support factor's 1 - 1/e (a
#: point per strip of ``vision``'s, whose height scales with the frame's).
FULL_SUPPORT_POINTS = 8.0


def full_support_points(ground_top_px: tuple[float, float] | None, height_px: int) -> float:
    """The support asked of a row in a frame whose ground starts at ``ground_top_px``
    (the horizon and the band under it where rows merge, at the left and right edges;
    None: the whole frame is ground).

    A row's points come one per strip, and only the strips below the ground's top have
    any: a forward camera that sees the horizon offers its rows a fraction of a paddy
    camera's strips (a real rover recording at 5 deg pitch: 55 %), and asking them as
    many points as a row down the whole frame failed 16 % of its frames on support
    alone. The count scales with the share of the frame that is ground, and is never
    under one point (a ground's top at the frame's bottom leaves none)."""
    if ground_top_px is None:
        return FULL_SUPPORT_POINTS
    top = min(max(0.5 * (ground_top_px[0] + ground_top_px[1]), 0.0), float(height_px))
    return max(FULL_SUPPORT_POINTS * (1.0 - top / height_px), 1.0)


def spacing_tolerance_for(spread_frac: float) -> float:
    """The spacing check's tolerance (``GuidanceConfig.row_spacing_tolerance``) that lets
    lane widths spreading ``spread_frac`` from frame to frame pass: the factor is exp(-1)
    at its tolerance, so a lane two spreads off keeps that much (the default 0.2 is a
    10 % spread's). A low forward camera measures its lanes about 4 % wider per degree
    it pitches further up than its model says: a rover recording replayed without the
    hull's attitude spread them 13 %, and at the default the check doubted one frame in
    12."""
    return SPACING_TOLERANCE_SPREADS * spread_frac


def _gauss(x: float, width: float) -> float:
    return math.exp(-((x / width) ** 2))


def _across(centre: GroundLine, g: GroundLine, forward_m: float) -> float:
    """Where ``g`` crosses the line across the lane ``forward_m`` ahead of the control
    point, in metres right of the lane centre (point + s * direction, from the lane
    centre's point, along the lane's normal)."""
    (dx, dy), (cx, cy) = centre.direction, centre.point_m
    px, py = g.point_m[0] - cx, g.point_m[1] - cy
    gx, gy = g.direction
    s = (forward_m - (px * dx + py * dy)) / max(gx * dx + gy * dy, 1e-6)
    return (py + s * gy) * dx - (px + s * gx) * dy


def lattice_error(centre: GroundLine, others: Sequence[GroundLine], row_spacing_m: float,
                  forward_m: float, lane: Sequence[GroundLine] = (), span: int = 1) -> float:
    """RMS distance, in row spacings, of the rows about a lane centred on ``centre``
    from the lattice of equally spaced rows, measured across the lane ``forward_m``
    ahead of the control point, where the rows are seen (extrapolating to the vehicle
    would magnify small angle errors), over the rows within ``LATTICE_REACH_SPACINGS``
    of the centre; 0 without any of ``others``.

    Given the ``lane``'s own two rows (``span`` spacings apart), the factor asks only
    whether the rows are equally spaced, and leaves whether that spacing is the
    configured one to the spacing factor. With ``LATTICE_FIT_MIN_OTHERS`` other rows or
    more, the lattice is fitted to all of them (an offset and a spacing, least squares
    on each row's whole index, twice; the indices taken first at the lane's own width
    and at the configured spacing, the better fit kept) and the error is the
    residual's standard error in fitted spacings. With fewer, it is the others' RMS
    distance from the lane's own lattice, in lane widths.

    Either way a lane measured off the configured spacing is judged once, not twice:
    a low forward camera pitched a degree off its model (a rover's footage, replayed
    without the hull's attitude) measures its lanes 4 % off per degree, and a row k
    spacings out lies k times that off the configured lattice. Indexed at the
    configured spacing alone, a row 2.5 spacings out beside a lane 20 % narrow took
    its neighbour's index and evenly spaced rows failed (a drone's vineyard clip:
    lattice factor 0.02 at one roll, 0.97 a degree away).

    Without the lane's rows the lattice is the lane's at the configured spacing
    (centre +- (k + 1/2) ``row_spacing_m``)."""
    rel = []
    for g in others:
        r = _across(centre, g, forward_m) / row_spacing_m - 0.5
        # The lane's neighbours only: a row k spacings out is off its place by k times
        # any error of the spacing, of the camera's pitch or of the feature height (a
        # forward camera sees ten rows and more), and a phantom row that could be taken
        # for a lane row lies next to the lane.
        if abs(r + 0.5) <= LATTICE_REACH_SPACINGS:
            rel.append(r)
    if not rel:
        return 0.0
    if len(lane) != 2:
        return math.sqrt(sum((r - round(r)) ** 2 for r in rel) / len(rel))
    # In configured spacings, the lane's right row less half a spacing (0 on the lattice).
    ends = sorted(_across(centre, g, forward_m) / row_spacing_m - 0.5 for g in lane)
    offset, spacing = ends[1], max((ends[1] - ends[0]) / span, 1e-6)
    if len(rel) < LATTICE_FIT_MIN_OTHERS:
        k = [(r - offset) / spacing for r in rel]  # in lane widths from the right row
        return math.sqrt(sum((v - round(v)) ** 2 for v in k) / len(k))
    u = ends + rel
    # Whole indices from the lane's lattice or the configured one, whichever fits the
    # rows better: either may be the one that is off (a lane whose row was found a
    # little to one side, a camera pitched off its model).
    return min(_fitted_lattice_error(u, offset, spacing),
               _fitted_lattice_error(u, ends[1], 1.0))


def _fitted_lattice_error(u: Sequence[float], offset: float, spacing: float) -> float:
    """The residual standard error, in fitted spacings, of the lattice fitted to rows at
    ``u`` (configured spacings across the lane), their whole indices taken from the
    lattice (``offset``, ``spacing``) and then from the one fitted (inf when no
    increasing lattice fits)."""
    for _ in range(2):
        k = [round((v - offset) / spacing) for v in u]
        fit = _straight_line_fit(k, u)
        if fit is None or fit[1] <= 0.0:
            return math.inf
        offset, spacing = fit
    sq = sum((v - offset - spacing * i) ** 2 for i, v in zip(k, u, strict=True))
    return math.sqrt(sq / (len(u) - 2)) / spacing


def _straight_line_fit(x: Sequence[float], y: Sequence[float]) -> tuple[float, float] | None:
    """Least-squares (intercept, slope) of y = a + b x, or None when the x are all equal.
    Python floats: a handful of rows on the per-frame path, where NumPy's calls cost
    more than the sums."""
    n = len(x)
    sx, sy = sum(x), sum(y)
    sxx = sum(v * v for v in x)
    sxy = sum(a * b for a, b in zip(x, y, strict=True))
    det = n * sxx - sx * sx
    if det == 0:
        return None
    slope = (n * sxy - sx * sy) / det
    return (sy - slope * sx) / n, slope


def measure(left: RowLike, right: RowLike, cam: CameraModel, *, row_spacing_m: float,
            spacing_tolerance: float = 0.2, plane_height_m: float = 0.0,
            full_support_points: float = FULL_SUPPORT_POINTS,
            ground: tuple[GroundLine, GroundLine] | None = None,
            others: Sequence[GroundLine] = (), span: int = 1) -> Measurement | None:
    """Heading error, cross-track error and confidence from the two lane rows.

    Parameters
    ----------
    left, right : ImageRow
        The rows left and right of the lane, in an image of the camera's size; with
        ``span`` > 1, the nearest rows seen either side of it, that many spacings apart.
    row_spacing_m : float
        Configured row spacing, for the spacing check.
    spacing_tolerance : float
        Relative spacing error at which that factor is exp(-1).
    full_support_points : float
        Points per row at which the support factor reaches 1 - 1/e (see
        :func:`full_support_points`).
    ground : (GroundLine, GroundLine), optional
        The two rows already projected with :func:`project_row` (not projected again).
    others : sequence of GroundLine
        The frame's other detected rows on the ground, for the lattice check.
    span : int
        Row spacings between ``left`` and ``right``: rows between them were missed (a
        gap in both of the lane's rows, the ragged end of a field, sparse young
        plants). The lane is the one of the ``span`` lanes between them that holds the
        control point, at its place on the lattice they imply.

    Returns
    -------
    Measurement or None
        None when a row does not project onto the water.

    Notes
    -----
    Each factor is in [0, 1]:

    * support: ``1 - exp(-n / full_support_points)`` for the weaker row's points n;
    * residual: ``exp(-(r / 0.15 s)^2)`` for the rows' mean RMS residual r against the
      lane's width s in pixels at the bottom (a rice hill is about a third of a lane
      wide, so its points scatter by a few percent of s about the row line);
    * parallelism: ``exp(-(a / 5 deg)^2)`` for the angle a between the two rows on the
      ground (rows are parallel: in the image, they must share a vanishing point; each
      detected row's direction is good to about a degree);
    * spacing: ``exp(-((m / c - 1) / tolerance)^2)`` for measured m and configured c;
    * lattice: ``exp(-(e / 0.2)^2)`` for the RMS distance e, in row spacings, of the
      rows about the lane from equally spaced positions (:func:`lattice_error`: with
      one other row, its distance from the lane's rows plus whole lane widths; with
      more, the residual of the lattice fitted to them all; the lane's width itself is
      the spacing factor's to judge). Crop rows are planted equally
      spaced; rows of a pencil are parallel by construction, so a set of chance
      alignments (duckweed patches, weeds) shows itself by where its lines lie, not by
      their angles. 1 without other rows;
    * span: ``1 / span``. The lane's own rows were not seen, and a pair of lines
      ``span`` spacings apart is a chance alignment ``span`` times as likely as one
      about a single spacing apart. The spacing check of such a pair is on the whole
      width, ``exp(-((m - span c) / (c tolerance))^2)``: the same slack in metres
      as for one lane, not ``span`` times it.

    The confidence is the product of the factors.
    """
    if ground is None:
        gl = project_row(left, cam, cam.height_px, plane_height_m)
        gr = project_row(right, cam, cam.height_px, plane_height_m)
    else:
        gl, gr = ground
    if gl is None or gr is None:
        return None
    # Lane centre: the midline of the two ground lines.
    dx, dy = gl.direction[0] + gr.direction[0], gl.direction[1] + gr.direction[1]
    norm = math.hypot(dx, dy)
    dx, dy = dx / norm, dy / norm
    # Offsets along the normal to the right of the lane direction, (-dy, dx).
    off_l = gl.point_m[1] * dx - gl.point_m[0] * dy
    off_r = gr.point_m[1] * dx - gr.point_m[0] * dy
    spacing = abs(off_r - off_l) / span  # one lane's width
    # The lane of the span that holds the control point (the origin).
    lane = min(max(math.floor(-min(off_l, off_r) / spacing), 0), span - 1)
    at = min(off_l, off_r) + (lane + 0.5) * spacing
    centre = GroundLine((-dy * at, dx * at), (dx, dy))
    cos_lr = gl.direction[0] * gr.direction[0] + gl.direction[1] * gr.direction[1]
    parallel_deg = math.degrees(math.acos(max(-1.0, min(1.0, cos_lr))))
    lane_px = max(abs(right.x_bottom - left.x_bottom) / span, 1.0)
    factors = {
        "support": 1.0 - math.exp(-min(left.points, right.points) / full_support_points),
        "residual": _gauss((left.residual_px + right.residual_px) / 2.0, 0.15 * lane_px),
        "parallel": _gauss(parallel_deg, PARALLEL_TOLERANCE_DEG),
        "spacing": _gauss(span * (spacing / row_spacing_m - 1.0), spacing_tolerance),
        "lattice": _gauss(lattice_error(centre, others, row_spacing_m,
                                        (gl.point_m[0] + gr.point_m[0]) / 2.0, (gl, gr),
                                        span),
                          LATTICE_TOLERANCE),
        "span": 1.0 / span,
    }
    confidence = math.prod(factors.values())
    seen_ahead = max(g.far_point_m[0] * dx + g.far_point_m[1] * dy for g in (gl, gr))
    leave_view = min(left.y_min_px, right.y_min_px) <= VIEW_EDGE_FRAC * cam.height_px
    return Measurement(centre.heading_deg, centre.lateral_offset_m(), spacing, confidence,
                       factors, seen_ahead, leave_view)
