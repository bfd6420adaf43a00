"""The dry run's estimate: the cost model's arithmetic on given costs, and the member-step
count of a short grid exactly. No wall time is compared with the model here (that
depends on the machine): ``benchmarks/estimate_accuracy.py`` measures a short grid
against its estimate."""

from __future__ import annotations

import pytest
from mlflow.tracking import MlflowClient

from harness.config import make_config
from harness.grids.expansion import expand
from harness.grids.grid import parse_grid
from harness.grids.launch import run_grid
from harness.grids.planning import (
    ENV_STEP_S,
    FINAL_STEP_S,
    FRAME_S,
    GRID_START_S,
    MACHINE_FACTOR,
    MEMBER_FRAME_S,
    START_MEMBER_S,
    START_S,
    UPDATE_MEMBER_S,
    UPDATE_OVERHEAD_S,
    estimate_s,
    makespan,
    member_steps,
    pack,
    population_cost,
)

GRID = {
    "name": "estimate", "profile": "quick",
    "axes": {"algo": ["ddpg"], "strategy": ["random", "dynamic"], "reward": ["all"],
             "seed": [0, 1]},
    "overrides": {"episodes": 12, "gif": False, "eval_every": 6},
}


def test_the_population_cost_is_the_models_sum_of_frames_evaluations_and_start_up() -> None:
    """Recomputed by hand from the model's constants for a population of 4 DDPG runs of
    12 episodes × 30 steps at width 64 / batch 64 (work factor 1)."""
    configs = [s.config for s in expand(parse_grid(GRID))]
    k = len(configs)
    assert k == 4
    frame = (FRAME_S + (ENV_STEP_S + MEMBER_FRAME_S) * k
             + UPDATE_OVERHEAD_S["ddpg"] + UPDATE_MEMBER_S["ddpg"] * k)
    evals = (12 // 6 + 2) * 3 * 30 * k  # two evaluations, the two baselines; 3 episodes each
    final = 4 * 20 * 30 * k  # final and best actors, guide, rest: 20 scenarios (quick)
    expected = (12 * 30 * frame + evals * (ENV_STEP_S + FRAME_S) + final * FINAL_STEP_S
                + START_S + START_MEMBER_S * k)
    assert population_cost(configs) == pytest.approx(expected, rel=1e-12)


def test_a_torchrl_loss_is_costed_by_its_own_update_redq_six_times_ddpg_a_frame() -> None:
    """REDQ's ten critics: its population of 5 took 12 episodes where TorchRL's DDPG took
    75 and TD3 60, side by side (Pendulum, 256/256); the model once costed every
    ``torchrl-*`` update alike (REDQ's estimate was DDPG's)."""
    def cost(algo: str, episodes: int) -> float:
        return population_cost([make_config(
            algo, "paper", env="Pendulum-v1", strategy="random", hidden=256, batch_size=256,
            episodes=episodes, max_steps=10, eval_every=40, seed=s) for s in range(5)])

    def frame(algo: str) -> float:  # 20 episodes more, the same evaluations: 200 frames
        return (cost(algo, 40) - cost(algo, 20)) / 200

    ddpg, td3, redq = (frame(f"torchrl-{a}") for a in ("ddpg", "td3", "redq"))
    assert redq / ddpg == pytest.approx(75 / 12, rel=0.25)
    assert td3 / ddpg == pytest.approx(75 / 60, rel=0.1)


def test_the_estimate_is_the_longest_first_makespan_plus_start_up_times_the_factor() -> None:
    costs = [5.0, 4.0, 3.0, 3.0, 1.0]
    # longest first, each to the least loaded of 2 workers: [5, 3] and [4, 3, 1] -> 8
    assert makespan(costs, 2) == 8.0
    assert makespan(costs, 1) == sum(costs)
    assert makespan(costs, 10) == 5.0
    assert estimate_s(costs, 2) == pytest.approx((8.0 + GRID_START_S) * MACHINE_FACTOR)
    assert estimate_s(costs, 2, factor=1.0) == pytest.approx(8.0 + GRID_START_S)
    assert estimate_s([], 2) == 0.0  # nothing to do: no start-up either


def test_a_short_grid_packs_into_one_population_whose_cost_is_the_models() -> None:
    grid = parse_grid(GRID)
    specs = expand(grid)
    populations = pack(grid.name, specs, None, workers=1)
    assert len(populations) == 1 and len(populations[0].specs) == 4  # one population of 4
    assert [p.cost for p in populations] == [population_cost([s.config for s in specs])]
    assert member_steps([s.config for s in specs]) == 4 * 12 * 30


@pytest.mark.slow
def test_no_run_of_a_short_grid_takes_more_member_steps_than_the_model_counts(
        store: str) -> None:
    """The model's member-step count is the grid's episodes × max_steps over its runs,
    and no run takes more (an episode may end early)."""
    grid = parse_grid(GRID)
    steps = member_steps([s.config for s in expand(grid)])
    assert run_grid(GRID, workers=1, progress=False) == 0
    client = MlflowClient(store)
    runs = [r for r in client.search_runs([client.get_experiment_by_name(grid.name)
                                           .experiment_id])
            if "episode/length" in r.data.metrics]  # the members (not the grid's parent run)
    taken = sum(sum(m.value for m in client.get_metric_history(r.info.run_id,
                                                               "episode/length"))
                for r in runs)
    assert len(runs) == 4 and 0 < taken <= steps


def test_max_hours_packs_no_population_the_model_says_is_longer() -> None:
    """``--max-hours``: auto K tries only K whose populations fit (K = 1 when none does);
    a given K is lowered until its populations fit."""
    grid = parse_grid({**GRID, "axes": {**GRID["axes"], "seed": [0, 1, 2, 3, 4, 5]},
                       "overrides": {"episodes": 200, "gif": False}})
    specs = expand(grid)
    free = pack(grid.name, specs, None, workers=1)
    assert [len(p.specs) for p in free] == [12]  # one worker: one population of all
    one = population_cost([specs[0].config]) * MACHINE_FACTOR
    bound = population_cost([s.config for s in specs[:4]]) * MACHINE_FACTOR
    packed = pack(grid.name, specs, None, workers=1, max_s=bound)
    assert all(p.cost * MACHINE_FACTOR <= bound for p in packed)
    assert sum(len(p.specs) for p in packed) == 12 and max(len(p.specs) for p in packed) <= 4
    given = pack(grid.name, specs, 12, workers=1, max_s=bound)
    assert max(len(p.specs) for p in given) <= 4
    tiny = pack(grid.name, specs, None, workers=1, max_s=one / 2)  # nothing fits: singles
    assert [len(p.specs) for p in tiny] == [1] * 12


def test_the_kinematic_arm_costs_its_cheaper_env_step() -> None:
    from harness.grids.planning import KINEMATIC_STEP_S, env_step_s

    dyn = parse_grid(GRID)
    kin = parse_grid({**GRID, "overrides": {**GRID["overrides"],
                                            "env_options": {"arm": "kinematic"}}})
    assert env_step_s(expand(kin)[0].config) == KINEMATIC_STEP_S
    assert env_step_s(expand(dyn)[0].config) == ENV_STEP_S
    c_dyn = population_cost([s.config for s in expand(dyn)])
    c_kin = population_cost([s.config for s in expand(kin)])
    steps = 4 * 12 * 30 + (12 // 6 + 2) * 3 * 30 * 4 + 4 * 20 * 30 * 4  # train, evals, final
    assert c_dyn - c_kin == pytest.approx(steps * (ENV_STEP_S - KINEMATIC_STEP_S))
