"""The grid's progress line: a member that fails while its population trains on."""

from __future__ import annotations

import pytest

from harness.config import make_config
from harness.grids.expansion import RunSpec
from harness.grids.planning import Population, population_cost
from harness.grids.progress import Progress


def _population(episodes: int = 100) -> Population:
    specs = [RunSpec(make_config("td3", "smoke", strategy=s, seed=0, episodes=episodes),
                     ("table4",)) for s in ("random", "dynamic")]
    return Population(specs, cost=population_cost([s.config for s in specs]))


def test_a_failed_member_has_no_episodes_left_and_is_counted_failed(
        capsys: pytest.CaptureFixture) -> None:
    pop = _population()
    random, dynamic = (s.config_hash for s in pop.specs)
    bar = Progress("grid g", [pop], workers=1, enabled=True, every_s=0.0)
    bar.update({random: (30, "RUNNING"), dynamic: (30, "RUNNING")})
    assert (bar.total, bar.failed_in_flight()) == (200, 0)
    left_running = bar.eta_s()
    # The dynamic member diverges at episode 40 (FAILED); the random one trains on.
    bar.update({random: (50, "RUNNING"), dynamic: (40, "FAILED")})
    assert (bar.total, bar.failed_in_flight()) == (140, 1)
    assert bar._left() == [pytest.approx(50 / 200)]  # the random member's 50 episodes
    assert bar.eta_s() < left_running
    bar.show("runs 0/2 done, 1 failed", force=True)
    assert "grid g: 90/140 ep (64%)" in capsys.readouterr().err
    bar.ended.add(0)  # the population's job returned: its failures are the caller's count
    assert bar.failed_in_flight() == 0
