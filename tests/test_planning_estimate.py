"""The dry run's estimate against a short measured grid (slow: it trains a small grid)."""

from __future__ import annotations

import time

import pytest
from mlflow.tracking import MlflowClient

from harness.grids.expansion import expand
from harness.grids.grid import parse_grid
from harness.grids.launch import run_grid
from harness.grids.planning import (
    MACHINE_FACTOR,
    estimate_s,
    member_steps,
    pack,
    population_cost,
)

FACTOR = 4.0  # how far the estimate may be from the measured wall time, either way

GRID = {
    "name": "estimate", "profile": "quick",
    "axes": {"algo": ["ddpg"], "strategy": ["random", "dynamic"], "reward": ["all"],
             "seed": [0, 1]},
    "overrides": {"episodes": 12, "gif": False, "eval_every": 6},
}


@pytest.mark.slow
def test_the_dry_run_estimate_of_a_short_grid_is_within_a_factor_4_of_its_run(
        store: str) -> None:
    """The member-steps exactly, the wall time loosely.

    The model's member-step count is the grid's episodes × max_steps over its runs, and
    no run takes more (an episode may end early). The wall time is a loose check: the
    estimate (cost model × MACHINE_FACTOR, what ``--dry-run`` prints) must be within ×4
    of the measured run either way, generous enough for a machine shared with a study
    (and marked slow, so the fast tier never times anything).
    """
    grid = parse_grid(GRID)
    specs = expand(grid)
    populations = pack(grid.name, specs, None, workers=1)
    assert len(populations) == 1 and len(populations[0].specs) == 4  # one population of 4
    assert [p.cost for p in populations] == [population_cost([s.config for s in specs])]
    estimate = estimate_s([p.cost for p in populations], workers=1)
    steps = member_steps([s.config for s in specs])
    assert steps == 4 * 12 * 30
    t0 = time.perf_counter()
    assert run_grid(GRID, workers=1, progress=False) == 0
    wall = time.perf_counter() - t0
    client = MlflowClient(store)
    runs = [r for r in client.search_runs([client.get_experiment_by_name(grid.name)
                                           .experiment_id])
            if "episode/length" in r.data.metrics]  # the members (not the grid's parent run)
    taken = sum(sum(m.value for m in client.get_metric_history(r.info.run_id,
                                                               "episode/length"))
                for r in runs)
    assert len(runs) == 4 and 0 < taken <= steps
    print(f"estimate {estimate:.1f} s (model × {MACHINE_FACTOR:g}), measured {wall:.1f} s")
    assert estimate / FACTOR <= wall <= estimate * FACTOR, (
        f"measured {wall:.1f} s, estimate {estimate:.1f} s: outside ×{FACTOR:g}")
