"""The vehicle's pose at a frame's capture: the autopilot's samples on our clock."""

import pytest

from paddypilot.companion.vehicle import AutopilotTime, VehicleState


def test_autopilot_time_maps_by_the_least_delayed_message():
    clock = AutopilotTime()
    # Messages stamped 1.0, 1.1, 1.2 s on the autopilot arrive 50, 20 and 80 ms late.
    assert clock.local(1000, 101.05) == pytest.approx(101.05)
    assert clock.local(1100, 101.12) == pytest.approx(101.12)  # the offset is now 100.02
    assert clock.local(1200, 101.28) == pytest.approx(101.22)
    # A reboot (its clock starts again) starts the mapping over.
    assert clock.local(50, 200.0) == pytest.approx(200.0)


def test_pose_at_interpolates_attitude_and_position_and_unwraps_yaw():
    v = VehicleState()
    v.attitudes.add(10.0, (0.0, 2.0, 358.0))
    v.attitudes.add(10.1, (1.0, 4.0, 362.0))  # turned across north
    v.positions.add(10.0, (0.0, 0.0, 0.8, 0.0))
    v.positions.add(10.1, (0.08, 0.01, 0.8, 0.1))
    p = v.pose_at(10.05)
    assert p.yaw_deg == pytest.approx(0.0)
    assert (p.roll_deg, p.pitch_deg) == pytest.approx((0.5, 3.0))
    assert (p.north_m, p.east_m) == pytest.approx((0.04, 0.005))
    assert p.ve_m_s == pytest.approx(0.05)
    assert v.pose_at(11.0).north_m == pytest.approx(0.08)  # clamped to the newest
    assert VehicleState().pose_at(10.0) is None


def test_history_keeps_two_seconds_and_drops_stale_samples():
    v = VehicleState()
    for k in range(50):
        v.positions.add(0.1 * k, (float(k), 0.0, 0.0, 0.0))
    assert v.positions.t[0] >= 4.9 - 2.0 - 1e-9
    v.positions.add(4.0, (99.0, 0.0, 0.0, 0.0))  # older than the newest: ignored
    assert v.positions.v[-1][0] == 49.0


def test_mode_names_of_px4_and_ardupilot():
    from paddypilot.companion.vehicle import mode_name
    from paddypilot.mavlink import ROVER_GUIDED, mav

    px4, rover = mav.MAV_AUTOPILOT_PX4, mav.MAV_TYPE_GROUND_ROVER
    # PX4: main mode in bits 16-23, sub mode in 24-31 (its boot mode is AUTO.LOITER).
    assert mode_name(px4, rover, (4 << 16) | (3 << 24)) == "LOITER"
    assert mode_name(px4, rover, 6 << 16) == "OFFBOARD"
    assert mode_name(px4, rover, 3 << 16) == "POSCTL"
    assert mode_name(px4, rover, 99 << 16) == "PX4:99"  # no name: the number
    assert mode_name(mav.MAV_AUTOPILOT_ARDUPILOTMEGA, rover, ROVER_GUIDED) == "GUIDED"
