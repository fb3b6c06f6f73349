"""The synthetic camera as a frame source: renders what the vehicle would see from the pose
the autopilot reports over MAVLink (LOCAL_POSITION_NED + ATTITUDE, roll and pitch
included: the camera moves with the hull), so the same loop runs against the built-in
simulator and against a real SITL."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from paddypilot.companion.clock import Clock
from paddypilot.companion.sources import Frame, PacedSource
from paddypilot.guidance import VehiclePose
from paddypilot.sim.render import render_frame
from paddypilot.sim.world import FieldPlacement, load_field, synthetic_camera

#: pose_provider() -> the vehicle's reported pose, or None while it is unknown.
PoseProvider = Callable[[], VehiclePose | None]


class SyntheticCameraSource(PacedSource):
    """Frames of a simulated field at ``fps``, drawn from the reported vehicle pose.

    ``jpeg_quality`` > 0 passes every frame through a real JPEG encode/decode, as a
    compressed camera stream would. ``placement`` may be changed while running (the
    demo lays the field where the vehicle is when guidance starts); with None, no frame
    is drawn. ``latency_s``: a frame is handed over this long after its exposure, as a
    real camera's pipeline and a real computer's rendering take time (on a simulated
    clock that would otherwise be none at all)."""

    def __init__(self, field: str | Path | FieldPlacement | None, pose_provider: PoseProvider,
                 fps: float = 30.0, clock: Clock | None = None, width_px: int = 640,
                 height_px: int = 480, jpeg_quality: int = 90, seed: int = 0,
                 latency_s: float = 0.0) -> None:
        super().__init__(fps, False, clock)
        self.placement: FieldPlacement | None = (
            field if isinstance(field, FieldPlacement) else load_field(field))
        self.field = self.placement.build()
        self.camera = synthetic_camera(width_px, height_px)
        self.pose_provider = pose_provider
        self.jpeg_quality = jpeg_quality
        self._rng = np.random.default_rng(seed)
        self._stalled_until = -float("inf")
        self.latency_s = latency_s
        self._pending: tuple[float, Frame] | None = None

    def stall(self, seconds: float) -> None:
        """Deliver nothing for ``seconds`` (a camera that freezes), as a fault to test."""
        self._stalled_until = self.clock.now() + seconds

    def read(self, timeout_s: float = 0.0) -> Frame | None:
        if self._pending is not None:
            if self.clock.now() < self._pending[0]:
                return None  # still in the camera's pipeline
            frame, self._pending = self._pending[1], None
            return frame
        pose = self.pose_provider()
        if self.clock.now() < self._stalled_until:
            self.stats["stalled"] += 1
            self.clock.sleep(timeout_s)
            return None
        if pose is None or self.placement is None:
            self.stats["no_pose" if pose is None else "no_field"] += 1
            self.clock.sleep(timeout_s)  # as a camera waits for its next frame
            return None
        if not self._due(timeout_s):
            return None
        # The exposure: the pose is sampled now, and the frame is stamped with this
        # moment, as a camera driver stamps the start of its exposure.
        exposure_s = self.clock.now()
        pose = self.pose_provider() or pose
        cam = self.camera.with_hull_attitude(pose.roll_deg, pose.pitch_deg)
        img = render_frame(self.field, cam, self.placement.to_field(
            pose.north_m, pose.east_m, pose.yaw_deg), self._rng)
        if self.jpeg_quality > 0:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else img
        frame = self._frame(img, "synthetic", exposure_s)
        ready_s = exposure_s + self.latency_s
        if self.clock.now() >= ready_s:
            return frame
        self._pending = (ready_s, frame)
        return None

