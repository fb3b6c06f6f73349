"""What the scenarios on PX4 SITL's SIH rover change in a boat's configuration."""

from paddypilot.guidance import CoverageConfig, GuidanceConfig
from paddypilot.sim.px4_sitl import (
    SIH_ROVER_MIN_SPEED_FRACTION,
    SIH_ROVER_SPEED_M_S,
    sih_rover_coverage,
    sih_rover_guidance,
)


def test_the_rover_turns_no_slower_than_it_moves_and_a_faster_turn_stands():
    floor = SIH_ROVER_SPEED_M_S * SIH_ROVER_MIN_SPEED_FRACTION
    assert CoverageConfig().turn_speed_m_s < floor  # a boat's turn: the rover creeps
    assert sih_rover_coverage(CoverageConfig()).turn_speed_m_s == floor
    faster = CoverageConfig(turn_speed_m_s=floor + 0.2)
    assert sih_rover_coverage(faster).turn_speed_m_s == floor + 0.2
    assert sih_rover_coverage(CoverageConfig()).turn_radius_m == CoverageConfig().turn_radius_m


def test_the_rover_steers_by_the_plain_line_of_sight_law():
    boat = GuidanceConfig()
    assert boat.los_lag_m > 0
    rover = sih_rover_guidance(boat)
    assert rover.los_lag_m == 0.0 and rover.los_lookahead_m == boat.los_lookahead_m
