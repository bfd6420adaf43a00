"""Checks shared by the tests of the ``torchrl-*`` learners (and one native learners' test).

Not a test module (pytest collects ``test_*.py`` only): the test files import it as a
sibling, ``from torchrl_support import ...``, as they import one another.

- :func:`make_batch`, :func:`stacked_update`: a member-first batch, and one update as
  ``harness.training.update.StackedUpdate`` makes it.
- :func:`assert_stacked_members_are_solo_runs`: K stacked members are K one-member runs on
  the same batches and noise, and a paused member does not move at all.
- :func:`assert_short_population_trains`, :func:`assert_harness_run_trains`,
  :func:`assert_stopped_population_resumes_exactly`: real training on the UR5 env
  (``Trainer.fresh``; ``harness run`` in a fresh process; a population stopped by
  SIGTERM and run again ends with the uninterrupted curves).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from mlflow.tracking import MlflowClient

from harness.config import RunConfig, make_config
from harness.training.masked_adam import MaskedAdam
from harness.training.update import make_optimizers

OBS, ACT, BATCH = 12, 6, 16
TOL: dict[str, float] = {"rtol": 1e-6, "atol": 1e-6}
STATE_TOL: dict[str, float] = {"rtol": 1e-5, "atol": 1e-6}
ROOT = Path(__file__).resolve().parents[1]


def make_batch(k: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    """A member-first batch ``[k, BATCH, ...]`` from ``gen`` (some transitions terminated)."""
    return {"obs": torch.randn(k, BATCH, OBS, generator=gen),
            "action": torch.rand(k, BATCH, ACT, generator=gen) * 2 - 1,
            "reward": torch.randn(k, BATCH, generator=gen),
            "terminated": (torch.rand(k, BATCH, generator=gen) < 0.3).float(),
            "next_obs": torch.randn(k, BATCH, OBS, generator=gen)}


def stacked_update(learner: Any, opts: Mapping[str, MaskedAdam],
                   batch: Mapping[str, torch.Tensor], noise: torch.Tensor,
                   updates: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
    """One update as ``harness.training.update.StackedUpdate`` makes it (every due group in
    one backward: the simultaneous order), each group's ``after_step`` included.

    ``updates`` (each member's update count) is advanced in place for the members in
    ``mask``; returns the losses, detached.
    """
    updates += mask.long()
    due = learner.due(updates, mask)
    groups = [g for g in opts if bool(due[g].any())]
    losses = learner.losses(batch, noise, groups)
    total = sum(torch.where(due[g], v, 0.0).sum() for g, v in losses.items())
    for g in groups:
        opts[g].zero_grad()
    total.backward()  # type: ignore[union-attr]
    for g in groups:
        opts[g].step(due[g])
        learner.after_step(g, due[g])
    learner.soft_update(due["target"], learner.configs[0].tau)
    return {g: v.detach() for g, v in losses.items()}


# -- member = alone -------------------------------------------------------------------------

def assert_stacked_members_are_solo_runs(
        build: Callable[..., Any], seeds: Sequence[int], fields: Mapping[str, Any], *,
        masks: Sequence[torch.Tensor] | None = None, expect_groups: set[str] | None = None,
        partial_groups: bool = False, lr: float = 3e-3, tol: Mapping[str, float] = TOL,
) -> tuple[Any, dict[str, MaskedAdam]]:
    """``build(seeds, **fields)`` stacked equals ``build([s], **fields)`` for each seed alone.

    Member k starts from its solo run's weights; then, update by update (``masks``: the
    members on; by default three updates with every member on and a fourth with member 1
    paused) on the same batch and noise rows, member k's losses are the solo run's (to
    ``tol``) and so is its whole state after the step (to :data:`STATE_TOL`). A paused
    member's state (parameters, buffers) and Adam moments stay bit for bit. A solo run's
    groups are the stacked update's (``partial_groups``: a subset of them, as another
    member may be due where k is not), and the stacked update's are ``expect_groups``
    when given. Optimisers: the trainer's :func:`make_optimizers` at ``lr``.

    Returns the stacked learner and its optimisers, for the caller's own checks.
    """
    k_all = len(seeds)
    if masks is None:
        paused = torch.ones(k_all, dtype=torch.bool)
        paused[1] = False
        masks = [torch.ones(k_all, dtype=torch.bool)] * 3 + [paused]
    stacked = build(list(seeds), **fields)
    alone = [build([s], **fields) for s in seeds]
    opts = make_optimizers(stacked, lr)
    opts_alone = [make_optimizers(a, lr) for a in alone]
    for k, a in enumerate(alone):  # member k starts from its own weights, whatever K
        for name, t in a.state_dict().items():
            assert torch.equal(stacked.state_dict()[name][k], t[0]), name
    gen = torch.Generator().manual_seed(99)
    updates = torch.zeros(k_all, dtype=torch.long)
    updates_alone = [torch.zeros(1, dtype=torch.long) for _ in seeds]
    for mask in masks:
        batch = make_batch(k_all, gen)
        noise = torch.randn(k_all, BATCH, stacked.noise_dim, generator=gen)
        before = {n: t.clone() for n, t in stacked.state_dict().items()}
        moments = {g: [m.clone() for m in o.exp_avg + o.exp_avg_sq] for g, o in opts.items()}
        losses = stacked_update(stacked, opts, batch, noise, updates, mask)
        after = stacked.state_dict()
        if expect_groups is not None:
            assert set(losses) == expect_groups, sorted(losses)
        for k, a in enumerate(alone):
            if not mask[k]:  # paused: parameters, buffers, Adam moments bit for bit in place
                for name, t in after.items():
                    assert torch.equal(t[k], before[name][k]), f"{name}: paused member moved"
                for g, o in opts.items():
                    for m, was in zip(o.exp_avg + o.exp_avg_sq, moments[g], strict=True):
                        assert torch.equal(m[k], was[k]), f"{g}: a paused member's moments"
                continue
            one = {n: v[k:k + 1] for n, v in batch.items()}
            solo = stacked_update(a, opts_alone[k], one, noise[k:k + 1], updates_alone[k],
                                  torch.ones(1, dtype=torch.bool))
            if partial_groups:
                assert set(solo) <= set(losses), (sorted(solo), sorted(losses))
            else:
                assert set(solo) == set(losses), (sorted(solo), sorted(losses))
            for g, v in solo.items():
                torch.testing.assert_close(losses[g][k], v[0], **tol)
            for name, t in a.state_dict().items():
                torch.testing.assert_close(after[name][k], t[0], **STATE_TOL)
    return stacked, opts


# -- real training --------------------------------------------------------------------------

class Sink:
    """A member's record dropped (the trainer needs one per member)."""

    def log_metrics(self, metrics: dict[str, float], step: int) -> None: ...
    def log_table(self, frame: object, name: str) -> None: ...
    def log_bytes(self, data: bytes, name: str) -> None: ...
    def log_text(self, text: str, name: str) -> None: ...
    def set_tags(self, tags: dict[str, str]) -> None: ...
    def flush(self) -> None: ...
    def heartbeat(self) -> None: ...


def members(algo: str, **overrides: Any) -> list[RunConfig]:
    """Two smoke-profile members of ``algo``: (dynamic, seed 0) and (random, seed 1)."""
    return [make_config(algo, "smoke", strategy=s, seed=seed, **overrides)
            for s, seed in (("dynamic", 0), ("random", 1))]


def curve(uri: str, run_id: str, key: str) -> list[tuple[int, float]]:
    """Run ``run_id``'s metric ``key`` in the store ``uri``: (step, value) in order."""
    return [(m.step, m.value) for m in MlflowClient(uri).get_metric_history(run_id, key)]


def assert_short_population_trains(algo: str, keys: Sequence[str]) -> None:
    """Two members of ``algo`` (two episodes of 20 steps, ``Trainer.fresh``) finish, and
    each second episode (every step updated) has finite ``keys`` in its row."""
    from harness.training.callbacks import Callback
    from harness.training.trainer import Trainer

    rows: list[dict[str, float]] = []

    class Rows(Callback):
        def on_episode_end(self, member: int, episode: int, row: dict[str, float]) -> None:
            rows.append(row)

    trainer = Trainer.fresh(members(algo, episodes=2, max_steps=20), [Sink(), Sink()],
                            callback=Rows())
    ended = trainer.run()
    assert [m.status for m in ended] == ["finished"] * 2, [m.reason for m in ended]
    assert len(rows) == 4
    for row in rows[2:]:  # the second episodes: every step updated
        for key in keys:
            assert torch.isfinite(torch.tensor(row[key])), (key, row)


def assert_harness_run_trains(store: str, algo: str) -> None:
    """``harness run --algo ALGO`` (smoke, two episodes of 20 steps) in a fresh process
    exits 0 and leaves one FINISHED run in ``store`` with a finite critic loss."""
    done = subprocess.run([sys.executable, "-m", "harness_cli", "run", "--algo", algo,
                           "--profile", "smoke", "--episodes", "2", "--max-steps", "20",
                           "--experiment", "cli", "--quiet"], cwd=ROOT, env=dict(os.environ),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    client = MlflowClient(store)
    runs = client.search_runs([client.get_experiment_by_name("cli").experiment_id])
    assert [r.info.status for r in runs] == ["FINISHED"]
    assert torch.isfinite(torch.tensor(runs[0].data.metrics["loss/critic"]))


def assert_stopped_population_resumes_exactly(store: str, configs: Sequence[RunConfig],
                                              keys: Sequence[str]) -> None:
    """``configs`` (four episodes, checkpoints every two) trained uninterrupted, and again
    stopped by SIGTERM in member 1's third episode (both members KILLED) and run again
    (both FINISHED): the resumed runs' curves of ``keys`` are the uninterrupted ones,
    which are not empty, and the episode returns are logged at episodes 1 to 4 once."""
    from harness.training.runner import train_population

    full = train_population(configs, experiment="uninterrupted")

    def stop(member: int, episode: int, _row: dict) -> None:
        if member == 1 and episode == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    first = train_population(configs, experiment="stopped", on_episode=stop)
    assert [r.status for r in first] == ["KILLED"] * 2
    second = train_population(configs, experiment="stopped")
    assert [r.status for r in second] == ["FINISHED"] * 2
    for b, c in zip(second, full, strict=True):
        for key in keys:
            assert curve(store, c.run_id, key), key
            assert curve(store, b.run_id, key) == curve(store, c.run_id, key), key
        assert [s for s, _ in curve(store, b.run_id, "episode/return")] == [1, 2, 3, 4]
