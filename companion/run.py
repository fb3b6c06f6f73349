"""``paddypilot run``: the companion's main loop, source -> vision -> guidance -> link.

Each turn of the loop reads what the autopilot sent, takes the newest frame (if one is
ready), detects rows, updates guidance, and sends the freshest command when one is due.

Safety rules, in one place (:meth:`Companion.commanding_allowed`):

* guidance messages go out only while the autopilot heartbeats (within 3 s), reports
  itself armed, and is in a guidance mode (ArduPilot GUIDED, PX4 OFFBOARD), and never
  with ``dry_run``; otherwise the loop runs in **advisory** mode: it detects, logs and
  telemeters, and sends no setpoint at all;
* the mode is never changed and the vehicle never armed, unless ``allow_mode_change``
  is set (simulation only);
* when the rows are lost (guidance coasted for ``lost_after_s`` without a usable
  frame, or the camera delivers nothing) or end, a zero-speed command goes out at the
  next command slot and a STATUSTEXT says so; with ``stop_action = "zero-speed"`` (the
  default, and always for PX4) zero speed with the heading held keeps being sent; with
  ``"hold-position"`` (ArduPilot outputs, position known), after ``brake_s`` a position
  target on the spot makes the autopilot station-keep there, which suits a boat that
  turns on the spot: a rudder boat drives loops to reach it (measured on SITL: up to
  9.8 m from the point at 1.5 m/s); the speed also falls as confidence drops;
* when the autopilot's heartbeat is lost, commanding stops at once (the autopilot's own
  3 s GUIDED timeout then stops a rover or makes a boat station-keep), logging goes on
  and the link keeps trying;
* SIGINT / SIGTERM: one last stop command if commanding, log flushed, exit 0.
"""

from __future__ import annotations

import enum
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, TextIO

from paddypilot.companion.clock import Clock, RealClock
from paddypilot.companion.link import OUTPUTS, LinkConfig, MavLink
from paddypilot.companion.sources import FrameSource
from paddypilot.companion.telemetry_log import TelemetryLog
from paddypilot.guidance import (
    CameraModel,
    Guidance,
    GuidanceConfig,
    GuidanceOutput,
    RowState,
    VehiclePose,
)
from paddypilot.mavlink import ROVER_GUIDED
from paddypilot.vision import CropRowDetector, Detection, DetectorConfig

#: A live source that delivers nothing for this long counts as a failed camera.
CAMERA_FAILED_S = 2.0
#: Commands follow fresh frames (at most at the command rate); only a gap of this many
#: command periods without one is filled by re-sending the freshest command, so that a
#: camera running near the command rate is never phase-locked behind a timer.
KEEPALIVE_PERIODS = 1.5
#: The autopilot's position and attitude count as the vehicle's pose at a frame for this
#: long after they arrived (it streams both at 20 Hz on request).
POSE_FRESH_S = 0.5


@dataclass(frozen=True)
class RunConfig:
    """The ``[run]`` section (every key also a ``paddypilot run`` option).

    Attributes
    ----------
    source : str
        Camera index, /dev/videoN, stream URL, video file, image folder/glob, synthetic:F.
    mavlink : str
        pymavlink connection string to the autopilot.
    baud : int
        Serial baud rate (serial connections only).
    output : {"attitude", "turn-rate", "velocity", "px4"}
        Guidance message kind (see companion.link).
    command_rate_hz : float
        Setpoint rate while commanding, in [2, 50].
    telemetry_rate_hz : float
        NAMED_VALUE_FLOAT rate to the ground station.
    heartbeat_timeout_s : float
        Autopilot heartbeat silence after which the link counts as lost.
    system_id : int
        Our MAVLink system id; unset = the vehicle's, learned from its heartbeat.
    dry_run : bool
        Never send a guidance message.
    allow_mode_change : bool
        Set GUIDED and arm (simulation only).
    source_fps : float
        Replay rate of files and folders; unset = the file's own.
    loop_source : bool
        Loop files and folders (soak runs).
    log_dir : str
        Folder of the telemetry logs.
    log_max_mb : float
        Log size at which it rotates.
    tlog : bool
        Also write a MAVLink .tlog of the link.
    record : str
        Keep raw and annotated video beside the log.
    signing_key_hex : str
        MAVLink 2 signing key (64 hex digits); unsigned or wrongly signed input ignored.
    stop_action : {"zero-speed", "hold-position"}
        What to do after braking when the rows are lost: keep sending zero speed with
        the heading held, or a position target on the spot (skid-steered boats only: a
        rudder boat cannot turn on the spot and drives loops to reach it).
    brake_s : float
        Zero-speed commands for this long before holding the position.
    """

    source: str = "0"
    mavlink: str = "udpin:0.0.0.0:14550"
    baud: int = 57600
    output: Literal["attitude", "turn-rate", "velocity", "px4"] = "attitude"
    command_rate_hz: float = 10.0
    telemetry_rate_hz: float = 2.0
    heartbeat_timeout_s: float = 3.0
    system_id: int | None = None
    dry_run: bool = False
    allow_mode_change: bool = False
    source_fps: float | None = None
    loop_source: bool = False
    log_dir: str = "runs"
    log_max_mb: float = 64.0
    tlog: bool = False
    record: str | None = None
    signing_key_hex: str | None = None
    stop_action: Literal["zero-speed", "hold-position"] = "zero-speed"
    brake_s: float = 1.5

    def __post_init__(self) -> None:
        if self.stop_action not in ("hold-position", "zero-speed"):
            raise ValueError(f"stop_action must be hold-position or zero-speed, got "
                             f"{self.stop_action!r}")
        if self.brake_s < 0:
            raise ValueError(f"brake_s must be >= 0, got {self.brake_s}")
        if self.output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, got {self.output!r}")
        if not 2.0 <= self.command_rate_hz <= 50.0:
            raise ValueError("command_rate_hz must be in [2, 50]: ArduPilot stops after 3 s "
                             f"without a setpoint and PX4 needs > 2 Hz; got "
                             f"{self.command_rate_hz}")
        if not 0.2 <= self.telemetry_rate_hz <= 10.0:
            raise ValueError(f"telemetry_rate_hz must be in [0.2, 10], got "
                             f"{self.telemetry_rate_hz}")
        if self.heartbeat_timeout_s <= 0:
            raise ValueError("heartbeat_timeout_s must be > 0")
        if self.system_id is not None and not 1 <= self.system_id <= 255:
            raise ValueError(f"system_id must be in [1, 255], got {self.system_id}")
        if self.signing_key_hex is not None:
            try:
                key = bytes.fromhex(self.signing_key_hex)
            except ValueError:
                raise ValueError("signing_key_hex must be hexadecimal") from None
            if len(key) != 32:
                raise ValueError("signing_key_hex must be 32 bytes (64 hex digits)")


class LinkState(enum.Enum):
    WAITING = "waiting"  # no autopilot heartbeat yet
    ADVISORY = "advisory"  # autopilot there, not (armed and in a guidance mode), or dry run
    COMMANDING = "commanding"
    LINK_LOST = "link_lost"


@dataclass
class Counters:
    frames: int = 0
    rejected_frames: int = 0
    time_reversals: int = 0
    detector_errors: int = 0
    commands: int = 0
    stops: int = 0
    telemetry: int = 0
    status_changes: int = 0
    latency_ms: list[float] = field(default_factory=list)


class Companion:
    """The loop, with every part handed in (so the same code runs on the boat, in the
    simulation and in tests)."""

    def __init__(self, run: RunConfig, source: FrameSource, link: MavLink, camera: CameraModel,
                 detector: DetectorConfig | None = None, guidance: GuidanceConfig | None = None,
                 clock: Clock | None = None, log: TelemetryLog | None = None,
                 status_stream: TextIO | None = None) -> None:
        self.cfg = run
        self.source = source
        self.link = link
        self.clock: Clock = clock or RealClock()
        self.detector = CropRowDetector(detector or DetectorConfig())
        self.guidance = Guidance(camera, guidance or GuidanceConfig())
        self.log = log
        self.status_stream = status_stream
        self.counters = Counters()
        self.link_state = LinkState.WAITING
        self.row_state = RowState.SEARCHING
        self.last_output: GuidanceOutput | None = None
        self.last_detection: Detection | None = None
        self._last_frame_t: float | None = None
        self._camera_failed = False
        t = self.clock.now()
        self._next_heartbeat = t
        self._last_command_t = -float("inf")
        self._next_telemetry = t
        self._next_status = t + 1.0
        self._next_mode_request = t
        self._stop_requested = False
        self._closed = False
        self.frames_with_lane = 0
        self._stop_since: float | None = None
        self._hold_point: tuple[float, float] | None = None
        self.commanding_s = 0.0
        self._last_turn_t = t
        self.recorder = None
        self.preview = None  # companion.preview.Preview, when --preview is given
        self._fps_marks: list[float] = []
        self._lane_restores = 0
        self._halted: str | None = None
        #: When the companion first commanded, and first tracked a lane while making way
        #: along it (the lane it then keeps: ``Guidance.lane_committed``).
        self.commanding_since_s: float | None = None
        self.acquired_at_s: float | None = None

    @property
    def halted(self) -> bool:
        """Guidance holds the vehicle stopped until the operator takes over."""
        return self.last_output is not None and self.last_output.halted is not None

    @property
    def guiding(self) -> bool:
        """Commanding, and steering along the rows (not stopping)."""
        out = self.last_output
        return self.link_state is LinkState.COMMANDING and out is not None and \
            out.estimate.valid and out.command.speed_m_s > 0

    # -- rules ------------------------------------------------------------------------------
    def commanding_allowed(self) -> bool:
        v = self.link.vehicle
        return (not self.cfg.dry_run and self.link.heartbeat_fresh() and v.armed
                and v.in_guidance_mode)

    def _pose(self, at_s: float | None = None) -> VehiclePose | None:
        """The vehicle's pose at ``at_s`` (a frame's capture; None = the newest), if the
        autopilot reported its attitude and position just now."""
        v = self.link.vehicle
        now = self.clock.now()
        if v.position_t_s is None or v.attitude_t_s is None or \
                now - min(v.position_t_s, v.attitude_t_s) > POSE_FRESH_S:
            return None
        return v.latest() if at_s is None else v.pose_at(at_s)

    def _update_link_state(self) -> None:
        v = self.link.vehicle
        if self.guidance.lane is not None and v.last_heartbeat_s is not None and \
                not (v.armed and v.in_guidance_mode):
            # The operator has the vehicle: where it is brought back into guidance is
            # their choice of lane, not the one remembered from before.
            self.guidance.forget_lane()
        if v.last_heartbeat_s is None:
            new = LinkState.WAITING
        elif not self.link.heartbeat_fresh():
            new = LinkState.LINK_LOST
        elif self.commanding_allowed():
            new = LinkState.COMMANDING
        else:
            new = LinkState.ADVISORY
        if new is not self.link_state:
            texts = {LinkState.COMMANDING: ("PADDYPILOT COMMANDING", "notice"),
                     LinkState.ADVISORY: (f"PADDYPILOT ADVISORY ({self._why_advisory()})",
                                          "notice"),
                     LinkState.LINK_LOST: ("PADDYPILOT AUTOPILOT LINK LOST", "warning"),
                     LinkState.WAITING: ("PADDYPILOT WAITING FOR AUTOPILOT", "info")}
            text, sev = texts[new]
            if new is LinkState.COMMANDING and self.commanding_since_s is None:
                self.commanding_since_s = self.clock.now()
            was_unheard = self.link_state in (LinkState.WAITING, LinkState.LINK_LOST)
            # Leaving control sends nothing: outside a guidance mode the autopilot (or
            # the operator) is in charge, and not one setpoint may go out.
            self.link_state = new
            self._announce(text, sev)
            if was_unheard and new in (LinkState.ADVISORY, LinkState.COMMANDING):
                # The ground station may have missed the row state while the link was down.
                self._announce(f"PADDYPILOT ROWS {self.row_state.value.upper()}")

    def _why_advisory(self) -> str:
        v = self.link.vehicle
        if self.cfg.dry_run:
            return "dry run"
        if not v.armed:
            return "disarmed"
        return f"mode {v.mode}"

    def _announce(self, text: str, severity: str = "info") -> None:
        self.counters.status_changes += 1
        if self.link.vehicle.last_heartbeat_s is not None:
            self.link.send_statustext(text, self.link.severity(severity))
        if self.status_stream is not None:
            print(f"\n[{self.clock.now():9.2f}] {text}", file=self.status_stream, flush=True)

    # -- one turn ---------------------------------------------------------------------------
    def step(self, frame_timeout_s: float = 0.0) -> bool:
        """One turn of the loop; False once a finite source is exhausted."""
        self.link.poll()
        now = self.clock.now()
        if self.link_state is LinkState.COMMANDING:
            self.commanding_s += now - self._last_turn_t
        self._last_turn_t = now
        if now >= self._next_heartbeat:
            self.link.send_heartbeat(active=True)
            self.link.request_streams()
            self._next_heartbeat = now + 1.0
        if self.cfg.allow_mode_change:
            self._operate_vehicle(now)
        self._update_link_state()
        frame = self.source.read(frame_timeout_s)
        if frame is not None:
            self._process(frame)  # sends the command itself when one is due
        else:
            if self._last_frame_t is not None and now - self._last_frame_t > \
                    CAMERA_FAILED_S and not self._camera_failed:
                self._camera_failed = True
                self._announce("PADDYPILOT CAMERA FAILED", "error")
        if self.clock.now() - self._last_command_t >= KEEPALIVE_PERIODS / self.cfg.command_rate_hz:
            # Fill a gap between frames (or their absence) with a command from the pose
            # now; guidance declares the rows lost when no frame has shown them for long.
            self._set_output(self.guidance.tick(self.clock.now(), self._pose()), None)
            self._command()
        if now >= self._next_telemetry:
            self._telemetry()
            self._next_telemetry = now + 1.0 / self.cfg.telemetry_rate_hz
        if self.status_stream is not None and now >= self._next_status:
            self._print_status()
            self._next_status = now + 1.0
        return not self.source.exhausted

    def _process(self, frame) -> None:  # type: ignore[no-untyped-def]
        t0 = self.clock.now()
        wall0 = time.perf_counter()
        age_s = max(0.0, t0 - frame.t_capture_s)  # how old the frame was when read
        if self._camera_failed:
            self._camera_failed = False
            self._announce("PADDYPILOT CAMERA OK")
        h, w = frame.image.shape[:2]
        cam = self.guidance.camera
        if abs(w * cam.height_px - h * cam.width_px) > max(w, h):  # not the camera's shape
            self.counters.rejected_frames += 1
            if self.counters.rejected_frames == 1:
                self._announce(f"PADDYPILOT FRAME {w}x{h} IS NOT THE CAMERA'S "
                               f"{cam.width_px}x{cam.height_px}: SKIPPED", "warning")
            return
        if self._last_frame_t is not None and frame.t_capture_s < self._last_frame_t:
            self.counters.time_reversals += 1  # guidance holds its clock (never backwards)
        self._last_frame_t = frame.t_capture_s
        self.counters.frames += 1
        try:
            det = self.detector.detect(frame.image)
        except Exception as e:  # a detector fault on one frame must not stop guidance
            self.counters.detector_errors += 1
            det = None
            err = f"{type(e).__name__}: {e}"
        else:
            err = None
        self.last_detection = det
        pose = self._pose(frame.t_capture_s)
        out = (self.guidance.update_from_rows(frame.t_capture_s, det.lane_rows, det.lane, w, h,
                                              pose)
               if det else self.guidance.step(frame.t_capture_s, None, pose))
        if out.measurement is not None and \
                out.measurement.confidence >= self.guidance.config.min_confidence:
            self.frames_with_lane += 1
        if self.guidance.lane_restores != self._lane_restores:
            self._lane_restores = self.guidance.lane_restores
            self._announce("PADDYPILOT OWN LANE FOUND AGAIN AFTER DRIFT", "notice")
        now_pose = self._pose()
        # The command steers from where the vehicle is now (a lane line tracked in the
        # local frame moves with it), not from where it was when the frame was taken.
        self._set_output(self.guidance.tick(self.clock.now(), now_pose)
                         if out.estimate.line and now_pose is not None else out, det)
        sent = None
        # A fresh result goes out at once if that keeps within the rate (10 % slack so a
        # camera at exactly the command rate triggers every frame).
        if self.clock.now() - self._last_command_t >= 0.9 / self.cfg.command_rate_hz:
            sent = self._command(latency_base=(wall0, age_s))
        if self.recorder is not None and det is not None:
            self.recorder.write(frame.image, det, out, self.link_state.value)
        if self.preview is not None:
            self.preview.publish(frame.image, det, out, self._preview_status())
        self._log_frame(frame, det, out, sent, t0, err, pose)

    def _set_output(self, out: GuidanceOutput, det: Detection | None) -> None:
        self.last_output = out
        new = out.estimate.state
        if new is not self.row_state:
            old, self.row_state = self.row_state, new
            if new is RowState.TRACKING and old in (RowState.SEARCHING, RowState.LOST):
                self._announce("PADDYPILOT ROWS ACQUIRED")
            elif new is RowState.LOST:
                self._announce("PADDYPILOT ROWS LOST: STOPPING", "warning")
        if self.acquired_at_s is None and self.link_state is LinkState.COMMANDING and \
                new is RowState.TRACKING and self.guidance.lane_committed:
            self.acquired_at_s = self.clock.now()  # tracking, under way along a lane
        if out.halted != self._halted:
            self._halted = out.halted
            if out.halted is not None:
                self._announce(f"PADDYPILOT {out.halted.upper()}: STOPPED", "notice"
                               if out.end_of_rows else "warning")

    def _command(self, latency_base: tuple[float, float] | None = None
                 ) -> dict[str, Any] | None:
        """Send the freshest command if allowed; returns what was sent (for the log).

        ``latency_base`` = (wall time the frame was read, its age then): the latency from
        capture to the message leaving the socket is measured in wall time, so that it
        is real even on the simulated clock."""
        self._last_command_t = self.clock.now()
        if not self.commanding_allowed() or self.last_output is None:
            return None
        out = self.last_output
        cmd = out.command
        if out.estimate.valid:
            self._stop_since = None
            ok = self.link.send_guidance(self.cfg.output, heading_change_deg=cmd.heading_change_deg,
                                         yaw_rate_deg_s=cmd.yaw_rate_deg_s,
                                         speed_m_s=cmd.speed_m_s)
            kind = "guidance"
            self.counters.commands += ok
        else:
            ok, kind = self._stop()
            self.counters.stops += ok
        if not ok:
            return None
        sent: dict[str, Any] = {"kind": kind, "output": self.cfg.output,
                                "heading_change_deg": round(cmd.heading_change_deg, 3),
                                "yaw_rate_deg_s": round(cmd.yaw_rate_deg_s, 3),
                                "speed_m_s": round(cmd.speed_m_s, 3)}
        if latency_base is not None:
            lat = ((time.perf_counter() - latency_base[0]) + latency_base[1]) * 1e3
            sent["latency_ms"] = round(lat, 3)
            self.counters.latency_ms.append(lat)
            del self.counters.latency_ms[:-10000]
        return sent

    def _preview_status(self) -> dict[str, Any]:
        now = self.clock.now()
        self._fps_marks.append(now)
        del self._fps_marks[:-30]
        span = self._fps_marks[-1] - self._fps_marks[0]
        fps = (len(self._fps_marks) - 1) / span if span > 0 else None
        return {"frames": self.counters.frames, "fps": fps, "link": self.link_state.value,
                "commands": self.counters.commands, "stops": self.counters.stops}

    def _stop(self) -> tuple[bool, str]:
        """One stop command: brake with zero speed, then hold the position (see the
        module docstring)."""
        now = self.clock.now()
        v = self.link.vehicle
        if self._stop_since is None:
            self._stop_since = now
            self._hold_point = None
        braked = now - self._stop_since >= self.cfg.brake_s
        if self.cfg.stop_action == "hold-position" and self.cfg.output != "px4" and braked:
            if self._hold_point is None and v.north_m is not None and v.east_m is not None:
                # Where the boat came to rest, not where braking began: a point left
                # behind would make the autopilot turn round to reach it.
                self._hold_point = (v.north_m, v.east_m)
            if self._hold_point is not None:
                return self.link.send_hold_position(*self._hold_point), "hold"
        return self.link.send_stop(self.cfg.output), "stop"

    def _telemetry(self) -> None:
        if self.link.vehicle.last_heartbeat_s is None or self.last_output is None:
            return
        est = self.last_output.estimate
        values = {"conf": est.confidence,
                  "rows": float(len(self.last_detection.rows)) if self.last_detection else 0.0,
                  "state": float(list(RowState).index(est.state))}
        if est.xte_m is not None and est.heading_err_deg is not None:
            values |= {"xte": est.xte_m, "hdg_err": est.heading_err_deg}
        self.link.send_named_floats(values)
        self.counters.telemetry += 1

    def _operate_vehicle(self, now: float) -> None:
        """Simulation only: engage GUIDED and arm, as the operator would."""
        v = self.link.vehicle
        if v.last_heartbeat_s is None or now < self._next_mode_request:
            return
        if not v.in_guidance_mode:
            self.link.set_mode(ROVER_GUIDED)
            self._next_mode_request = now + 1.0
        elif not v.armed:
            self.link.arm(True)
            self._next_mode_request = now + 1.0

    # -- log and status -----------------------------------------------------------------------
    def log_field(self, placement: dict[str, Any]) -> None:
        """Record where a simulated field was laid (``paddypilot report`` draws it)."""
        if self.log is not None:
            self.log.write({"type": "field", "t_s": self.clock.now(), "field": placement})

    def _log_frame(self, frame, det: Detection | None, out: GuidanceOutput,  # type: ignore[no-untyped-def]
                   sent: dict[str, Any] | None, t0: float, err: str | None,
                   pose: VehiclePose | None) -> None:
        if self.log is None:
            return
        v = self.link.vehicle
        rec = frame_record(frame, det, out, (self.clock.now() - t0) * 1e3, self.clock.now(),
                           command=sent, link=self.link_state.value, mode=v.mode,
                           armed=v.armed, pose=None if pose is None else {
                               k: round(getattr(pose, k), 4) for k in (
                                   "north_m", "east_m", "yaw_deg", "roll_deg", "pitch_deg",
                                   "vn_m_s", "ve_m_s")})
        if err:
            rec["error"] = err
        if not self.log.write(rec) and self.log.write_errors == 1:
            self._announce(f"PADDYPILOT LOG WRITE FAILED ({self.log.last_error})", "error")

    def _print_status(self) -> None:
        c = self.counters
        lat = sorted(c.latency_ms[-100:])
        est = self.last_output.estimate if self.last_output else None
        xte = f"{est.xte_m * 100:+5.1f}cm" if est and est.xte_m is not None else "   --  "
        hdg = f"{est.heading_err_deg:+5.1f}deg" if est and est.heading_err_deg is not None \
            else "   --  "
        line = (f"\r{self.link_state.value:<10} rows {self.row_state.value:<9} xte {xte} "
                f"hdg {hdg} frames {c.frames} cmds {c.commands} stops {c.stops} "
                f"lat {lat[len(lat) // 2]:.1f}ms" if lat else
                f"\r{self.link_state.value:<10} rows {self.row_state.value:<9} xte {xte} "
                f"hdg {hdg} frames {c.frames} cmds {c.commands} stops {c.stops}")
        print(line, end="", file=self.status_stream, flush=True)

    # -- lifetime -------------------------------------------------------------------------------
    def request_stop(self, *_: object) -> None:
        self._stop_requested = True

    def run(self, max_seconds: float | None = None) -> int:
        """Loop until the source ends, a signal arrives or ``max_seconds`` pass."""
        end = None if max_seconds is None else self.clock.now() + max_seconds
        while not self._stop_requested and (end is None or self.clock.now() < end):
            if not self.step(frame_timeout_s=0.005):
                break
        return self.shutdown()

    def shutdown(self) -> int:
        """Stop the vehicle if commanding, close the log, source and link (idempotent)."""
        if self._closed:
            return 0
        self._closed = True
        if self.commanding_allowed():
            self.link.send_stop(self.cfg.output)
        if self.log is not None:
            self.log.write({"type": "end", "t_s": self.clock.now(),
                            "counters": {k: v for k, v in asdict(self.counters).items()
                                         if k != "latency_ms"},
                            "source_stats": dict(self.source.stats),
                            "link_stats": dict(self.link.stats),
                            "guidance_stats": {"lane_shifts": self.guidance.lane_shifts,
                                               "lane_restores": self.guidance.lane_restores}})
            self.log.close()
        if self.recorder is not None:
            self.recorder.close()
        if self.preview is not None:
            self.preview.close()
        self.source.close()
        self.link.close()
        if self.status_stream is not None:
            print(file=self.status_stream)
        return 0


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
                     else round(out.rows_left_m, 3), "crab_deg": round(out.crab_deg, 3)},
        "planned": {"heading_change_deg": round(out.command.heading_change_deg, 3),
                    "yaw_rate_deg_s": round(out.command.yaw_rate_deg_s, 3),
                    "speed_m_s": round(out.command.speed_m_s, 3)},
        **extra,
    }


def install_signal_handlers(companion: Companion) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, companion.request_stop)


def new_log_path(log_dir: str | Path, clock_wall: float | None = None) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(clock_wall))
    return Path(log_dir) / f"run-{stamp}.jsonl"


def link_config(run: RunConfig, log_path: Path | None) -> LinkConfig:
    return LinkConfig(connection=run.mavlink, baud=run.baud, system_id=run.system_id,
                      heartbeat_timeout_s=run.heartbeat_timeout_s,
                      tlog_path=str(log_path.with_suffix(".tlog")) if run.tlog and log_path
                      else None, signing_key_hex=run.signing_key_hex)


def header(run: RunConfig, camera: CameraModel, detector: DetectorConfig,
           guidance: GuidanceConfig) -> dict[str, Any]:
    return {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "argv": sys.argv,
            "run": asdict(run), "camera": camera.to_dict(), "detector": asdict(detector),
            "guidance": asdict(guidance)}
