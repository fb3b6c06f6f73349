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
    SET_POSITION_TARGET_LOCAL_NED in BODY_NED, type_mask 0x05C7: forward velocity + yaw
    rate, for PX4 OFFBOARD (which needs a stream above 2 Hz).

Setpoints are never acknowledged; their effect is seen in ATTITUDE / VFR_HUD.
"""

from __future__ import annotations

import math

from paddypilot.mavlink import (
    MASK_ATTITUDE_THRUST,
    MASK_VEL_YAW,
    MASK_VEL_YAW_RATE,
    MASK_YAW_RATE_THRUST,
    mav,
)

OUTPUTS = ("attitude", "turn-rate", "velocity", "px4")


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
        return "set_position_target_local_ned_send", (
            mav.MAV_FRAME_BODY_NED, MASK_VEL_YAW_RATE, 0.0, 0.0, 0.0, speed_m_s, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, math.radians(yaw_rate_deg_s))
    raise ValueError(f"unknown output {output!r}; choose one of {OUTPUTS}")
