"""One owner per configuration and a driver that owns its workers (claims, kills, the UI)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient
from net_support import free_port
from test_launch import REPO, _finished_by_hash, _runs, tiny_grid

from harness import ownership
from harness.contract import harness_home
from harness.grids.grid import expand, parse_grid
from harness.grids.launch import run_grid
from harness.store import tracking

pytestmark = pytest.mark.slow  # spawns launchers and kills them

HOLD = ("import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
        "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, b'9@elsewhere since 0'); "
        "print('held', flush=True); time.sleep(60)")  # parked until the test kills it


def _hold(path: Path) -> subprocess.Popen:
    """Another process holding the claim file ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"held"
    return proc


def test_a_claim_is_exclusive_all_or_nothing_and_ends_with_its_holder(store: str) -> None:
    mine = ownership.Claims("exp")
    assert mine.claim(["b", "a"]) and set(mine.held) == {"a", "b"}
    assert ownership.holder("exp", "a").startswith(f"{os.getpid()}@")  # seen from outside
    other = _hold(ownership.claims_dir("exp") / "c.lock")
    try:
        assert ownership.holder("exp", "c") == "9@elsewhere since 0"
        assert not mine.claim(["c", "d"])  # c is held: d is not kept either
        assert set(mine.held) == {"a", "b"}
    finally:
        other.kill()
        other.wait()
    assert ownership.holder("exp", "c") is None  # the lease ended with its holder
    assert mine.claim(["c", "d"])
    mine.close()
    assert ownership.holder("exp", "a") is None


def test_dry_run_reports_a_configuration_claimed_elsewhere(
        store: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = tiny_grid(tmp_path / "g.yaml")
    first, _ = expand(parse_grid(yaml.safe_load(path.read_text())))
    other = _hold(ownership.claims_dir("tiny") / f"{first.config_hash}.lock")
    try:
        assert run_grid(path, dry_run=True) == 0
    finally:
        other.kill()
        other.wait()
    out = capsys.readouterr().out
    assert "running elsewhere (skipped) claimed by 9@elsewhere since 0" in out
    assert out.count("would start") == 1 and "1 running elsewhere" in out
    assert not (tmp_path / "home" / "mlflow.db").exists()


def test_a_claimed_configuration_is_skipped_not_trained(
        store: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = tiny_grid(tmp_path / "g.yaml", algos=("ddpg",))
    (spec,) = expand(parse_grid(yaml.safe_load(path.read_text())))
    other = _hold(ownership.claims_dir("tiny") / f"{spec.config_hash}.lock")
    try:
        assert run_grid(path, workers=1, progress=False) == 1
    finally:
        other.kill()
        other.wait()
    out = capsys.readouterr().out
    assert "RUNNING" in out and "running elsewhere (claimed by 9@elsewhere" in out
    assert _runs(store, "tiny") == []  # nothing trained, no grid run either
    assert MlflowClient(store).get_experiment_by_name("tiny").tags[
        "mlflow.experimentKind"] == "custom_model_development"


def _grid_cmd(path: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "harness_cli", "grid", str(path), "--no-progress", *extra]


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.add(child)
            todo.append(child)
    return out


def _alive(pids: set[int]) -> set[int]:
    out = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            out.add(pid)
    return out


def _left_after(pids: set[int], timeout: float) -> dict[int, str]:
    """Those of ``pids`` still alive after ``timeout`` seconds, with their command lines."""
    deadline = time.time() + timeout
    while _alive(pids) and time.time() < deadline:
        time.sleep(0.3)
    out = {}
    for pid in _alive(pids):
        try:
            out[pid] = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            pass
    return out


def _wait_running(uri: str, experiment: str, proc: subprocess.Popen, timeout: float = 90):
    """The first member run RUNNING in the store (the driver is then well under way)."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
        if not (harness_home() / "mlflow.db").exists():
            continue
        # the pid tag follows the run's creation: wait for it (a loaded machine is slow)
        running = [r for r in _runs(uri, experiment)
                   if r.status == "RUNNING" and "pid" in r.tags]
        if running:
            return running[0]
    raise AssertionError("no run started")


def test_two_grids_at_once_on_a_fresh_store_train_each_configuration_once(
        store: str, tmp_path: Path) -> None:
    path = tiny_grid(tmp_path / "g.yaml", name="twice", algos=("ddpg", "td3", "sac"))
    specs = expand(parse_grid(yaml.safe_load(path.read_text())))
    env = {**os.environ, "MLFLOW_TRACKING_URI": store}
    procs = [subprocess.Popen(_grid_cmd(path, "--workers", "1", "--population", "1"),
                              cwd=REPO, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT) for _ in range(2)]
    outs = [p.communicate(timeout=300)[0].decode(errors="replace") for p in procs]
    for proc, out in zip(procs, outs, strict=True):
        assert "Traceback" not in out and "duplicate column" not in out, out
        assert proc.returncode in (0, 1), out
    finished = _finished_by_hash(store, "twice")
    assert sorted(finished) == sorted(s.config_hash for s in specs)
    assert all(len(ids) == 1 for ids in finished.values()), finished
    assert len(_runs(store, "twice")) == len(specs)  # nothing KILLED or FAILED beside
    # Every member run is nested under the grid run of the driver that created it.
    client = MlflowClient(store)
    exp = client.get_experiment_by_name("twice")
    grid_runs = {r.info.run_id: r for r in client.search_runs([exp.experiment_id])
                 if r.data.tags.get("harness.kind") == "grid"}
    assert 1 <= len(grid_runs) <= 2
    for ids in finished.values():
        tags = client.get_run(ids[0]).data.tags
        assert tags["mlflow.parentRunId"] in grid_runs
        assert tags["mlflow.source.name"].startswith("harness grid ")  # the command line
        assert tags["mlflow.source.git.commit"] == tags["git_commit"]
    for run in grid_runs.values():
        assert run.info.status == "FINISHED"
        names = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"grid.yaml", "plan.txt", "summary.txt"} <= names
        assert tracking.read_artifact_text(client, run.info.run_id, "grid.yaml") == \
            path.read_text()


def test_kill9_of_the_driver_leaves_no_worker_and_a_rerun_reuses_its_killed_run(
        store: str, tmp_path: Path) -> None:
    # No checkpoint before the end: the killed run has nothing to resume from.
    path = tiny_grid(tmp_path / "g.yaml", name="k9", algos=("ddpg",), episodes=60,
                     max_steps=20, checkpoint_every=1000)
    driver = subprocess.Popen(_grid_cmd(path, "--workers", "1"), cwd=REPO,
                              env={**os.environ, "MLFLOW_TRACKING_URI": store},
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        victim = _wait_running(store, "k9", driver)
        below = _descendants(driver.pid)
        assert int(victim.tags["pid"]) in below
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait()
        assert not _left_after(below, 20)
    finally:
        for pid in _alive(_descendants(driver.pid)):
            os.kill(pid, signal.SIGKILL)
    # The worker ended its run KILLED on its way out (or the rerun marks it an orphan).
    assert run_grid(path, workers=1, progress=False) == 0
    runs = _runs(store, "k9")
    assert [(r.run_id, r.status) for r in runs] == [(victim.run_id, "FINISHED")]
    assert runs[0].tags["resumed"] == "true"


def test_sigterm_of_the_driver_ends_runs_killed_prints_the_summary_and_a_rerun_finishes(
        store: str, tmp_path: Path) -> None:
    path = tiny_grid(tmp_path / "g.yaml", name="term", episodes=60, max_steps=20)
    specs = expand(parse_grid(yaml.safe_load(path.read_text())))
    driver = subprocess.Popen(_grid_cmd(path, "--workers", "1", "--population", "1"),
                              cwd=REPO, env={**os.environ, "MLFLOW_TRACKING_URI": store},
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        victim = _wait_running(store, "term", driver)
        ckpts = harness_home() / "checkpoints" / "term"
        deadline = time.time() + 60
        while not list(ckpts.glob("*/checkpoint.pt")) and time.time() < deadline:
            time.sleep(0.3)
        below = _descendants(driver.pid)
        driver.send_signal(signal.SIGTERM)
        out = driver.communicate(timeout=120)[0].decode(errors="replace")
    finally:
        if driver.poll() is None:
            driver.kill()
    assert driver.returncode == 1, out
    assert "Traceback" not in out, out
    assert "grid term: 2 runs: 2 KILLED" in out, out  # the summary, both runs
    assert "interrupted before it started" in out  # the second never began
    assert not _left_after(below, 5)
    runs = _runs(store, "term")
    assert [(r.run_id, r.status) for r in runs] == [(victim.run_id, "KILLED")], (
        out, [r.tags for r in runs])
    assert "SIGTERM" in runs[0].tags["killed_reason"]
    client = MlflowClient(store)
    parent = client.get_run(runs[0].tags["mlflow.parentRunId"])
    assert parent.info.status == "KILLED"
    assert list(ckpts.glob("*/checkpoint.pt"))  # kept for the rerun

    assert run_grid(path, workers=1, progress=False) == 0
    runs = _runs(store, "term")
    assert sorted(r.status for r in runs) == ["FINISHED", "FINISHED"]
    assert len({r.tags["config_hash"] for r in runs}) == len(specs)
    resumed = client.get_run(victim.run_id)
    assert resumed.info.status == "FINISHED" and resumed.data.tags["resumed"] == "true"
    # Resumed runs keep the parent that created them; the rerun's grid run is noted too.
    assert resumed.data.tags["mlflow.parentRunId"] == parent.info.run_id
    assert resumed.data.tags["grid_run"] != parent.info.run_id


def test_ui_stops_its_mlflow_server_on_sigterm(store: str) -> None:
    tracking.ensure_experiment("ui", store)
    port = free_port()
    ui = subprocess.Popen([sys.executable, "-m", "harness_cli", "ui", "--port", str(port)],
                          cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            with socket.socket() as sock:
                if sock.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.5)
        else:
            raise AssertionError("the MLflow server never listened")
        below = _descendants(ui.pid)
        assert below
        ui.send_signal(signal.SIGTERM)
        ui.wait(timeout=30)
        assert not _left_after(below, 15)
        with socket.socket() as sock:
            assert sock.connect_ex(("127.0.0.1", port)) != 0
    finally:
        if ui.poll() is None:
            ui.kill()


def test_ui_links_open_each_experiment_on_its_runs_table(store: str) -> None:
    """MLflow 3 opens an experiment on its GenAI overview unless the URL asks for the
    model-training views; `harness ui` prints a runs-table link per experiment with runs."""
    tracking.ensure_experiment("empty", store)
    run_id = tracking.start_grid_run("withruns", "grid-withruns", "harness grid g.yaml", store)
    exp_id = MlflowClient(store).get_run(run_id).info.experiment_id
    assert tracking.ui_links("http://127.0.0.1:5000", store) == [
        ("withruns", f"http://127.0.0.1:5000/#/experiments/{exp_id}/runs"
                     "?workflowType=machine_learning&viewStateShareKey=harness")]


def test_a_new_run_names_its_owner_from_its_creation(store: str,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """A worker torn down right after creating its run (the pool broke under it) once left
    a RUNNING run with no pid: mark_orphans could not judge it and it stayed RUNNING."""
    from harness.config import make_config

    created: dict[str, str] = {}
    create = MlflowClient.create_run

    def spy(self: MlflowClient, experiment_id: str, *args: object, **kw: object):
        created.update(kw.get("tags") or {})
        return create(self, experiment_id, *args, **kw)

    monkeypatch.setattr(MlflowClient, "create_run", spy)
    tracker = tracking.RunTracker.start(make_config("ddpg", "smoke"), "owner",
                                        tracking_uri=store)
    assert (created["pid"], created["host"]) == (str(os.getpid()), socket.gethostname())
    assert "heartbeat" in created
    tracker.finish("FINISHED")


def test_harness_run_refuses_a_configuration_another_driver_trains(store: str) -> None:
    # A grid's driver holds the claim of each configuration it trains; `harness run` of the
    # same configuration must not train inside its run nor share its checkpoint folder.
    from harness.config import make_config

    config = make_config("ddpg", "smoke", seed=3)
    other = _hold(ownership.claims_dir("exp") / f"{config.config_hash()}.lock")
    try:
        done = subprocess.run(
            [sys.executable, "-m", "harness_cli", "run", "--algo", "ddpg", "--profile",
             "smoke", "--seed", "3", "--experiment", "exp", "--quiet"],
            capture_output=True, text=True, cwd=REPO, env={**os.environ})
    finally:
        other.kill()
        other.wait()
    assert done.returncode != 0
    last = done.stderr.strip().splitlines()[-1]
    assert last.endswith(f"configuration {config.config_hash()} is being trained by "
                         f"9@elsewhere since 0 (it holds the claim in "
                         f"{ownership.claims_dir('exp')}); wait for it or stop it"), last
    assert _runs(store, "exp") == []  # nothing was trained or recorded
    assert ownership.holder("exp", config.config_hash()) is None  # nor left claimed
