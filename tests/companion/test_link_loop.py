"""The companion loop against a real MAVLink peer on loopback: identity, rates, safety."""

import math
import time

import pytest

from paddypilot.companion.link import HOLD_HEADING_M_S
from paddypilot.companion.run_log import read_log
from paddypilot.companion.sources import ImageFolderSource
from paddypilot.mavlink import (
    ACC_IGNORE,
    MASK_ATTITUDE_THRUST,
    MASK_VEL,
    MASK_VEL_YAW,
    MASK_YAW_RATE_THRUST,
)
from tests.mavpeer import GUIDED, HOLD, Rig, mav

#: PX4's custom_mode in OFFBOARD, and in AUTO/LOITER (where it boots): main << 16, sub << 24.
PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)

pytestmark = pytest.mark.integration  # a companion and an autopilot peer on loopback


@pytest.fixture
def rig(frames, tmp_path):
    r = Rig(frames, tmp_path)
    yield r
    r.close()


def test_identity_streams_and_advisory_outside_guided(rig):
    rig.peer.mode, rig.peer.armed = HOLD, True
    rig.spin(1.5)
    hb = rig.peer.received["HEARTBEAT"]
    assert hb, "the companion must heartbeat"
    assert all(m.type == mav.MAV_TYPE_ONBOARD_CONTROLLER and
               m.autopilot == mav.MAV_AUTOPILOT_INVALID for m in hb)
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in hb[1:]} == {(1, 191)}
    assert 1 <= len(hb) <= 3  # 1 Hz
    assert all(m.get_header().mlen > 0 for m in hb)
    intervals = {int(m.param1) for m in rig.peer.received["COMMAND_LONG"]
                 if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert {mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED} <= intervals
    assert rig.peer.received["PARAM_REQUEST_READ"]
    assert rig.link.vehicle.wp_speed_m_s == 2.0
    # In HOLD: not one setpoint.
    assert not rig.peer.received["SET_ATTITUDE_TARGET"]
    assert not rig.peer.received["SET_POSITION_TARGET_LOCAL_NED"]
    texts = [m.text for m in rig.peer.received["STATUSTEXT"]]
    assert any("ADVISORY" in t for t in texts)


@pytest.mark.slow  # seconds of real time on loopback
def test_guided_and_armed_commands_at_rate_with_right_fields(rig):
    rig.peer.mode, rig.peer.armed = GUIDED, True
    rig.spin(1.0)
    t0 = time.monotonic()
    rig.spin(1.5)
    msgs = [m for m, t in zip(rig.peer.received["SET_ATTITUDE_TARGET"],
                              rig.peer.t_received["SET_ATTITUDE_TARGET"], strict=True) if t >= t0]
    rate = len(msgs) / 1.5
    assert 7.0 <= rate <= 13.0, rate
    for m in msgs:
        assert (m.target_system, m.target_component) == (1, 1)
        assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)
        assert m.type_mask == MASK_ATTITUDE_THRUST
        assert 0.0 <= m.thrust <= 0.8 / 2.0 + 1e-6  # cruise 0.8 m/s over WP_SPEED 2
        assert abs(sum(q * q for q in m.q) - 1.0) < 1e-4
    assert max(m.thrust for m in msgs) > 0.1  # it is actually driving
    texts = [m.text for m in rig.peer.received["STATUSTEXT"]]
    assert any("COMMANDING" in t for t in texts)
    assert any("ROWS TRACKING" in t or "ROWS ACQUIRED" in t for t in texts)
    names = {m.name for m in rig.peer.received["NAMED_VALUE_FLOAT"]}
    assert {"xte", "hdg_err", "conf", "rows"} <= names


def test_disarm_stops_commanding(rig):
    rig.peer.mode, rig.peer.armed = GUIDED, True
    rig.spin_until_commanding()
    assert rig.peer.received["SET_ATTITUDE_TARGET"]
    rig.peer.armed = False
    rig.spin(0.4)
    t0 = time.monotonic()
    rig.spin(0.6)
    assert rig.peer.count("SET_ATTITUDE_TARGET", t0) == 0


@pytest.mark.slow  # seconds of real time on loopback
def test_rows_lost_sends_stop(rig, frames):
    rig.peer.mode, rig.peer.armed = GUIDED, True
    rig.spin_until_commanding()
    rig.comp.source = ImageFolderSource(frames / "water", fps=30, loop=True)
    rig.spin(1.2)  # lost after 0.5 s
    t0 = time.monotonic()
    rig.spin(0.8)
    late = [m for m, t in zip(rig.peer.received["SET_ATTITUDE_TARGET"],
                              rig.peer.t_received["SET_ATTITUDE_TARGET"], strict=True) if t >= t0]
    assert late and all(m.thrust == 0.0 for m in late)
    assert any("ROWS LOST" in m.text for m in rig.peer.received["STATUSTEXT"])


@pytest.mark.slow  # seconds of real time on loopback
def test_heartbeat_loss_stops_commanding_though_the_streams_flow(frames, tmp_path):
    r = Rig(frames, tmp_path, link_kw={"heartbeat_timeout_s": 1.5})
    try:
        r.peer.mode, r.peer.armed = GUIDED, True
        r.spin_until_commanding()
        assert r.peer.received["SET_ATTITUDE_TARGET"]
        r.peer.next_heartbeat_s = math.inf  # ATTITUDE and position go on
        t_stop = time.monotonic()
        r.spin(1.8)
        assert r.comp.link_state.value == "link_lost"
        assert r.link.vehicle.attitude_t_s > t_stop + 1.5  # the streams never stopped
        sent = r.peer.t_received["SET_ATTITUDE_TARGET"]
        assert sent[-1] - t_stop < 1.5 + 0.1  # heartbeat_timeout_s and a turn of the loop
    finally:
        r.close()


def test_dry_run_sends_no_guidance_at_all(frames, tmp_path):
    r = Rig(frames, tmp_path, dry_run=True)
    try:
        r.peer.mode, r.peer.armed = GUIDED, True
        r.spin(1.5)
        assert r.peer.received["HEARTBEAT"]
        assert not r.peer.received["SET_ATTITUDE_TARGET"]
        assert not r.peer.received["SET_POSITION_TARGET_LOCAL_NED"]
    finally:
        r.close()
    _, records = read_log(r.log_path)
    frames_ = [x for x in records if x["type"] == "frame"]
    assert frames_ and all(x["command"] is None for x in frames_)
    assert any(x["measurement"] for x in frames_)


@pytest.mark.parametrize(("output", "kind", "mask", "frame"),
                         [("turn-rate", "SET_ATTITUDE_TARGET", MASK_YAW_RATE_THRUST, None),
                          ("velocity", "SET_POSITION_TARGET_LOCAL_NED", MASK_VEL_YAW, 1),
                          ("px4", "SET_POSITION_TARGET_LOCAL_NED", MASK_VEL, 1)])
def test_other_outputs(frames, tmp_path, output, kind, mask, frame):
    px4 = output == "px4"
    r = Rig(frames, tmp_path, output=output,
            autopilot=mav.MAV_AUTOPILOT_PX4 if px4 else mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
            vehicle_type=mav.MAV_TYPE_GROUND_ROVER if px4 else mav.MAV_TYPE_SURFACE_BOAT)
    try:
        r.peer.mode, r.peer.armed = (PX4_OFFBOARD if px4 else GUIDED), True
        r.spin(1.2)
        msgs = r.peer.received[kind]
        assert msgs
        assert all(m.type_mask == mask for m in msgs)
        if frame is not None:
            assert all(m.coordinate_frame == frame for m in msgs)
            # Acceleration always ignored (ArduPilot rejects the message otherwise).
            assert all(m.type_mask & ACC_IGNORE == ACC_IGNORE for m in msgs)
    finally:
        r.close()


def test_log_records_every_frame_with_latency(rig):
    rig.peer.mode, rig.peer.armed = GUIDED, True
    rig.spin(1.5)
    rig.comp.shutdown()
    header, records = read_log(rig.log_path)
    assert header["version"] == 1
    frames_ = [x for x in records if x["type"] == "frame"]
    assert len(frames_) >= 20
    sent = [x["command"] for x in frames_ if x["command"]]
    assert sent and all(c["latency_ms"] >= 0 for c in sent if "latency_ms" in c)
    assert records[-1]["type"] == "end"


def _rover_rig(frames, tmp_path, **run_kw):
    return Rig(frames, tmp_path, autopilot=mav.MAV_AUTOPILOT_PX4,
               vehicle_type=mav.MAV_TYPE_GROUND_ROVER, **run_kw)


def test_px4_gets_zero_motion_until_offboard_then_steering_and_nothing_moves_after(
        frames, tmp_path):
    """PX4 accepts OFFBOARD only once setpoints stream: armed and not in OFFBOARD, the
    companion streams velocity 0 and nothing else; in OFFBOARD it steers (``auto``
    picks the px4 output); back out of OFFBOARD, motion stops at once."""
    r = _rover_rig(frames, tmp_path)
    try:
        r.peer.mode, r.peer.armed = PX4_LOITER, False
        r.spin(0.6)
        assert not r.peer.received["SET_POSITION_TARGET_LOCAL_NED"]  # disarmed: nothing
        r.peer.armed = True
        r.spin(1.2)
        primed = list(r.peer.received["SET_POSITION_TARGET_LOCAL_NED"])
        assert len(primed) >= 8  # about the command rate, 10 Hz: OFFBOARD can be engaged
        still = HOLD_HEADING_M_S + 1e-9  # a direction for the heading, no motion
        assert all(m.type_mask == MASK_VEL and math.hypot(m.vx, m.vy) <= still for m in primed)
        assert r.comp.link_state.value == "advisory"
        r.peer.mode = PX4_OFFBOARD
        r.spin(1.5)
        moving = [m for m in r.peer.received["SET_POSITION_TARGET_LOCAL_NED"][len(primed):]
                  if math.hypot(m.vx, m.vy) > 0.05]
        assert moving and all(m.type_mask == MASK_VEL and m.coordinate_frame == 1
                              for m in moving)
        assert not r.peer.received["SET_ATTITUDE_TARGET"]
        r.peer.mode = PX4_LOITER  # the operator takes the rover back
        r.spin(0.3)
        n = len(r.peer.received["SET_POSITION_TARGET_LOCAL_NED"])
        r.spin(1.0)
        after = r.peer.received["SET_POSITION_TARGET_LOCAL_NED"][n:]
        assert after and all(math.hypot(m.vx, m.vy) <= still for m in after)
    finally:
        r.close()


def test_an_output_px4_cannot_steer_by_is_refused_saying_so(frames, tmp_path):
    r = _rover_rig(frames, tmp_path, output="attitude")
    try:
        r.peer.mode, r.peer.armed = PX4_OFFBOARD, True
        r.spin(1.2)
        assert not r.peer.received["SET_ATTITUDE_TARGET"]
        assert not r.peer.received["SET_POSITION_TARGET_LOCAL_NED"]  # not even zero motion
        assert r.comp.link_state.value == "advisory"
        texts = [m.text for m in r.peer.received["STATUSTEXT"]]
        assert "PADDYPILOT ADVISORY (PX4 takes no attitude output)" in texts, texts
    finally:
        r.close()
