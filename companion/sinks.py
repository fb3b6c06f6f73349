"""Where each processed frame goes besides guidance: the telemetry log, the recorder and
the live preview, handed to the loop at its construction (any of them may be absent).
``frame_record`` is the one log line of a frame, written alike by ``run`` and ``replay``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from paddypilot.companion.run_log import RunLog
from paddypilot.guidance import GuidanceOutput, VehiclePose
from paddypilot.vision import Detection

#: Frames over which the preview's frame rate is measured.
PREVIEW_FPS_FRAMES = 30


def frame_record(frame, det: Detection | None, out: GuidanceOutput, processing_ms: float,  # type: ignore[no-untyped-def]
                 t_done_s: float, **extra: Any) -> dict[str, Any]:
    """One frame's line of the telemetry log (``run`` and ``replay`` write the same)."""
    est, m = out.estimate, out.measurement
    return {
        "type": "frame", "seq": frame.seq, "name": frame.name,
        "t_capture_s": round(frame.t_capture_s, 6), "t_done_s": round(t_done_s, 6),
        "processing_ms": round(processing_ms, 3),
        "rows": [r.as_dict() for r in det.rows] if det else None,
        "guidance_line": det.guidance.as_dict() if det and det.guidance else None,
        "method": det.method if det else None,
        "detect_ms": round(det.total_ms, 3) if det else None,
        "measurement": None if m is None else {
            "heading_err_deg": round(m.heading_err_deg, 4), "xte_m": round(m.xte_m, 5),
            "row_spacing_m": round(m.row_spacing_m, 4), "confidence": round(m.confidence, 4),
            "factors": {k: round(v, 3) for k, v in m.factors.items()}},
        "estimate": {"state": est.state.value, "heading_err_deg": est.heading_err_deg,
                     "xte_m": est.xte_m, "confidence": round(est.confidence, 4),
                     "outlier": est.outlier, "line": est.line,
                     "rows_left_m": None if out.rows_left_m is None
                     else round(out.rows_left_m, 3), "crab_deg": round(out.crab_deg, 3),
                     "halted": out.halted},
        "planned": {"heading_change_deg": round(out.command.heading_change_deg, 3),
                    "yaw_rate_deg_s": round(out.command.yaw_rate_deg_s, 3),
                    "speed_m_s": round(out.command.speed_m_s, 3)},
        **extra,
    }


#: The pose's fields the log keeps for each frame.
POSE_RECORD_KEYS = ("north_m", "east_m", "yaw_deg", "roll_deg", "pitch_deg", "vn_m_s",
                    "ve_m_s")


def pose_record(pose: VehiclePose | None) -> dict[str, float] | None:
    """The pose at a frame's capture, as the log keeps it."""
    if pose is None:
        return None
    return {k: round(getattr(pose, k), 4) for k in POSE_RECORD_KEYS}


def pose_from_record(record: dict[str, float] | None) -> VehiclePose | None:
    """The pose a frame's log record kept (:func:`pose_record`), back."""
    if record is None:
        return None
    return VehiclePose(**{k: float(record[k]) for k in POSE_RECORD_KEYS})


class FrameSinks:
    """The log, the recorder and the preview of a run; ``on_log_failure(error)`` is told
    the first time the log cannot be written."""

    def __init__(self, log: RunLog | None = None, recorder: Any = None,
                 preview: Any = None,
                 on_log_failure: Callable[[str], None] | None = None) -> None:
        self.log = log
        self.recorder = recorder
        self.preview = preview
        self.on_log_failure = on_log_failure
        self._fps_marks: list[float] = []

    def frame(self, t_s: float, frame, det: Detection | None, out: GuidanceOutput,  # type: ignore[no-untyped-def]
              record: dict[str, Any], link_state: str, status: dict[str, Any]) -> None:
        """A processed frame to every sink."""
        if self.recorder is not None and det is not None:
            self.recorder.write(frame.image, det, out, link_state, status.get("lane"))
        if self.preview is not None:
            self._fps_marks.append(t_s)
            del self._fps_marks[:-PREVIEW_FPS_FRAMES]
            span = self._fps_marks[-1] - self._fps_marks[0]
            fps = (len(self._fps_marks) - 1) / span if span > 0 else None
            self.preview.publish(frame.image, det, out, status | {"fps": fps})
        self.write(record)

    def write(self, record: dict[str, Any]) -> None:
        if self.log is None:
            return
        if not self.log.write(record) and self.log.write_errors == 1 and \
                self.on_log_failure is not None:
            self.on_log_failure(str(self.log.last_error))

    def close(self) -> None:
        if self.log is not None:
            self.log.close()
        if self.recorder is not None:
            self.recorder.close()
        if self.preview is not None:
            self.preview.close()
