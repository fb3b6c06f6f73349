"""The serial line of the SITL tests: two real ttys, MAVLink across, at the baud's pace."""

import time

from paddypilot.mavlink import mav, mavutil
from paddypilot.sim.serial_pair import SerialPair


def test_mavlink_crosses_both_ways_over_real_ttys():
    with SerialPair(115200) as line:
        autopilot = mavutil.mavlink_connection(line.autopilot_path, baud=115200,
                                               source_system=1, source_component=1)
        companion = mavutil.mavlink_connection(f"{line.companion_path},115200",
                                               source_system=1, source_component=191)
        try:
            autopilot.mav.heartbeat_send(mav.MAV_TYPE_SURFACE_BOAT,
                                         mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
            hb = companion.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
            assert hb is not None and hb.type == mav.MAV_TYPE_SURFACE_BOAT
            companion.mav.statustext_send(mav.MAV_SEVERITY_INFO, b"PADDYPILOT TEST")
            text = autopilot.recv_match(type="STATUSTEXT", blocking=True, timeout=3)
            assert text is not None and text.text == "PADDYPILOT TEST"
        finally:
            autopilot.close()
            companion.close()


def test_the_line_carries_no_more_than_its_baud():
    baud = 9600  # 960 bytes/s at 8N1
    with SerialPair(baud) as line:
        with open(line.autopilot_path, "wb", buffering=0) as tx, \
                open(line.companion_path, "rb", buffering=0) as rx:
            t0 = time.monotonic()
            tx.write(bytes(960))
            got = 0
            while got < 960:
                got += len(rx.read(960 - got))
            elapsed = time.monotonic() - t0
    assert elapsed >= 0.9, elapsed  # a second of wire time, not a memcpy
    assert line.bytes_relayed["to_companion"] == 960
