"""Planning against the store, dry runs, and real grids on the local process pool."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

from harness.contract import harness_home
from harness.grids.grid import expand, parse_grid
from harness.grids.launch import run_grid
from harness.grids.planning import plan
from harness.store import tracking
from harness_cli.main import main as _cli_main

pytestmark = pytest.mark.slow  # launches grids, spawns and kills launchers


def main_grid(argv: list[str]) -> int:
    """``harness grid ARGV`` through the console entry point."""
    return _cli_main(["grid", *argv])

REPO = Path(__file__).resolve().parent.parent


def tiny_grid(path: Path, name: str = "tiny", algos: tuple[str, ...] = ("ddpg", "td3"),
              **overrides: object) -> Path:
    """A 2-run smoke grid (seconds per run) written to ``path``."""
    data = {
        "name": name, "profile": "smoke",
        "axes": {"algo": list(algos), "strategy": ["dynamic"], "reward": ["all"], "seed": [0]},
        "studies": {"table4": {}, "table5": {"algo": [algos[0]]}},
        "overrides": {"episodes": 2, "max_steps": 8, **overrides},
    }
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture()
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """A fresh (not yet created) sqlite store; returns its URI."""
    home = tmp_path / "home"
    uri = f"sqlite:///{home / 'mlflow.db'}"
    monkeypatch.setenv("HARNESS_HOME", str(home))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri


def _dead_pid() -> str:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return str(proc.pid)


def _seed_run(uri: str, experiment: str, spec, status: str | None, pid: str | None = None,
              episodes: int = 0) -> str:
    """Put a run for ``spec`` in the store through the harness's own tracker, with
    ``episodes`` episodes' returns logged."""
    tracker = tracking.RunTracker.start(spec.config, experiment, tracking_uri=uri,
                                        grid=experiment, studies=list(spec.studies))
    for episode in range(1, episodes + 1):
        tracker.log_metrics({"train/episode_return": -1.0}, step=episode)
    tracker.flush()
    if pid is not None:
        tracker.client.set_tag(tracker.run_id, "pid", pid)
    if status is not None:
        tracker.finish(status)
    return tracker.run_id


def _runs(uri: str, experiment: str) -> list:
    return [r for runs in tracking.existing_runs(experiment, uri).values() for r in runs]


def test_dry_run_on_a_fresh_store_creates_nothing(store: str, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    assert main_grid([str(REPO / "ablations" / "smoke.yaml"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.count("would start") == 12
    assert "grid smoke: 12 runs: 0 done, 12 to run in 3 population(s)" in out
    assert "0 orphan(s)" in out
    assert "ddpg-dynamic-all-s0" in out and "table4,table5" in out
    assert not (tmp_path / "home").exists()


def test_dry_run_lists_done_orphans_and_live_runs_and_changes_nothing(
        store: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    grid = parse_grid(yaml.safe_load(tiny_grid(tmp_path / "g.yaml", algos=("ddpg", "td3", "sac"))
                                     .read_text()))
    done, orphan, live = expand(grid)
    tracking.ensure_experiment(grid.name, store)
    done_id = _seed_run(store, grid.name, done, "FINISHED")
    orphan_id = _seed_run(store, grid.name, orphan, None, pid=_dead_pid(), episodes=1)
    live_id = _seed_run(store, grid.name, live, None, episodes=2)  # this very (live) process
    before = {r.run_id: r.status for r in _runs(store, grid.name)}

    planned, orphans = plan(grid, store, stale_after_s=120.0, dry_run=True)
    assert [(p.action, p.run_id) for p in planned] == [
        ("done", done_id), ("resume", orphan_id), ("busy", live_id)]
    assert orphans == [orphan_id]

    assert main_grid([str(tmp_path / "g.yaml"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    n = live.config.episodes
    assert "done (FINISHED)" in out and f"would resume (orphan, episode 1/{n})" in out
    assert f"running elsewhere (skipped, episode 2/{n})" in out and orphan_id in out
    assert f"1 running elsewhere (2 of {n} episodes)" in out
    assert "1 orphan(s) would be marked KILLED" in out
    assert {r.run_id: r.status for r in _runs(store, grid.name)} == before


def test_live_run_is_not_duplicated_and_finished_runs_are_not_redone(
        store: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = tiny_grid(tmp_path / "g.yaml")
    grid = parse_grid(yaml.safe_load(path.read_text()))
    done, live = expand(grid)
    tracking.ensure_experiment(grid.name, store)
    _seed_run(store, grid.name, done, "FINISHED")
    live_id = _seed_run(store, grid.name, live, None)
    # Nothing is left to start: no worker pool, exit 1 because one run is not FINISHED.
    assert run_grid(path, workers=1, progress=False) == 1
    out = capsys.readouterr().out
    assert "RUNNING" in out and "running elsewhere" in out and "done earlier" in out
    runs = _runs(store, grid.name)
    assert len(runs) == 2
    assert {r.run_id: r.status for r in runs}[live_id] == "RUNNING"
    MlflowClient(store).set_terminated(live_id, "FINISHED")
    assert run_grid(path, workers=1, progress=False) == 0
    assert len(_runs(store, grid.name)) == 2


def _finished_by_hash(uri: str, experiment: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for run in _runs(uri, experiment):
        if run.status == "FINISHED":
            out.setdefault(run.tags["config_hash"], []).append(run.run_id)
    return out


def test_local_pool_failure_does_not_stop_the_grid_and_rerun_completes_it(
        store: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = tiny_grid(tmp_path / "g.yaml")
    grid = parse_grid(yaml.safe_load(path.read_text()))
    good, bad = expand(grid)
    # A file where one run's checkpoint folder goes makes exactly that run fail (its
    # first checkpoint cannot be written; a corrupt checkpoint would be refused, kept
    # aside and retrained: tests/test_checkpoint_trust.py).
    broken = harness_home() / "checkpoints" / grid.name / bad.config_hash
    broken.parent.mkdir(parents=True)
    broken.write_bytes(b"not a folder")

    assert run_grid(path, workers=2, command="harness grid g.yaml") == 1
    out, err = capsys.readouterr()
    # The progress bar (stderr): episodes, runs done/total, failed; the failure as one line.
    assert "grid tiny: " in err and "ep/s" in err
    assert "runs 2/2 done, 1 failed" in err and "ETA 0s" in err  # none left to run
    assert f"{bad.run_name}: FAILED: " in err
    assert f"{good.run_name}  {good.config_hash}  FINISHED" in out
    assert f"{bad.run_name}   {bad.config_hash}  FAILED" in out
    assert "grid tiny: 2 runs: 1 FAILED, 1 FINISHED" in out
    finished = _finished_by_hash(store, grid.name)
    assert list(finished) == [good.config_hash]
    run = MlflowClient(store).get_run(finished[good.config_hash][0])
    assert run.data.tags["grid"] == "tiny"
    assert run.data.tags["studies"] == "table4,table5"
    assert tracking.read_artifact_text(MlflowClient(store), run.info.run_id,
                                       "command.txt").strip() == "harness grid g.yaml"

    broken.unlink()
    assert run_grid(path, workers=2, progress=False) == 0
    out = capsys.readouterr().out
    assert "done earlier" in out and "grid tiny: 2 runs: 2 FINISHED" in out
    after = _finished_by_hash(store, grid.name)
    assert after[good.config_hash] == finished[good.config_hash]  # not redone
    assert sorted(after) == sorted([good.config_hash, bad.config_hash])
    assert all(len(ids) == 1 for ids in after.values())
    n_runs = len(_runs(store, grid.name))
    # A third pass has nothing to do: no new run, exit 0.
    assert run_grid(path, workers=2, progress=False) == 0
    assert len(_runs(store, grid.name)) == n_runs


def _ppid(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


def test_kill9_of_a_worker_then_rerun_resumes_without_duplicates(
        store: str, tmp_path: Path) -> None:
    path = tiny_grid(tmp_path / "g.yaml", name="killed", episodes=10, max_steps=20)
    grid = parse_grid(yaml.safe_load(path.read_text()))
    specs = expand(grid)
    launcher = subprocess.Popen([sys.executable, "-m", "harness_cli", "grid", str(path),
                                 "--workers", "2", "--no-progress"], cwd=REPO,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True)
    try:
        # Wait for a run's first checkpoint, then kill -9 the worker that runs it. This
        # process opens the store as soon as the driver has put it in place (a fresh
        # store appears whole: tracking._create_store), so that on a loaded machine the
        # first look at the runs does not cost the seconds a short run lasts.
        victim = None
        ckpts = harness_home() / "checkpoints" / grid.name
        db = Path(store.removeprefix("sqlite:///"))
        deadline = time.time() + 120  # generous: cores shared with a study are slow
        opened = False
        while victim is None and time.time() < deadline and launcher.poll() is None:
            time.sleep(0.3)
            if not opened and db.exists():
                _runs(store, grid.name)
                opened = True
            hashes = {p.parent.name for p in ckpts.glob("*/checkpoint.pt")}
            if not hashes:
                continue
            for run in _runs(store, grid.name):
                if run.status == "RUNNING" and run.tags.get("config_hash") in hashes:
                    victim = run
                    break
        assert victim is not None, "no run reached its first checkpoint"
        pid = int(victim.tags["pid"])
        assert _ppid(pid) == launcher.pid  # a worker of the pool, not the driver
        os.kill(pid, signal.SIGKILL)
        out, _ = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    text = out.decode(errors="replace")
    assert launcher.returncode == 1, text
    assert "worker process died" in text
    # The launcher left nothing RUNNING: the killed run is marked KILLED.
    statuses = {r.run_id: r for r in _runs(store, grid.name)}
    assert statuses[victim.run_id].status == "KILLED"
    assert "killed_reason" in statuses[victim.run_id].tags
    # The pool's other worker, terminated when the pool broke, ends its run KILLED on
    # its way out; on a loaded machine that can land just after the launcher's exit.
    deadline = time.time() + 30
    while any(r.status == "RUNNING" for r in statuses.values()) and time.time() < deadline:
        time.sleep(0.5)
        statuses = {r.run_id: r for r in _runs(store, grid.name)}
    assert all(r.status != "RUNNING" for r in statuses.values()), [
        (r.run_id, r.tags.get("pid")) for r in statuses.values()
        if r.status == "RUNNING"]

    assert run_grid(path, workers=2, progress=False) == 0
    finished = _finished_by_hash(store, grid.name)
    assert sorted(finished) == sorted(s.config_hash for s in specs)
    assert all(len(ids) == 1 for ids in finished.values())  # none duplicated
    client = MlflowClient(store)
    # The victim had a checkpoint: the rerun resumed it (same run id, back to FINISHED),
    # and every episode is in its history exactly once.
    resumed = client.get_run(victim.run_id)
    assert resumed.info.status == "FINISHED"
    assert resumed.data.tags.get("resumed") == "true"
    for ids in finished.values():
        steps = [m.step for m in client.get_metric_history(ids[0], "episode/return")]
        assert sorted(steps) == list(range(1, 11))
    assert not list((harness_home() / "checkpoints" / grid.name).glob("*"))  # nor folders


def test_a_busy_store_while_polling_progress_does_not_end_the_driver(
        store: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """sqlite's "database is locked" (another process holding the write lock past the
    timeout) while the driver polls progress once ended the driver with a traceback and
    left its workers training unwatched; the poll is best effort."""
    from mlflow.exceptions import MlflowException

    def busy(*_args: object, **_kw: object) -> int:
        raise MlflowException("(sqlite3.OperationalError) database is locked")

    from harness.grids import progress

    monkeypatch.setattr(progress, "episodes_by_run", busy)
    path = tiny_grid(tmp_path / "g.yaml", algos=("ddpg",))
    assert run_grid(path, workers=1, progress=True) == 0
    assert len(_finished_by_hash(store, "tiny")) == 1


def test_dry_run_estimates_each_study_and_counts_the_committed_export(
        store: str, capsys: pytest.CaptureFixture) -> None:
    assert main_grid([str(REPO / "ablations" / "standard.yaml"), "--dry-run",
                      "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "estimate: the cost model (harness/grids/planning.py) × " in out
    assert "docs/profiles.md" in out
    for study in ("table4", "table5"):
        assert f"  study {study}: " in out and "member-steps to do, ≈ " in out
    assert "exports/standard holds 84 of the grid's 84 runs" in out
    assert "warning: the rest of grid standard is hours of work on this machine" in out


def test_progress_on_a_pipe_prints_lines_with_an_eta_and_no_pybullet_banner(
        store: str, tmp_path: Path) -> None:
    """stderr to a pipe (not a terminal, no width): plain progress lines, each whole."""
    path = tiny_grid(tmp_path / "g.yaml", algos=("ddpg",))
    proc = subprocess.run([sys.executable, "-m", "harness_cli", "grid", str(path),
                           "--workers", "1"], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    progress = [line for line in lines if line.startswith("grid tiny: ")]
    assert progress, proc.stderr
    assert all(" ep/s, ETA " in line for line in progress), progress
    assert progress[-1].startswith("grid tiny: 2/2 ep (100%)"), progress
    assert "?ep/s" not in proc.stderr
    assert not any("pybullet build time" in line for line in lines), proc.stderr
    client = MlflowClient(store)
    exp = client.get_experiment_by_name("tiny")
    parent = [r for r in client.search_runs([exp.experiment_id])
              if r.data.tags.get("harness.kind") == "grid"]
    plan_txt = tracking.read_artifact_text(client, parent[0].info.run_id, "plan.txt")
    assert "would" not in plan_txt and " started " in plan_txt  # what was done
    assert "1 runs: 0 done, 1 started in 1 population(s)" in plan_txt


def test_the_bar_draws_on_a_terminal_that_reports_no_size(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A terminal of 0 x 0 (some terminals, `script`): tqdm alone drew nothing at all."""
    import fcntl
    import pty
    import struct
    import termios

    from harness.grids.planning import Population, population_cost
    from harness.grids.progress import Progress

    spec = expand(parse_grid(yaml.safe_load(tiny_grid(tmp_path / "g.yaml").read_text())))[0]
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 0, 0, 0, 0))
    with os.fdopen(slave, "w") as tty:
        monkeypatch.setattr(sys, "stderr", tty)
        bar = Progress("grid tiny", [Population([spec], cost=population_cost(
            [spec.config]))], workers=1, enabled=True)
        bar.episodes = {spec.config_hash: 1}
        bar.show("runs 0/1 done")
        bar.close()
    # Read to the end: one read can return part of what was written when the kernel has
    # not yet moved the rest across the pty (its flush runs later on a loaded machine);
    # with the slave side closed, the master reads what is left, then EIO.
    chunks = []
    while True:
        try:
            chunk = os.read(master, 65536)
        except OSError:
            break
        if not chunk:
            break
        chunks.append(chunk)
    os.close(master)
    text = b"".join(chunks).decode(errors="replace")
    assert "grid tiny:  50%|" in text and "1/2 ep" in text, text
    assert " ep/s, ETA " in text and ", , " not in text, text
