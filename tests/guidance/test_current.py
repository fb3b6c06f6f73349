import math

import numpy as np
import pytest

from paddypilot.guidance.current import CurrentObserver


def observer() -> CurrentObserver:
    return CurrentObserver(xte_noise_m=0.02, sway_noise_m_s=0.03, current_walk_m_s=0.02,
                           lane_jump_m=0.15)


def simulate(current, heading_err_deg, t_end_s=20.0, dt=0.1, speed=0.8, noise_m=0.01,
             seed=0):
    """A boat's cross-track error from de/dt = u sin(h) - c, measured with noise."""
    rng = np.random.default_rng(seed)
    obs, e, out = observer(), 0.0, []
    for k in range(int(t_end_s / dt)):
        t = k * dt
        h = heading_err_deg(t)
        out.append((t, obs.update(t, e + rng.normal(0, noise_m), h, speed)))
        e += (speed * math.sin(math.radians(h)) - current(t)) * dt
    return np.array(out)


def test_a_swinging_boat_in_still_water_is_no_current():
    # +-20 deg of heading swing, period 6 s: the cross-track error swings by +-0.4 m; a
    # rate fitted over a window would lag it and read up to ~0.1 m/s of current.
    a = simulate(lambda t: 0.0, lambda t: 20.0 * math.sin(2 * math.pi * t / 6.0))
    assert np.abs(a[a[:, 0] > 2.0, 1]).max() < 0.03


def test_a_current_that_sets_in_is_followed_within_seconds():
    a = simulate(lambda t: 0.15 * (t >= 5.0), lambda t: 0.0)
    assert np.abs(a[a[:, 0] < 5.0, 1]).max() < 0.03
    late = a[a[:, 0] > 9.0, 1]
    assert late.mean() == pytest.approx(0.15, abs=0.01) and late.std() < 0.015


def test_the_neighbouring_lane_is_the_same_water():
    obs = observer()
    for k in range(40):  # at rest, drifting right at 0.1 m/s, over a row at k = 20
        e = -0.01 * k + (0.3 if k >= 20 else 0.0)
        c = obs.update(0.1 * k, e, 0.0, 0.0)
    assert c == pytest.approx(0.1, abs=0.01)


def test_a_current_known_from_the_last_lane_is_not_read_again_from_a_boat_entering():
    """Entering a lane, the boat is still 20 deg off its rows and the camera's first
    cross-track errors scatter by 3 cm (the twin and SITL: +-4 cm frame to frame there).
    Started with nothing known, the observer reads 0.24 m/s of current into them on
    average (the crab the law then steered with swung to its 25 deg limit); started
    from the last lane's current and its uncertainty, grown over the turn, it stays
    near the water's."""
    true_c, dt, speed = 0.1, 0.1, 0.5

    def worst_error(sd: float, seed: int) -> float:
        rng = np.random.default_rng(seed)
        obs = CurrentObserver(xte_noise_m=0.02, sway_noise_m_s=0.03, current_walk_m_s=0.02,
                              lane_jump_m=0.15, current_m_s=true_c, current_sd_m_s=sd)
        e, worst = 0.0, 0.0
        for k in range(30):  # 3 s, the heading error 20 -> 8 deg
            h = 20.0 - 12.0 * k / 30
            c = obs.update(k * dt, e + rng.normal(0.0, 0.03), h, speed)
            worst = max(worst, abs(c - true_c)) if k else worst
            e += (speed * math.sin(math.radians(h)) - true_c) * dt
        return worst

    fresh = np.mean([worst_error(0.3, seed) for seed in range(20)])
    carried = np.mean([worst_error(0.1, seed) for seed in range(20)])  # 0.02 + a 25 s walk
    assert fresh > 0.15 and carried < 0.5 * fresh, (fresh, carried)
