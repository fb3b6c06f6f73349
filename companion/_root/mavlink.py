"""The MAVLink vocabulary of paddypilot, in one place, by pymavlink's names.

The companion's link, the simulated autopilot and ground station, and the tests all take
the dialect, the mode numbers and the setpoint type masks from here. Importing it puts
pymavlink in MAVLink 2 (``MAVLINK20``) with ArduPilot's dialect, whatever imported
pymavlink before.

Type masks are built from the MAVLink enums: a set bit tells the autopilot to *ignore*
that field (``../shared/mavlink-conventions.md`` has what ArduPilot Rover does with each).
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"  # before pymavlink builds its dialect

from pymavlink import mavutil

mavutil.set_dialect("ardupilotmega")  # re-read MAVLINK20: MAVLink 2 even if imported before
mav = mavutil.mavlink

#: ArduPilot Rover's custom mode numbers by name (pymavlink's table).
ROVER_MODES: dict[str, int] = {name: number for number, name in
                               mavutil.mode_mapping_rover.items()}
ROVER_GUIDED = ROVER_MODES["GUIDED"]
ROVER_HOLD = ROVER_MODES["HOLD"]
PX4_MAIN_MODE_OFFBOARD = mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD

_A = mav  # the enums, shorter below
#: SET_ATTITUDE_TARGET: heading (quaternion yaw) + thrust; body rates ignored. 0x07
MASK_ATTITUDE_THRUST = (_A.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                        | _A.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                        | _A.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
#: SET_ATTITUDE_TARGET: body yaw rate + thrust; attitude, roll and pitch rates ignored. 0x83
MASK_YAW_RATE_THRUST = (_A.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                        | _A.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                        | _A.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
#: The three acceleration bits ArduPilot insists on (else it refuses the setpoint). 0x1C0
ACC_IGNORE = (_A.POSITION_TARGET_TYPEMASK_AX_IGNORE | _A.POSITION_TARGET_TYPEMASK_AY_IGNORE
              | _A.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
POS_IGNORE = (_A.POSITION_TARGET_TYPEMASK_X_IGNORE | _A.POSITION_TARGET_TYPEMASK_Y_IGNORE
              | _A.POSITION_TARGET_TYPEMASK_Z_IGNORE)
VEL_IGNORE = (_A.POSITION_TARGET_TYPEMASK_VX_IGNORE | _A.POSITION_TARGET_TYPEMASK_VY_IGNORE
              | _A.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
YAW_IGNORE = _A.POSITION_TARGET_TYPEMASK_YAW_IGNORE
YAW_RATE_IGNORE = _A.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
#: SET_POSITION_TARGET_LOCAL_NED: velocity + yaw. 0x09C7
MASK_VEL_YAW = POS_IGNORE | ACC_IGNORE | YAW_RATE_IGNORE
#: SET_POSITION_TARGET_LOCAL_NED: velocity + yaw rate. 0x05C7
MASK_VEL_YAW_RATE = POS_IGNORE | ACC_IGNORE | YAW_IGNORE
#: SET_POSITION_TARGET_LOCAL_NED: velocity alone, its direction the heading (what PX4's
#: rover offboard mode follows: yaw and yaw rate are ignored). 0x0DC7
MASK_VEL = POS_IGNORE | ACC_IGNORE | YAW_IGNORE | YAW_RATE_IGNORE
#: SET_POSITION_TARGET_LOCAL_NED: position only. 0x0DF8
MASK_POSITION = VEL_IGNORE | ACC_IGNORE | YAW_IGNORE | YAW_RATE_IGNORE

#: Heartbeats from these vehicle types are not an autopilot (pymavlink's rule too).
NOT_AUTOPILOT_TYPES = frozenset({mav.MAV_TYPE_GCS, mav.MAV_TYPE_GIMBAL, mav.MAV_TYPE_ADSB,
                                 mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_TYPE_CAMERA})
#: The vehicles paddypilot steers: anything else (a copter, a plane) that heartbeats as
#: the autopilot is never sent a setpoint, whatever mode it reports.
STEERED_VEHICLE_TYPES = frozenset({mav.MAV_TYPE_GROUND_ROVER, mav.MAV_TYPE_SURFACE_BOAT})


def vehicle_type_name(vehicle_type: int) -> str:
    """``MAV_TYPE_QUADROTOR`` -> ``quadrotor``; the number where pymavlink has no name."""
    entry = mav.enums["MAV_TYPE"].get(vehicle_type)
    return entry.name.removeprefix("MAV_TYPE_").lower() if entry else f"type {vehicle_type}"
