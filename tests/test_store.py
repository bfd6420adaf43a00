"""The local store: created whole or not at all, and every experiment's artifacts inside
HARNESS_HOME (issue 24, items 1 and 4). Real sqlite stores, real processes."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from harness.config import make_config
from harness.store.tracking import StoreError, client, ensure_experiment
from harness.training.runner import train

pytestmark = pytest.mark.slow  # trains a run, kills processes creating a store

DIE_WHILE_CREATING = textwrap.dedent("""
    import os, signal
    import mlflow.store.db.utils as utils
    real = utils._initialize_tables
    def dying(engine):
        real(engine)  # the tables are made; the store is not in place yet
        os.kill(os.getpid(), signal.SIGKILL)
    utils._initialize_tables = dying
    from harness.store.tracking import client
    client()
""")


def test_a_driver_killed_while_it_creates_the_store_leaves_no_store(fresh_home: Path) -> None:
    died = subprocess.run([sys.executable, "-c", DIE_WHILE_CREATING], capture_output=True)
    assert died.returncode == -signal.SIGKILL
    db = fresh_home / "mlflow.db"
    assert not db.exists()
    assert list(fresh_home.glob("mlflow.db.creating-*"))  # what the kill left: a temp file
    assert ensure_experiment("after") != "0"  # the next command builds the store afresh
    assert db.exists() and not list(fresh_home.glob("mlflow.db.creating-*"))


def test_a_damaged_store_is_named_in_one_line_with_what_to_do(tmp_path: Path) -> None:
    db = tmp_path / "damaged.db"
    client(f"sqlite:///{db}")
    with sqlite3.connect(db) as conn:  # as a migration killed half-way leaves it
        conn.execute("DROP TABLE experiment_tags")
    broken = tmp_path / "copy.db"  # another URI: this process has not opened it yet
    db.rename(broken)
    with pytest.raises(StoreError, match=rf"^store {broken} cannot be opened \(.+\); .*"
                                         rf"move it aside and rerun \(mv {broken} "):
        client(f"sqlite:///{broken}")


def test_the_default_experiment_keeps_its_artifacts_under_harness_home(
        fresh_home: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    result = train(make_config("ddpg", "smoke", episodes=2), experiment="Default")
    assert result.status == "FINISHED"
    run = client().get_run(result.run_id)
    assert run.info.experiment_id == "0"
    assert run.info.artifact_uri.startswith((fresh_home / "artifacts").as_uri())
    assert list(elsewhere.iterdir()) == []  # no ./mlruns


def test_an_old_store_whose_default_writes_outside_is_refused(fresh_home: Path) -> None:
    ensure_experiment("Default")
    with sqlite3.connect(fresh_home / "mlflow.db") as conn:  # as MLflow itself makes it
        conn.execute("UPDATE experiments SET artifact_location = 'file:///elsewhere/mlruns/0' "
                     "WHERE experiment_id = 0")
    with pytest.raises(StoreError, match=r"^experiment 'Default' of .* keeps its artifacts at "
                                         r"/elsewhere/mlruns/0, outside .* \(an experiment "
                                         r"MLflow created, not the harness\): use another "
                                         r"--experiment name$"):
        ensure_experiment("Default")


def test_a_finished_population_leaves_no_folder_even_after_a_write_was_killed(
        fresh_home: Path) -> None:
    # A worker killed (kill -9) inside checkpoint.save leaves atomic_write's temporary file;
    # the rerun that finishes the population must still remove its folder.
    from harness.training.checkpointing import checkpoint

    config = make_config("ddpg", "smoke")
    path = checkpoint.checkpoint_path("killed", config)
    checkpoint.save(path, {"run_ids": ["x"]}, members=[config.config_hash()])
    (path.parent / f"{path.name}k3x9a1.tmp").write_bytes(b"half a checkpoint")
    (path.parent / "someone_elses.txt").write_text("kept")
    checkpoint.remove(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["someone_elses.txt"]
    (path.parent / "someone_elses.txt").unlink()
    checkpoint.save(path, {"run_ids": ["x"]}, members=[config.config_hash()])
    (path.parent / f"{checkpoint.MANIFEST}q1w2e3.tmp").write_bytes(b"")
    checkpoint.remove(path)
    assert not path.parent.exists()
