"""Checkpoints are verified before they are trusted (issue 41.2).

A checkpoint that fails any check — its digest (a byte flipped anywhere), its values
(NaN weights or moments, a negative second moment, a bad Adam step), its structure
(unknown keys, wrong shapes), its identities against the store (run ids of another
configuration or experiment, a status its run does not have) — is refused with one
line, kept aside with its reason, and the run is trained from episode 0 in its own
MLflow run: it ends FINISHED with the uninterrupted curve, and no other run is written.
Real training (smoke profile), a real MLflow sqlite store.
"""

from __future__ import annotations

import os
import re
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch
from mlflow.tracking import MlflowClient

from harness.config import make_config
from harness.store.tracking import existing_runs
from harness.training.checkpointing import checkpoint
from harness.training.runner import train

pytestmark = pytest.mark.slow  # trains runs, kills and resumes them

CONFIG = dict(episodes=4, checkpoint_every=2)


def _stop_at_3(episode: int, _row: dict) -> None:
    if episode == 3:
        os.kill(os.getpid(), signal.SIGINT)


def _returns(uri: str, run_id: str) -> list[tuple[int, float]]:
    hist = MlflowClient(uri).get_metric_history(run_id, "episode/return")
    return sorted((m.step, m.value) for m in hist)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> dict[int, list]:
    """Each seed's curve trained in one go (the curve a refused resume must give)."""
    home = tmp_path_factory.mktemp("whole")
    with pytest.MonkeyPatch.context() as env:  # module-scoped: restored on leaving
        env.setenv("HARNESS_HOME", str(home))
        env.delenv("MLFLOW_TRACKING_URI", raising=False)
        out = {}
        for seed in (0, 1):
            result = train(make_config("td3", "smoke", seed=seed, **CONFIG), experiment="whole")
            out[seed] = _returns(f"sqlite:///{home / 'mlflow.db'}", result.run_id)
        return out


def _flip(offset: Callable[[int], int]) -> Callable[[Path, dict, dict], None]:
    def edit(path: Path, _state: dict, _ctx: dict) -> None:
        data = bytearray(path.read_bytes())
        data[offset(len(data))] ^= 0x01
        path.write_bytes(bytes(data))
    return edit


def _edit(change: Callable[[dict, dict], None]) -> Callable[[Path, dict, dict], None]:
    """Change the loaded state and save it as a well-formed checkpoint (a valid digest)."""
    def edit(path: Path, state: dict, ctx: dict) -> None:
        change(state, ctx)
        checkpoint.save(path, {k: v for k, v in state.items() if k != "format"})
    return edit


def _nan_weight(state: dict, _ctx: dict) -> None:
    state["learner"]["actor.flat"][0, 3] = float("nan")


def _nan_moment(state: dict, _ctx: dict) -> None:
    state["optimizers"]["critic"]["exp_avg"][0][0, 5] = float("inf")


def _negative_second_moment(state: dict, _ctx: dict) -> None:
    state["optimizers"]["critic"]["exp_avg_sq"][0][0, 1] = -1e-3


def _negative_step(state: dict, _ctx: dict) -> None:
    state["optimizers"]["actor"]["step"][0] = -4.0


def _step_past_updates(state: dict, _ctx: dict) -> None:
    state["optimizers"]["critic"]["step"][0] = float(state["updates"][0]) + 7.0


def _finished_status(state: dict, _ctx: dict) -> None:
    state["members"][0]["status"] = "finished"


def _other_runs_id(state: dict, ctx: dict) -> None:
    state["run_ids"] = [ctx["other_run_id"]]


def _unknown_key(state: dict, _ctx: dict) -> None:
    state["notes"] = torch.zeros(1)


def _wrong_shape(state: dict, _ctx: dict) -> None:
    t = state["learner"]["actor.flat"]
    state["learner"]["actor.flat"] = torch.zeros(t.shape[0], t.shape[1] + 1)


CASES: dict[str, tuple[Callable[[Path, dict, dict], None], str]] = {
    "byte flipped in the header": (_flip(lambda n: 3), r"not a checkpoint of format 3"),
    "byte flipped in the digest": (_flip(lambda n: 30), r"sha256 digest does not match"),
    "byte flipped in the middle": (_flip(lambda n: n // 2), r"sha256 digest does not match"),
    "byte flipped at the end": (_flip(lambda n: n - 1), r"sha256 digest does not match"),
    "NaN in a weight": (_edit(_nan_weight),
                        r"learner\.actor\.flat: a non-finite value in a running member's row"),
    "inf in an Adam moment": (_edit(_nan_moment), r"optimizers\.critic\.exp_avg\[0\]: a "
                              r"non-finite value"),
    "negative second moment": (_edit(_negative_second_moment),
                               r"optimizers\.critic\.exp_avg_sq\[0\]: a negative second moment"),
    "negative Adam step": (_edit(_negative_step), r"optimizers\.actor\.step: an Adam step count"),
    "Adam step past the updates": (_edit(_step_past_updates),
                                   r"optimizers\.critic\.step: an Adam step count"),
    "edited status": (_edit(_finished_status),
                      r"members\[0\]: status 'finished' but its MLflow run \w+ is KILLED"),
    "run ids of another run": (_edit(_other_runs_id),
                               r"run_ids\[0\]: MLflow run \w+ is configuration \w+, not its "
                               r"member's \w+"),
    "unknown top-level key": (_edit(_unknown_key), r"top level: unexpected key 'notes'"),
    "a tensor of another shape": (_edit(_wrong_shape), r"learner\.actor\.flat: expected a "
                                  r"torch\.float32 tensor of shape"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_checkpoint_that_fails_a_check_is_refused_kept_and_the_run_starts_afresh(
        case: str, store: str, uninterrupted: dict, capfd: pytest.CaptureFixture) -> None:
    edit, reason = CASES[case]
    experiment = re.sub(r"\W+", "-", case)
    config = make_config("td3", "smoke", seed=0, **CONFIG)
    other = make_config("td3", "smoke", seed=1, **CONFIG)
    first = train(config, experiment=experiment, on_episode=_stop_at_3)
    second = train(other, experiment=experiment, on_episode=_stop_at_3)
    assert first.status == second.status == "KILLED"
    client = MlflowClient(store)
    other_before = _returns(store, second.run_id)
    path = checkpoint.checkpoint_path(experiment, config)
    state: dict[str, Any] = checkpoint.load(path)
    assert state["members"][0]["episode"] == 3  # the checkpoint of episode 2
    edit(path, state, {"other_run_id": second.run_id})
    bad = path.read_bytes()
    capfd.readouterr()

    resumed = train(config, experiment=experiment)

    err = [ln for ln in capfd.readouterr().err.splitlines() if "checkpoint" in ln]
    assert len(err) == 1, err
    assert re.fullmatch(rf"warning: checkpoint {re.escape(str(path))} refused: .*{reason}.*; "
                        r"kept as refused-\d{8}T\d{6}Z\.pt; the population of 1 starts from "
                        r"episode 0", err[0]), err[0]
    aside = list(path.parent.glob("refused-*.pt"))
    assert len(aside) == 1 and aside[0].read_bytes() == bad  # kept, byte for byte
    assert re.search(reason, aside[0].with_suffix(".txt").read_text())
    # The run went on in its own MLflow run, from episode 0, to the uninterrupted curve.
    assert resumed.status == "FINISHED" and resumed.run_id == first.run_id
    assert _returns(store, first.run_id) == uninterrupted[0]
    runs = existing_runs(experiment, store)
    assert [r.run_id for r in runs[config.config_hash()]] == [first.run_id]
    # No other run was written: seed 1's stays KILLED with its own episodes only.
    assert client.get_run(second.run_id).info.status == "KILLED"
    assert _returns(store, second.run_id) == other_before


def test_a_sound_checkpoint_still_resumes_where_it_stopped(store: str, uninterrupted: dict
                                                           ) -> None:
    config = make_config("td3", "smoke", seed=0, **CONFIG)
    first = train(config, experiment="sound", on_episode=_stop_at_3)
    assert first.status == "KILLED"
    seen: list[int] = []
    resumed = train(config, experiment="sound", on_episode=lambda e, _r: seen.append(e))
    assert resumed.status == "FINISHED" and resumed.run_id == first.run_id
    assert seen[0] == 3  # from the checkpoint, not from episode 0
    assert _returns(store, first.run_id) == uninterrupted[0]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_harness_run_killed_before_its_first_checkpoint_reruns_in_the_same_run(
        sig: signal.Signals, store: str) -> None:
    """One MLflow run per configuration after the rerun, none RUNNING (issue 41.3); the
    SIGTERM reason says there was no checkpoint."""
    import subprocess
    import sys
    import time

    argv = [sys.executable, "-m", "harness_cli", "run", "--algo", "ddpg", "--profile", "smoke",
            "--quiet", "--set", "episodes=400", "--set", "checkpoint_every=1000",
            "--set", "final_eval_episodes=0"]
    proc = subprocess.Popen(argv, env=os.environ.copy(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    client = MlflowClient(store)
    # generous: the loop leaves as soon as the run starts; a loaded machine may need minutes
    deadline, run = time.time() + 600, None
    while time.time() < deadline and proc.poll() is None:
        if Path(store.removeprefix("sqlite:///")).exists():
            exp = client.get_experiment_by_name("adhoc")
            runs = client.search_runs([exp.experiment_id]) if exp else []
            if runs and runs[0].info.status == "RUNNING":  # created: training has begun
                run = runs[0]
                time.sleep(1.0)
                break
        time.sleep(0.2)
    assert run is not None, "the run never started"
    proc.send_signal(sig)
    proc.wait(timeout=600)
    key = make_config("ddpg", "smoke", episodes=400, checkpoint_every=1000).config_hash()
    assert not checkpoint.checkpoint_path("adhoc", make_config(
        "ddpg", "smoke", episodes=400, checkpoint_every=1000)).exists()
    status = client.get_run(run.info.run_id)
    if sig == signal.SIGTERM:
        assert status.info.status == "KILLED"
        assert "before its first checkpoint" in status.data.tags["killed_reason"]
        assert "resumable from checkpoint" not in status.data.tags["killed_reason"]
    else:
        assert status.info.status == "RUNNING"  # nothing could mark it
    done = subprocess.run(argv, env=os.environ.copy(), capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    runs = existing_runs("adhoc", store)[key]
    assert [(r.run_id, r.status) for r in runs] == [(run.info.run_id, "FINISHED")]
