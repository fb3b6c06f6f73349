import pytest

from paddypilot.sim.sitl import parse_sim_params


def test_sitl_params_take_the_simulated_world_only_and_say_what_is_wrong():
    assert parse_sim_params(["SIM_WIND_SPD=0", "SIM_TIDE_DIR=90.5"]) == {
        "SIM_WIND_SPD": 0.0, "SIM_TIDE_DIR": 90.5}
    with pytest.raises(ValueError, match=r"never the vehicle.s settings.*WP_SPEED"):
        parse_sim_params(["WP_SPEED=2"])
    with pytest.raises(ValueError, match="'SIM_WIND_SPD=fast': not a number"):
        parse_sim_params(["SIM_WIND_SPD=fast"])
