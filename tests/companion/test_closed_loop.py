"""Short closed-loop runs: the whole stack against the simulated autopilot."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from paddypilot.companion.run_log import read_log
from paddypilot.sim.loopback import free_udp_port
from paddypilot.sim.scenario import Scenario, run_builtin, run_external

pytestmark = pytest.mark.integration  # closed loops of the whole stack (slow ones marked so)


@pytest.mark.slow
@pytest.mark.parametrize("level", ["weak", "moderate", "strong"])
def test_short_run_stays_in_lane_and_stops_at_the_end(level, tmp_path):
    s = run_builtin(Scenario(level=level, distance_m=5.0, seed=3), tmp_path)
    assert s["in_lane_fraction"] == 1.0, s
    assert s["reached_end"] and s["stopped_at_end"], s
    assert s["command_rate_hz"] >= 9.0
    assert s["detection_rate"] > 0.5
    _header, records = read_log(tmp_path / "run.jsonl")
    kinds = {r["command"]["kind"] for r in records if r.get("command")}
    assert "guidance" in kinds and (kinds & {"stop", "hold"})
    assert (tmp_path / "demo.png").exists()
    # The track the figures come from, one sample a row: the summary's worst
    # cross-track error is one of its samples (written to 0.1 mm).
    import csv
    with (tmp_path / "track.csv").open() as f:
        track = list(csv.DictReader(f))
    assert track and set(track[0]) >= {"t_s", "along_m", "xte_m", "guiding", "phase"}
    errors = [abs(float(r["xte_m"])) for r in track if r["guiding"] == "1"]
    assert min(abs(e - s["max_xte_all_m"]) for e in errors) < 6e-5


@pytest.mark.slow
@pytest.mark.parametrize("spacing_m", [0.2, 0.5])
def test_the_demo_follows_rows_of_another_spacing(spacing_m, tmp_path):
    """``demo --row-spacing``: the field, the companion's configured spacing and the start
    offset (a third of a lane) all follow it. From the default start, turned 8 deg away,
    the boat runs on outwards before its heading answers the helm: at 0.2 m the law that
    steers by where it is let it out past the half lane (94 % in lane); the law aims from
    where its course takes it (``los_lag_m``)."""
    r = subprocess.run([sys.executable, "-m", "paddypilot", "demo", "--distance", "5",
                        "--seed", "3", "--row-spacing", str(spacing_m), "--json",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["scenario"]["row_spacing_m"] == spacing_m
    assert s["scenario"]["start_offset_m"] == pytest.approx(spacing_m / 3)
    header, _records = read_log(tmp_path / "run.jsonl")
    assert header["guidance"]["row_spacing_m"] == spacing_m
    assert s["in_lane_fraction"] == 1.0, s
    assert s["rms_xte_m"] < 0.03, s
    assert s["reached_end"] and s["stopped_at_end"], s


def test_demo_refuses_a_row_spacing_it_cannot_simulate():
    r = subprocess.run([sys.executable, "-m", "paddypilot", "demo", "--row-spacing", "0.05"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "row_spacing_m must be in [0.1, 1.5] m" in r.stderr


@pytest.mark.parametrize(("side", "from_deg"), [("right", 100.0), ("left", 280.0),
                                               ("ahead", 10.0), ("behind", 190.0)])
def test_the_scenario_current_comes_from_where_it_says(side, from_deg):
    # Rows heading 10 deg: the twin's current and SITL's SIM_TIDE_DIR (where the water
    # comes from) agree.
    sc = Scenario(current_m_s=0.2, current_from=side)
    assert sc.disturbances(10.0).current_from_deg == pytest.approx(from_deg)
    assert sc.sitl_params(10.0)["SIM_TIDE_DIR"] == pytest.approx(from_deg)
    with pytest.raises(ValueError, match="current_from must be one of"):
        Scenario(current_from="below")


@pytest.mark.slow
def test_results_do_not_depend_on_the_speedup(tmp_path):
    fast = run_builtin(Scenario(distance_m=5.0, seed=5), tmp_path / "fast")
    slow = run_builtin(Scenario(distance_m=5.0, seed=5, speedup=3.0), tmp_path / "slow")
    assert slow["realtime_factor"] <= 3.3
    for key in ("rms_xte_m", "max_xte_all_m", "in_lane_fraction", "distance_m", "frames"):
        assert fast[key] == pytest.approx(slow[key], rel=1e-6, abs=1e-9), key


@pytest.mark.slow
def test_demo_against_an_external_autopilot_process(tmp_path):
    """``paddypilot sim`` in its own process (its simulated operator engages GUIDED from a
    ground-station link of its own), driven by ``demo --mavlink`` in real time."""
    root = Path(__file__).resolve().parents[2]
    port = free_udp_port()
    field = tmp_path / "field.toml"
    field.write_text("[field]\nrow_length_m = 60.0\nlevel = \"weak\"\n"
                     "[disturbances]\nwind_m_s = 0.0\nwave_amplitude_m = 0.0\n")
    sim = subprocess.Popen([sys.executable, "-m", "paddypilot", "sim", "--field", str(field),
                            "--mavlink", f"udpin:127.0.0.1:{port}", "--duration", "120",
                            "--engage"], cwd=root, stderr=subprocess.PIPE)
    try:
        s = run_external(Scenario(level="weak", distance_m=3.0, speed_m_s=1.0),
                         f"udpout:127.0.0.1:{port}", tmp_path / "ext", wait_s=20)
    finally:
        sim.terminate()
        sim.wait(10)
    assert s["autopilot"].startswith("udpout")
    assert s["in_lane_fraction"] == 1.0, s
    assert s["reached_end"], s
    json.dumps(s)
