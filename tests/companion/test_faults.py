"""Faults a vehicle meets in a field, injected for real: link loss and restarts, garbage
on the wire, floods, hostile peers, wrong signing keys, bad frames, a full disk."""

import itertools
import os
import socket
import time
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from paddypilot.companion.link import LinkConfig, MavLink
from paddypilot.companion.run import Companion, RunConfig
from paddypilot.companion.run_log import RunLog, read_log
from paddypilot.companion.sources import FrameError, ImageFolderSource, normalise_frame
from paddypilot.guidance import GuidanceConfig
from paddypilot.sim.world import synthetic_camera
from tests.mavpeer import GUIDED, HOLD, AutopilotPeer, Rig, free_udp_port, mav, mavutil


@pytest.fixture
def rig(frames, tmp_path):
    r = Rig(frames, tmp_path)
    yield r
    r.close()


def companion_address(rig) -> tuple[str, int]:
    return rig.link._conn.port.getsockname()


def _statustexts(peer) -> list[str]:
    return [m.text for m in peer.received["STATUSTEXT"]]


def guided_and_flowing(rig):
    rig.peer.mode, rig.peer.armed = GUIDED, True
    rig.spin_until_commanding()
    assert rig.peer.received["SET_ATTITUDE_TARGET"]


@pytest.mark.slow
def test_total_silence_stops_commanding_within_1_5_s(rig):
    guided_and_flowing(rig)
    rig.peer.alive = False
    t_dead = time.monotonic()
    last = t_dead
    while time.monotonic() - t_dead < 2.5:
        rig.spin(0.02)
        if rig.peer.count("SET_ATTITUDE_TARGET", last) > 0:
            last = rig.peer.t_received["SET_ATTITUDE_TARGET"][-1]
    assert last - t_dead < 1.5


@pytest.mark.slow  # seconds of real time on loopback
def test_a_pause_of_the_autopilots_stream_sends_nothing_into_the_gap(rig):
    """An autopilot that reboots goes quiet first: setpoints stop after ``quiet_s``
    (0.5 s), long before the link is declared lost, and resume when it speaks again."""
    guided_and_flowing(rig)
    rig.peer.alive = False
    t_quiet = time.monotonic()
    rig.spin(0.9)  # under silence_timeout_s (1.2 s): the link is not lost yet
    assert rig.comp.link_state.value == "commanding"
    sent = rig.peer.t_received["SET_ATTITUDE_TARGET"]
    assert sent[-1] - t_quiet < 0.5 + 0.1  # quiet_s and a turn of the loop
    rig.peer.alive = True
    t_back = time.monotonic()
    rig.spin(0.5)
    assert rig.peer.count("SET_ATTITUDE_TARGET", t_back) > 0
    assert not any("LINK LOST" in t for t in _statustexts(rig.peer))


@pytest.mark.slow  # seconds of real time on loopback
def test_an_autopilot_that_streams_again_before_it_heartbeats_is_not_commanded(rig):
    """A rebooted ArduPilot may stream before its first heartbeat (SITL did, 1.6 s
    after a restart, while GUIDED and armed were 1.7 s old): what it said before it went
    quiet is not its word now. Nothing goes out, and the link is not announced as
    commanding, until a heartbeat says so."""
    guided_and_flowing(rig)
    rig.peer.alive = False
    rig.spin(1.3)  # quiet past silence_timeout_s (1.2 s): link lost
    assert rig.comp.link_state.value == "link_lost"
    rig.peer.mode, rig.peer.armed = 0, False  # rebooted: MANUAL, disarmed
    rig.peer.alive = True
    t_back = time.monotonic()
    rig.peer.next_heartbeat_s = t_back + 0.6  # streams first
    rig.spin(0.5)
    assert rig.link.vehicle.attitude_t_s > t_back  # it was heard
    assert rig.link.vehicle.armed  # and the old heartbeat still stands, unrenewed
    assert rig.peer.count("SET_ATTITUDE_TARGET", t_back) == 0
    assert rig.comp.link_state.value == "link_lost"  # not "commanding" on old news
    rig.spin(0.5)  # its heartbeat: MANUAL, disarmed
    assert rig.comp.link_state.value == "advisory"
    assert rig.peer.count("SET_ATTITUDE_TARGET", t_back) == 0
    rig.peer.mode, rig.peer.armed = GUIDED, True  # the operator re-engages
    t_engaged = time.monotonic()
    rig.spin(0.6)
    assert rig.peer.count("SET_ATTITUDE_TARGET", t_engaged) > 0


@pytest.mark.slow
def test_autopilot_restart_relearns_ids_and_waits_for_guided(rig, frames):
    guided_and_flowing(rig)
    port = rig.peer.conn.port.getsockname()[1]
    rig.peer.close()
    end = time.monotonic() + 3.5  # the old autopilot is gone: link lost
    while time.monotonic() < end:
        rig.comp.step(frame_timeout_s=0.002)
    assert rig.comp.link_state.value == "link_lost"
    rig.peer = AutopilotPeer(port, system_id=2)  # restarted, as another system id, MANUAL
    rig.peer.mode, rig.peer.armed = 0, False
    rig.spin(1.5)
    assert rig.link.vehicle.system_id == 2
    assert not rig.peer.received["SET_ATTITUDE_TARGET"]  # not before GUIDED and armed
    rig.peer.mode, rig.peer.armed = GUIDED, True
    rig.spin(1.0)
    msgs = rig.peer.received["SET_ATTITUDE_TARGET"]
    assert msgs and all(m.target_system == 2 for m in msgs)
    hb = rig.peer.received["HEARTBEAT"][-1]
    assert hb.get_srcSystem() == 2  # the companion speaks as part of the new system


def _interval_requests(peer) -> int:
    return sum(1 for m in peer.received["COMMAND_LONG"]
               if m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL)


def test_a_rebooted_autopilot_is_asked_for_its_streams_again(rig):
    guided_and_flowing(rig)
    asked = _interval_requests(rig.peer)
    assert asked > 0
    rig.spin(0.5)
    assert _interval_requests(rig.peer) == asked  # once per autopilot, not every turn
    rig.peer.booted_s = time.monotonic()  # its boot clock starts again from zero
    rig.spin(0.5)
    assert _interval_requests(rig.peer) >= 2 * asked
    assert rig.link.stats["autopilot_rebooted"] == 1


@pytest.mark.slow
def test_garbage_bad_crc_and_truncated_frames_are_survived_and_counted(rig):
    guided_and_flowing(rig)
    rng = np.random.default_rng(0)
    good = rig.peer.conn.mav.heartbeat_encode(mav.MAV_TYPE_SURFACE_BOAT,
                                              mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 129, GUIDED, 4)
    packet = bytearray(good.pack(rig.peer.conn.mav))
    for _ in range(200):
        kind = rng.integers(3)
        if kind == 0:
            junk = rng.integers(0, 256, rng.integers(1, 300)).astype(np.uint8).tobytes()
        elif kind == 1:
            bad = bytearray(packet)
            bad[-1] ^= 0xFF  # bad CRC
            junk = bytes(bad)
        else:
            junk = bytes(packet[: rng.integers(1, len(packet))])  # truncated
        rig.peer.conn.write(junk)
        rig.spin(0.002)
    # Still guiding: the next ten commands go out and all of them arrive. Counted in
    # commands, not per second, so that a loaded host slows the test, not fails it.
    t0 = time.monotonic()
    sent_before = rig.comp.commander.counts.commands
    end = t0 + 10.0
    while rig.comp.commander.counts.commands < sent_before + 10 and time.monotonic() < end:
        rig.spin(0.02)
    rig.spin(0.05)  # the last one's way over loopback
    sent = rig.comp.commander.counts.commands - sent_before
    assert rig.link.stats["bad_data"] + rig.link.stats["bad_data_msgs"] > 0
    assert sent >= 10
    assert rig.comp.link_state.value == "commanding"
    assert rig.peer.count("SET_ATTITUDE_TARGET", t0) >= sent


@pytest.mark.slow
def _bare_receive_s(n_messages: int, rounds: int = 10) -> float:
    """What pymavlink alone takes to receive ``n_messages`` DEBUG messages over loopback
    UDP (median over rounds, per message times ``n_messages``): the flood's own cost on
    this machine now, which no companion can go below."""
    port = free_udp_port()
    rx = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    tx = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                    source_component=1)
    per_message = []
    try:
        for _ in range(rounds):
            for _ in range(n_messages):
                tx.mav.debug_send(0, 1, 1.0)
            time.sleep(0.01)
            t, n = time.perf_counter(), 0
            while rx.recv_msg() is not None:
                n += 1
            if n:
                per_message.append((time.perf_counter() - t) / n)
    finally:
        rx.close()
        tx.close()
    return float(np.median(per_message)) * n_messages


@pytest.mark.slow  # seconds of real time on loopback
def test_flood_of_unrelated_messages_keeps_the_loop_responsive(rig):
    """300 unrelated messages a turn cost the loop no more than receiving them costs
    pymavlink itself (both measured in the same run: the turn's own cost, and the
    parsing, are the machine's)."""
    guided_and_flowing(rig)

    def turns(flood: int) -> list[float]:
        durations = []
        for _ in range(40):
            time.sleep(0.04)  # a frame of the 30 fps folder is due at every turn
            for _ in range(flood):
                rig.peer.conn.mav.debug_send(0, 1, 1.0)
            t = time.perf_counter()
            rig.comp.step(0.0)
            durations.append(time.perf_counter() - t)
            rig.peer.pump()
        return durations

    quiet, flooded = turns(0), turns(300)
    parse_s = _bare_receive_s(300)
    assert max(flooded) < 0.25
    # The flood's cost in the loop: pymavlink's own receiving of it, with a margin for a
    # busy machine, and nothing per message on top.
    added = np.median(flooded) - np.median(quiet)
    assert added < 1.5 * parse_s + 0.005, (np.median(quiet), np.median(flooded), parse_s)


@pytest.mark.slow
def test_hostile_peer_claiming_guided_is_ignored(rig):
    rig.peer.mode, rig.peer.armed = HOLD, True  # the real autopilot holds
    rig.spin(1.0)
    hostile = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mavlink = mavutil.mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    hb = mavlink.heartbeat_encode(mav.MAV_TYPE_SURFACE_BOAT, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                  mav.MAV_MODE_FLAG_SAFETY_ARMED | 1, GUIDED, 4).pack(mavlink)
    for _ in range(30):
        hostile.sendto(hb, companion_address(rig))
        rig.spin(0.05)
    hostile.close()
    assert not rig.peer.received["SET_ATTITUDE_TARGET"]
    assert rig.link.vehicle.system_id == 1
    assert rig.link.stats["foreign_heartbeats"] > 0


@pytest.mark.integration
@pytest.mark.parametrize("vehicle_type, custom_mode", [
    (mav.MAV_TYPE_QUADROTOR, GUIDED),  # Rover's GUIDED number is Copter's AUTOTUNE
    pytest.param(mav.MAV_TYPE_QUADROTOR, 4, marks=pytest.mark.slow),  # Copter's GUIDED
    pytest.param(mav.MAV_TYPE_FIXED_WING, GUIDED, marks=pytest.mark.slow)])
def test_a_copter_or_plane_autopilot_is_never_commanded(frames, tmp_path, vehicle_type,
                                                         custom_mode):
    rig = Rig(frames, tmp_path, vehicle_type=vehicle_type)
    try:
        rig.peer.mode, rig.peer.armed = custom_mode, True
        rig.spin(1.5)
        assert rig.link.vehicle.heartbeats > 2
        assert not rig.peer.received["SET_ATTITUDE_TARGET"]
        assert rig.comp.link_state.value == "advisory"
        name = "quadrotor" if vehicle_type == mav.MAV_TYPE_QUADROTOR else "fixed_wing"
        assert f"PADDYPILOT ADVISORY (wrong vehicle {name})" in \
            _statustexts(rig.peer)
    finally:
        rig.close()


@pytest.mark.slow
def test_copter_heartbeats_under_the_boats_ids_stop_commanding_until_they_end(rig):
    guided_and_flowing(rig)
    impostor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mavlink = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                  mav.MAV_MODE_FLAG_SAFETY_ARMED | 1, GUIDED, 4).pack(mavlink)
    impostor.sendto(hb, companion_address(rig))
    t_hb = time.monotonic()
    rig.spin(0.3)
    stopped = time.monotonic()
    for _ in range(20):  # one copter heartbeat a second among the boat's, for 2 s
        if time.monotonic() - t_hb >= 1.0:
            impostor.sendto(hb, companion_address(rig))
            t_hb = time.monotonic()
        rig.spin(0.1)
    impostor.close()
    assert rig.peer.count("SET_ATTITUDE_TARGET", stopped) == 0
    assert any("wrong vehicle quadrotor" in t for t in _statustexts(rig.peer))
    assert rig.link.stats["wrong_vehicle_heartbeats"] >= 2
    quiet = time.monotonic()
    rig.spin(4.0)  # the copter silent for the heartbeat timeout: the boat alone again
    assert rig.peer.count("SET_ATTITUDE_TARGET", quiet) > 0
    assert rig.peer.received["SET_ATTITUDE_TARGET"][-1].target_system == 1


@pytest.mark.integration
@pytest.mark.slow
def test_a_boat_heard_beside_a_copter_learned_first_is_the_one_followed(frames, tmp_path):
    rig = Rig(frames, tmp_path, vehicle_type=mav.MAV_TYPE_QUADROTOR)
    try:
        rig.peer.mode, rig.peer.armed = GUIDED, True
        rig.spin(0.6)
        assert rig.link.vehicle.vehicle_type == mav.MAV_TYPE_QUADROTOR
        boat = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        mavlink = mavutil.mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
        hb = mavlink.heartbeat_encode(mav.MAV_TYPE_SURFACE_BOAT,
                                      mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, HOLD, 4).pack(mavlink)
        for _ in range(5):
            boat.sendto(hb, companion_address(rig))
            rig.spin(0.2)
        boat.close()
        assert rig.link.vehicle.system_id == 7
        assert rig.link.vehicle.vehicle_type == mav.MAV_TYPE_SURFACE_BOAT
        assert not rig.peer.received["SET_ATTITUDE_TARGET"]  # the copter: never
    finally:
        rig.close()


@pytest.mark.integration
@pytest.mark.slow
def test_signing_wrong_key_and_unsigned_are_ignored(frames, tmp_path):
    key = bytes(range(32))
    for peer_key, accepted in ((key, True), (bytes(32), False), (None, False)):
        port = free_udp_port()
        peer = AutopilotPeer(port, signing_key=peer_key)
        link = MavLink(LinkConfig(connection=f"udpout:127.0.0.1:{port}",
                                  signing_key_hex=key.hex()))
        try:
            peer.mode, peer.armed = GUIDED, True
            end = time.monotonic() + 1.2
            while time.monotonic() < end:
                link.poll()
                link.send_heartbeat()
                peer.pump(0.02)
            assert (link.vehicle.system_id == 1) is accepted, peer_key
            if not accepted:
                assert link.signing_rejected() > 0
            else:  # our own messages go out signed
                assert all(m.get_signed() for m in peer.received["HEARTBEAT"])
        finally:
            link.close()
            peer.close()


# -- camera faults ------------------------------------------------------------------------------
@pytest.mark.parametrize(("img", "shape"), [
    (np.zeros((48, 64), np.uint8), (48, 64, 3)),
    (np.zeros((48, 64, 1), np.uint8), (48, 64, 3)),
    (np.zeros((48, 64, 4), np.uint8), (48, 64, 3)),
    (np.full((48, 64, 3), 65535, np.uint16), (48, 64, 3)),
])
def test_convertible_frames_are_converted(img, shape):
    out = normalise_frame(img)
    assert out.shape == shape and out.dtype == np.uint8


@pytest.mark.parametrize(("img", "reason"), [
    (np.zeros((0, 0, 3), np.uint8), "empty"),
    (None, "empty"),
    (np.full((4, 4, 3), np.nan, np.float32), "non_finite"),
    (np.zeros((4, 4, 2), np.uint8), "bad_channels"),
    (np.zeros((4, 4, 3), np.int64), "bad_dtype"),
])
def test_unusable_frames_give_a_reason(img, reason):
    with pytest.raises(FrameError) as e:
        normalise_frame(img)
    assert e.value.reason == reason


def test_wrong_size_against_the_camera(tmp_path):
    with pytest.raises(FrameError, match="wrong_size"):
        normalise_frame(np.zeros((10, 10, 3), np.uint8), (640, 480))


def test_frames_of_another_shape_and_reversed_time_are_counted(frames, tmp_path):
    import cv2

    odd = tmp_path / "odd"
    odd.mkdir()
    cv2.imwrite(str(odd / "a.png"), np.zeros((100, 400, 3), np.uint8))  # 4:1, not 4:3
    cv2.imwrite(str(odd / "b.png"), np.zeros((480, 640, 3), np.uint8))  # all black
    cv2.imwrite(str(odd / "c.png"), np.full((480, 640, 3), 255, np.uint8))  # all white
    g = np.zeros((480, 640, 3), np.uint8)
    g[..., 1] = 255
    cv2.imwrite(str(odd / "d.png"), g)  # all green
    link_cfg = LinkConfig(connection=f"udpout:127.0.0.1:{free_udp_port()}")
    link = MavLink(link_cfg)
    # Calibrated intrinsics (not a field of view alone, which fits any frame size).
    calibrated = replace(synthetic_camera(), hfov_deg=None)
    comp = Companion(RunConfig(link=link_cfg, dry_run=True),
                     ImageFolderSource(odd, fps=0), link, calibrated,
                     guidance=GuidanceConfig(lost_after_s=0.2))
    while comp.step(0.0):
        pass
    assert comp.counters.rejected_frames == 1
    assert comp.counters.frames == 3
    assert comp.last_output is not None and not comp.last_output.estimate.valid
    comp.shutdown()


def test_full_disk_is_reported_and_counted_not_raised():
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full here")
    log = RunLog("/dev/full", {"x": 1}, fsync_interval_s=0.0)
    assert log.write({"type": "frame"}) is False
    assert log.write_errors >= 2 and log.last_error
    log.close()


# -- safety invariants ------------------------------------------------------------------------
EVENTS = st.lists(st.sampled_from(["guided", "hold", "arm", "disarm", "rows", "water",
                                   "link_down", "link_up"]), min_size=4, max_size=10)


@pytest.mark.integration
@settings(max_examples=8, deadline=None, suppress_health_check=list(HealthCheck))
@given(EVENTS)
@pytest.mark.slow
def test_never_commands_outside_guided_armed_and_stops_on_loss(frames, tmp_path_factory,
                                                               events):
    r = Rig(frames, tmp_path_factory.mktemp("prop"))
    timeline = []  # (time, allowed, how long the companion may take to notice)
    try:
        for ev in events:
            if ev == "guided":
                r.peer.mode = GUIDED
            elif ev == "hold":
                r.peer.mode = HOLD
            elif ev in ("arm", "disarm"):
                r.peer.armed = ev == "arm"
            elif ev in ("rows", "water"):
                r.comp.source = ImageFolderSource(frames / ev, fps=30, loop=True)
            else:
                r.peer.alive = ev == "link_up"
            allowed = r.peer.mode == GUIDED and r.peer.armed and r.peer.alive
            # A mode or arm change shows in the next 5 Hz heartbeat; a dead link within
            # the 1.2 s silence timeout (issue: commanding stops within 1.5 s).
            react_s = 1.5 if ev == "link_down" else 0.35
            timeline.append((time.monotonic(), allowed, react_s))
            r.spin(0.6)
    finally:
        r.close()
    for t_msg in r.peer.t_received["SET_ATTITUDE_TARGET"]:
        before = [(t, a, dt) for t, a, dt in timeline if t <= t_msg]
        assert before, events
        if before[-1][1]:
            continue  # allowed now
        # Forbidden now: since the event that made it so (the last allowed -> forbidden
        # step; later events changed nothing), only that event's reaction time may pass.
        j = len(before) - 1
        while j > 0 and not before[j - 1][1]:
            j -= 1
        assert j > 0, (events, "sent before commanding was ever allowed")
        t_forbid, _, react_s = before[j]
        assert t_msg - t_forbid <= react_s, (events, t_msg - t_forbid)
    # Rows declared lost while commanding: the next command, within one command period
    # (0.1 s) plus a frame, is a stop. (Not while the autopilot is away: the log says
    # "commanding" until the 1.2 s silence timeout, but nothing goes into 0.5 s of
    # silence, a stop neither; what went out then is checked above.)
    _, records = read_log(r.log_path)
    frames_ = [x for x in records if x.get("type") == "frame"]
    for prev, cur in itertools.pairwise(frames_):
        allowed_then = [a for t, a, _ in timeline if t <= cur["t_capture_s"]]
        if cur["estimate"]["state"] == "lost" and prev["estimate"]["state"] != "lost" \
                and cur["link"] == "commanding" and allowed_then and allowed_then[-1]:
            after = [x for x in frames_ if cur["t_capture_s"] <= x["t_capture_s"] <=
                     cur["t_capture_s"] + 0.1 + 0.04 and x["command"]]
            assert after and after[0]["command"]["kind"] in ("stop", "hold"), events


@pytest.fixture(scope="module")
def fuzz_link():
    """One link on a socket for every fuzzed stream (not one socket per example)."""
    port = free_udp_port()
    link = MavLink(LinkConfig(connection=f"udpin:127.0.0.1:{port}"))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield link, tx, port
    tx.close()
    link.close()


@pytest.mark.integration
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.lists(st.one_of(st.binary(max_size=300),
                          st.tuples(st.integers(0, 200), st.integers(0, 255))),
                min_size=1, max_size=20))
def test_fuzzed_byte_streams_never_raise_out_of_the_link(fuzz_link, chunks):
    """Random bytes and mutated real packets into the receive path: nothing escapes, and
    the link still reads the next good heartbeat and attitude after them."""
    link, tx, port = fuzz_link
    m = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytearray(m.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(m) +
                     m.heartbeat_encode(11, 3, 129, 15, 4).pack(m))
    for c in chunks:
        if isinstance(c, tuple):
            pos, val = c
            data = bytearray(good)
            data[pos % len(data)] = val
            data = bytes(data)
        else:
            data = c
        tx.sendto(data, ("127.0.0.1", port))
        link.poll()
    # The autopilot's next messages (it sends them over and over: a garbage frame may
    # swallow the first as its own payload) are read again.
    before = link.vehicle.last_heartbeat_s
    good_again = m.heartbeat_encode(11, 3, 129, 15, 4).pack(m)
    for _ in range(20):
        tx.sendto(good_again, ("127.0.0.1", port))
        time.sleep(0.005)
        link.poll()
        if link.vehicle.last_heartbeat_s not in (None, before):
            break
    assert link.vehicle.last_heartbeat_s not in (None, before)
