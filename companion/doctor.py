"""The pre-flight check: everything the boat needs, looked at before it moves.

``paddypilot doctor`` opens the camera and the autopilot's link as ``run`` would, from
the same configuration, and says of each thing it looked at: pass, warn or fail, what
it found, and what to do about it (:class:`Check`). Nothing is commanded: the link
heartbeats as the companion and asks for the telemetry streams and a few parameters,
and sends no setpoint, no mode change, no arming.

The checks:

* the camera: it opens; the frame size and the rate it delivers (measured, against what
  ``[run.capture]`` asked); the exposure (dark or burnt-out frames); vegetation and
  crop rows in view (the detector on a few frames);
* the link: a heartbeat; the autopilot and its vehicle type; mode and armed; the
  position estimate (EKF flags, an origin: LOCAL_POSITION_NED), the GPS fix; the
  stream rates against those asked for; the parameters that bear on guidance (speed
  limits, the guided timeout, the GCS failsafe);
* the configuration against what was found: a camera model for the frames' size, the
  output message kind against the autopilot, the cruise speed against its limit;
* the disk for the logs.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from paddypilot.companion.link import STREAMS_HZ, LinkConfig, MavLink
from paddypilot.companion.setpoints import OUTPUTS_BY_AUTOPILOT, autopilot_name, output_for
from paddypilot.companion.sources import (
    FrameSource,
    LiveCaptureSource,
    open_source,
    source_losses,
)
from paddypilot.guidance.config import GPS_FIX_LABELS, GPS_FIXES, CoverageConfig
from paddypilot.mavlink import STEERED_VEHICLE_TYPES, mav, vehicle_type_name
from paddypilot.vision import CropRowDetector, DetectorConfig
from paddypilot.vision.indices import grey_index, has_colour

Status = Literal["pass", "warn", "fail"]

#: Below this rate (frames/s) the guidance line is too old to steer by at cruise speed.
MIN_CAMERA_FPS = 5.0
#: Mean brightness (0-255, the frames' grey) below which a frame counts as dark, and the
#: share of burnt-out pixels (>= 250) above which it counts as overexposed.
DARK_MEAN = 45.0
BURNT_OUT_SHARE = 0.2
#: Frames the detector is tried on, and the share of crop pixels below which there is
#: nothing green in view.
DETECTOR_FRAMES = 6
MIN_CROP_SHARE = 0.02
#: The parameters asked for, by autopilot: speed limits, the guided timeout, failsafes.
ARDUPILOT_PARAMS = ("WP_SPEED", "CRUISE_SPEED", "FS_GCS_ENABLE", "MAV_GCS_SYSID",
                    "SYSID_MYGCS")
PX4_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT")
#: Rover's guided timeout for heading and rate setpoints: hard-coded (mode_guided.cpp);
#: Rover has no GUID_TIMEOUT parameter.
ARDUPILOT_GUIDED_TIMEOUT_S = 3.0


@dataclass(frozen=True)
class Check:
    """One line of the doctor's table."""

    area: str            # camera, link, config, disk
    name: str
    status: Status
    found: str
    fix: str = ""

    def to_json(self) -> dict[str, str]:
        return asdict(self)


@dataclass
class CameraFindings:
    """What the camera showed: frames' size (width, height), rate (frames/s)."""

    frame_size: tuple[int, int] | None = None
    fps: float | None = None


# -- the camera ---------------------------------------------------------------------------
def check_camera(source_spec: str, open_kwargs: dict, detector: DetectorConfig,
                 sample_s: float, timeout_s: float) -> tuple[list[Check], CameraFindings]:
    """Open the source as ``run`` does (``open_kwargs`` for :func:`open_source`), read
    frames for ``sample_s`` and judge them."""
    found = CameraFindings()
    if source_spec == "synthetic" or source_spec.startswith("synthetic:"):
        return [Check("camera", "opens", "warn", f"{source_spec}: the simulator's camera",
                      "nothing to check on a boat; give the real camera with --source")], found
    try:
        source = open_source(source_spec, **open_kwargs)
    except (OSError, ValueError) as e:
        return [Check("camera", "opens", "fail", str(e),
                      "--source names the camera (0, /dev/video0, /dev/v4l/by-id/...); "
                      "`ls /dev/v4l/by-id/` lists the cameras the system sees")], found
    try:
        frames, times = _sample(source, sample_s, timeout_s)
        checks = _camera_checks(source, source_spec, frames, times, found)
        if frames:
            checks += _scene_checks(frames, detector)
        return checks, found
    finally:
        source.close()


def _sample(source: FrameSource, sample_s: float, timeout_s: float
            ) -> tuple[list[np.ndarray], list[float]]:
    """Frames (and their capture times) for ``sample_s`` after the first, which may take
    up to ``timeout_s``."""
    if isinstance(source, LiveCaptureSource):
        source.wait_first_frame(timeout_s)
    frames: list[np.ndarray] = []
    times: list[float] = []
    end = time.monotonic() + (timeout_s if not isinstance(source, LiveCaptureSource)
                              else sample_s)
    first_s = None
    while time.monotonic() < end and not source.exhausted:
        frame = source.read(timeout_s=0.2)
        if frame is None:
            continue
        frames.append(frame.image)
        times.append(frame.t_capture_s)
        if first_s is None:
            first_s = time.monotonic()
            end = first_s + sample_s
    return frames, times


def _camera_checks(source: FrameSource, spec: str, frames: list[np.ndarray],
                   times: list[float], found: CameraFindings) -> list[Check]:
    lost = source_losses(source.stats)
    if not frames:
        return [Check("camera", "opens", "fail", f"{spec}: no frame"
                      + (f" ({lost})" if lost else ""),
                      "check the cable and that no other program holds the camera "
                      "(`fuser /dev/video0`); the user needs the video group")]
    h, w = frames[0].shape[:2]
    found.frame_size = (w, h)
    checks = [Check("camera", "opens", "warn" if lost else "pass",
                    f"{spec}: {len(frames)} frames" + (f"; lost {lost}" if lost else ""),
                    "run skips and counts such frames; many of them from a camera mean a "
                    "loose cable or a USB port short of power, from files damaged copies"
                    if lost else "")]
    live = isinstance(source, LiveCaptureSource)
    asked = live and source.capture.width_px is not None
    mismatches = source.mismatches if live else []
    size_said = [m for m in mismatches if "x" in m.split(",")[0]]
    checks.append(Check("camera", "frame size", "warn" if size_said else "pass",
                        f"{w}x{h}" + (f"; {size_said[0]}" if size_said else
                                      " as asked" if asked else ""),
                        "set [run.capture] width_px, height_px to a size the camera offers "
                        "(`v4l2-ctl --list-formats-ext`)" if size_said else ""))
    span = times[-1] - times[0] if len(times) > 1 else 0.0
    fps = source.measured_fps if live else (len(times) - 1) / span if span > 0 else None
    found.fps = fps
    if fps is None:
        checks.append(Check("camera", "frame rate", "warn", "too few frames to measure",
                            "run doctor with a longer --sample"))
    else:
        low = fps < MIN_CAMERA_FPS
        delivered = source.delivered if live else None
        said = f"; the driver says {delivered.fps:g}" if delivered and delivered.fps else ""
        checks.append(Check("camera", "frame rate", "fail" if low else "pass",
                            f"{fps:.1f} frames/s measured{said}",
                            f"at least {MIN_CAMERA_FPS:g} frames/s are needed: ask for MJPG "
                            "([run.capture] fourcc) or a smaller size" if low else ""))
    return checks


def _scene_checks(frames: list[np.ndarray], detector: DetectorConfig) -> list[Check]:
    """Exposure, and vegetation and rows in view, on frames spread over the sample."""
    picked = [frames[i] for i in np.linspace(0, len(frames) - 1,
                                             min(DETECTOR_FRAMES, len(frames))).astype(int)]
    grey = [f.mean(axis=2) for f in picked]
    mean = float(np.mean([g.mean() for g in grey]))
    burnt = float(np.mean([(g >= 250).mean() for g in grey]))
    if mean < DARK_MEAN:
        exposure = Check("camera", "exposure", "warn", f"dark: mean brightness {mean:.0f}/255",
                         "[run.capture] exposure = \"auto\", or a longer manual exposure")
    elif burnt > BURNT_OUT_SHARE:
        exposure = Check("camera", "exposure", "warn",
                         f"overexposed: {100 * burnt:.0f} % of pixels burnt out",
                         "[run.capture] exposure = \"auto\", or a shorter manual exposure; "
                         "a polarising filter takes glare off the water")
    else:
        exposure = Check("camera", "exposure", "pass",
                         f"mean brightness {mean:.0f}/255, {100 * burnt:.1f} % burnt out")
    found_rows, crop = 0, []
    det = CropRowDetector(detector)
    for img in picked:
        d = det.detect(img)
        found_rows += d.guidance is not None
        crop.append(float((grey_index(img, detector.index) > d.crop_threshold).mean()))
    share = float(np.median(crop))
    if not any(has_colour(img) for img in picked):
        scene = Check("camera", "rows in view", "fail",
                      "the camera gives no colour (grey frames): a colour index sees no "
                      "plant", "a colour camera, or the colour format of this one "
                      "([run.capture] fourcc, e.g. \"MJPG\" or \"YUYV\")")
    elif share < MIN_CROP_SHARE:
        scene = Check("camera", "rows in view", "warn",
                      f"hardly any vegetation: {100 * share:.1f} % of the frame",
                      "point the camera down the rows, ahead of the bow")
    else:
        ok = found_rows * 2 >= len(picked)
        scene = Check("camera", "rows in view", "pass" if ok else "warn",
                      f"a lane between rows in {found_rows} of {len(picked)} frames; "
                      f"vegetation {100 * share:.0f} % of the frame",
                      "" if ok else "aim the camera along the rows with the lane's two rows "
                      "in view; check [guidance] row_spacing_m and the camera's pitch")
    return [exposure, scene]


# -- the link -----------------------------------------------------------------------------
@dataclass
class LinkFindings:
    """What the autopilot said: ``autopilot`` (MAV_AUTOPILOT), its parameters."""

    autopilot: int | None = None
    params: dict[str, float] | None = None
    #: The GPS fix it reported (``guidance.config.GPS_FIXES``; None: none heard).
    gps_fix: str | None = None


def check_link(config: LinkConfig, timeout_s: float, sample_s: float
               ) -> tuple[list[Check], LinkFindings]:
    """Listen to the autopilot for up to ``timeout_s`` for a heartbeat, then ``sample_s``
    more for its streams and parameters."""
    found = LinkFindings()
    link = MavLink(config)
    try:
        if not link.connected:
            return [Check("link", "opens", "fail",
                          f"{config.connection}: {getattr(link, 'last_error', 'cannot open')}",
                          _link_fix(config.connection))], found
        heard = _listen(link, timeout_s, until_heartbeat=True)
        v = link.vehicle
        if not heard:
            return [Check("link", "heartbeat", "fail",
                          f"no autopilot heartbeat on {config.connection} in {timeout_s:g} s",
                          _link_fix(config.connection))], found
        link.request_streams()
        names = ARDUPILOT_PARAMS if v.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA \
            else PX4_PARAMS
        for name in names:
            link.request_param(name)
        before = dict(link.stats)
        _listen(link, sample_s)
        rates = {k: (link.stats[f"rx_{k}"] - before.get(f"rx_{k}", 0)) / sample_s
                 for k in ("ATTITUDE", "LOCAL_POSITION_NED")}
        found.autopilot, found.params, found.gps_fix = v.autopilot, dict(v.params), v.gps_fix
        return _vehicle_checks(link) + _estimate_checks(link) + \
            _stream_checks(rates) + _param_checks(v.autopilot, v.params), found
    finally:
        link.close()


def _listen(link: MavLink, seconds: float, until_heartbeat: bool = False) -> bool:
    """Poll the link, heartbeating once a second as the companion; True once a heartbeat
    came (when ``until_heartbeat``, returns then)."""
    end = time.monotonic() + seconds
    next_beat = 0.0
    while time.monotonic() < end:
        if time.monotonic() >= next_beat:
            link.send_heartbeat(active=False)
            next_beat = time.monotonic() + 1.0
        link.poll()
        if until_heartbeat and link.vehicle.heartbeats:
            return True
        time.sleep(0.01)
    return link.vehicle.heartbeats > 0


def _link_fix(connection: str) -> str:
    if connection.startswith("/dev/") or connection.startswith("COM"):
        return ("check the wiring (TX to RX), the baud (the autopilot's SERIALn_BAUD: 57 = "
                "57600, 115 = 115200, 921 = 921600), SERIALn_PROTOCOL = 2, and that the user "
                "is in the dialout group")
    return ("check the connection string (udpin:0.0.0.0:14550 listens; tcp:HOST:PORT "
            "connects) and that the autopilot (or its router) sends there")


def _vehicle_checks(link: MavLink) -> list[Check]:
    v = link.vehicle
    name = {mav.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot", mav.MAV_AUTOPILOT_PX4: "PX4"}.get(
        v.autopilot or -1, f"autopilot type {v.autopilot}")
    kind = vehicle_type_name(v.vehicle_type or 0)
    steered = v.vehicle_type in STEERED_VEHICLE_TYPES
    checks = [Check("link", "heartbeat", "pass",
                    f"{name} {kind}, system {v.system_id}, component {v.component_id}"),
              Check("link", "vehicle", "pass" if steered else "fail", kind,
                    "" if steered else "paddypilot steers rovers and boats: is this the "
                    "right autopilot, or FRAME_CLASS wrong?")]
    mode = f"{v.mode}, {'armed' if v.armed else 'disarmed'}"
    if v.armed and v.in_guidance_mode:
        checks.append(Check("link", "mode", "warn", mode + ": the companion commands at once",
                            "start the companion with the vehicle in HOLD or MANUAL; the "
                            "operator engages GUIDED when ready"))
    else:
        checks.append(Check("link", "mode", "pass", mode))
    return checks


def _estimate_checks(link: MavLink) -> list[Check]:
    v = link.vehicle
    checks = []
    if v.ekf_flags is not None:
        trusted = v.position_trusted
        checks.append(Check("link", "position estimate", "pass" if trusted else "fail",
                            f"EKF flags 0x{v.ekf_flags:x}: {_flag_names(v.ekf_flags)}",
                            "" if trusted else "wait for the EKF to use the GPS (an absolute "
                            "position, no constant-position mode): a minute after a 3D fix "
                            "in open sky"))
    has_position = v.position_t_s is not None
    checks.append(Check("link", "local position", "pass" if has_position else "fail",
                        "LOCAL_POSITION_NED streaming" if has_position
                        else "no LOCAL_POSITION_NED: the autopilot has no EKF origin yet",
                        "" if has_position else "wait for a GPS fix (or set the EKF origin "
                        "from the ground station)"))
    if v.gps_fix_type is None:
        checks.append(Check("link", "GPS", "warn", "no GPS_RAW_INT heard",
                            "check the autopilot streams GPS_RAW_INT"))
    else:
        ok = v.gps_fix_type >= mav.GPS_FIX_TYPE_3D_FIX
        checks.append(Check("link", "GPS", "pass" if ok else "warn",
                            f"fix type {v.gps_fix_type}",
                            "" if ok else "wait for a 3D fix in open sky"))
    return checks


def _flag_names(flags: int) -> str:
    """The EKF_STATUS_REPORT flags set, by name (EKF_POS_HORIZ_ABS -> pos_horiz_abs)."""
    entries = mav.enums["EKF_STATUS_FLAGS"]
    names = [e.name.removeprefix("EKF_").lower() for bit, e in sorted(entries.items())
             if bit and flags & bit and not e.name.endswith("ENUM_END")]
    return ", ".join(names) or "none"


def _stream_checks(rates: dict[str, float]) -> list[Check]:
    checks = []
    for name, hz in rates.items():
        asked = STREAMS_HZ[getattr(mav, f"MAVLINK_MSG_ID_{name}")]
        ok = hz >= 0.5 * asked
        checks.append(Check("link", f"{name} rate", "pass" if ok else "warn",
                            f"{hz:.1f} Hz (asked {asked:g})",
                            "" if ok else "the link is too slow or the autopilot ignores "
                            "SET_MESSAGE_INTERVAL: raise the baud, or set SRn_ rates"))
    return checks


def _param_checks(autopilot: int | None, params: dict[str, float]) -> list[Check]:
    if autopilot != mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        loss = params.get("COM_OF_LOSS_T")
        return [Check("link", "offboard timeout", "pass" if loss is not None else "warn",
                      f"COM_OF_LOSS_T {loss:g} s" if loss is not None
                      else "COM_OF_LOSS_T not read", "" if loss is not None
                      else "read it from the ground station")]
    checks = [Check("link", "guided timeout", "pass",
                    f"{ARDUPILOT_GUIDED_TIMEOUT_S:g} s, fixed in Rover (no GUID_TIMEOUT)")]
    gcs = params.get("FS_GCS_ENABLE")
    if gcs is None:
        checks.append(Check("link", "GCS failsafe", "warn", "FS_GCS_ENABLE not read",
                            "read it from the ground station"))
    else:
        checks.append(Check("link", "GCS failsafe", "pass" if gcs else "warn",
                            f"FS_GCS_ENABLE {gcs:g}",
                            "" if gcs else "with FS_GCS_ENABLE 0 only the 3 s guided "
                            "timeout stops the boat if the ground station goes: set 1"))
    return checks


# -- the configuration against what was found ----------------------------------------------
def check_field_pass(coverage: CoverageConfig, link: LinkFindings) -> list[Check]:
    """A pass of several lanes turns only on the GPS fix it asks for
    (``CoverageConfig.min_gps_fix``): said before the boat sets out, not at the first
    lane's end."""
    need = coverage.min_gps_fix
    if coverage.lanes < 2 or link.gps_fix is None or need == "none":
        return []
    have = link.gps_fix
    ok = GPS_FIXES.index(have) >= GPS_FIXES.index(need)
    detail = f"GPS {GPS_FIX_LABELS[have]}, the turns need {GPS_FIX_LABELS[need]}"
    if ok:
        return [Check("config", "field pass", "pass", f"{coverage.lanes} lanes: {detail}")]
    return [Check("config", "field pass", "warn",
                  f"{coverage.lanes} lanes: {detail}; the pass will hold at the end of the "
                  "first lane",
                  "wait for the RTK fix (base station and corrections reaching the "
                  "autopilot), or pass one lane at a time; [coverage] min_gps_fix lowers "
                  "the need, at the risk of entering a neighbour lane")]


def check_config(camera_model: object | None, camera: CameraFindings, link: LinkFindings,
                 output: str, cruise_speed_m_s: float) -> list[Check]:
    """``camera_model`` is the configured CameraModel (None without a [camera])."""
    checks = []
    if camera_model is None:
        checks.append(Check("config", "camera model", "fail", "no [camera] section",
                            "measure height_m and pitch_deg, and run paddypilot calibrate "
                            "(or give hfov_deg)"))
    elif camera.frame_size is not None:
        try:
            camera_model.with_size(*camera.frame_size)  # type: ignore[attr-defined]
            checks.append(Check("config", "camera model", "pass",
                                f"fits {camera.frame_size[0]}x{camera.frame_size[1]} frames"))
        except ValueError as e:
            checks.append(Check("config", "camera model", "fail", str(e),
                                "calibrate at the frames' size, or set [run.capture] to it"))
    if link.autopilot is not None:
        checks.append(_output_check(output, link.autopilot))
        if link.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and link.params is not None:
            checks.append(_speed_check(link.params, cruise_speed_m_s))
    return checks


def _output_check(output: str, autopilot: int) -> Check:
    chosen = output_for(output, autopilot)
    name = autopilot_name(autopilot)
    usable = ", ".join(OUTPUTS_BY_AUTOPILOT.get(autopilot, ()))
    return Check("config", "output", "pass" if chosen else "fail",
                 f"[run] output {output!r} to {name}"
                 + (f": sends {chosen}" if chosen and chosen != output else ""),
                 "" if chosen else f"{name} takes {usable} (or leave output = \"auto\")")


def _speed_check(params: dict[str, float], cruise_speed_m_s: float) -> Check:
    wp, cruise = params.get("WP_SPEED"), params.get("CRUISE_SPEED")
    if wp is None and cruise is None:
        return Check("config", "speed limit", "warn", "WP_SPEED and CRUISE_SPEED not read",
                     "read them from the ground station")
    # ArduPilot clamps the setpoints' speed to WP_SPEED, or CRUISE_SPEED where that is 0.
    limit = wp if wp else cruise
    ok = limit is not None and limit >= cruise_speed_m_s
    return Check("config", "speed limit", "pass" if ok else "warn",
                 f"cruise_speed_m_s {cruise_speed_m_s:g} against the autopilot's "
                 f"{'WP_SPEED' if wp else 'CRUISE_SPEED'} {limit:g}",
                 "" if ok else f"the boat will not go faster than {limit:g} m/s: raise "
                 "WP_SPEED or lower [guidance] cruise_speed_m_s")


# -- the disk -----------------------------------------------------------------------------
def check_disk(log_dir: str | Path, log_max_mb: float) -> list[Check]:
    """The log folder is writable and has room for a few rotated logs (4 x
    ``log_max_mb``; a recording needs more)."""
    folder = Path(log_dir)
    existing = next((p for p in [folder, *folder.resolve().parents] if p.exists()), Path("/"))
    free_mb = shutil.disk_usage(existing).free / (1 << 20)
    need_mb = 4 * log_max_mb
    writable = os.access(existing, os.W_OK)
    if not writable:
        return [Check("disk", "log folder", "fail", f"{folder}: not writable",
                      "set [run] log_dir to a folder the service's user owns")]
    ok = free_mb >= need_mb
    return [Check("disk", "log folder", "pass" if ok else "fail",
                  f"{folder}: {free_mb / 1024:.1f} GB free" if free_mb >= 1024
                  else f"{folder}: {free_mb:.0f} MB free",
                  "" if ok else f"free at least {need_mb:.0f} MB, or lower [run] log_max_mb")]


def format_table(checks: list[Check]) -> str:
    """The checks as a table an operator reads at a glance: status, what, found, fix."""
    width = max((len(f"{c.area}: {c.name}") for c in checks), default=10)
    lines = []
    for c in checks:
        lines.append(f"{c.status.upper():4}  {f'{c.area}: {c.name}':{width}}  {c.found}")
        if c.fix and c.status != "pass":
            lines.append(f"{'':4}  {'':{width}}  -> {c.fix}")
    counts = {s: sum(c.status == s for c in checks) for s in ("pass", "warn", "fail")}
    lines.append(f"{counts['pass']} pass, {counts['warn']} warn, {counts['fail']} fail")
    return "\n".join(lines)
