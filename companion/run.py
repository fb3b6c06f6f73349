"""``paddypilot run``: the companion's main loop, source -> vision -> guidance -> link.

Each turn of the loop reads what the autopilot sent, takes the newest frame (if one is
ready), takes it through detection and guidance (``companion.frame_path``), and sends the
freshest command when one is due. Each rule has one home:

* when a setpoint may go out at all (armed, in a guidance mode, heartbeat fresh, not a
  dry run): ``companion.gate``; the companion never changes the mode or arms;
* what goes out and when (rate, keepalive, zero speed or a position target when the rows
  are lost or end): ``companion.commander``;
* what the ground station and the console are told: ``companion.announce``;
* where each frame is kept (log, recorder, preview): ``companion.sinks``.

When the autopilot's heartbeat is lost, commanding stops at once (the autopilot's own
3 s GUIDED timeout then stops a rover or makes a boat station-keep), logging goes on and
the link keeps trying. SIGINT / SIGTERM: one last stop command if commanding, log
flushed, exit 0.
"""

from __future__ import annotations

import signal
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, TextIO

from paddypilot.companion.announce import Announcer
from paddypilot.companion.capture import CaptureConfig
from paddypilot.companion.clock import Clock, RealClock
from paddypilot.companion.commander import Commander
from paddypilot.companion.frame_path import process_frame
from paddypilot.companion.gate import CommandGate, LinkState
from paddypilot.companion.link import LinkConfig, MavLink
from paddypilot.companion.run_log import RunLog
from paddypilot.companion.setpoints import OUTPUTS
from paddypilot.companion.sinks import FrameSinks, frame_record, pose_record
from paddypilot.companion.sources import FrameSource
from paddypilot.companion.vehicle import POSE_FRESH_S
from paddypilot.guidance import (
    CameraModel,
    CoverageConfig,
    FieldPass,
    Guidance,
    GuidanceConfig,
    GuidanceOutput,
    RowState,
    VehiclePose,
)
from paddypilot.guidance.config import GPS_FIX_LABELS
from paddypilot.guidance.types import PATH_PHASES, Phase
from paddypilot.vision import CropRowDetector, Detection, DetectorConfig

#: A live source that delivers nothing for this long counts as a failed camera.
CAMERA_FAILED_S = 2.0


@dataclass(frozen=True)
class RunConfig:
    """The ``[run]`` section (every key also a ``paddypilot run`` option).

    Attributes
    ----------
    source : str
        Camera index, video device (/dev/video0 or a link to it: /dev/rowcam,
        /dev/v4l/by-id/...), stream URL, video file, image folder/glob, synthetic:F.
    link : LinkConfig
        The autopilot's link: the ``[run.link]`` table.
    capture : CaptureConfig
        What a live camera is asked for (size, rate, format, exposure): ``[run.capture]``.
    output : {"auto", "attitude", "turn-rate", "velocity", "px4"}
        Guidance message kind (companion.setpoints); auto: px4 for PX4, attitude for
        ArduPilot. One the autopilot cannot steer by keeps the companion advisory.
    command_rate_hz : float
        Setpoint rate while commanding, in [2, 50].
    telemetry_rate_hz : float
        NAMED_VALUE_FLOAT rate to the ground station.
    dry_run : bool
        Never send a guidance message.
    source_fps : float
        Replay rate of files and folders; unset = the file's own.
    loop_source : bool
        Loop files and folders (soak runs).
    log_dir : str
        Folder of the telemetry logs.
    log_max_mb : float
        Log size at which it rotates.
    tlog : bool
        Also write a MAVLink .tlog of the link beside the log.
    record : bool
        Keep raw and annotated video beside the log (``--record``).
    stop_action : {"zero-speed", "hold-position"}
        What to do after braking when the rows are lost: keep sending zero speed with
        the heading held, or a position target on the spot (skid-steered boats only: a
        rudder boat cannot turn on the spot and drives loops to reach it).
    brake_s : float
        Zero-speed commands for this long before holding the position.
    preview : str
        HOST:PORT of a read-only live page for setting up the camera (annotated MJPEG
        and figures), e.g. "127.0.0.1:8080"; unset = none.
    """

    source: str = "0"
    link: LinkConfig = field(default_factory=LinkConfig)
    capture: CaptureConfig = field(default_factory=CaptureConfig)
    output: Literal["auto", "attitude", "turn-rate", "velocity", "px4"] = "auto"
    command_rate_hz: float = 10.0
    telemetry_rate_hz: float = 2.0
    dry_run: bool = False
    source_fps: float | None = None
    loop_source: bool = False
    log_dir: str = "runs"
    log_max_mb: float = 64.0
    tlog: bool = False
    record: bool = False
    stop_action: Literal["zero-speed", "hold-position"] = "zero-speed"
    brake_s: float = 1.5
    preview: str | None = None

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


@dataclass(frozen=True)
class Counters:
    """The run's tallies."""

    frames: int
    rejected_frames: int
    time_reversals: int
    detector_errors: int
    commands: int
    stops: int
    #: Zero-motion setpoints streamed to a PX4 vehicle armed and not yet in OFFBOARD.
    zero_motion: int
    telemetry: int
    status_changes: int
    latency_ms: list[float]


class Companion:
    """The loop, with every part handed in (so the same code runs on the boat, in the
    simulation and in tests): the frame source, the autopilot link, the camera, the
    detector and guidance settings, the clock, and the frame sinks (log, recorder,
    preview)."""

    def __init__(self, run: RunConfig, source: FrameSource, link: MavLink, camera: CameraModel,
                 detector: DetectorConfig | None = None, guidance: GuidanceConfig | None = None,
                 clock: Clock | None = None, log: RunLog | None = None,
                 status_stream: TextIO | None = None, recorder: Any = None,
                 preview: Any = None, coverage: CoverageConfig | None = None) -> None:
        self.cfg = run
        self.source = source
        self.link = link
        self.clock: Clock = clock or RealClock()
        self.detector = CropRowDetector(detector or DetectorConfig())
        self.guidance = Guidance(camera, guidance or GuidanceConfig())
        self.field_pass = FieldPass(coverage or CoverageConfig(), self.guidance)
        self._phase = (self.field_pass.phase, self.field_pass.lane)
        self.gate = CommandGate(link, run.dry_run, run.output)
        self.commander = Commander(link, self.clock, run.output, run.command_rate_hz,
                                   run.stop_action, run.brake_s)
        self.announcer = Announcer(link, self.clock, run.telemetry_rate_hz, status_stream)
        self.sinks = FrameSinks(log, recorder, preview, on_log_failure=lambda e:
                                self.announcer.announce(f"PADDYPILOT LOG WRITE FAILED ({e})",
                                                        "error"))
        self.announcer.on_announce = lambda t, text, severity: self.sinks.write(
            {"type": "status", "t_s": t, "text": text, "severity": severity})
        self.row_state = RowState.SEARCHING
        self.last_output: GuidanceOutput | None = None
        self.last_detection: Detection | None = None
        self.frames = self.rejected_frames = self.time_reversals = self.detector_errors = 0
        self.frames_with_lane = 0
        self.commanding_s = 0.0
        #: When the companion first commanded, and first tracked a lane while making way
        #: along it (the lane it then keeps: ``Guidance.lane_committed``).
        self.commanding_since_s: float | None = None
        self.acquired_at_s: float | None = None
        self._last_frame_t: float | None = None
        self._camera_failed = False
        self._lane_restores = 0
        self._halted: str | None = None
        self._position_jumps = 0
        self._position_trusted = True
        t = self.clock.now()
        self._next_heartbeat = t
        self._last_turn_t = t
        self._stop_requested = False
        self._closed = False

    # -- what the loop knows ------------------------------------------------------------------
    @property
    def link_state(self) -> LinkState:
        return self.gate.state

    @property
    def counters(self) -> Counters:
        c = self.commander.counts
        return Counters(self.frames, self.rejected_frames, self.time_reversals,
                        self.detector_errors, c.commands, c.stops, c.zero_motion,
                        self.announcer.sent,
                        self.announcer.announced, c.latency_ms)

    @property
    def halted(self) -> bool:
        """Guidance holds the vehicle stopped until the operator takes over."""
        return self.last_output is not None and self.last_output.halted is not None

    @property
    def guiding(self) -> bool:
        """Commanding, and steering along the rows (not stopping)."""
        out = self.last_output
        return self.gate.state is LinkState.COMMANDING and out is not None and \
            out.steers and out.command.speed_m_s > 0

    def _pose(self, at_s: float | None = None) -> VehiclePose | None:
        """The vehicle's pose at ``at_s`` (a frame's capture; None = the newest), if the
        autopilot reported its attitude and position just now and says its position can
        be believed (else guidance steers by vision alone)."""
        v = self.link.vehicle
        now = self.clock.now()
        if v.position_trusted != self._position_trusted:
            self._position_trusted = v.position_trusted
            self.announcer.announce("PADDYPILOT POSITION OK: TRACKING THE LANE LINE"
                                    if v.position_trusted else
                                    "PADDYPILOT POSITION UNTRUSTED: VISION ONLY", "warning")
        if v.position_t_s is None or v.attitude_t_s is None or not v.position_trusted or \
                now - min(v.position_t_s, v.attitude_t_s) > POSE_FRESH_S:
            return None
        return v.latest() if at_s is None else v.pose_at(at_s)

    # -- one turn ---------------------------------------------------------------------------
    def step(self, frame_timeout_s: float = 0.0) -> bool:
        """One turn of the loop; False once a finite source is exhausted."""
        self.link.poll()
        now = self.clock.now()
        if self.gate.state is LinkState.COMMANDING:
            self.commanding_s += now - self._last_turn_t
        self._last_turn_t = now
        if now >= self._next_heartbeat:
            self.link.send_heartbeat(active=True)
            self._next_heartbeat = now + 1.0
        self.link.request_streams()  # at once for an autopilot new or rebooted (else no-op)
        self._update_gate()
        frame = self.source.read(frame_timeout_s)
        if frame is not None:
            self._process(frame)  # sends the command itself when one is due
        elif self._last_frame_t is not None and now - self._last_frame_t > \
                CAMERA_FAILED_S and not self._camera_failed:
            self._camera_failed = True
            self.announcer.announce("PADDYPILOT CAMERA FAILED", "error")
        if self.commander.due(fresh=False):
            # Fill a gap between frames (or their absence) with a command from the pose
            # now; guidance declares the rows lost when no frame has shown them for long.
            pose = self._pose()
            self._set_output(self.guidance.tick(self.clock.now(), pose), pose)
            self._send()
        self.announcer.tick(self.last_output,
                            len(self.last_detection.rows) if self.last_detection else 0,
                            {"lane": float(self.field_pass.lane),
                             "phase": float(self.field_pass.phase.code)})
        self.announcer.status_line(self._status_line())
        return not self.source.exhausted

    def _update_gate(self) -> None:
        if self.gate.operator_has_vehicle() and self.commanding_since_s is not None:
            # The operator has the vehicle: where it is brought back into guidance is
            # their choice of lane, not the one remembered from before, and a field
            # pass is over (it is resumed from a lane of their choice).
            if self.guidance.lane is not None:
                self.guidance.forget_lane()
            self.field_pass.operator_took_over(self.clock.now())
            self._announce_phase()
        old = self.gate.update()
        if old is None:
            return
        # Leaving control sends nothing: outside a guidance mode the autopilot (or the
        # operator) is in charge, and not one setpoint may go out.
        new = self.gate.state
        if new is LinkState.COMMANDING and self.commanding_since_s is None:
            self.commanding_since_s = self.clock.now()
        self.announcer.announce(*self.gate.announcement())
        fix = self.link.vehicle.gps_fix
        if new is LinkState.COMMANDING and self.field_pass.fix_short_of_turns(fix):
            # Said as the pass sets out, not only where it holds at the first lane's end.
            need = GPS_FIX_LABELS[self.field_pass.config.min_gps_fix]
            self.announcer.announce(f"PADDYPILOT GPS {GPS_FIX_LABELS[fix or 'none']}: TURNS "
                                    f"NEED {need}".upper()[:50], "warning")
        if old in (LinkState.WAITING, LinkState.LINK_LOST) and \
                new in (LinkState.ADVISORY, LinkState.COMMANDING):
            # The ground station may have missed the row state while the link was down.
            self.announcer.announce(f"PADDYPILOT ROWS {self.row_state.value.upper()}")

    def _process(self, frame) -> None:  # type: ignore[no-untyped-def]
        t0 = self.clock.now()
        wall0 = time.perf_counter()
        age_s = max(0.0, t0 - frame.t_capture_s)  # how old the frame was when read
        if self._camera_failed:
            self._camera_failed = False
            self.announcer.announce("PADDYPILOT CAMERA OK")
        h, w = frame.image.shape[:2]
        try:
            self.guidance.camera_for(w, h)  # another aspect than the calibration's
        except ValueError as e:
            self.rejected_frames += 1
            if self.rejected_frames == 1:
                cam = self.guidance.camera
                self.announcer.announce(f"PADDYPILOT FRAME {w}x{h} IS NOT THE CAMERA'S "
                                        f"{cam.width_px}x{cam.height_px}: SKIPPED", "warning")
                if self.announcer.console is not None:
                    print(f"run: {e}", file=self.announcer.console)
            return
        if self._last_frame_t is not None and frame.t_capture_s < self._last_frame_t:
            self.time_reversals += 1  # guidance holds its clock (never backwards)
        self._last_frame_t = frame.t_capture_s
        self.frames += 1
        pose = self._pose(frame.t_capture_s)
        result = process_frame(self.detector, self.guidance, frame.image, frame.t_capture_s,
                               pose, self.last_detection)
        det, out = result.detection, result.output
        self.field_pass.saw_frame(out)
        self.detector_errors += result.error is not None
        self.last_detection = det
        if out.measurement is not None and \
                out.measurement.confidence >= self.guidance.config.min_confidence:
            self.frames_with_lane += 1
        if self.guidance.lane_restores != self._lane_restores:
            self._lane_restores = self.guidance.lane_restores
            if not self.halted:  # (a stopped boat drifting is not guided back)
                self.announcer.announce("PADDYPILOT OWN LANE FOUND AGAIN AFTER DRIFT",
                                        "notice")
        now_pose = self._pose()
        # The command steers from where the vehicle is now (a lane line tracked in the
        # local frame moves with it), not from where it was when the frame was taken.
        self._set_output(self.guidance.tick(self.clock.now(), now_pose)
                         if out.estimate.line and now_pose is not None else out, now_pose)
        sent = None
        if self.commander.due(fresh=True):
            sent = self._send(latency_base=(wall0, age_s))
        v = self.link.vehicle
        c = self.commander.counts
        # (the measurement is the frame's; the estimate and command the ones sent on)
        record = frame_record(frame, det, replace(self.last_output, measurement=out.measurement),
                              (self.clock.now() - t0) * 1e3, self.clock.now(),
                              command=sent, link=self.gate.state.value, mode=v.mode,
                              armed=v.armed, pose=pose_record(pose),
                              lane=self.field_pass.lane, phase=self.field_pass.phase.value)
        if result.error:
            record["error"] = result.error
        self.sinks.frame(self.clock.now(), frame, det, out, record, self.gate.state.value,
                         {"frames": self.frames, "link": self.gate.state.value,
                          "commands": c.commands, "stops": c.stops} | self._pass_status())

    def _send(self, latency_base: tuple[float, float] | None = None) -> dict[str, Any] | None:
        """The latest output to the commander, the gate asked afresh: what the autopilot
        said while the frame was being processed (it left GUIDED, say) is read first."""
        self.link.poll()
        self._update_gate()
        assert self.last_output is not None
        return self.commander.send(self.last_output, self.gate.allowed(), latency_base,
                                   zero_motion=self.gate.primes_offboard())

    def _set_output(self, out: GuidanceOutput, pose: VehiclePose | None) -> None:
        """Guidance's output, through the field pass (which steers through the headland
        and turns), becomes the one the commander sends."""
        out = self.field_pass.steer(self.clock.now(), pose, out, self.link.vehicle.gps_fix)
        self.last_output = out
        self._announce_phase()
        new = out.estimate.state
        # In a turn the rows are out of sight, or askew, by design: the phase is what
        # the ground station is told, not the rows' state.
        if new is not self.row_state and out.phase not in PATH_PHASES:
            old = self.row_state
            if new is RowState.TRACKING and old in (RowState.SEARCHING, RowState.LOST):
                self.announcer.announce("PADDYPILOT ROWS ACQUIRED")
            elif new is RowState.LOST and out.halted is None:  # (a halt says why itself)
                self.announcer.announce("PADDYPILOT ROWS LOST: STOPPING", "warning")
        self.row_state = new
        if self.acquired_at_s is None and self.gate.state is LinkState.COMMANDING and \
                new is RowState.TRACKING and self.guidance.lane_committed:
            self.acquired_at_s = self.clock.now()  # tracking, under way along a lane
        if self.guidance.position_jumps != self._position_jumps:
            self._position_jumps = self.guidance.position_jumps
            self.announcer.announce("PADDYPILOT POSITION JUMPED: LANE KEPT", "warning")
        if out.halted != self._halted:
            self._halted = out.halted
            if out.halted is not None:
                self.announcer.announce(f"PADDYPILOT {out.halted.upper()}: STOPPED",
                                        "notice" if out.end_of_rows else "warning")

    def _pass_status(self) -> dict[str, str]:
        """A field pass's lane ("2/4") and phase for the preview and the recording."""
        fp = self.field_pass
        if fp.config.lanes < 2:
            return {}
        return {"lane": fp.lane_label, "phase": fp.phase.value}

    def _announce_phase(self) -> None:
        """Tell the ground station where a field pass is: lane and phase on change."""
        fp = self.field_pass
        now = (fp.phase, fp.lane)
        if now == self._phase or fp.config.lanes < 2:
            self._phase = now
            return
        self._phase = now
        if fp.phase is Phase.DONE:
            self.announcer.announce(f"PADDYPILOT FIELD DONE: {fp.lanes_completed} LANES",
                                    "notice")
        elif fp.phase in (Phase.HELD, Phase.ENDED):
            self.announcer.announce(f"PADDYPILOT PASS {fp.phase.value.upper()} IN LANE "
                                    f"{fp.lane_label}: {(fp.reason or '').upper()}"[:50],
                                    "warning")
        else:
            self.announcer.announce(f"PADDYPILOT LANE {fp.lane_label}: "
                                    f"{fp.phase.value.upper()}")

    def _status_line(self) -> str:
        c = self.commander.counts
        lat = sorted(c.latency_ms[-100:])
        est = self.last_output.estimate if self.last_output else None
        xte = f"{est.xte_m * 100:+5.1f}cm" if est and est.xte_m is not None else "   --  "
        hdg = f"{est.heading_err_deg:+5.1f}deg" if est and est.heading_err_deg is not None \
            else "   --  "
        fp = self.field_pass
        lane = f"lane {fp.lane_label} {fp.phase.value} " \
            if fp.config.lanes > 1 else ""
        line = (f"{self.gate.state.value:<10} {lane}rows {self.row_state.value:<9} xte {xte} "
                f"hdg {hdg} frames {self.frames} cmds {c.commands} stops {c.stops}")
        return line + (f" lat {lat[len(lat) // 2]:.1f}ms" if lat else "")

    # -- log ---------------------------------------------------------------------------------
    def log_field(self, placement: dict[str, Any]) -> None:
        """Record where a simulated field was laid (``paddypilot report`` draws it)."""
        self.sinks.write({"type": "field", "t_s": self.clock.now(), "field": placement})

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
        """Stop the vehicle if commanding, close the sinks, source and link (idempotent)."""
        if self._closed:
            return 0
        self._closed = True
        if self.gate.allowed():
            self.commander.final_stop()
        self.sinks.write({"type": "end", "t_s": self.clock.now(),
                          "counters": {k: v for k, v in asdict(self.counters).items()
                                       if k != "latency_ms"},
                          "source_stats": dict(self.source.stats),
                          "link_stats": dict(self.link.stats),
                          "guidance_stats": {"lane_shifts": self.guidance.lane_shifts,
                                             "lane_restores": self.guidance.lane_restores}})
        self.sinks.close()
        self.source.close()
        self.link.close()
        if self.announcer.console is not None:
            print(file=self.announcer.console)
        return 0


def install_signal_handlers(companion: Companion) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, companion.request_stop)


def new_log_path(log_dir: str | Path, clock_wall: float | None = None) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(clock_wall))
    return Path(log_dir) / f"run-{stamp}.jsonl"


def link_config(run: RunConfig, log_path: Path | None) -> LinkConfig:
    """The run's link, with its .tlog beside the log when ``run.tlog`` asks for one."""
    if run.tlog and log_path is not None and run.link.tlog_path is None:
        return replace(run.link, tlog_path=str(log_path.with_suffix(".tlog")))
    return run.link


def header(run: RunConfig, camera: CameraModel, detector: DetectorConfig,
           guidance: GuidanceConfig, coverage: CoverageConfig | None = None
           ) -> dict[str, Any]:
    return {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "argv": sys.argv,
            "run": asdict(run), "camera": camera.to_dict(), "detector": asdict(detector),
            "guidance": asdict(guidance), "coverage": asdict(coverage or CoverageConfig())}
