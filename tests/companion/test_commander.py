"""The commander's schedule: commands follow fresh frames at the command rate."""

import itertools

import pytest

from paddypilot.companion.commander import Commander
from paddypilot.companion.link import LinkConfig, MavLink
from paddypilot.sim.clock import SimClock


def _sends(frame_period_s: float, seconds: float = 10.0, rate_hz: float = 10.0
           ) -> list[float]:
    """When a 10 Hz commander sends, in a loop that turns every 10 ms and gets a frame
    every ``frame_period_s`` (the schedule only: nothing is allowed out)."""
    clock = SimClock()
    commander = Commander(MavLink(LinkConfig()), clock, "attitude", rate_hz)
    sent, next_frame = [], 0.0
    while clock.now() < seconds:
        fresh = clock.now() >= next_frame
        if fresh:
            next_frame += frame_period_s
        if commander.due(fresh=fresh):
            commander.send(None, allowed=False)  # type: ignore[arg-type]
            sent.append(clock.now())
        clock.advance(0.01)
    return sent


@pytest.mark.parametrize("fps", [12.0, 15.0, 30.0])
def test_a_camera_faster_than_the_rate_commands_at_the_rate(fps):
    # At 12 fps a command per period since the last one took every other frame: 6-7 Hz.
    sent = _sends(1.0 / fps)
    assert len(sent) / 10.0 == pytest.approx(10.0, abs=0.6)
    assert min(b - a for a, b in itertools.pairwise(sent)) >= 0.04 - 1e-9


def test_a_camera_at_the_rate_triggers_every_frame():
    sent = _sends(0.1)
    assert len(sent) == pytest.approx(100, abs=1)


def test_a_slow_camera_is_filled_by_keepalives():
    sent = _sends(0.5)
    gaps = [b - a for a, b in itertools.pairwise(sent)]
    assert max(gaps) <= 0.15 + 0.01 + 1e-9  # KEEPALIVE_PERIODS of a 10 Hz rate
