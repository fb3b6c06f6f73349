"""The simulated autopilot accepts and rejects exactly like ArduPilot Rover (boat)."""

import math

import pytest

from paddypilot.mavlink import MASK_ATTITUDE_THRUST, MASK_VEL_YAW
from paddypilot.sim.autopilot import GUIDED, MODES, SimAutopilot
from paddypilot.sim.boat import Boat, BoatState, Disturbances, SensorParams
from paddypilot.sim.clock import SimClock
from tests.mavpeer import free_udp_port, mav, mavutil

pytestmark = pytest.mark.integration  # the simulated autopilot on a loopback socket


class Bench:
    """Autopilot on udpin, a companion-like pymavlink peer on udpout, one SimClock."""

    def __init__(self):
        port = free_udp_port()
        self.clock = SimClock()
        boat = Boat(state=BoatState(), disturbances=Disturbances.calm(),
                    sensors=SensorParams.perfect())
        self.ap = SimAutopilot(f"udpin:127.0.0.1:{port}", self.clock, boat)
        self.gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                              source_component=191)
        self.got: list = []
        self.gcs.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                    0, 0, 0)
        self.run(0.1)

    def run(self, seconds, every=None, dt=0.01):
        for i in range(round(seconds / dt)):
            if every is not None and i % round(0.2 / dt) == 0:
                every()
            self.ap.step(dt)
            self.clock.advance(dt)
            while (m := self.gcs.recv_msg()) is not None:
                self.got.append(m)

    def of(self, kind):
        return [m for m in self.got if m.get_type() == kind]

    def command(self, cmd, *p):
        p = [*p, 0, 0, 0, 0, 0, 0, 0][:7]
        self.gcs.mav.command_long_send(1, 1, cmd, 0, *p)
        self.run(0.05)
        return self.of("COMMAND_ACK")[-1]

    def guided_armed(self):
        assert self.command(mav.MAV_CMD_DO_SET_MODE, 1, GUIDED).result == mav.MAV_RESULT_ACCEPTED
        assert self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0

    def heading(self, yaw_deg, thrust, mask=MASK_ATTITUDE_THRUST):
        h = math.radians(yaw_deg) / 2
        self.gcs.mav.set_attitude_target_send(0, 1, 1, mask, [math.cos(h), 0, 0, math.sin(h)],
                                              0, 0, 0, thrust)

    @property
    def s(self):
        return self.ap.boat.s

    def close(self):
        self.gcs.close()
        self.ap.close()


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def test_heartbeat_identity_and_modes(bench):
    hb = bench.of("HEARTBEAT")[-1]
    assert hb.type == mav.MAV_TYPE_SURFACE_BOAT and hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == MODES["MANUAL"] and not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    bench.guided_armed()
    bench.run(1.1)
    hb = bench.of("HEARTBEAT")[-1]
    assert hb.custom_mode == GUIDED and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert bench.command(mav.MAV_CMD_DO_SET_MODE, 1, 99).result == mav.MAV_RESULT_FAILED
    # Compiled out of current Rover:
    assert bench.command(mav.MAV_CMD_NAV_SET_YAW_SPEED, 10, 2, 0).result == \
        mav.MAV_RESULT_UNSUPPORTED


def test_heading_setpoint_speed_is_thrust_times_wp_speed(bench):
    bench.guided_armed()
    acks_before = len(bench.of("COMMAND_ACK"))
    bench.run(8.0, every=lambda: bench.heading(90.0, 0.16))
    assert bench.s.speed_m_s == pytest.approx(0.8, abs=0.02)  # 0.16 x WP_SPEED 5
    assert math.degrees(bench.s.yaw_rad) == pytest.approx(90.0, abs=1.0)
    assert len(bench.of("COMMAND_ACK")) == acks_before  # setpoints are never ACKed


def test_setpoints_ignored_outside_guided_or_disarmed(bench):
    bench.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # armed, but MANUAL
    bench.run(3.0, every=lambda: bench.heading(90.0, 0.5))
    assert abs(bench.s.speed_m_s) < 1e-6
    bench.command(mav.MAV_CMD_DO_SET_MODE, 1, MODES["HOLD"])
    bench.run(3.0, every=lambda: bench.heading(90.0, 0.5))
    assert abs(bench.s.speed_m_s) < 0.05
    assert bench.ap.stats["setpoint_outside_guided"] > 0


def test_thrust_ignored_means_no_motion(bench):
    bench.guided_armed()
    bench.run(3.0, every=lambda: bench.heading(90.0, 0.5, mask=0x47))
    assert abs(bench.s.speed_m_s) < 1e-6


def test_three_second_timeout_then_station_keeping_in_guided(bench):
    bench.guided_armed()
    bench.run(5.0, every=lambda: bench.heading(0.0, 0.5))
    assert bench.s.speed_m_s > 0.9
    bench.run(2.5)
    assert not any("target not received" in m.text for m in bench.of("STATUSTEXT"))
    bench.run(1.0)
    assert any("target not received last 3secs, stopping" in m.text
               for m in bench.of("STATUSTEXT"))
    bench.run(10.0)
    assert abs(bench.s.speed_m_s) < 0.3
    assert bench.of("HEARTBEAT")[-1].custom_mode == GUIDED  # stays in GUIDED


def test_position_target_needs_acc_ignore(bench):
    bench.guided_armed()

    def bad():
        bench.gcs.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0807, 0, 0, 0, 1, 0, 0,
                                                         0, 0, 0, 0, 0)
    bench.run(1.0, every=bad)
    assert any(m.text.startswith("Ignoring SET_POSITION_TARGET_LOCAL_NED")
               for m in bench.of("STATUSTEXT"))
    assert abs(bench.s.speed_m_s) < 1e-6


def test_local_velocity_with_yaw_yaw_wins(bench):
    bench.guided_armed()

    def sp():  # velocity north, yaw east: ArduPilot turns to the yaw
        bench.gcs.mav.set_position_target_local_ned_send(0, 1, 1, 1, MASK_VEL_YAW, 0, 0, 0, 1.0, 0,
                                                         0, 0, 0, 0, math.radians(90), 0)
    bench.run(8.0, every=sp)
    assert math.degrees(bench.s.yaw_rad) == pytest.approx(90.0, abs=1.5)
    assert bench.s.speed_m_s == pytest.approx(1.0, abs=0.05)


def test_body_frame_relative_yaw_is_a_runaway_turn(bench):
    bench.guided_armed()

    def sp():  # BODY_NED yaw -10 deg, re-applied on every message
        bench.gcs.mav.set_position_target_local_ned_send(0, 1, 1, 8, MASK_VEL_YAW, 0, 0, 0, 1.0, 0,
                                                         0, 0, 0, 0, math.radians(-10), 0)
    bench.run(10.0, every=sp)
    turned = math.degrees(bench.ap.boat.s.yaw_rad)
    assert turned < -60 or turned > 60  # far past the 10 deg asked: a continuous turn


def test_frames_other_than_1_7_8_9_are_ignored(bench):
    bench.guided_armed()

    def sp():
        bench.gcs.mav.set_position_target_local_ned_send(0, 1, 1, 20, 0x0DC7, 0, 0, 0, 1.0, 0,
                                                         0, 0, 0, 0, 0, 0)
    bench.run(2.0, every=sp)
    assert abs(bench.s.speed_m_s) < 1e-6


def test_message_interval_and_params(bench):
    bench.run(2.0)
    before = len(bench.of("ATTITUDE"))
    ack = bench.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 1e5)
    assert ack.result == mav.MAV_RESULT_ACCEPTED
    n0 = len(bench.of("ATTITUDE"))
    bench.run(2.0)
    assert len(bench.of("ATTITUDE")) - n0 >= 18  # 10 Hz now
    assert n0 - before <= 10  # 4 Hz before
    bench.gcs.mav.param_request_read_send(1, 1, b"WP_SPEED", -1)
    bench.run(0.1)
    p = bench.of("PARAM_VALUE")[-1]
    assert p.param_id == "WP_SPEED" and p.param_value == 5.0  # rover.parm's
    bench.gcs.mav.param_set_send(1, 1, b"WP_SPEED", 3.0, mav.MAV_PARAM_TYPE_REAL32)
    bench.run(0.1)
    assert bench.of("PARAM_VALUE")[-1].param_value == 3.0
    bench.gcs.mav.param_request_read_send(1, 1, b"GUID_TIMEOUT", -1)  # not in Rover
    n = len(bench.of("PARAM_VALUE"))
    bench.run(0.2)
    assert len(bench.of("PARAM_VALUE")) == n


def test_reports_position_and_speed(bench):
    bench.guided_armed()
    bench.run(6.0, every=lambda: bench.heading(0.0, 0.2))  # 0.2 x WP_SPEED 5 = 1 m/s
    lp = bench.of("LOCAL_POSITION_NED")[-1]
    assert lp.x == pytest.approx(bench.s.north_m, abs=0.3)  # reported at 4 Hz, moving 1 m/s
    assert bench.of("VFR_HUD")[-1].groundspeed == pytest.approx(1.0, abs=0.1)
    gp = bench.of("GLOBAL_POSITION_INT")[-1]
    assert gp.lat > 0 and gp.lon > 0


def test_two_links_route_like_ardupilot_and_guided_waits_for_the_ekf():
    """Replies on the asking link, streams on both, untargeted messages forwarded to the
    other link and never echoed; GUIDED refused until the EKF is ready."""
    from paddypilot.sim.ground_station import GroundStation

    clock = SimClock()
    p1, p2 = free_udp_port(), free_udp_port()
    ap = SimAutopilot([f"udpin:127.0.0.1:{p1}", f"udpin:127.0.0.1:{p2}"], clock,
                      Boat(disturbances=Disturbances.calm()), ekf_delay_s=5.0)
    companion = mavutil.mavlink_connection(f"udpout:127.0.0.1:{p1}", source_system=1,
                                           source_component=191)
    gcs = GroundStation(f"udpout:127.0.0.1:{p2}", clock.now)
    got: list = []

    def run(seconds):
        for _ in range(round(seconds / 0.01)):
            ap.step(0.01)
            clock.advance(0.01)
            gcs.poll()
            while (m := companion.recv_msg()) is not None:
                got.append(m)

    try:
        run(0.1)  # both links have spoken: the autopilot knows where its peers are
        companion.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                     mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        companion.mav.named_value_float_send(0, b"xte", 0.04)
        run(1.5)
        v = gcs.vehicle
        assert v.heartbeats_from.get((1, 191)) == mav.MAV_TYPE_ONBOARD_CONTROLLER
        assert v.named_values == {"xte": pytest.approx(0.04)}
        assert not [m for m in got if m.get_type() == "NAMED_VALUE_FLOAT"]  # not echoed
        assert [m for m in got if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 255]
        assert [m for m in got if m.get_type() == "ATTITUDE"]  # streams reach both
        gcs.arm()
        gcs.set_mode(GUIDED)
        run(0.5)
        assert v.armed and not v.guided and "Flight mode change failed" in v.statustexts
        assert not [m for m in got if m.get_type() == "COMMAND_ACK"]  # ACKs go to the asker
        while not gcs.engage():
            run(0.2)
        assert clock.now() >= 5.0 and v.guided
    finally:
        companion.close()
        gcs.close()
        ap.close()


def test_simstate_tells_the_truth_behind_a_wandering_ekf():
    """As SITL: SIMSTATE on request is the true pose (what a camera on the boat sees);
    LOCAL_POSITION_NED is the EKF's, centimetres off it and wandering."""
    from paddypilot.sim.ground_station import GroundStation

    port = free_udp_port()
    clock = SimClock()
    boat = Boat(state=BoatState(north_m=3.0, east_m=-2.0, yaw_rad=0.5),
                disturbances=Disturbances.calm(), seed=4)
    ap = SimAutopilot(f"udpin:127.0.0.1:{port}", clock, boat)
    gs = GroundStation(f"udpout:127.0.0.1:{port}", clock.now)
    try:
        errors = []
        for k in range(6000):  # 60 s
            ap.step(0.01)
            clock.advance(0.01)
            gs.poll()
            truth = gs.truth_pose()
            if k % 100 == 99 and truth is not None and gs.vehicle.north_m is not None:
                s = boat.s
                # SIMSTATE's 1e-7 deg is about a centimetre.
                assert truth.north_m == pytest.approx(s.north_m, abs=0.012)
                assert truth.east_m == pytest.approx(s.east_m, abs=0.012)
                assert truth.yaw_deg == pytest.approx(math.degrees(s.yaw_rad) % 360, abs=0.01)
                errors.append(math.hypot(gs.vehicle.north_m - s.north_m,
                                         gs.vehicle.east_m - s.east_m))
        assert len(errors) > 50
        # SensorParams' 2.2 cm per axis: the EKF is off by centimetres, not millimetres,
        # and not by decimetres.
        assert 0.01 < max(errors) < 0.15
    finally:
        gs.close()
        ap.close()
