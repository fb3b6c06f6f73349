"""Configuration of the camera, of guidance and of a field pass: the ``[camera]``,
``[guidance]`` and ``[coverage]`` sections.

On a real vehicle ``height_m`` and ``pitch_deg`` of the camera are required: a wrong tilt
or height biases every cross-track figure (a peer project shipped placeholder values and
steered off-line), so there is no default to fall back on silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from paddypilot.guidance.camera import CameraModel, pitch_from_vertical
from paddypilot.guidance.turns import turn_depth_m


@dataclass(frozen=True)
class CameraConfig:
    """The ``[camera]`` section: intrinsics from a calibration (or a field of view) and the
    mounting measured on the vehicle.

    Attributes
    ----------
    height_m : float
        Optical centre above the water surface.
    pitch_deg : float
        Tilt of the optical axis; see ``pitch_reference``.
    pitch_reference : {"below_horizontal", "from_vertical"}
        How ``pitch_deg`` is measured: depression below the horizon (the paper's 60 deg)
        or angle from straight down.
    width_px, height_px : int
        Image size the calibrated intrinsics belong to; frames of another size at the
        same aspect are scaled to it, another aspect is refused (see
        ``CameraModel.with_size``). With ``hfov_deg`` alone any frame size works:
        square pixels and a centred principal point at the frames' own size.
    hfov_deg : float or None
        Horizontal field of view (deg), from the lens's data sheet, when there are no
        calibrated intrinsics.
    fx_px, fy_px, cx_px, cy_px : float or None
        Calibrated intrinsics (``paddypilot calibrate`` writes them). When absent,
        ``hfov_deg`` gives square pixels and a centred principal point.
    dist_coeffs : tuple of float
        OpenCV distortion (k1, k2, p1, p2, k3).
    roll_deg, yaw_deg : float
        Mounting roll (right side down) and yaw (right of the bow).
    forward_offset_m, lateral_offset_m : float
        Camera position relative to the vehicle's control point (forward, right).
    """

    height_m: float
    pitch_deg: float
    pitch_reference: Literal["below_horizontal", "from_vertical"] = "below_horizontal"
    width_px: int = 640
    height_px: int = 480
    hfov_deg: float | None = None
    fx_px: float | None = None
    fy_px: float | None = None
    cx_px: float | None = None
    cy_px: float | None = None
    dist_coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    roll_deg: float = 0.0
    yaw_deg: float = 0.0
    forward_offset_m: float = 0.0
    lateral_offset_m: float = 0.0

    def __post_init__(self) -> None:
        if self.fx_px is None and self.hfov_deg is None:
            raise ValueError("give the intrinsics fx_px, fy_px, cx_px, cy_px (from "
                             "'paddypilot calibrate') or at least hfov_deg")
        self.model()  # validates every value through CameraModel

    def model(self) -> CameraModel:
        pitch = (pitch_from_vertical(self.pitch_deg)
                 if self.pitch_reference == "from_vertical" else self.pitch_deg)
        pose = dict(height_m=self.height_m, pitch_deg=pitch, roll_deg=self.roll_deg,
                    yaw_deg=self.yaw_deg, forward_offset_m=self.forward_offset_m,
                    lateral_offset_m=self.lateral_offset_m)
        if self.fx_px is not None:
            fy = self.fy_px if self.fy_px is not None else self.fx_px
            cx = self.cx_px if self.cx_px is not None else (self.width_px - 1) / 2
            cy = self.cy_px if self.cy_px is not None else (self.height_px - 1) / 2
            return CameraModel(self.width_px, self.height_px, self.fx_px, fy, cx, cy,
                               dist_coeffs=self.dist_coeffs, **pose)
        assert self.hfov_deg is not None
        cam = CameraModel.from_hfov(self.width_px, self.height_px, self.hfov_deg, **pose)
        if any(self.dist_coeffs):
            from dataclasses import replace

            cam = replace(cam, dist_coeffs=self.dist_coeffs)
        return cam


@dataclass(frozen=True)
class GuidanceConfig:
    """The ``[guidance]`` section: field, estimation and the control law.

    Attributes
    ----------
    row_spacing_m : float
        Configured distance between crop rows; measured spacing is checked against it.
    row_spacing_tolerance : float
        Relative disagreement of measured and configured spacing at which the spacing
        factor of the confidence has fallen to exp(-1). The default suits lanes whose
        measured widths spread 10 %; ``calibrate --from-footage`` writes twice the
        spread it measures when that is more (a low forward camera whose hull's
        attitude is not known: a rover recording's 13 %).
    feature_height_m : float
        Height above the water of what the detector sees of a row; image lines are
        projected onto that plane (0 = the water).
    hull_attitude : bool
        Project each frame's rows through the camera at the hull's roll and pitch when
        the frame was taken (the autopilot's ATTITUDE, interpolated to the capture): a
        boat pitching in waves otherwise misreads the rows' spacing and direction.
    unknown_roll_deg : float
        How far the camera's roll may be from its mount's in a frame that comes without
        the hull's attitude (``replay`` without ``--poses``, or ``hull_attitude``
        false): such a frame is measured at the roll, in whole degrees within +- this,
        whose rows make the most confident lane. A wrong roll squeezes one side of the
        ground picture, and rows evenly spaced fail the lattice check: a hand-carried
        maize clip, replayed at its mount's roll, tracked 83 %, at the best roll within
        its 4.6 deg of spread 91 %. ``calibrate --from-footage`` writes the footage's
        roll spread. 0: the mount's roll.
    merged_rows_frac : float
        Where rows come closer in the image than this fraction of its width (the band
        under the horizon, computed from the camera at the frame's hull attitude,
        ``CameraModel.rows_merge_row_px``), the detector looks at nothing: that band
        and the sky, trees and far headland above it are left out. 0 turns it off.
    vp_band_deg : float
        The rows' vanishing point is looked for within this angle of the horizon (rows on
        level water meet on it; the slack is for the camera's pitch calibration and the
        hull's attitude): a pencil through a VP outside it is not taken. 0 turns it off.
    min_confidence : float
        Measurements below this confidence are not used.
    lost_after_s : float
        Rows are declared lost after this long without a usable measurement (the filter
        coasts until then).
    coast_seen_rows_s : float
        With the lane line tracked in the local frame, the estimate coasts up to this long
        (instead of ``lost_after_s``) while the rows seen earlier still go on ahead of the
        vehicle and frames keep coming: the line stays where it was seen, so a detector
        that falters where the rows end or over a gap does not stop the boat short of
        them. A camera that delivers nothing still stops the boat after ``lost_after_s``.
    stop_decel_m_s2, stop_latency_s : float
        How hard the autopilot brakes (ArduPilot ATC_DECEL_MAX, or ATC_ACCEL_MAX when that
        is 0: 1 m/s/s by default), and how long the boat runs on before it does (the
        command's way to the autopilot, its speed controller, the hull): the stop at the
        end of the rows is commanded v t + v^2 / 2a before it, so that the boat comes to
        rest there. Measured on SITL's motorboat: from 0.4 m/s at rest 0.24 m on, from
        0.8 m/s 0.40 m on (``tests/data/sitl/responses.csv``, ``speed->0``).
    position_jump_m : float
        A change of the reported position this much beyond what the reported velocity
        explains, between two of the autopilot's samples, is the EKF resetting its
        position (a GPS glitch): the tracked lane is moved with it.
    max_restore_lanes : int
        A vehicle that finds its remembered lane more than this many lanes away (it
        drifted while stopped) does not go back across the rows: it stays stopped until
        the operator takes over.
    lane_memory_s : float
        How long after the rows are lost the tracked lane's centre line is remembered
        in the autopilot's local frame (from LOCAL_POSITION_NED and ATTITUDE). Rows
        found again within it are taken as that lane's, shifted by whole row spacings
        if the vehicle drifted over a row meanwhile; the memory is forgotten when the
        vehicle leaves the guidance mode or disarms. 0 turns it off.
    lane_memory_m : float
        ... and only within this distance along the lane of where it was last seen: the
        line's direction is known to about a degree, so its position 3 m away to about
        5 cm (a sixth of a spacing), 40 m away not at all.
    gate_sigma : float
        Innovation gate of the filter: a measurement this many standard deviations off
        the prediction is rejected as an outlier.
    reset_after_outliers : int
        This many consecutive outliers re-initialise the filter on the measurement.
    xte_noise_m, heading_noise_deg : float
        Measurement noise at confidence 1. The cross-track noise is at least
        ``XTE_NOISE_SPACINGS`` row spacings (:attr:`xte_noise_at_spacing_m`): the
        rows' width and their plants' scatter, and with them where the detector puts a
        row, grow with the spacing, and a 2 cm noise on 2.5 m vine rows gated good
        frames out as outliers (a real drone clip: 5.5 % of them).
    xte_accel_m_s2, heading_accel_deg_s2 : float
        Process noise (random acceleration) of the constant-velocity filters used when
        the vehicle's pose is not known.
    line_offset_walk_m, line_direction_walk_deg : float
        Process noise (random walk per square-root second) of the lane line tracked in
        the autopilot's local frame when the pose is known: how fast the EKF's position
        and heading may drift against the rows, and the rows may curve. The EKF is
        trusted for the motion between frames, vision for where the lane is: an EKF
        that a GPS glitch drags sideways at 0.2-0.3 m/s (measured on SITL) must not
        carry the line with it, so vision re-places it within a couple of frames.
    making_way_m_s : float
        Above this speed along its heading the vehicle counts as making way, with
        steerage enough to hold a lane: the lane it is in then is committed to (before,
        a boat drifting in a current follows the lane it drifts into), and the
        cross-track integral runs only then (a boat held at rest must not wind it up).
    current_walk_m_s, sway_noise_m_s : float
        The current across the lane is observed from the camera (``guidance.current``):
        how fast it may change (random walk, m/s per square-root second: a boat at rest
        drifts with the wind more than under way), and the sideways velocity its model
        does not explain (sideslip, gusts; white, m/s per square-root hertz). The boat
        heads into it by asin(current / speed).
    max_crab_deg : float
        Largest angle the boat heads into a current.
    control_law : {"los", "stanley", "pure_pursuit"}
        ``los`` (line of sight, the default; see ``guidance.control`` for why it suits a
        rudder boat), ``stanley`` or ``pure_pursuit``.
    los_lookahead_m : float
        Delta of the line-of-sight law: 4 zeta^2 v tau for the damping zeta wanted and
        the autopilot's heading time constant tau at speed v (1.4 m: zeta 0.8 with
        ArduPilot Rover's default heading loop on SITL's motorboat, tau 0.66 s at 0.8 m/s).
    los_lag_m : float
        L of the line-of-sight law: how far the boat runs on its course before the
        autopilot's heading loop has turned it, v tau (0.53 m on SITL's motorboat: tau
        0.66 s at 0.8 m/s); the law aims from the cross-track error e + L sin psi_e
        the boat will have by then. 0 is the plain law.
    stanley_gain : float
        k of the Stanley law, 1/s.
    stanley_softening_m_s : float
        v0 of the Stanley law, keeps the cross-track term finite at low speed.
    xte_integral_gain : float
        k_i (1/s) of the integral of the cross-track error added to it: a cross current
        or wind makes the boat crab at a steady heading error, which the Stanley law
        alone balances with a steady offset; the integral removes it (0 = plain law).
    xte_integral_limit_m : float
        Anti-windup: the integral term k_i * integral(e) is clamped to this.
    pursuit_lookahead_s, pursuit_min_lookahead_m : float
        Pure pursuit lookahead = max(min, speed x time).
    heading_time_constant_s : float
        A heading change delta is asked for as the yaw rate delta / this.
    max_heading_change_deg : float
        Saturation of the heading change.
    max_yaw_rate_deg_s, max_yaw_accel_deg_s2 : float
        Saturation and rate limit of the yaw-rate command.
    cruise_speed_m_s : float
        Speed with full confidence and small errors.
    full_speed_confidence : float
        Confidence from which the cruise speed is allowed in full.
    min_speed_fraction : float
        Least fraction of cruise speed while the rows are tracked. A rudder boat steers
        only as fast as it moves (half the speed, half the turn rate): slowing a boat
        that is off its line slows its correction and makes the loop swing.
    slow_xte_m, slow_heading_deg : float
        Errors at which the speed has fallen to ``min_speed_fraction``.
    """

    row_spacing_m: float = 0.30
    row_spacing_tolerance: float = 0.2
    feature_height_m: float = 0.0
    hull_attitude: bool = True
    unknown_roll_deg: float = 0.0
    merged_rows_frac: float = 0.01
    vp_band_deg: float = 5.0
    min_confidence: float = 0.25
    lost_after_s: float = 1.0
    coast_seen_rows_s: float = 4.0
    stop_decel_m_s2: float = 1.0
    stop_latency_s: float = 0.3
    position_jump_m: float = 0.2
    max_restore_lanes: int = 1
    lane_memory_s: float = 30.0
    lane_memory_m: float = 3.0
    gate_sigma: float = 4.0
    reset_after_outliers: int = 5
    xte_noise_m: float = 0.02
    heading_noise_deg: float = 1.0
    xte_accel_m_s2: float = 0.3
    heading_accel_deg_s2: float = 30.0
    line_offset_walk_m: float = 0.1
    line_direction_walk_deg: float = 0.5
    making_way_m_s: float = 0.4
    current_walk_m_s: float = 0.02
    sway_noise_m_s: float = 0.03
    max_crab_deg: float = 25.0
    control_law: Literal["los", "stanley", "pure_pursuit"] = "los"
    los_lookahead_m: float = 1.4
    los_lag_m: float = 0.53
    stanley_gain: float = 1.5
    stanley_softening_m_s: float = 0.3
    xte_integral_gain: float = 0.1
    xte_integral_limit_m: float = 0.15
    pursuit_lookahead_s: float = 1.5
    pursuit_min_lookahead_m: float = 0.8
    heading_time_constant_s: float = 1.0
    max_heading_change_deg: float = 30.0
    max_yaw_rate_deg_s: float = 30.0
    max_yaw_accel_deg_s2: float = 90.0
    cruise_speed_m_s: float = 0.8
    full_speed_confidence: float = 0.5
    min_speed_fraction: float = 0.6
    slow_xte_m: float = 1.0
    slow_heading_deg: float = 90.0

    def __post_init__(self) -> None:
        positive = ("row_spacing_m", "row_spacing_tolerance", "lost_after_s",
                    "coast_seen_rows_s", "stop_decel_m_s2", "position_jump_m", "gate_sigma",
                    "xte_noise_m", "heading_noise_deg", "xte_accel_m_s2",
                    "heading_accel_deg_s2", "line_offset_walk_m", "line_direction_walk_deg",
                    "current_walk_m_s", "sway_noise_m_s", "los_lookahead_m", "stanley_gain",
                    "stanley_softening_m_s",
                    "pursuit_lookahead_s", "pursuit_min_lookahead_m",
                    "heading_time_constant_s", "max_heading_change_deg",
                    "max_yaw_rate_deg_s", "max_yaw_accel_deg_s2", "slow_xte_m",
                    "slow_heading_deg")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("lane_memory_s", "lane_memory_m", "making_way_m_s", "max_crab_deg",
                     "stop_latency_s", "unknown_roll_deg", "los_lag_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.xte_integral_gain < 0 or self.xte_integral_limit_m < 0:
            raise ValueError("xte_integral_gain and xte_integral_limit_m must be >= 0")
        if not self.min_confidence < self.full_speed_confidence <= 1.0:
            raise ValueError("full_speed_confidence must be in (min_confidence, 1]")
        for name in ("min_confidence", "min_speed_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.cruise_speed_m_s < 0:
            raise ValueError(f"cruise_speed_m_s must be >= 0, got {self.cruise_speed_m_s}")
        if self.control_law not in ("los", "stanley", "pure_pursuit"):
            raise ValueError(f"control_law must be los, stanley or pure_pursuit, got "
                             f"{self.control_law!r}")
        if self.max_restore_lanes < 0:
            raise ValueError("max_restore_lanes must be >= 0")
        if self.reset_after_outliers < 1:
            raise ValueError("reset_after_outliers must be >= 1")

    @property
    def xte_noise_at_spacing_m(self) -> float:
        """The cross-track measurement noise at confidence 1 at these rows' spacing:
        ``xte_noise_m``, or ``XTE_NOISE_SPACINGS`` of a spacing when that is more (m)."""
        return max(self.xte_noise_m, XTE_NOISE_SPACINGS * self.row_spacing_m)


#: The least cross-track measurement noise, in row spacings: the default 2 cm at 0.3 m
#: rows (see ``GuidanceConfig.xte_noise_m``).
XTE_NOISE_SPACINGS = 0.02 / 0.3

#: GNSS fixes from the worst to the best, as ``CoverageConfig.min_gps_fix`` names them
#: (the companion maps MAVLink's GPS_FIX_TYPE onto them).
GPS_FIXES = ("none", "2d", "3d", "dgps", "rtk_float", "rtk_fixed")
#: How the ground station is told each fix.
GPS_FIX_LABELS = {"none": "no fix", "2d": "2D", "3d": "3D", "dgps": "DGPS",
                  "rtk_float": "RTK float", "rtk_fixed": "RTK fixed"}


@dataclass(frozen=True)
class CoverageConfig:
    """The ``[coverage]`` section: a pass over the field, lane after lane.

    Attributes
    ----------
    lanes : int
        Lanes to follow (1 = one lane, stopping at its end: no turns).
    lane_step : int
        Lanes from one followed lane to the next (1 = the neighbour). A step of d =
        lane_step x row spacing under twice the turning radius takes a bulb turn.
    first_turn : {"right", "left"}
        Side of the first turn; the turns alternate, so every next lane lies on the same
        side of the first.
    start_lane : int
        The lane the pass starts in (1 = the first, as the ground station's "lane n/N"
        counts), to resume an interrupted pass: the boat is put in that lane, headed the
        way that lane is followed.
    headland_m : float
        Room past the rows' end for the turn (the straight run-out is what the turn
        leaves of it).
    turn_radius_m : float
        Radius the turn is planned with: the boat's tightest turn (0.97 m measured on the
        twin and on SITL's motorboat, ``benchmarks/turn_radius.py``) with a margin left
        for the steering to correct.
    turn_speed_m_s : float
        Speed through the headland and the turn; at least ``CURRENT_TURN_SPEED_RATIO``
        times the current the last turn drifted in, or this one drifts in once its
        heading has swept enough to tell (up to the cruise speed): a turn not much
        faster than the water is carried off its path.
    min_runout_m : float
        Least straight before and after the turn (the boat lines up on it).
    lookahead_m : float
        Pure-pursuit look-ahead along the path. The boat's heading lags about a second
        at turn speed: a look-ahead much shorter than that second's travel brings it
        out of the turn behind the path and swinging.
    entry_search_m : float
        The new lane's rows must be locked onto within this distance past its start.
    entry_frames : int
        Frames in a row that must track the new lane, each seeing its centre where the
        last one did and where the filter has it (within ``LANE_LOCK_TOLERANCE``
        spacings), before vision takes over: a boat that comes in over a row sees the
        lanes on either side of it by turns, and a filter handed over on that mix sits
        between them and walks into the wrong one (twin, 0.2 m rows).
    entry_max_offset_lanes : float
        Vision takes over only if the lane it tracks lies within this many row
        spacings of the planned one. Further off, the position and the rows disagree
        on which lane it is (at half a spacing it is a coin toss): the pass holds,
        saying how far, rather than enter a guess.
    lined_up_m, lined_up_deg : float
        ... and the boat must be lined up on the entry, within this distance of the path
        and this angle of its direction over ground (or among the rows already): a boat
        handed over while still swinging out of the turn starts its lane off the centre
        and heading away.
    max_path_error_m : float
        Largest distance from the planned path before the pass holds.
    overrun_factor : float
        A turn that takes longer than this times its planned time (plus
        ``overrun_slack_s``), or goes further than this times its length (plus
        ``overrun_slack_m``), is held.
    overrun_slack_s, overrun_slack_m : float
        See ``overrun_factor``.
    min_gps_fix : {"none", "3d", "dgps", "rtk_float", "rtk_fixed"}
        The least GNSS fix (as the autopilot reports it, GPS_RAW_INT) a turn starts
        and goes on with. Which lane is next rests on the position over the turn,
        vision only telling where in its lane the boat comes out: the position must
        not wander half a lane (10-15 cm at 0.2-0.3 m rows) in 20-25 s. RTK fixed
        does not (SITL's EKF: 5.4 cm p95 over a turn); a plain GPS can wander
        decimetres in that time, and the boat then enters a neighbour lane as readily
        as the planned one. Below it the pass holds at the lane's end (or where the
        fix has been short for ``coverage.FIX_LOSS_GRACE_S``) and says so; "none"
        checks nothing. An autopilot that reports no fix at all is taken at its word.
    """

    lanes: int = 1
    lane_step: int = 1
    first_turn: Literal["right", "left"] = "right"
    start_lane: int = 1
    headland_m: float = 5.0
    turn_radius_m: float = 1.3
    turn_speed_m_s: float = 0.5
    min_runout_m: float = 1.0
    lookahead_m: float = 1.3
    entry_search_m: float = 3.0
    entry_frames: int = 3
    entry_max_offset_lanes: float = 0.4
    lined_up_m: float = 0.05
    lined_up_deg: float = 8.0
    max_path_error_m: float = 1.0
    overrun_factor: float = 1.5
    overrun_slack_s: float = 5.0
    overrun_slack_m: float = 2.0
    min_gps_fix: Literal["none", "3d", "dgps", "rtk_float", "rtk_fixed"] = "rtk_fixed"

    def __post_init__(self) -> None:
        if self.min_gps_fix not in GPS_FIXES or self.min_gps_fix == "2d":
            raise ValueError("min_gps_fix must be one of none, 3d, dgps, rtk_float, "
                             f"rtk_fixed, got {self.min_gps_fix!r}")
        if self.lanes < 1:
            raise ValueError(f"lanes must be >= 1, got {self.lanes}")
        if self.lane_step < 1:
            raise ValueError(f"lane_step must be >= 1, got {self.lane_step}")
        if self.first_turn not in ("right", "left"):
            raise ValueError(f"first_turn must be right or left, got {self.first_turn!r}")
        if not 1 <= self.start_lane <= self.lanes:
            raise ValueError(f"start_lane must be a lane of the pass, 1 to lanes = "
                             f"{self.lanes}, got {self.start_lane}")
        for name in ("headland_m", "turn_radius_m", "turn_speed_m_s", "lookahead_m",
                     "entry_search_m", "max_path_error_m", "overrun_factor", "lined_up_m",
                     "lined_up_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("min_runout_m", "overrun_slack_s", "overrun_slack_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.entry_frames < 1:
            raise ValueError(f"entry_frames must be >= 1, got {self.entry_frames}")
        if not 0 < self.entry_max_offset_lanes <= 0.5:
            raise ValueError("entry_max_offset_lanes must be in (0, 0.5] (half a lane "
                             f"is the next lane's edge), got {self.entry_max_offset_lanes}")

    @property
    def start_index(self) -> int:
        """``start_lane`` counted from 0, as the pass numbers its lanes inside."""
        return self.start_lane - 1

    def check_fits(self, row_spacing_m: float) -> None:
        """Raise ValueError when the turn does not fit in the headland."""
        if self.lanes < 2:
            return
        d = self.lane_step * row_spacing_m
        need = turn_depth_m(d, self.turn_radius_m) + self.min_runout_m
        if need > self.headland_m:
            raise ValueError(
                f"a turn of {self.lane_step} lane(s) ({d:.2f} m) at radius "
                f"{self.turn_radius_m} m needs {need:.1f} m of headland (turn "
                f"{turn_depth_m(d, self.turn_radius_m):.1f} m + run-out "
                f"{self.min_runout_m} m); headland_m is {self.headland_m}: give a longer "
                f"headland, or a lane_step of at least "
                f"{math.ceil(2 * self.turn_radius_m / row_spacing_m)} for a U-turn")
