"""Durable state through a URI (``HARNESS_STATE_URI``) and the cluster's claim registry,
without a cluster: fsspec's in-memory file system stands for an object store."""

from __future__ import annotations

from pathlib import Path

import fsspec
import pytest
import torch
import yaml

from harness.config import make_config
from harness.grids import ray_claims
from harness.grids.ray_claims import ClaimRegistry
from harness.store import state_uri
from harness.store.state_uri import StatePath
from harness.training.checkpointing import checkpoint


@pytest.fixture
def memory_uri(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> str:
    """``HARNESS_STATE_URI`` on a fresh in-memory store (HARNESS_HOME in tmp_path)."""
    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "home"))
    uri = f"memory://state-{tmp_path.name}"
    monkeypatch.setenv(state_uri.STATE_URI_ENV, uri)
    yield uri
    if fsspec.filesystem("memory").exists(f"/state-{tmp_path.name}"):
        fsspec.filesystem("memory").rm(f"/state-{tmp_path.name}", recursive=True)


def test_a_checkpoint_goes_to_the_state_uri_whole_and_comes_back(
        memory_uri: str, tmp_path: Path) -> None:
    config = make_config("ddpg", "smoke")
    path = checkpoint.checkpoint_path("exp", config)
    assert isinstance(path, StatePath)
    assert str(path) == f"{memory_uri}/checkpoints/exp/{config.config_hash()}/checkpoint.pt"
    assert checkpoint.load(path) is None and checkpoint.populations("exp") == {}
    checkpoint.save(path, {"run_ids": ["r1"], "w": torch.arange(3)},
                    members=[config.config_hash()])
    state = checkpoint.load(path)
    assert state is not None and state["run_ids"] == ["r1"] and state["w"].tolist() == [0, 1, 2]
    assert checkpoint.populations("exp") == {config.config_hash(): [config.config_hash()]}
    assert not (tmp_path / "home").exists()  # nothing on the node's own disk
    checkpoint.remove(path)
    assert not path.exists() and not path.parent.exists()
    assert checkpoint.populations("exp") == {}


def test_a_write_that_fails_midway_leaves_the_old_checkpoint_and_no_litter(
        memory_uri: str) -> None:
    config = make_config("td3", "smoke")
    path = checkpoint.checkpoint_path("exp", config)
    checkpoint.save(path, {"run_ids": ["old"]}, members=[config.config_hash()])

    class Boom:
        def __reduce__(self):  # noqa: ANN204 (pickled by torch.save)
            raise RuntimeError("killed while writing")

    with pytest.raises(RuntimeError, match="^killed while writing$"):
        checkpoint.save(path, {"run_ids": ["new"], "x": Boom()})
    assert checkpoint.load(path)["run_ids"] == ["old"]
    assert sorted(p.name for p in path.parent.glob("*")) == ["checkpoint.pt", "members.txt"]


def test_a_wrong_checkpoint_in_the_store_is_refused_and_kept(memory_uri: str) -> None:
    config = make_config("sac", "smoke")
    path = checkpoint.checkpoint_path("exp", config)
    path.write_atomic(lambda fh: torch.save({"format": 1}, fh))  # an older format
    with pytest.raises(checkpoint.CheckpointRefused,
                       match=r"^not a checkpoint of format 3 \(no b'harness-checkpoint/3' "
                             r"header\)$"):
        checkpoint.load(path)
    data = checkpoint.encode({"run_ids": ["x"]})
    path.write_atomic(lambda fh: fh.write(data[:-1] + bytes([data[-1] ^ 1])))  # one bit
    with pytest.raises(checkpoint.CheckpointRefused, match="sha256 digest does not match"):
        checkpoint.load(path)
    assert path.exists()  # kept for a person to look at
    aside = checkpoint.move_aside(path, "a test")  # a remote store: copied, then removed
    assert not path.exists() and aside.exists() and aside.name.startswith("refused-")
    note = aside.parent / (aside.name.removesuffix(".pt") + ".txt")
    assert note.read_text() == "checkpoint.pt refused: a test\n"


def test_a_local_state_uri_is_the_default_layout_exactly(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    config = make_config("ddpg", "smoke")
    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "home"))
    monkeypatch.delenv(state_uri.STATE_URI_ENV, raising=False)
    default = checkpoint.checkpoint_path("exp", config)
    assert default == tmp_path / "home" / "checkpoints" / "exp" / config.config_hash() / \
        "checkpoint.pt"
    for uri in ((tmp_path / "home").as_uri(), str(tmp_path / "home")):
        monkeypatch.setenv(state_uri.STATE_URI_ENV, uri)
        assert checkpoint.checkpoint_path("exp", config) == default  # a plain Path


def test_an_unknown_scheme_is_refused_in_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(state_uri.STATE_URI_ENV, "nosuchfs://bucket/x")
    with pytest.raises(ValueError, match=r"^state URI 'nosuchfs://bucket/x': Protocol not "
                                         r"known: nosuchfs$"):
        checkpoint.checkpoint_path("exp", make_config("ddpg", "smoke"))
    monkeypatch.setenv(state_uri.STATE_URI_ENV, "memory://x")  # a name never leaves the root
    with pytest.raises(ValueError, match="^experiment: '../x' must be 1 to 64 characters"):
        state_uri.experiment_folder("checkpoints", "../x")


def test_the_registry_is_all_or_nothing_and_a_lease_not_renewed_lapses(
        monkeypatch: pytest.MonkeyPatch) -> None:
    now = [100.0]
    monkeypatch.setattr(ray_claims.time, "monotonic", lambda: now[0])
    reg = ClaimRegistry()
    assert reg.claim("a", "1@h since 0", ["x", "y"], lease_s=30)
    assert not reg.claim("b", "2@h since 0", ["z", "y"], lease_s=30)  # y is a's: z not taken
    assert reg.holder("z") is None and reg.holder("y") == "1@h since 0"
    assert reg.claim("a", "1@h since 0", ["y"], lease_s=30)  # its own: still its own
    now[0] += 20
    assert reg.renew("a", ["x"], lease_s=30) == []  # x renewed until 150, y not (until 130)
    now[0] += 15
    assert reg.holder("y") is None and reg.holder("x") == "1@h since 0"
    assert reg.claim("b", "2@h since 0", ["y"], lease_s=30)  # a's lapsed lease: b takes it
    assert reg.renew("a", ["x", "y"], lease_s=30) == ["y"]  # a learns that it lost y
    reg.release("a", ["x", "y"])  # a cannot release b's claim
    assert reg.holder("x") is None and reg.holder("y") == "2@h since 0"


def test_a_grid_with_a_state_uri_of_an_unknown_scheme_is_refused_and_creates_nothing(
        fresh_home: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    from harness.grids.launch import run_grid

    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump({
        "name": "g", "profile": "smoke", "studies": {"table4": {}},
        "axes": {"algo": ["ddpg"], "strategy": ["random"], "reward": ["all"], "seed": [0]}}))
    monkeypatch.setenv(state_uri.STATE_URI_ENV, "nosuchfs://bucket/x")
    assert run_grid(path, progress=False) == 2
    assert capsys.readouterr().err == ("error: state URI 'nosuchfs://bucket/x': Protocol not "
                                       "known: nosuchfs\n")
    assert not fresh_home.exists()
