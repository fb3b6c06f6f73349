"""The guidance setpoints the companion sends, encoded for pymavlink's senders.

Guidance outputs (see ``../shared/mavlink-conventions.md``, "Verified against a real
ArduPilot Rover SITL"):

``attitude`` (default)
    SET_ATTITUDE_TARGET, type_mask 0x07 (body rates ignored): absolute heading as a yaw
    quaternion + thrust = speed / WP_SPEED (ArduPilot: speed = thrust x WP_SPEED).
``turn-rate``
    SET_ATTITUDE_TARGET, type_mask 0x83 (attitude, roll and pitch rate ignored): body
    yaw rate + thrust.
``velocity``
    SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED, type_mask 0x09C7: velocity along the
    target heading + absolute yaw (needs the EKF origin). Never BODY_NED with relative
    yaw, which the firmware re-applies on every message: a runaway turn.
``px4``
    SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED, type_mask 0x0DC7: a velocity along the
    target heading, nothing else. PX4's rover offboard mode drives at |v| towards
    atan2(v_e, v_n) and ignores yaw and yaw rate (measured on PX4 SITL's SIH rover,
    ``../shared/px4-sitl/README.txt``); it cannot reverse. PX4 OFFBOARD needs the stream
    above 2 Hz, and accepts the mode only once setpoints have streamed for a second.

``auto`` (the default) picks by the heartbeat's autopilot: ``px4`` for PX4, ``attitude``
otherwise. A named output the autopilot cannot steer by is refused
(:func:`output_for`): attitude targets move no PX4 rover.

Setpoints are never acknowledged; their effect is seen in ATTITUDE / VFR_HUD.
"""

from __future__ import annotations

import math

from paddypilot.mavlink import (
    MASK_ATTITUDE_THRUST,
    MASK_VEL,
    MASK_VEL_YAW,
    MASK_YAW_RATE_THRUST,
    mav,
)

OUTPUTS = ("auto", "attitude", "turn-rate", "velocity", "px4")
#: The outputs each autopilot steers by; the first is ``auto``'s choice.
OUTPUTS_BY_AUTOPILOT = {mav.MAV_AUTOPILOT_PX4: ("px4", "velocity"),
                        mav.MAV_AUTOPILOT_ARDUPILOTMEGA: ("attitude", "turn-rate", "velocity")}


def output_for(configured: str, autopilot: int | None) -> str | None:
    """The output to send to ``autopilot`` (a MAV_AUTOPILOT) when ``configured`` is
    asked for; None when that autopilot cannot steer by it (or is not known yet)."""
    if autopilot is None:
        return None
    usable = OUTPUTS_BY_AUTOPILOT.get(autopilot, OUTPUTS_BY_AUTOPILOT[
        mav.MAV_AUTOPILOT_ARDUPILOTMEGA])
    if configured == "auto":
        return usable[0]
    return configured if configured in usable else None


def autopilot_name(autopilot: int | None) -> str:
    return {mav.MAV_AUTOPILOT_PX4: "PX4", mav.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot"}.get(
        autopilot or -1, f"autopilot {autopilot}")


def yaw_quaternion(yaw_deg: float) -> list[float]:
    """(w, x, y, z) of a pure yaw rotation, as SET_ATTITUDE_TARGET.q wants it."""
    h = math.radians(yaw_deg) / 2.0
    return [math.cos(h), 0.0, 0.0, math.sin(h)]


def guidance_setpoint(output: str, yaw_deg: float, wp_speed_m_s: float | None,
                      heading_change_deg: float, yaw_rate_deg_s: float, speed_m_s: float
                      ) -> tuple[str, tuple[object, ...]]:
    """(pymavlink sender, its fields after time_boot_ms and the target ids) of one
    setpoint of ``output`` for a vehicle at ``yaw_deg`` whose full thrust is
    ``wp_speed_m_s`` (None: unknown, thrust 0)."""
    thrust = max(-1.0, min(1.0, speed_m_s / wp_speed_m_s)) if wp_speed_m_s else 0.0
    if output == "attitude":
        return "set_attitude_target_send", (MASK_ATTITUDE_THRUST,
                                            yaw_quaternion(yaw_deg + heading_change_deg),
                                            0.0, 0.0, 0.0, thrust)
    if output == "turn-rate":
        return "set_attitude_target_send", (MASK_YAW_RATE_THRUST, [1.0, 0.0, 0.0, 0.0],
                                            0.0, 0.0, math.radians(yaw_rate_deg_s), thrust)
    if output == "velocity":
        yaw = math.radians(yaw_deg + heading_change_deg)
        return "set_position_target_local_ned_send", (
            mav.MAV_FRAME_LOCAL_NED, MASK_VEL_YAW, 0.0, 0.0, 0.0,
            speed_m_s * math.cos(yaw), speed_m_s * math.sin(yaw), 0.0, 0.0, 0.0, 0.0, yaw, 0.0)
    if output == "px4":
        # (no reverse on PX4's rover: a braking speed astern is a stop)
        speed = max(0.0, speed_m_s)
        yaw = math.radians(yaw_deg + heading_change_deg)
        return "set_position_target_local_ned_send", (
            mav.MAV_FRAME_LOCAL_NED, MASK_VEL, 0.0, 0.0, 0.0, speed * math.cos(yaw),
            speed * math.sin(yaw), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    raise ValueError(f"unknown output {output!r}; choose one of {OUTPUTS}")
