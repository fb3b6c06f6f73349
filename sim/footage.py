"""Synthetic recordings of a forward camera driving down a lane, with what real footage has.

A camera at low pitch sees the horizon: above it a sky that darkens upward, a tree line
and a house (green foliage and bright walls a vegetation index does see), below it the
far headland's grass beyond the rows' end. Real footage also shakes (the hull pitches and
rolls), steps its exposure (auto-exposure), smears (motion blur) and glints (the sun on
ripples). :func:`drive_footage` renders such a sequence with each frame's exact truth, and
:func:`write_footage` stores it as a video plus one label line per frame, for ``replay``
and ``calibrate --from-footage`` tests.

The backdrop is fixed in the world: each image column's azimuth picks the same stretch of
tree line in every frame, so it moves with the camera as a real one does.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from paddypilot.guidance.camera import CameraModel
from paddypilot.sim.field import FieldLayout, PaddyField, generate_field
from paddypilot.sim.labels import Label
from paddypilot.sim.levels import appearance_for
from paddypilot.sim.render import FieldPose, FrameTruth, frame_truth, render_frame

SKY_TOP_BGR = (190, 140, 95)
FOLIAGE_BGR = (40, 95, 45)
GRASS_BGR = (55, 140, 90)
WALL_BGR = (205, 210, 215)
ROOF_BGR = (50, 60, 140)


@dataclass(frozen=True)
class ForwardCamera:
    """A rover's forward camera: low, looking at the horizon (the issue's 1280x720)."""

    width_px: int = 1280
    height_px: int = 720
    hfov_deg: float = 69.0
    height_m: float = 0.9
    pitch_deg: float = 15.0

    def model(self) -> CameraModel:
        return CameraModel.from_hfov(self.width_px, self.height_px, self.hfov_deg,
                                     height_m=self.height_m, pitch_deg=self.pitch_deg)


@dataclass(frozen=True)
class FootageEffects:
    """What a real recording adds to a clean render. Angles in degrees, gains as
    factors; 0 turns an effect off."""

    backdrop: bool = True  # sky gradient, tree line, a house, the far headland's grass
    tree_height_deg: float = 10.0  # how high the tree line rises above the horizon
    shake_deg: float = 0.6  # sd of the hull's pitch and roll, slowly varying
    exposure_step: float = 0.25  # auto-exposure: gain jumps by up to this factor ...
    exposure_period_s: float = 1.5  # ... about this often
    motion_blur_px: float = 4.0  # length of the smear at the image bottom
    glint_per_frame: int = 60  # sun glints on the water (small saturated specks)


def _tree_profile(seed: int, height_deg: float, n: int = 720) -> np.ndarray:
    """Tree-line height above the horizon (rad) at every half degree of azimuth: a
    canopy about ``height_deg`` high with crowns rising up to half as much again."""
    rng = np.random.default_rng(seed)
    top = math.radians(height_deg)
    base = top * rng.uniform(0.8, 1.0)
    crowns = np.zeros(n)
    for _ in range(90):
        c, w, h = rng.integers(n), rng.uniform(2, 12), rng.uniform(0.1, 0.5) * top
        k = np.arange(n)
        dist = np.minimum(np.abs(k - c), n - np.abs(k - c))
        crowns = np.maximum(crowns, h * np.sqrt(np.clip(1 - (dist / w) ** 2, 0, 1)))
    return base + crowns


def _azimuth_rad(cam: CameraModel, yaw_deg: float, u: np.ndarray) -> np.ndarray:
    return math.radians(yaw_deg) + np.arctan((u - cam.cx_px) / cam.fx_px)


def draw_backdrop(img: np.ndarray, cam: CameraModel, fld: PaddyField, pose: FieldPose,
                  seed: int, tree_height_deg: float = 10.0) -> None:
    """Sky gradient, tree line and house above the horizon, the far headland's grass
    below it, in place. The horizon is the camera's (hull attitude included)."""
    h, w = img.shape[:2]
    u = np.arange(w, dtype=np.float64)
    horizon = np.array([cam.horizon_row_px(float(x)) for x in (0.0, w - 1.0)])
    y_h = horizon[0] + (horizon[1] - horizon[0]) * u / (w - 1)
    rows = np.arange(h, dtype=np.float64)[:, None]
    above = rows < y_h[None, :]
    if not above.any():
        return
    rng = np.random.default_rng(seed)
    # Sky: from the horizon's haze to a deeper blue at the top.
    frac = np.clip((y_h[None, :] - rows) / max(h * 0.6, 1.0), 0, 1)[..., None]
    haze = np.asarray(fld.appearance.sky_bgr, np.float64)
    sky = haze * (1 - frac) + np.asarray(SKY_TOP_BGR, np.float64) * frac
    img[above] = sky[above].astype(np.uint8)
    # Far headland: grass on the ground beyond the rows' end, up to the horizon.
    lay = fld.layout
    far_x = lay.row_length_m + lay.headland_m
    ys = np.linspace(lay.row_y_m[0] - 60, lay.row_y_m[-1] + 60, 400)
    from paddypilot.sim.render import field_to_vehicle

    to_v = field_to_vehicle(pose)
    pts = np.column_stack((np.full_like(ys, far_x), ys)) @ to_v[:2, :2].T + to_v[:2, 2]
    uv, ok = cam.ground_to_pixels(pts)
    texture = rng.normal(1.0, 0.18, (h, w)).astype(np.float32)
    texture = cv2.GaussianBlur(texture, (0, 0), 1.2)
    if ok.sum() >= 2:
        order = np.argsort(uv[ok, 0])
        y_far = np.interp(u, uv[ok, 0][order], uv[ok, 1][order])
        grass = (rows >= y_h[None, :]) & (rows < y_far[None, :])
        img[grass] = np.clip(np.asarray(GRASS_BGR)[None, :] * texture[grass][:, None], 0,
                             255).astype(np.uint8)
    # Tree line: crowns whose height follows the azimuth, foliage textured.
    profile = _tree_profile(seed, tree_height_deg)
    az = np.degrees(_azimuth_rad(cam, pose.yaw_deg, u)) % 360.0
    height_rad = np.interp(az, np.arange(len(profile)) * 0.5, profile, period=360.0)
    y_top = y_h - cam.fy_px * np.tan(height_rad)
    # Foliage in clumps with sky showing through, as a real canopy's edge is.
    clumps = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0),
                              max(2.0, 0.004 * w))
    trees = (rows >= y_top[None, :]) & above & (clumps > -0.35 * clumps.std())
    leaf = rng.normal(1.0, 0.3, (h, w)).astype(np.float32)
    leaf = cv2.GaussianBlur(leaf, (0, 0), 1.5)
    img[trees] = np.clip(np.asarray(FOLIAGE_BGR)[None, :] * leaf[trees][:, None], 0,
                         255).astype(np.uint8)
    # A house: walls and a roof, fixed at 20 deg of azimuth to the left of the rows.
    centre_u = cam.cx_px + cam.fx_px * math.tan(math.radians(-20.0 - pose.yaw_deg))
    half = cam.fx_px * math.tan(math.radians(3.0))
    y_base = float(np.interp(centre_u, u, y_h)) if 0 <= centre_u < w else None
    if y_base is not None:
        wall_h, roof_h = cam.fy_px * math.tan(math.radians(3.5)), cam.fy_px * \
            math.tan(math.radians(2.0))
        x0, x1 = int(centre_u - half), int(centre_u + half)
        cv2.rectangle(img, (x0, int(y_base - wall_h)), (x1, int(y_base)), WALL_BGR, -1)
        roof = np.array([[x0 - 6, y_base - wall_h], [x1 + 6, y_base - wall_h],
                         [centre_u, y_base - wall_h - roof_h]], np.int32)
        cv2.fillPoly(img, [roof], ROOF_BGR)


def _glints(img: np.ndarray, y_from: float, n: int, rng: np.random.Generator) -> None:
    h, w = img.shape[:2]
    if n <= 0 or y_from >= h:
        return
    xs = rng.integers(0, w, n)
    ys = rng.integers(int(max(y_from, 0)), h, n)
    for x, y in zip(xs.tolist(), ys.tolist(), strict=True):
        cv2.circle(img, (x, y), int(rng.integers(1, 3)), (250, 250, 250), -1)


def _motion_blur(img: np.ndarray, length_px: float) -> np.ndarray:
    k = max(1, round(length_px))
    if k <= 1:
        return img
    kernel = np.zeros((k, k), np.float32)
    kernel[:, k // 2] = 1.0 / k  # along the direction of travel: the image's vertical
    return cv2.filter2D(img, -1, kernel)


@dataclass(frozen=True)
class FootageFrame:
    """One frame of a recording, with its truth and the camera it was taken with."""

    image: np.ndarray
    truth: FrameTruth
    camera: CameraModel
    pose: FieldPose
    time_s: float


def drive_footage(n: int, seed: int = 1, level: str = "moderate",
                  camera: ForwardCamera | CameraModel | None = None,
                  effects: FootageEffects | None = None, fps: float = 30.0,
                  speed_m_s: float = 0.8, row_spacing_m: float = 0.3,
                  sway_m: float = 0.03, sway_deg: float = 2.0) -> Iterator[FootageFrame]:
    """``n`` frames of a forward camera driven down the middle lane of a field at
    ``speed_m_s``, swaying gently, with the ``effects`` of a real recording."""
    effects = effects or FootageEffects()
    cam0 = camera.model() if isinstance(camera, ForwardCamera) else (
        camera or ForwardCamera().model())
    step_m = speed_m_s / fps
    layout = FieldLayout(row_spacing_m=row_spacing_m, hill_spacing_m=0.15,
                         plant_height_m=0.18, n_rows=15,
                         row_length_m=25.0 + step_m * n, headland_m=3.0, side_margin_m=2.0)
    fld = generate_field(layout, appearance_for(level, glare_strength=0.5,
                                                sky_reflection=0.35), seed)
    rng = np.random.default_rng(seed)
    lane = layout.n_rows // 2
    # Shake: a slow random walk of the hull's pitch and roll (a few Hz and below).
    shake = np.zeros((n, 2))
    if effects.shake_deg > 0:
        raw = rng.normal(0, 1, (n + 30, 2))
        kernel = np.hanning(9)
        smooth = np.column_stack([np.convolve(raw[:, i], kernel, "same") for i in range(2)])
        # Scaled by the sd a long walk of this kind has (sqrt of the kernel's energy).
        shake = smooth[15:15 + n] / np.sqrt(np.sum(kernel**2)) * effects.shake_deg
    gain, next_step = 1.0, effects.exposure_period_s
    for i in range(n):
        t = i / fps
        pose = FieldPose(x_m=1.0 + step_m * i,
                         y_m=layout.lane_centre_y_m(lane) + sway_m * math.sin(t / 1.7),
                         yaw_deg=sway_deg * math.sin(t / 2.1))
        cam = cam0.with_hull_attitude(float(shake[i, 1]), float(shake[i, 0]))
        img = render_frame(fld, cam, pose, rng)
        if effects.backdrop:
            draw_backdrop(img, cam, fld, pose, seed, effects.tree_height_deg)
        _glints(img, cam.horizon_row_px() + 0.25 * cam.height_px, effects.glint_per_frame, rng)
        if effects.motion_blur_px > 0:
            img = _motion_blur(img, effects.motion_blur_px)
        if effects.exposure_step > 0 and t >= next_step:
            gain = float(np.clip(gain * rng.uniform(1 - effects.exposure_step,
                                                    1 + effects.exposure_step), 0.6, 1.5))
            next_step += effects.exposure_period_s * rng.uniform(0.6, 1.4)
        if gain != 1.0:
            img = cv2.convertScaleAbs(img, alpha=gain)
        yield FootageFrame(img, frame_truth(fld, cam, pose), cam, pose, t)


def write_footage(path: str | Path, frames: Iterator[FootageFrame], fps: float = 30.0
                  ) -> Path:
    """Write frames as an MJPG AVI at ``path`` and their truth beside it, one JSON label
    per line (``<path>.truth.jsonl``); returns the label file's path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    truth_path = path.with_suffix(path.suffix + ".truth.jsonl")
    writer = None
    try:
        with truth_path.open("w") as out:
            for k, f in enumerate(frames):
                h, w = f.image.shape[:2]
                if writer is None:
                    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps,
                                             (w, h))
                    if not writer.isOpened():
                        raise OSError(f"cannot write video {path}")
                writer.write(f.image)
                label = Label(image=f"{k:05d}", width=w, height=h, condition="footage",
                              rows=f.truth.rows, rows_partial=f.truth.rows_partial,
                              guidance=f.truth.guidance,
                              truth={"heading_err_deg": f.truth.heading_err_deg,
                                     "xte_m": f.truth.xte_m, "time_s": f.time_s},
                              camera=f.camera.to_dict())
                out.write(json.dumps(label.to_json()) + "\n")
    finally:
        if writer is not None:
            writer.release()
    return truth_path


def footage_meta(camera: ForwardCamera, effects: FootageEffects) -> dict[str, object]:
    return {"camera": asdict(camera), "effects": asdict(effects)}


__all__ = ["FootageEffects", "FootageFrame", "ForwardCamera", "draw_backdrop",
           "drive_footage", "footage_meta", "replace", "write_footage"]
