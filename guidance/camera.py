"""Calibrated pinhole camera over a flat water plane: the project's one camera model.

Frames and conventions (the only place they are defined; everything else refers here)
--------------------------------------------------------------------------------------
Vehicle frame
    x forward, y right, z down (metres). The origin is the vehicle's control point,
    projected onto the water plane, which is ``z = 0``.
Camera frame
    OpenCV's: x right, y down (in the image), z along the optical axis.
Camera pose
    The camera sits at ``(forward_offset_m, lateral_offset_m, -height_m)``.
    ``pitch_deg`` is the depression of the optical axis **below the horizontal**
    (0 = looking at the horizon, 90 = straight down). A mounting angle measured from the
    vertical (as some papers and brackets state it) converts with
    :func:`pitch_from_vertical`. ``yaw_deg`` turns the camera to the right of the bow,
    ``roll_deg`` turns it about its optical axis, positive = right side down.
Hull attitude
    ``hull_roll_deg`` (right side down) and ``hull_pitch_deg`` (bow up) of the vehicle at
    the frame's capture, as the autopilot reports them (ATTITUDE): the mounting turns
    with the hull about the control point, while the vehicle frame above stays level
    (x forward along the heading, z down to the water). 0 = an even keel.
Guidance errors (see ``guidance.measurement``)
    Positive heading error and positive cross-track error both mean "the lane is to the
    right: steer right"; positive yaw rate is a right (clockwise seen from above) turn, as
    in MAVLink's NED frames.

The model is a frozen dataclass; its rotation is derived once in ``__post_init__``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

#: Rays whose downward component is below this (per unit length) are treated as
#: hitting the water "at the horizon" and rejected: beyond ~1000 camera heights away.
MIN_RAY_DOWN = 1e-3


def pitch_from_vertical(tilt_from_vertical_deg: float) -> float:
    """Convert a tilt measured from the vertical (nadir) to depression below horizontal."""
    return 90.0 - tilt_from_vertical_deg


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


#: The rows' merge line is found to this many pixels (a tenth: it blanks whole rows).
MERGE_ROW_PRECISION_PX = 0.1

#: Relative difference of two aspect ratios taken for the same (a 1280x720 and an 854x480
#: frame differ by 0.06 %; 4:3 and 16:9 by 33 %).
ASPECT_TOLERANCE = 0.01

# Columns: the camera's x (right), y (down) and z (forward) axes in the vehicle frame
# for a level, forward-looking camera.
_LEVEL_CAMERA_AXES = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with OpenCV distortion, mounted on the vehicle above the water.

    Parameters
    ----------
    width_px, height_px : int
        Image size.
    fx_px, fy_px, cx_px, cy_px : float
        Intrinsics in pixels (OpenCV's camera matrix).
    height_m : float
        Optical centre above the water surface.
    pitch_deg : float
        Depression of the optical axis below the horizontal, in (0, 90].
    roll_deg, yaw_deg : float
        Mounting roll about the optical axis and yaw to the right of the bow.
    forward_offset_m, lateral_offset_m : float
        Camera position relative to the control point (forward, right).
    dist_coeffs : tuple of float
        OpenCV's ``(k1, k2, p1, p2, k3)``; all zero for an ideal lens.
    hull_roll_deg, hull_pitch_deg : float
        The vehicle's roll (right side down) and pitch (bow up) when the frame was taken
        (:meth:`with_hull_attitude`).
    hfov_deg : float or None
        Set when the intrinsics come from a horizontal field of view alone
        (:meth:`from_hfov`): square pixels and a centred principal point, which hold at
        any frame size (:meth:`with_size`).
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    height_m: float
    pitch_deg: float
    roll_deg: float = 0.0
    yaw_deg: float = 0.0
    forward_offset_m: float = 0.0
    lateral_offset_m: float = 0.0
    dist_coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    hull_roll_deg: float = 0.0
    hull_pitch_deg: float = 0.0
    hfov_deg: float | None = None
    _r_vc: np.ndarray = field(init=False, repr=False, compare=False)
    _p_v: np.ndarray = field(init=False, repr=False, compare=False)
    # The same as floats, for the per-frame work on a few points (``ground_points``):
    # NumPy's per-call overhead, with the caches cold after the detector, costs more
    # than the arithmetic there.
    _r_rows: tuple[tuple[float, float, float], ...] = field(init=False, repr=False,
                                                            compare=False)
    _p_xyz: tuple[float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.width_px < 1 or self.height_px < 1:
            raise ValueError(f"image size must be positive, got {self.width_px}x{self.height_px}")
        if self.fx_px <= 0 or self.fy_px <= 0:
            raise ValueError("focal lengths fx_px, fy_px must be > 0")
        if self.height_m <= 0:
            raise ValueError(f"height_m must be > 0 (camera above the water), got {self.height_m}")
        if not 0.0 < self.pitch_deg <= 90.0:
            raise ValueError(
                f"pitch_deg is the depression below horizontal and must be in (0, 90], got "
                f"{self.pitch_deg}; a tilt measured from the vertical converts as 90 - tilt"
            )
        if len(self.dist_coeffs) not in (4, 5, 8):
            raise ValueError("dist_coeffs takes OpenCV's 4, 5 or 8 coefficients")
        # The hull's attitude (Z-Y-X Euler angles without the yaw, which the level
        # vehicle frame already carries) turns the mounted camera about the control point.
        r_hull = self._hull_rotation()
        r_vc = r_hull @ self._mount_rotation(self.pitch_deg)
        p_v = r_hull @ np.array([self.forward_offset_m, self.lateral_offset_m, -self.height_m])
        if p_v[2] >= 0:
            raise ValueError(f"hull attitude roll {self.hull_roll_deg}, pitch "
                             f"{self.hull_pitch_deg} deg puts the camera under the water")
        object.__setattr__(self, "_r_vc", r_vc)
        object.__setattr__(self, "_p_v", p_v)
        object.__setattr__(self, "_r_rows", tuple(tuple(row) for row in r_vc.tolist()))
        object.__setattr__(self, "_p_xyz", tuple(p_v.tolist()))

    def _hull_rotation(self) -> np.ndarray:
        return _rot_y(math.radians(self.hull_pitch_deg)) @ \
            _rot_x(math.radians(self.hull_roll_deg))

    def _hull_down_row(self) -> tuple[float, float, float]:
        """The hull rotation's last (down) row: (-sin p, cos p sin r, cos p cos r)."""
        p, r = math.radians(self.hull_pitch_deg), math.radians(self.hull_roll_deg)
        return -math.sin(p), math.cos(p) * math.sin(r), math.cos(p) * math.cos(r)

    def _mount_rotation(self, pitch_deg: float) -> np.ndarray:
        """The camera's axes in the hull's frame, with the mount pitched ``pitch_deg``
        (read-only: one array per mount, kept)."""
        return _mount_axes(self.yaw_deg, pitch_deg, self.roll_deg)

    # -- construction -------------------------------------------------------------------
    @classmethod
    def from_hfov(
        cls, width_px: int, height_px: int, hfov_deg: float, **pose: float
    ) -> CameraModel:
        """Square-pixel camera with the principal point at the image centre."""
        if not 1.0 < hfov_deg < 179.0:
            raise ValueError(f"hfov_deg must be in (1, 179), got {hfov_deg}")
        f = (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(
            width_px=width_px,
            height_px=height_px,
            fx_px=f,
            fy_px=f,
            cx_px=(width_px - 1) / 2.0,
            cy_px=(height_px - 1) / 2.0,
            hfov_deg=hfov_deg,
            **pose,
        )

    def to_dict(self) -> dict[str, object]:
        """The constructor's arguments (what a label or a log stores)."""
        from dataclasses import fields

        d = {f.name: getattr(self, f.name) for f in fields(self) if f.init}
        d["dist_coeffs"] = list(self.dist_coeffs)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> CameraModel:
        kw = dict(d)
        if "dist_coeffs" in kw:
            kw["dist_coeffs"] = tuple(kw["dist_coeffs"])  # type: ignore[arg-type]
        return cls(**kw)  # type: ignore[arg-type]

    # -- derived quantities -------------------------------------------------------------
    @property
    def camera_matrix(self) -> np.ndarray:
        """OpenCV's 3x3 intrinsic matrix K."""
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )

    @property
    def rotation_vehicle_from_camera(self) -> np.ndarray:
        """3x3 rotation whose columns are the camera axes in the vehicle frame."""
        return self._r_vc.copy()

    @property
    def position_m(self) -> np.ndarray:
        """Optical centre in the (level) vehicle frame, shape (3,)."""
        return self._p_v.copy()

    @property
    def height_above_water_m(self) -> float:
        """Height of the optical centre above the water at this hull attitude."""
        return float(-self._p_v[2])

    def with_hull_attitude(self, roll_deg: float, pitch_deg: float) -> CameraModel:
        """The same camera on a hull rolled and pitched by these angles (deg)."""
        if roll_deg == self.hull_roll_deg and pitch_deg == self.hull_pitch_deg:
            return self
        return replace(self, hull_roll_deg=roll_deg, hull_pitch_deg=pitch_deg)

    @property
    def has_distortion(self) -> bool:
        return any(c != 0.0 for c in self.dist_coeffs)

    def with_size(self, width_px: int, height_px: int) -> CameraModel:
        """The same camera for frames of another size.

        Intrinsics from a field of view alone (``hfov_deg``) are made anew for the size:
        square pixels, centred, whatever the aspect. Calibrated intrinsics are scaled,
        which keeps them true only at the aspect they were calibrated at (a camera
        set to 16:9 crops or bins its sensor differently from 4:3): another aspect
        raises ValueError, saying what to set, rather than squeezing the geometry."""
        if (width_px, height_px) == (self.width_px, self.height_px):
            return self
        if self.hfov_deg is not None:
            return replace(self, width_px=width_px, height_px=height_px,
                           fx_px=(width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2),
                           fy_px=(width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2),
                           cx_px=(width_px - 1) / 2.0, cy_px=(height_px - 1) / 2.0)
        aspect, own = width_px / height_px, self.width_px / self.height_px
        if abs(aspect / own - 1.0) > ASPECT_TOLERANCE:
            raise ValueError(
                f"frames are {width_px}x{height_px} (aspect {aspect:.3f}) but the camera's "
                f"intrinsics are for {self.width_px}x{self.height_px} (aspect {own:.3f}): "
                f"calibrate at the frames' size ('paddypilot calibrate'), or set the "
                f"camera to deliver {self.width_px}x{self.height_px}, or give [camera] "
                f"hfov_deg alone instead of fx_px/fy_px")
        sx, sy = width_px / self.width_px, height_px / self.height_px
        return replace(self, width_px=width_px, height_px=height_px, fx_px=self.fx_px * sx,
                       fy_px=self.fy_px * sy, cx_px=(self.cx_px + 0.5) * sx - 0.5,
                       cy_px=(self.cy_px + 0.5) * sy - 0.5)

    # -- projection -----------------------------------------------------------------------
    def pixels_to_rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit ray directions in the vehicle frame for pixels ``uv``, shape (N, 2) -> (N, 3)."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        if self.has_distortion:
            import cv2

            # Iterate to convergence: the default is a fixed 5 iterations (~0.01 px off).
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
            src, k, d = uv.reshape(-1, 1, 2), self.camera_matrix, np.asarray(self.dist_coeffs)
            if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4 spells it so
                xy = cv2.undistortPointsIter(src, k, d, None, None, criteria)
            else:
                xy = cv2.undistortPoints(src, k, d, R=None, P=None, criteria=criteria)
            rays_c = np.ones((len(uv), 3))
            rays_c[:, :2] = xy.reshape(-1, 2)
        else:
            rays_c = np.ones((len(uv), 3))
            rays_c[:, :2] = (uv - (self.cx_px, self.cy_px)) / (self.fx_px, self.fy_px)
        rays_v = rays_c @ self._r_vc.T
        rays_v /= np.sqrt((rays_v * rays_v).sum(axis=1))[:, None]
        return rays_v

    def pixels_to_ground(self, uv: np.ndarray, plane_height_m: float = 0.0
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Inverse perspective mapping of pixels onto the water plane.

        Parameters
        ----------
        uv : (N, 2) array_like
            Pixel coordinates (column, row).
        plane_height_m : float
            Intersect with the horizontal plane this far above the water instead (the
            height of what is seen, e.g. the centre of the crop's foliage).

        Returns
        -------
        xy_m : (N, 2) ndarray
            Ground points in the vehicle frame (forward, right), metres. Rows for pixels
            that do not see the water (at or above the horizon) are set to 0.
        valid : (N,) bool ndarray
            False where the pixel's ray never meets the water in front of the camera.
        """
        rays = self.pixels_to_rays(uv)
        down = rays[:, 2]
        valid = down > MIN_RAY_DOWN
        drop = self.height_above_water_m - plane_height_m
        pts = self._p_v[:2] + rays[:, :2] * (drop / np.maximum(down, MIN_RAY_DOWN))[:, None]
        pts[~valid] = 0.0
        return pts, valid

    def ground_points(self, uv_px: Sequence[tuple[float, float]], plane_height_m: float = 0.0
                      ) -> list[tuple[float, float] | None]:
        """:meth:`pixels_to_ground` of a few pixels, as (forward, right) pairs in metres,
        None where a pixel does not see the water. An ideal lens takes float arithmetic
        (a frame's dozen row ends: NumPy's per-call overhead, with the caches cold after
        the detector, was most of guidance's time per frame); a distorted one goes
        through :meth:`pixels_to_ground`."""
        if self.has_distortion:
            pts, ok = self.pixels_to_ground(np.asarray(uv_px, dtype=np.float64), plane_height_m)
            return [(x, y) if k else None for (x, y), k in zip(pts.tolist(), ok.tolist(),
                                                               strict=True)]
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._r_rows
        px, py, pz = self._p_xyz
        drop = -pz - plane_height_m
        out: list[tuple[float, float] | None] = []
        for u, v in uv_px:
            xn, yn = (u - self.cx_px) / self.fx_px, (v - self.cy_px) / self.fy_px
            rx, ry, rz = (r00 * xn + r01 * yn + r02, r10 * xn + r11 * yn + r12,
                          r20 * xn + r21 * yn + r22)  # the ray in the vehicle frame
            norm = math.sqrt(rx * rx + ry * ry + rz * rz)
            if rz / norm <= MIN_RAY_DOWN:
                out.append(None)
                continue
            t = drop / rz  # along the (unnormalised) ray, to the plane
            out.append((px + rx * t, py + ry * t))
        return out

    def ground_to_pixels(self, xyz_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project vehicle-frame points (N, 3) (or ground points (N, 2), z = 0) to pixels.

        Returns ``(uv, in_front)``: (N, 2) pixel coordinates and a mask of the points that
        lie in front of the camera (positive depth); ``uv`` is meaningless elsewhere.
        """
        pts = np.asarray(xyz_m, dtype=np.float64)
        pts = pts.reshape(-1, pts.shape[-1])
        if pts.shape[1] == 2:
            pts = np.column_stack((pts, np.zeros(len(pts))))
        p_c = (pts - self._p_v) @ self._r_vc
        depth = p_c[:, 2]
        in_front = depth > 1e-6
        safe = np.where(in_front, depth, 1.0)
        xn, yn = p_c[:, 0] / safe, p_c[:, 1] / safe
        if self.has_distortion:
            import cv2

            obj = np.column_stack((xn, yn, np.ones_like(xn)))
            uv, _ = cv2.projectPoints(
                obj, np.zeros(3), np.zeros(3), self.camera_matrix, np.asarray(self.dist_coeffs)
            )
            uv = uv.reshape(-1, 2)
        else:
            uv = np.column_stack((self.fx_px * xn + self.cx_px, self.fy_px * yn + self.cy_px))
        return uv, in_front

    def ground_homography(self) -> np.ndarray:
        """3x3 homography from ground points ``(x, y, 1)`` (vehicle frame, metres) to
        undistorted pixels ``(u, v, 1)``: ``K [r1 r2 t]`` of the plane z = 0."""
        r_cv = self._r_vc.T
        t = -r_cv @ self._p_v
        return self.camera_matrix @ np.column_stack((r_cv[:, 0], r_cv[:, 1], t))

    def rows_merge_row_px(self, row_spacing_m: float, min_spacing_px: float,
                          u_px: float | None = None, plane_height_m: float = 0.0) -> float:
        """Image row, at column ``u_px`` (centre by default), above which rows
        ``row_spacing_m`` apart on the water come closer than ``min_spacing_px`` in the
        image: the band under the horizon where they merge, with the horizon above it.

        The image spacing of two ground points a spacing apart across the view is
        ``f s / z``, with ``z`` their depth along the optical axis; it shrinks
        monotonically toward the horizon, so the row sought is found by bisection
        between the horizon and the bottom of the image (in closed form for an ideal
        lens, :meth:`_rows_merge_row_pinhole`). ``-inf`` when the rows are
        resolved up to the top of the image (a camera looking steeply down)."""
        u = self.cx_px if u_px is None else u_px
        if not self.has_distortion:
            return self._rows_merge_row_pinhole(row_spacing_m, min_spacing_px, u,
                                                plane_height_m)
        h = self.height_px

        def spacing_px(v: float) -> float:
            xy, ok = self.pixels_to_ground(np.array([[u, v]]), plane_height_m)
            if not ok[0]:
                return 0.0
            p = np.array([xy[0, 0], xy[0, 1], -plane_height_m])
            depth = float((p - self._p_v) @ self._r_vc[:, 2])
            return self.fx_px * row_spacing_m / max(depth, 1e-9)

        top = max(self.horizon_row_px(u), 0.0)
        if spacing_px(top + 1e-6) >= min_spacing_px:
            return -math.inf
        lo, hi = top, float(h - 1)
        if spacing_px(hi) < min_spacing_px:
            return hi
        while hi - lo > MERGE_ROW_PRECISION_PX:
            mid = 0.5 * (lo + hi)
            if spacing_px(mid) >= min_spacing_px:
                hi = mid
            else:
                lo = mid
        return hi

    def _rows_merge_row_pinhole(self, row_spacing_m: float, min_spacing_px: float,
                                u_px: float, plane_height_m: float) -> float:
        """:meth:`rows_merge_row_px` of an ideal lens, in closed form.

        The ray of pixel ``(xn, yn, 1)`` (normalised coordinates) meets the plane ``d``
        below the camera at depth ``z = d / (r0 xn + r1 yn + r2)``, with ``r`` the
        downward components of the camera's axes; so the image spacing ``f s / z`` is
        linear in ``yn``, and equals ``min_spacing_px`` at one row."""
        r = self._r_rows[2]
        drop = -self._p_xyz[2] - plane_height_m
        if r[1] <= 1e-12 or drop <= 0:  # image rows not descending toward the water
            return -math.inf
        xn = (u_px - self.cx_px) / self.fx_px
        down = min_spacing_px * drop / (self.fx_px * row_spacing_m)  # r . ray at that row
        v = self.fy_px * (down - r[0] * xn - r[2]) / r[1] + self.cy_px
        if v <= max(self.horizon_row_px(u_px), 0.0):
            return -math.inf
        return min(v, float(self.height_px - 1))

    def horizon_row_px(self, u_px: float | None = None) -> float:
        """Image row of the horizon at column ``u_px`` (centre by default), undistorted.

        Rows above (smaller than) it see the sky; it may be negative (off-image), and it
        is ``-inf`` for a camera looking straight down or beyond."""
        return self._horizon_rows(self._r_rows[2], (self.cx_px if u_px is None else u_px,))[0]

    def horizon_ends_px(self, pitch_change_deg: float = 0.0) -> tuple[float, float]:
        """The horizon's rows at the image's left and right edges (:meth:`horizon_row_px`);
        with ``pitch_change_deg``, of the camera pitched that much further down (the
        band the rows' vanishing point may lie in, ``Guidance.vp_band_px``)."""
        if pitch_change_deg == 0.0:
            down = self._r_rows[2]
        else:  # the down row of hull @ mount, without the whole product
            mount = self._mount_rotation(self.pitch_deg + pitch_change_deg).tolist()
            hull = self._hull_down_row()
            down = tuple(sum(hull[k] * mount[k][j] for k in range(3)) for j in range(3))
        left, right = self._horizon_rows(down, (0.0, self.width_px - 1.0))
        return left, right

    def _horizon_rows(self, down: Sequence[float], us_px: tuple[float, ...]) -> list[float]:
        """Horizon rows at columns ``us_px`` of a camera whose axes have the downward
        components ``down`` (the last row of its rotation to the vehicle frame)."""
        # A pixel is on the horizon when its ray has zero downward component.
        r0, r1, r2 = down
        if r1 < 1e-12:  # at or beyond the vertical: the forward horizon is out of view
            return [-math.inf] * len(us_px)
        return [self.fy_px * -(r0 * (u - self.cx_px) / self.fx_px + r2) / r1
                + self.cy_px for u in us_px]


@lru_cache(maxsize=64)
def _mount_axes(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """:meth:`CameraModel._mount_rotation`, computed once per mount (a camera is made
    anew for every frame's hull attitude, and the VP band asks for two more pitches)."""
    r = (_rot_z(math.radians(yaw_deg)) @ _rot_y(-math.radians(pitch_deg))
         @ _LEVEL_CAMERA_AXES @ _rot_z(math.radians(roll_deg)))
    r.flags.writeable = False
    return r
