"""One trainer protocol, one callback, and the checkpoint file they write.

Real env, real MLflow sqlite store, real SIGTERM; tiny budgets (smoke profile, 12-step
episodes). The checkpoint layout is pinned here (the envelope, not the learner's tensors)
because checkpoints written by earlier code must still load: a change to it fails here.
"""

from __future__ import annotations

import hashlib
import inspect
import io
import os
import signal
from pathlib import Path
from typing import Any

import pytest
import torch

from harness.config import RunConfig, make_config
from harness.store.tracking import RunTracker
from harness.training.callbacks import Callback, OnEpisode
from harness.training.checkpointing import FORMAT, MAGIC, MANIFEST, checkpoint
from harness.training.peers import PeerTrainer
from harness.training.protocol import PopulationTrainer
from harness.training.recorder import Member
from harness.training.runner import train_population
from harness.training.trainer import Trainer

# ``Trainer.state_dict``'s keys, in the order a checkpoint file holds them (after
# ``format``; the runner adds ``run_ids`` last).
STATE_KEYS = ["members", "config_hashes", "learner", "optimizers", "replay", "updates",
              "generators", "best_actors"]
FILE_KEYS = ["format", *STATE_KEYS, "run_ids"]
PROTOCOL = ("fresh", "from_checkpoint", "run", "skip", "state_dict")


def _configs(episodes: int = 4, n: int = 3) -> list[RunConfig]:
    return [make_config("ddpg", "smoke", seed=seed, episodes=episodes, checkpoint_every=2,
                        eval_every=100, final_eval_episodes=0) for seed in range(n)]


class Log(Callback):
    """Every phase, in the order it came."""

    wants_checkpoints = True

    def __init__(self) -> None:
        self.events: list[tuple[Any, ...]] = []
        self.payloads: list[dict[str, Any]] = []

    def on_episode_end(self, member: int, episode: int, row: dict[str, float]) -> None:
        self.events.append(("episode", member, episode))

    def on_member_end(self, member: int, result: Member) -> None:
        self.events.append(("end", member, result.status))

    def on_checkpoint(self, payload: dict[str, Any]) -> None:
        self.events.append(("checkpoint", tuple(m["episode"] for m in payload["members"])))
        self.payloads.append(payload)


# -- the protocol and the callback -------------------------------------------------------
def test_both_trainers_satisfy_the_one_protocol() -> None:
    config = make_config("ddpg", "smoke")
    cb = Log()
    ours = Trainer.fresh([config], [None], callback=cb)
    peer = PeerTrainer.fresh([make_config("sb3-ddpg", "smoke", strategy="random")], [None],
                             callback=cb)
    for trainer in (ours, peer):
        assert isinstance(trainer, PopulationTrainer)
        assert trainer.callback is cb and trainer.sinks == [None]
        assert [m.status for m in trainer.members] == ["running"]
    assert not isinstance(object(), PopulationTrainer)
    for name in PROTOCOL:  # the same parameters as the protocol declares
        declared = list(inspect.signature(getattr(PopulationTrainer, name)).parameters)
        for kind in (Trainer, PeerTrainer):
            assert list(inspect.signature(getattr(kind, name)).parameters) == declared, \
                (kind.__name__, name)


def test_the_base_callback_does_nothing_and_asks_for_no_checkpoint() -> None:
    cb = Callback()
    assert cb.wants_checkpoints is False
    assert cb.on_episode_end(0, 1, {}) is None and cb.on_member_end(0, Member()) is None
    assert cb.on_checkpoint({}) is None
    seen: list[tuple[int, int]] = []
    OnEpisode(lambda k, ep, _row: seen.append((k, ep))).on_episode_end(2, 3, {})
    assert seen == [(2, 3)] and OnEpisode.wants_checkpoints is False
    trainer = Trainer.fresh([make_config("ddpg", "smoke")], [None])  # no callback: the base
    assert type(trainer.callback) is Callback and trainer.barrier.save is None


# -- the checkpoint file, pinned -----------------------------------------------------------
def test_the_checkpoint_file_layout_is_pinned(tmp_path: Path) -> None:
    assert (FORMAT, MAGIC, MANIFEST) == (3, b"harness-checkpoint/3\n", "members.txt")
    data = checkpoint.encode({"members": [], "run_ids": ["a"]})
    head = len(MAGIC) + 65
    assert data[:len(MAGIC)] == MAGIC and data[head - 1:head] == b"\n"
    assert data[len(MAGIC):head - 1] == hashlib.sha256(data[head:]).hexdigest().encode()
    body = torch.load(io.BytesIO(data[head:]), weights_only=True)
    assert list(body) == ["format", "members", "run_ids"] and body["format"] == 3
    path = tmp_path / "pop" / "checkpoint.pt"
    checkpoint.save(path, {"members": [], "run_ids": ["a"]}, members=["h1", "h2"])
    assert path.read_bytes() == data and (path.parent / MANIFEST).read_text() == "h1\nh2"
    assert checkpoint.load(path) == {"format": 3, "members": [], "run_ids": ["a"]}


def test_a_trainers_state_has_the_pinned_keys() -> None:
    state = Trainer.fresh(_configs(n=2), [None, None]).state_dict()
    assert list(state) == STATE_KEYS
    assert [list(m) for m in state["members"]] == [["episode", "status", "reason", "rows",
                                                    "evals"]] * 2
    assert list(state["replay"]) == ["data", "size", "cursor"]
    assert list(state["best_actors"]) == ["rows", "kept"]
    assert state["config_hashes"] == [c.config_hash() for c in _configs(n=2)]
    assert len(state["generators"]) == 2


# -- the phases, with the caller's positions -------------------------------------------------
@pytest.mark.slow
def test_the_phases_come_in_order_with_the_callers_positions(store: str) -> None:
    configs = _configs()
    done = RunTracker.start(configs[1], "phases", tracking_uri=store)
    done.finish("FINISHED")  # member 1 is done: the trainer trains 0 and 2 as its 0 and 1
    log = Log()
    results = train_population(configs, experiment="phases", callback=log)
    assert [r.status for r in results] == ["FINISHED"] * 3
    assert results[1].skipped and results[1].run_id == done.run_id
    episodes = [e for e in log.events if e[0] == "episode"]
    for k in (0, 2):
        assert [e[2] for e in episodes if e[1] == k] == [1, 2, 3, 4]
    assert {e[1] for e in episodes} == {0, 2}
    # One checkpoint, once both members ended episode 2 and before either began episode 3.
    at = log.events.index(("checkpoint", (3, 3)))
    before, after = log.events[:at], log.events[at + 1:]
    assert sorted(e[1:] for e in before) == [(0, 1), (0, 2), (2, 1), (2, 2)]
    assert [e for e in after if e[0] == "checkpoint"] == []
    for k in (0, 2):  # each member ends after its last episode, once
        assert [e for e in after if e[0] == "end" and e[1] == k] == [("end", k, "finished")]
        assert after.index(("end", k, "finished")) > after.index(("episode", k, 4))
    payload = log.payloads[0]
    assert list(payload) == [*STATE_KEYS, "run_ids"]  # ``format`` is the file's own
    assert payload["run_ids"] == [results[0].run_id, results[2].run_id]  # trainer order
    assert payload["config_hashes"] == [configs[0].config_hash(), configs[2].config_hash()]
    assert not checkpoint.checkpoint_path("phases", [configs[0], configs[2]]).exists()


@pytest.mark.slow
def test_a_restored_trainer_is_given_the_callback(store: str) -> None:
    configs = _configs(episodes=5, n=2)

    def stop(member: int, episode: int, _row: dict[str, float]) -> None:
        if member == 1 and episode == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    first_log = Log()
    first = train_population(configs, experiment="restored", on_episode=stop,
                             callback=first_log)
    assert [r.status for r in first] == ["KILLED"] * 2
    assert ("checkpoint", (3, 3)) in first_log.events
    assert [e for e in first_log.events if e[0] == "end"] == []
    path = checkpoint.checkpoint_path("restored", configs)
    data = path.read_bytes()  # the file as the next session will read it
    head = len(MAGIC) + 65
    assert data.startswith(MAGIC)
    state = torch.load(io.BytesIO(data[head:]), weights_only=True)
    assert list(state) == FILE_KEYS and state["run_ids"] == [r.run_id for r in first]
    assert [m["episode"] for m in state["members"]] == [3, 3]

    log = Log()
    second = train_population(configs, experiment="restored", callback=log)
    assert [r.status for r in second] == ["FINISHED"] * 2
    assert [r.run_id for r in second] == [r.run_id for r in first]
    episodes = [e for e in log.events if e[0] == "episode"]
    for k in (0, 1):  # the restored trainer reports from where the checkpoint stood
        assert [e[2] for e in episodes if e[1] == k] == [3, 4, 5]
    assert ("checkpoint", (5, 5)) in log.events  # the barrier after episode 4: saved
    assert log.payloads[-1]["run_ids"] == [r.run_id for r in first]
    assert sorted(e for e in log.events if e[0] == "end") == [("end", 0, "finished"),
                                                               ("end", 1, "finished")]
    assert not path.exists()
