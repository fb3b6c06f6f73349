"""A field pass on the built-in twin: two lanes in closed loop, and the turn's faults,
each ending in hold with the ground station told (STATUSTEXT through the autopilot)."""

from dataclasses import replace

import pytest

from paddypilot.companion.run import LinkState
from paddypilot.companion.run_log import read_log
from paddypilot.guidance import CoverageConfig
from paddypilot.guidance.types import Phase
from paddypilot.sim.scenario import BuiltinWorld, Scenario, run_builtin

pytestmark = pytest.mark.integration  # closed loops of the whole stack (slow ones marked so)


@pytest.mark.slow
def test_two_lanes_in_closed_loop(tmp_path):
    s = run_builtin(Scenario(distance_m=6.0, lanes=2, seed=2), tmp_path)
    assert s["lanes_completed"] == 2 and s["turns"] == 1, s
    assert s["wrong_lane_entries"] == 0
    assert s["pass_phase"] == "done"
    for lane in s["lanes"]:
        assert lane["in_lane_fraction"] == 1.0, s["lanes"]
        assert lane["followed_m"] >= 0.7 * 6.0, s["lanes"]  # not cut short
    assert s["reached_end"] and s["stopped_at_end"], s
    assert 10.0 < s["turn_time_s"][0] < 60.0
    _header, records = read_log(tmp_path / "run.jsonl")
    phases = [r["phase"] for r in records if r.get("type") == "frame"]
    for p in ("following", "headland", "turning", "entering", "done"):
        assert p in phases
    assert {r["lane"] for r in records if r.get("type") == "frame"} == {0, 1}
    # What the ground station was told, as the log keeps it: each phase once, and not
    # buried under row-state chatter from the turn (rows out of sight or askew there).
    said = [r["text"] for r in records if r.get("type") == "status"]
    for text in ("PADDYPILOT LANE 1/2: HEADLAND", "PADDYPILOT LANE 1/2: TURNING",
                 "PADDYPILOT LANE 1/2: ENTERING", "PADDYPILOT LANE 2/2: FOLLOWING",
                 "PADDYPILOT FIELD DONE: 2 LANES"):
        assert said.count(text) == 1, said
    assert len(said) <= 15, said


def _world_at_the_turn(tmp_path, **coverage):
    """A two-lane scenario run until the pass has left the first lane's rows."""
    sc = Scenario(distance_m=4.0, lanes=2, seed=4)
    world = BuiltinWorld(sc, tmp_path, coverage=replace(sc.coverage(), **coverage))
    while world.comp.link_state is not LinkState.COMMANDING:
        world.hold_at_start()
        world.tick()
    while world.comp.field_pass.phase is Phase.FOLLOWING:
        world.tick()
        assert world.clock.now() < 60.0, "never reached the end of the rows"
    return world


def _held(world, limit_s, each_tick=lambda: None):
    fp = world.comp.field_pass
    end = world.clock.now() + limit_s
    while fp.phase is not Phase.HELD and world.clock.now() < end:
        each_tick()
        world.tick()
    for _ in range(300):  # 3 s more: braked, the telemetry through to the ground station
        each_tick()
        world.tick()
    texts = world.operator.vehicle.statustexts
    return fp, texts


def _stopped(world):
    vn, ve = world.sim.boat.velocity_ne
    return (vn * vn + ve * ve) ** 0.5 < 0.1


@pytest.mark.slow
def test_a_stale_position_in_the_turn_holds_and_tells_the_ground_station(tmp_path):
    world = _world_at_the_turn(tmp_path)
    try:
        world.sim._msg_local_position_ned = lambda: None  # its position stops coming
        fp, texts = _held(world, 10.0)
        assert fp.phase is Phase.HELD and "position stale" in fp.reason
        assert any("PASS HELD" in t and "POSITION STALE" in t for t in texts), texts
        assert _stopped(world)
    finally:
        world.close()


@pytest.mark.slow
def test_a_plain_gps_holds_at_the_lanes_end_and_tells_the_ground_station(tmp_path):
    """Which lane is next rests on the position over the turn: with a plain GPS (fix
    3D, the twin's GPS_RAW_INT) the pass does not turn into a lane it cannot tell from
    its neighbours, but stops at the end of the first one's rows."""
    sc = Scenario(distance_m=4.0, lanes=2, seed=4)
    world = BuiltinWorld(sc, tmp_path, coverage=sc.coverage())
    try:
        world.sim.gps_fix_type = 3
        fp = world.comp.field_pass
        while fp.phase is Phase.FOLLOWING:
            if world.comp.link_state is not LinkState.COMMANDING:
                world.hold_at_start()
            world.tick()
            assert world.clock.now() < 60.0, "never reached the end of the rows"
        fp, texts = _held(world, 1.0)
        assert fp.phase is Phase.HELD and fp.reason.startswith("GPS 3D, not RTK fixed"), \
            fp.reason
        assert fp.lane == 0 and fp.turns[-1].outcome == fp.reason
        assert any("PASS HELD IN LANE 1/2: GPS 3D, NOT RTK" in t for t in texts), texts
        assert "PADDYPILOT GPS 3D: TURNS NEED RTK FIXED" in texts, texts  # as it set out
        assert _stopped(world)
    finally:
        world.close()


@pytest.mark.slow
def test_rows_missing_in_the_new_lane_hold_and_tell_the_ground_station(tmp_path):
    world = _world_at_the_turn(tmp_path)
    try:
        world.camera.stall(120.0)  # nothing seen from here on: no rows in the new lane
        fp, texts = _held(world, 80.0)
        assert fp.reason == "rows not found in lane 2", fp.reason
        assert any("ROWS NOT FOUND IN LANE 2" in t for t in texts), texts
        assert _stopped(world)
    finally:
        world.close()


@pytest.mark.slow
def test_a_turn_that_overruns_holds_and_tells_the_ground_station(tmp_path):
    world = _world_at_the_turn(tmp_path, overrun_factor=1.0, overrun_slack_s=1.0)
    try:
        stuck = replace(world.sim.boat.s)

        def aground():  # the boat goes nowhere (caught in weed), whatever it is told
            world.sim.boat.s = replace(stuck)

        fp, texts = _held(world, 60.0, aground)
        assert fp.reason == "turn overran", fp.reason
        assert any("TURN OVERRAN" in t for t in texts), texts
    finally:
        world.close()


@pytest.mark.slow
def test_an_operator_taking_over_in_the_turn_ends_the_pass(tmp_path):
    world = _world_at_the_turn(tmp_path)
    try:
        from paddypilot.mavlink import ROVER_HOLD

        assert world.comp.counters.commands > 0  # the turn was being steered
        world.engage = False
        world.operator.set_mode(ROVER_HOLD)
        for _ in range(200):
            world.tick()
        fp = world.comp.field_pass
        assert fp.phase is Phase.ENDED and fp.reason == "operator took over"
        assert any("PASS ENDED" in t for t in world.operator.vehicle.statustexts)
        # Nothing more is sent to a vehicle in HOLD once the companion knows it: neither
        # counted by the companion nor received by the autopilot.
        sent = world.comp.counters.commands + world.comp.counters.stops
        outside = world.sim.stats["setpoint_outside_guided"]
        for _ in range(100):
            world.tick()
        assert world.comp.counters.commands + world.comp.counters.stops == sent
        assert world.sim.stats["setpoint_outside_guided"] == outside, world.sim.stats
    finally:
        world.close()


def test_a_headland_too_short_is_refused_before_anything_starts():
    with pytest.raises(ValueError, match="headland"):
        Scenario(lanes=2, headland_m=2.0)
    with pytest.raises(ValueError, match="headland"):
        CoverageConfig(lanes=2, headland_m=2.0).check_fits(0.3)


@pytest.mark.slow
@pytest.mark.parametrize("side, seed", [("right", 1), ("left", 1), ("left", 3)])
def test_rows_0_2_m_apart_in_a_current_every_planned_lane_is_entered(side, seed, tmp_path):
    # Half a lane is 10 cm; the twin's EKF wanders off the truth as SITL's does (p95
    # about 5 cm over a pass), and the water carries the boat across the rows in the
    # turns: the next lane must still come from what the camera sees, never the
    # position alone. (SITL, the same rows and current, 8 passes of 4 lanes with seeds 2
    # and 3: every lane entered as planned; two third lanes 97.2 and 99.0 % in lane.)
    # With seed 3 from the left the boat drifts over a row before it makes way and
    # follows the lane it drifted into: the next lane is planned from that one.
    s = run_builtin(Scenario(distance_m=8.0, lanes=3, row_spacing_m=0.2, current_m_s=0.1,
                             current_from=side, seed=seed), tmp_path)
    assert s["lanes_completed"] == 3 and s["wrong_lane_entries"] == 0, s["turn_log"]
    assert s["estimate_error_m"]["p95"] >= 0.02  # the drift is there
    for lane in s["lanes"]:
        assert lane["in_lane_fraction"] == 1.0, s["lanes"]
        assert lane["rms_xte_m"] <= 0.05 and lane["max_xte_m"] <= 0.10, s["lanes"]
    assert s["pass_phase"] == "done"
