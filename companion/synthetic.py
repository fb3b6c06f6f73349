"""The synthetic camera as a frame source: renders what the vehicle would see from the pose
the autopilot reports over MAVLink (LOCAL_POSITION_NED + ATTITUDE), so the same loop runs
against the built-in simulator and against a real SITL."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from companion.clock import Clock
from companion.sources import Frame, _PacedSource
from sim.render import render_frame
from sim.world import FieldPlacement, load_field, synthetic_camera

#: pose_provider() -> (north_m, east_m, yaw_deg) or None while the pose is unknown.
PoseProvider = Callable[[], tuple[float, float, float] | None]


class SyntheticCameraSource(_PacedSource):
    """Frames of a simulated field at ``fps``, drawn from the reported vehicle pose.

    ``jpeg_quality`` > 0 passes every frame through a real JPEG encode/decode, as a
    compressed camera stream would."""

    def __init__(self, field: str | Path | FieldPlacement | None, pose_provider: PoseProvider,
                 fps: float = 30.0, clock: Clock | None = None, width_px: int = 640,
                 height_px: int = 480, jpeg_quality: int = 90, seed: int = 0) -> None:
        super().__init__(fps, False, clock)
        self.placement = field if isinstance(field, FieldPlacement) else load_field(field)
        self.field = self.placement.build()
        self.camera = synthetic_camera(width_px, height_px)
        self.pose_provider = pose_provider
        self.jpeg_quality = jpeg_quality
        self._rng = np.random.default_rng(seed)

    def read(self, timeout_s: float = 0.0) -> Frame | None:
        pose = self.pose_provider()
        if pose is None:
            self.stats["no_pose"] += 1
            return None
        if not self._due(timeout_s):
            return None
        img = render_frame(self.field, self.camera, self.placement.to_field(*pose), self._rng)
        if self.jpeg_quality > 0:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else img
        # Stamped when the image is complete, as a camera stamps its frame at readout;
        # the pose was sampled when rendering began (the "exposure").
        return self._frame(img, "synthetic", self.clock.now())

