"""A grid on a real two-node Ray cluster with an MLflow tracking server, on one machine.

What it starts (and stops, also when a test fails): an ``mlflow server`` on 127.0.0.1
(sqlite in tmp, ``--serve-artifacts``), a Ray head (``ray start --head --block``, its
own ``--temp-dir``, one CPU) and a worker node (a second ``ray start --address``, its
own temp folder, one CPU). Both are separate raylets started by the CLI, as on a real
cluster (``ray.cluster_utils.Cluster`` would start them from the test's own process and
share its environment; here each node has its own ``HARNESS_HOME`` in its environment,
which is what its tasks see). The durable state goes to a shared folder
(``--state-uri``); the drivers run as ``harness grid`` processes.

Skipped with the reason when the cluster or the server cannot start here. Slow: 5.5 min
on a 2-core machine at load 11-16 (≈ 90 s of it starting the server and the nodes), too
long for ``make test``: it runs only with ``HARNESS_CLUSTER_TEST=1`` (CI runs it as a
step of its own: ``HARNESS_CLUSTER_TEST=1 .venv/bin/python -m pytest -q
tests/test_cluster.py``), and is in ``SLOW_FILES``.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

ray = pytest.importorskip("ray")
pytestmark = [
    pytest.mark.slow,  # starts a two-node Ray cluster and an MLflow server
    pytest.mark.skipif(
        not os.environ.get("HARNESS_CLUSTER_TEST"),
        reason="minutes of wall time: set HARNESS_CLUSTER_TEST=1 to run the two-node cluster test"),
]

from mlflow.tracking import MlflowClient  # noqa: E402
from net_support import free_port  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
START_S = 240.0  # a loaded 2-core machine starts MLflow and two raylets in ≈ 90 s
EPISODES = 16


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (``/proc``: a raylet's workers set their own group)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for kid in children.get(todo.pop(), []):
            out.append(kid)
            todo.append(kid)
    return out


def _kill_tree(proc: subprocess.Popen) -> None:
    """SIGKILL ``proc``, its process group and every process below it; reap it."""
    if proc.poll() is None:
        kids = _descendants(proc.pid)
        for kill in (lambda: os.killpg(proc.pid, signal.SIGKILL),
                     *(lambda k=k: os.kill(k, signal.SIGKILL) for k in kids)):
            try:
                kill()
            except (ProcessLookupError, PermissionError):
                pass
    proc.wait()


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


@dataclass
class Cluster:
    """What the fixture started: where the server, the head and the state are."""

    root: Path
    tracking_uri: str
    address: str
    state: Path
    homes: dict[str, Path]
    env: dict[str, str]
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, name: str, args: list[str], home: Path | None = None) -> None:
        env = dict(self.env, **({"HARNESS_HOME": str(home)} if home else {}))
        log = open(self.root / f"{name}.log", "wb")  # noqa: SIM115 (closed with the process)
        self.procs[name] = subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT,
                                            stdin=subprocess.DEVNULL, start_new_session=True)
        log.close()

    def stop(self, name: str) -> None:
        _kill_tree(self.procs.pop(name))

    def driver(self, grid: Path, home: Path, *extra: str) -> subprocess.CompletedProcess:
        """``harness grid`` against the cluster and the server (its own HARNESS_HOME)."""
        env = dict(self.env, HARNESS_HOME=str(home), MLFLOW_TRACKING_URI=self.tracking_uri)
        return subprocess.run(
            [sys.executable, "-m", "harness_cli", "grid", str(grid), "--backend", "ray",
             "--ray-address", self.address, "--state-uri", self.state.as_uri(),
             "--population", "1", "--no-progress", *extra],
            env=env, capture_output=True, text=True, timeout=600, cwd=self.root)


def _wait(what: str, ready, procs: list[subprocess.Popen], logs: list[Path]) -> None:  # noqa: ANN001
    deadline = time.time() + START_S
    while not ready():
        dead = [p for p in procs if p.poll() is not None]
        if dead or time.time() > deadline:
            why = "exited" if dead else f"not ready after {START_S:.0f} s"
            pytest.skip(f"{what} {why} on this machine:\n"
                        + "\n".join(_tail(log) for log in logs))
        time.sleep(0.5)


def _http_ok(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=2):
            return True
    except OSError:
        return False


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    """An MLflow server and a two-node Ray cluster, stopped (process trees killed) after
    the module's tests, whatever they did."""
    root = tmp_path_factory.mktemp("cluster")
    # Ray's socket paths must stay under 107 bytes: short temp folders, not tmp_path's.
    short = Path(tempfile.mkdtemp(prefix="hc", dir="/tmp"))
    env = {k: v for k, v in os.environ.items()
           if k not in ("MLFLOW_TRACKING_URI", "RAY_ADDRESS", "HARNESS_STATE_URI")}
    env |= {"RAY_raylet_start_wait_time_s": "120", "PYTHONPATH": str(REPO),
            "RAY_USAGE_STATS_ENABLED": "0"}
    homes = {n: root / f"home_{n}" for n in ("head", "worker", "driver", "report")}
    port, ray_port = free_port(), free_port()
    c = Cluster(root, f"http://127.0.0.1:{port}", f"127.0.0.1:{ray_port}", root / "shared",
                homes, env)
    try:
        c.start("mlflow", [str(BIN / "mlflow"), "server", "--host", "127.0.0.1", "--port",
                           str(port), "--backend-store-uri", f"sqlite:///{root / 'server.db'}",
                           "--serve-artifacts", "--artifacts-destination",
                           str(root / "server_artifacts"), "--workers", "1"])
        c.start("head", [str(BIN / "ray"), "start", "--head", "--block", "--port",
                         str(ray_port), "--num-cpus", "1", "--temp-dir", str(short / "h"),
                         "--include-dashboard", "false", "--disable-usage-stats"],
                homes["head"])
        c.start("worker", [str(BIN / "ray"), "start", "--block", "--address", c.address,
                           "--num-cpus", "1", "--temp-dir", str(short / "w"),
                           "--disable-usage-stats"], homes["worker"])
        ray_logs = [root / "head.log", root / "worker.log"]
        _wait("mlflow server", lambda: _http_ok(f"{c.tracking_uri}/health"),
              [c.procs["mlflow"]], [root / "mlflow.log"])
        _wait("ray head", lambda: _port_open(ray_port),
              [c.procs["head"], c.procs["worker"]], ray_logs)
        with pytest.MonkeyPatch.context() as environ:  # restored after the module
            if "RAY_raylet_start_wait_time_s" not in os.environ:
                environ.setenv("RAY_raylet_start_wait_time_s", "120")
            ray.init(address=c.address, logging_level="WARNING", namespace="harness-test")
            _wait("ray worker node", lambda: len([n for n in ray.nodes() if n["Alive"]]) == 2,
                  [c.procs["head"], c.procs["worker"]], ray_logs)
            yield c
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for name in list(c.procs)[::-1]:
            c.stop(name)
        shutil.rmtree(short, ignore_errors=True)


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _grid(path: Path, name: str) -> Path:
    """Four configurations of a few seconds each, GIFs on, a checkpoint every episode."""
    path.write_text(yaml.safe_dump({
        "name": name, "profile": "smoke",
        "axes": {"algo": ["ddpg", "td3"], "strategy": ["random", "dynamic"],
                 "reward": ["all"], "seed": [0]},
        "studies": {"table4": {}},
        "overrides": {"episodes": EPISODES, "max_steps": 12, "gif": True,
                      "checkpoint_every": 1},
    }))
    return path


def test_a_second_driver_finds_the_cluster_registry_claims_and_a_dead_drivers_lapse(
        cluster: Cluster, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from harness.grids.grid import expand, load_grid
    from harness.grids.ray_claims import RayClaims, registry

    grid = _grid(tmp_path / "held.yaml", "held")
    hashes = [s.config_hash for s in expand(load_grid(grid))]
    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "mine"))  # not the driver's flocks
    mine = RayClaims("held", ray)
    assert mine.claim(hashes)
    try:
        out = cluster.driver(grid, tmp_path / "other")
        assert out.returncode == 1, out.stderr[-3000:]
        assert out.stdout.count("running elsewhere (claimed by") == 4, out.stdout
        assert out.stdout.count("(ray registry)") == 4
        assert "grid held: 4 runs: 4 RUNNING" in out.stdout
        exp = MlflowClient(cluster.tracking_uri).get_experiment_by_name("held")
        assert not MlflowClient(cluster.tracking_uri).search_runs([exp.experiment_id])
    finally:
        mine.close()
    actor = registry(ray)

    def who() -> str | None:
        return ray.get(actor.holder.remote(f"held/{hashes[0]}"))

    assert who() is None  # released on close
    # A driver killed -9 stops renewing: its leases (4 s here) lapse, the next one claims.
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, cluster.address, *hashes], stdout=subprocess.PIPE,
        text=True, start_new_session=True,
        env=dict(cluster.env, HARNESS_HOME=str(tmp_path / "holder")))
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        # Held still after longer than its lease, because it renews. Real time in two
        # processes (the holder's renewing thread, the actor's clock), so a real wait:
        # past the 4 s lease on any machine; the holder renews every 4/3 s, so only one
        # starved of three renewals in a row fails it. The lease arithmetic itself runs
        # on an injected clock in test_state_uri's registry test.
        time.sleep(5.0)
        assert (who() or "").endswith("(ray registry)")
    finally:
        _kill_tree(holder)
    deadline = time.time() + 30
    while who() is not None and time.time() < deadline:
        time.sleep(0.2)
    assert who() is None
    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "next"))
    after = RayClaims("held", ray)
    try:
        assert after.claim(hashes)
    finally:
        after.close()


#: A driver that holds the registry's claims on argv[2:] (4 s leases) until it is killed.
HOLD = ("import sys, time, ray; ray.init(address=sys.argv[1], logging_level='ERROR'); "
        "from harness.grids.ray_claims import RayClaims; "
        "c = RayClaims('held', ray, lease_s=4.0); assert c.claim(sys.argv[2:]); "
        "print('held', flush=True); time.sleep(300)")  # parked until the test kills it


def _node_pids(cluster: Cluster, name: str) -> set[int]:
    return set(_descendants(cluster.procs[name].pid))


def _checkpoints(folder: Path) -> dict[str, Path]:
    return {p.parent.name: p for p in folder.glob("checkpoints/*/*/checkpoint.pt")}


def test_a_grid_across_two_nodes_survives_the_loss_of_the_worker_node(
        cluster: Cluster, tmp_path: Path) -> None:
    grid = _grid(tmp_path / "spread.yaml", "spread")
    client = MlflowClient(cluster.tracking_uri)
    driver = subprocess.Popen(
        [sys.executable, "-m", "harness_cli", "grid", str(grid), "--backend", "ray",
         "--ray-address", cluster.address, "--state-uri", cluster.state.as_uri(),
         "--population", "1", "--no-progress"],
        env=dict(cluster.env, HARNESS_HOME=str(cluster.homes["driver"]),
                 MLFLOW_TRACKING_URI=cluster.tracking_uri),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    node_of: dict[str, str] = {}  # run id -> the node whose worker process trained it
    victim = None
    try:
        deadline = time.time() + 400
        while victim is None and driver.poll() is None and time.time() < deadline:
            time.sleep(0.3)
            exp = client.get_experiment_by_name("spread")
            if exp is None:
                continue
            worker_pids, head_pids = _node_pids(cluster, "worker"), _node_pids(cluster, "head")
            runs = [r for r in client.search_runs([exp.experiment_id])
                    if r.data.tags.get("harness.kind") != "grid"]
            for r in runs:
                pid = int(r.data.tags.get("pid", "0"))
                if r.info.status == "RUNNING" and r.info.run_id not in node_of:
                    node_of[r.info.run_id] = ("worker" if pid in worker_pids else
                                              "head" if pid in head_pids else "?")
            done_on_worker = [r for r in runs if r.info.status == "FINISHED"
                              and node_of.get(r.info.run_id) == "worker"]
            ckpts = _checkpoints(cluster.state)
            for r in runs:
                if (r.info.status == "RUNNING" and node_of.get(r.info.run_id) == "worker"
                        and done_on_worker and r.data.tags["config_hash"] in ckpts
                        and 2 <= int(r.data.tags.get("progress", "0")) < EPISODES - 3):
                    victim = r
        assert victim is not None, f"no run to kill on the worker node: {node_of}"
        cluster.stop("worker")  # the node is lost: raylet, workers, kill -9
        out, _ = driver.communicate(timeout=400)
    finally:
        if driver.poll() is None:
            _kill_tree(driver)
    assert driver.returncode == 1, out[-3000:]
    key = victim.data.tags["config_hash"]
    assert key in _checkpoints(cluster.state)  # the worker node's checkpoint, shared
    assert not list(cluster.homes["worker"].glob("**/checkpoint.pt"))  # nothing on its disk
    assert client.get_run(victim.info.run_id).info.status == "KILLED"

    # Artifacts of a run trained on the worker node reached the server's store.
    finished_there = next(r for r in done_on_worker)
    names = {f.path for f in client.list_artifacts(finished_there.info.run_id)}
    assert {"episodes.parquet", "eval.parquet", "greedy_episode.gif", "health.md",
            "config.yaml"} <= names, names
    assert client.get_experiment_by_name("spread").artifact_location.startswith(
        "mlflow-artifacts:")

    # The rerun, on the head node alone, resumes the victim from the worker's checkpoint.
    rerun = cluster.driver(grid, cluster.homes["driver"])
    assert rerun.returncode == 0, rerun.stdout[-3000:] + rerun.stderr[-3000:]
    exp = client.get_experiment_by_name("spread")
    last = client.search_runs([exp.experiment_id], "tags.`harness.kind` = 'grid'",
                              order_by=["attributes.start_time DESC"])[0]
    plan = Path(client.download_artifacts(last.info.run_id, "plan.txt", str(tmp_path)))
    line = next(t for t in plan.read_text().splitlines() if victim.info.run_id in t)
    assert " resumed (KILLED, episode " in line, line  # in its own run, on the head node
    runs = [r for r in client.search_runs([exp.experiment_id])
            if r.data.tags.get("harness.kind") != "grid"]
    finished: dict[str, int] = {}
    for r in runs:
        assert r.info.status == "FINISHED", (r.info.run_name, r.info.status)
        finished[r.data.tags["config_hash"]] = finished.get(r.data.tags["config_hash"], 0) + 1
    assert sorted(finished.values()) == [1, 1, 1, 1]  # every configuration exactly once
    again = client.get_run(victim.info.run_id)
    assert again.data.tags["resumed"] == "true" and "resume_mismatch" not in again.data.tags
    steps = [m.step for m in client.get_metric_history(victim.info.run_id, "episode/return")]
    assert steps == list(range(1, EPISODES + 1))  # no episode logged twice
    assert not _checkpoints(cluster.state)  # consumed: the finished populations removed them

    # The report from the server alone (a fresh HARNESS_HOME, no local store).
    report = subprocess.run(
        [sys.executable, "-m", "harness_cli", "report", str(grid), "--out",
         str(tmp_path / "report")], capture_output=True, text=True, timeout=600,
        env=dict(cluster.env, HARNESS_HOME=str(cluster.homes["report"]),
                 MLFLOW_TRACKING_URI=cluster.tracking_uri), cwd=tmp_path)
    assert report.returncode == 0, report.stderr[-3000:]
    assert (tmp_path / "report" / "report.pdf").is_file()
    assert not (cluster.homes["report"] / "mlflow.db").exists()
