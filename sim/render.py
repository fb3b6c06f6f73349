"""Render camera frames of a :class:`sim.field.PaddyField` from any vehicle pose, with truth.

The water surface is one ``cv2.warpPerspective`` of the field's top-down texture through the
ground-plane homography of :class:`guidance.camera.CameraModel`; sky reflection and sun glare
are added in image space (they depend on the view, not on the field); plants are 3-D leaf
blades projected point by point and drawn far to near, so near leaves hide far ones. The
camera is ideal (no lens distortion): the truth lines are then exactly straight.

Ground truth (:class:`FrameTruth`) follows the project's label format (``sim.labels``):
each row is the image of its centreline on the water, where the hills are planted (a
definition that does not depend on any detector). Plants rise toward the camera, so near
the image corners the foliage a detector sees lies a few pixels outward of that line
(about 5 px at 640x480 with the default camera), as it does in a real camera; the
guidance line is the centre of the lane whose rows enclose the bottom-centre
pixel; heading and cross-track errors follow the sign convention of ``guidance.camera``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from paddypilot.guidance.camera import CameraModel
from paddypilot.sim.field import PaddyField
from paddypilot.sim.labels import ImageLine

#: Subpixel bits for cv2 drawing (coordinates are scaled by 2**DRAW_SHIFT).
DRAW_SHIFT = 4
#: Rows must be seen over at least this share of the image height to count as full rows.
FULL_ROW_MIN_SPAN = 0.5


@dataclass(frozen=True)
class FieldPose:
    """Vehicle control point in the field frame: position (m) and heading relative to the
    rows (deg, positive = turned to the right of the row direction)."""

    x_m: float
    y_m: float
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class FrameTruth:
    rows: list[ImageLine]
    rows_partial: list[ImageLine]
    guidance: ImageLine | None
    heading_err_deg: float
    xte_m: float | None
    lane: int | None


def field_to_vehicle(pose: FieldPose) -> np.ndarray:
    """3x3 affine map of field ground points (x, y, 1) to the vehicle frame."""
    c, s = math.cos(math.radians(pose.yaw_deg)), math.sin(math.radians(pose.yaw_deg))
    rot = np.array([[c, s], [-s, c]])
    m = np.eye(3)
    m[:2, :2] = rot
    m[:2, 2] = -rot @ np.array([pose.x_m, pose.y_m])
    return m


def vehicle_to_field(pose: FieldPose, xy_v: np.ndarray) -> np.ndarray:
    """Vehicle-frame ground points (N, 2) to the field frame."""
    c, s = math.cos(math.radians(pose.yaw_deg)), math.sin(math.radians(pose.yaw_deg))
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(xy_v, float) @ rot.T + np.array([pose.x_m, pose.y_m])


# ---------------------------------------------------------------------------------------
def _water(fld: PaddyField, cam: CameraModel, pose: FieldPose) -> np.ndarray:
    res = fld.texture_m_per_px
    x0, y0 = fld.texture_origin_m
    # Texture pixel (col, row) -> field (x, y): rows of the texture run along field y.
    field_from_tex = np.array([[res, 0.0, x0], [0.0, res, y0], [0.0, 0.0, 1.0]])
    h = cam.ground_homography() @ field_to_vehicle(pose) @ field_from_tex
    return cv2.warpPerspective(fld.texture_bgr, h, (cam.width_px, cam.height_px),
                               flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _sky_and_glare(img: np.ndarray, fld: PaddyField, cam: CameraModel,
                   rng: np.random.Generator) -> np.ndarray:
    """Blend the water toward the sky colour where it reflects the sky or the sun."""
    app = fld.appearance
    h, w = img.shape[:2]
    # Both effects are smooth, so their weight map is computed at 1/8 scale and resized.
    hs, ws = max(2, h // 8), max(2, w // 8)
    v = (np.arange(hs, dtype=np.float32) + 0.5) * (h / hs)
    u = (np.arange(ws, dtype=np.float32) + 0.5) * (w / ws)
    # Water reflects more of the sky at grazing angles: toward the horizon.
    horizon = cam.horizon_row_px()
    if math.isfinite(horizon):
        refl = app.sky_reflection * np.clip(1.0 - (v - horizon) / max(h - horizon, 1.0),
                                            0, 1) ** 2
    else:  # looking straight down: no grazing angle in view
        refl = np.zeros_like(v)
    alpha = np.repeat(refl[:, None], ws, axis=1)
    if app.glare_strength > 0:
        gu, gv = rng.uniform(0.1, 0.9) * w, rng.uniform(0.0, 0.6) * h
        r = app.glare_radius_frac * w * rng.uniform(0.6, 1.4)
        g = np.exp(-((v[:, None] - gv) ** 2 + (u[None, :] - gu) ** 2) / (2 * r * r))
        g *= app.glare_strength * rng.uniform(0.5, 1.0)
        alpha = 1.0 - (1.0 - alpha) * (1.0 - g)
    if horizon > 0:  # the sky itself, above the horizon
        alpha[v < horizon] = 1.0
    alpha = cv2.resize(alpha.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    sky = np.empty_like(img)
    sky[:] = app.sky_bgr
    return cv2.blendLinear(sky, img, alpha, 1.0 - alpha)


def _draw_plants(img: np.ndarray, fld: PaddyField, cam: CameraModel, pose: FieldPose) -> None:
    plants = fld.plants
    to_v = field_to_vehicle(pose)
    base_v = plants.base_m @ to_v[:2, :2].T + to_v[:2, 2]
    uv, in_front = cam.ground_to_pixels(base_v)
    margin = cam.height_px * 0.3
    near = (in_front & (uv[:, 0] > -margin) & (uv[:, 0] < cam.width_px + margin)
            & (uv[:, 1] > -margin) & (uv[:, 1] < cam.height_px + margin))
    idx = np.flatnonzero(near)
    if idx.size == 0:
        return
    # Depth of each base along the optical axis: draw far to near.
    depth = (np.column_stack((base_v[idx], np.zeros(idx.size))) - cam.position_m) @ \
        cam.rotation_vehicle_from_camera[:, 2]
    far_first = np.argsort(-depth)
    idx, depth = idx[far_first], depth[far_first]
    starts, ends = plants.start[idx], plants.start[idx + 1]
    blade_idx = np.concatenate([np.arange(a, b) for a, b in zip(starts, ends, strict=True)])
    pts = plants.points_m[blade_idx]  # (B, P, 3)
    xy = pts[..., :2] @ to_v[:2, :2].T + to_v[:2, 2]
    pts_v = np.concatenate((xy, pts[..., 2:]), axis=-1).reshape(-1, 3)
    puv, _ = cam.ground_to_pixels(pts_v)
    puv = np.round(puv * (1 << DRAW_SHIFT)).astype(np.int32).reshape(pts.shape[0], pts.shape[1], 2)
    np.clip(puv, -(1 << 20), 1 << 20, out=puv)
    half = pts.shape[1] // 2
    pos = 0
    for k, plant in enumerate(idx):
        nb = int(ends[k] - starts[k])
        blades = puv[pos : pos + nb]
        pos += nb
        thick = max(1, round(plants.width_m[plant] * cam.fx_px / max(depth[k], 1e-3)))
        lower = [b[: half + 1] for b in blades]
        upper = [b[half:] for b in blades]
        cv2.polylines(img, lower, False, plants.color_bgr[plant].tolist(), thick,
                      cv2.LINE_AA, DRAW_SHIFT)
        cv2.polylines(img, upper, False, plants.tip_color_bgr[plant].tolist(),
                      max(1, thick - 1), cv2.LINE_AA, DRAW_SHIFT)


def _camera_effects(img: np.ndarray, fld: PaddyField, rng: np.random.Generator) -> np.ndarray:
    """Exposure, white balance, optics blur and sensor noise, in that order."""
    app = fld.appearance
    gain = rng.uniform(*app.brightness) * rng.normal(1.0, app.white_balance_spread, 3)
    out = cv2.transform(img, np.diag(gain).astype(np.float32))
    if app.blur_sigma_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), app.blur_sigma_px)
    if app.noise_sigma > 0:
        out = cv2.add(out, _noise_frame(out.shape, app.noise_sigma, rng), dtype=cv2.CV_8U)
    return out


#: Sensor-noise frames are drawn once per (shape, sigma) and reused in random order and
#: orientation: Gaussian noise is drawn fresh only NOISE_BANK times, not every frame.
NOISE_BANK = 6
_noise_bank: dict[tuple[tuple[int, ...], float], list[np.ndarray]] = {}


def _noise_frame(shape: tuple[int, ...], sigma: float, rng: np.random.Generator) -> np.ndarray:
    key = (shape, sigma)
    bank = _noise_bank.get(key)
    if bank is None:
        bank = []
        for i in range(NOISE_BANK):
            n = np.empty(shape, np.int16)
            cv2.setRNGSeed(7919 * (i + 1))
            cv2.randn(n, 0.0, sigma)
            bank.append(n)
        _noise_bank.clear()  # one size at a time is what a run uses
        _noise_bank[key] = bank
    n = bank[int(rng.integers(NOISE_BANK))]
    flip = int(rng.integers(4))
    return n if flip == 3 else cv2.flip(n, flip - 1)


# ---------------------------------------------------------------------------------------
def row_image_lines(fld: PaddyField, cam: CameraModel, pose: FieldPose
                    ) -> tuple[list[ImageLine], list[ImageLine], list[int]]:
    """Project each row's centreline into the image.

    Returns the full rows (seen over >= half the image height), the partial rows, and
    the row index of each full row. Lines are given at the label format's anchors:
    ``y_bottom = H - 1`` and ``y_top`` = the row's highest visible point."""
    lay = fld.layout
    h, w = cam.height_px, cam.width_px
    to_v = field_to_vehicle(pose)
    xs = np.linspace(0.0, lay.row_length_m, 400)
    full, partial, full_idx = [], [], []
    for i, y in enumerate(lay.row_y_m):
        pf = np.column_stack((xs, np.full_like(xs, y)))
        pv = pf @ to_v[:2, :2].T + to_v[:2, 2]
        uv, ok = cam.ground_to_pixels(pv)
        vis = ok & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
        if vis.sum() < 2:
            continue
        # The projected centreline is straight; fit it exactly from two visible samples.
        a, b = np.polyfit(uv[ok, 1], uv[ok, 0], 1)
        y_top = float(uv[vis, 1].min())
        span = float(uv[vis, 1].max()) - y_top
        line = ImageLine(a * y_top + b, y_top, a * (h - 1) + b, float(h - 1))
        if span >= FULL_ROW_MIN_SPAN * h:
            full.append(line)
            full_idx.append(i)
        elif span > 0.05 * h:
            partial.append(line)
    order = np.argsort([ln.x_bottom for ln in full])
    return ([full[k] for k in order], sorted(partial, key=lambda ln: ln.x_bottom),
            [full_idx[k] for k in order])


def frame_truth(fld: PaddyField, cam: CameraModel, pose: FieldPose) -> FrameTruth:
    """Row lines, guidance line and the vehicle's true errors for a pose."""
    rows, partial, row_idx = row_image_lines(fld, cam, pose)
    lay = fld.layout
    bottom_centre = np.array([[(cam.width_px - 1) / 2.0, cam.height_px - 1.0]])
    g_v, ok = cam.pixels_to_ground(bottom_centre)
    guidance, xte, lane = None, None, None
    if ok[0]:
        y_f = vehicle_to_field(pose, g_v)[0, 1]
        k = math.floor((y_f - lay.row_y_m[0]) / lay.row_spacing_m)
        # The lane counts only when both of its rows are visible as full rows.
        if k in row_idx and k + 1 in row_idx:
            left, right = rows[row_idx.index(k)], rows[row_idx.index(k + 1)]
            y_top = max(left.y_top, right.y_top)
            guidance = ImageLine(
                (left.x_at(y_top) + right.x_at(y_top)) / 2, y_top,
                (left.x_bottom + right.x_bottom) / 2, left.y_bottom)
            lane = k
            # Perpendicular distance of the control point from the lane centre line,
            # positive when the lane lies to the vehicle's right.
            xte = lay.lane_centre_y_m(k) - pose.y_m
    return FrameTruth(rows, partial, guidance, -pose.yaw_deg, xte, lane)


def render_frame(fld: PaddyField, cam: CameraModel, pose: FieldPose,
                 rng: np.random.Generator | None = None) -> np.ndarray:
    """One BGR uint8 frame (H, W, 3) of the field seen from ``pose``.

    ``rng`` drives the per-frame effects (glare position, lighting, noise); pass a seeded
    generator for a reproducible frame."""
    rng = rng if rng is not None else np.random.default_rng(0)
    img = _water(fld, cam, pose)
    img = _sky_and_glare(img, fld, cam, rng)
    _draw_plants(img, fld, cam, pose)
    return _camera_effects(img, fld, rng)
