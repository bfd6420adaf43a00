"""A store that cannot be written (issue 41.6): a full disk is one line per failure naming
the cause, no traceback, nothing left RUNNING where the store can still take a run's end
(an orphan that the next start marks KILLED where it cannot), finished runs intact, and
a rerun once the disk has room completes.

The disk fills either for real (a small tmpfs, when this machine lets the tests mount
one) or by a patched write that every process of a grid installs (:func:`install`): once
it is armed, sqlite refuses every statement that would grow the database (``database or
disk is full``, raised inside SQLAlchemy as sqlite raises it) and every artifact and
checkpoint write is ENOSPC; updates in place still pass, as they may on a real full
disk, unless ``total`` (then nothing can be written). Real sqlite MLflow stores.
"""

from __future__ import annotations

import errno
import os
import re
import sqlite3
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow  # spawns processes against a full or read-only store

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
GRID = "fulldisk"
#: One line naming the store (or the file) and the cause.
ERROR = re.compile(r"^error: (the MLflow store \S+mlflow\.db|the artifact \S+|the file \S+|"
                   r"\S+ \(HARNESS_HOME\)) cannot be (written|created): (database or disk is "
                   r"full|no space left on device)(; .*)?$")
#: A run's failure as the grid prints it (one line each).
RUN_LINE = re.compile(r"^\S+: (FAILED|KILLED): (StorageError: .* cannot be (written|created): "
                      r"(database or disk is full|no space left on device)|OSError: \[Errno "
                      r"28\] No space left on device: '\S+')$")
#: The grid run's files (or the grid run) that a full disk kept from the store.
WARNING = re.compile(r"^warning: (grid run \w+ lacks its files|no grid run in MLflow): "
                     r"StorageError: .* cannot be (written|created): \w[\w ]+$")

# -- the patched write --------------------------------------------------------------------

_READS = ("SELECT", "PRAGMA", "BEGIN", "COMMIT", "ROLLBACK", "SAVEPOINT", "RELEASE")
_IN_PLACE = ("UPDATE", "DELETE")


def install(flag: Path, when: str | None = None, total: bool = False) -> Callable[[], None]:
    """Fill the disk in this process once ``flag`` exists, or once the SQL query ``when``
    gives a true value on the store before a write (the flag is then created, so every
    process of a grid sees the disk full from then on); return the function that removes
    the patch."""
    from mlflow.store.artifact.local_artifact_repo import LocalArtifactRepository
    from sqlalchemy import event
    from sqlalchemy.engine import Engine

    from harness.store import state_uri

    def full(cursor: sqlite3.Cursor | None = None) -> bool:
        if flag.exists():
            return True
        if when is None or cursor is None:
            return False
        try:  # what is committed: a connection of its own, read-only
            db = cursor.connection.execute("PRAGMA database_list").fetchone()[2]
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=30) as con:
                (now,) = con.execute(when).fetchone()
        except sqlite3.Error:  # no table yet: a store being created
            return False
        if now:
            flag.touch()
        return bool(now)

    def statement(cursor: sqlite3.Cursor, sql: str, *_args: object) -> None:
        verb = (sql.split(None, 1) or [""])[0].upper()
        if verb in _READS or (verb in _IN_PLACE and not total) or not full(cursor):
            return  # executed as usual
        raise sqlite3.OperationalError("database or disk is full")

    def no_space(original: Callable[..., object]) -> Callable[..., object]:
        def write(*args: object, **kwargs: object) -> object:
            if full():
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return original(*args, **kwargs)
        return write

    saved = {(LocalArtifactRepository, "log_artifact"): LocalArtifactRepository.log_artifact,
             (LocalArtifactRepository, "log_artifacts"): LocalArtifactRepository.log_artifacts,
             (state_uri, "atomic_write"): state_uri.atomic_write}
    for (owner, name), original in saved.items():
        setattr(owner, name, no_space(original))
    for name in ("do_execute", "do_executemany", "do_execute_no_params"):
        event.listen(Engine, name, statement)

    def remove() -> None:
        for name in ("do_execute", "do_executemany", "do_execute_no_params"):
            event.remove(Engine, name, statement)
        for (owner, name), original in saved.items():
            setattr(owner, name, original)

    return remove


#: When the disk fills, as the query :func:`install` asks before each write.
ONE_FINISHED = "SELECT count(*) >= 1 FROM runs WHERE status = 'FINISHED'"
RUN_EXISTS = "SELECT count(*) >= 1 FROM runs WHERE status = 'RUNNING'"
RUN_LOGGED = ("SELECT count(*) >= 1 FROM metrics m JOIN runs r ON r.run_uuid = m.run_uuid "
              "WHERE r.status = 'RUNNING'")


def install_from_env() -> None:
    """:func:`install` from ``FULL_FLAG``, ``FULL_WHEN`` and ``FULL_TOTAL`` (a grid's
    driver and its spawned workers, which import the driver's main script)."""
    if os.environ.get("FULL_FLAG"):
        install(Path(os.environ["FULL_FLAG"]), os.environ.get("FULL_WHEN") or None,
                os.environ.get("FULL_TOTAL") == "1")


#: ``harness`` with the patch installed in the driver and in every worker it spawns.
DRIVER = f"""import sys
sys.path.insert(0, {str(TESTS)!r})
from test_storage_errors import install_from_env

install_from_env()
if __name__ == "__main__":
    from harness_cli.main import main

    sys.exit(main(sys.argv[1:]))
"""

# -- helpers ------------------------------------------------------------------------------


def _grid(path: Path) -> Path:
    """4 smoke runs of 2 episodes × 8 steps, trained as 2 populations of 2."""
    path.write_text(yaml.safe_dump({
        "name": GRID, "profile": "smoke",
        "axes": {"algo": ["ddpg"], "strategy": ["random", "dynamic"], "reward": ["all"],
                 "seed": [0, 1]},
        "overrides": {"episodes": 2, "max_steps": 8}}, sort_keys=False))
    return path


def _harness(tmp_path: Path, home: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    """``harness ARGS`` in a fresh process (through :data:`DRIVER`)."""
    driver = tmp_path / "drive.py"
    driver.write_text(DRIVER)
    base = {k: v for k, v in os.environ.items()
            if k not in ("MLFLOW_TRACKING_URI", "FULL_FLAG", "FULL_WHEN", "FULL_TOTAL")}
    return subprocess.run([sys.executable, str(driver), *args], cwd=ROOT, text=True,
                          capture_output=True, timeout=600,
                          env={**base, "HARNESS_HOME": str(home), **env})


def _grid_args(path: Path) -> list[str]:
    return ["grid", str(path), "--workers", "1", "--population", "2", "--no-progress"]


def _runs(home: Path) -> dict[str, dict[str, object]]:
    """Every run of the store (grid runs included): name, status, and its metric points."""
    db = home / "mlflow.db"
    if not db.exists():
        return {}
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        rows = con.execute("SELECT run_uuid, name, status FROM runs").fetchall()
        points = dict(con.execute("SELECT run_uuid, count(*) FROM metrics GROUP BY run_uuid"))
    return {r: {"name": n, "status": s, "points": points.get(r, 0)} for r, n, s in rows}


def _error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("error:")]


def _check_failed_pass(proc: subprocess.CompletedProcess) -> None:
    """Exit 1, no traceback, one line per failed run and one ``error:`` line."""
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "autoflush" not in proc.stderr, proc.stderr
    errors = _error_lines(proc.stderr)
    assert len(errors) == 1 and ERROR.match(errors[0]), proc.stderr
    for line in proc.stderr.splitlines():
        assert line in errors or RUN_LINE.match(line) or WARNING.match(line), line
    assert "autoflush" not in proc.stdout


def _check_rerun(proc: subprocess.CompletedProcess, home: Path,
                 finished: dict[str, dict[str, object]]) -> None:
    """The rerun completes: every configuration FINISHED in one run, none RUNNING, and the
    runs FINISHED before the failure untouched."""
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"grid {GRID}: 4 runs: 4 FINISHED" in proc.stdout
    runs = _runs(home)
    assert not [r for r in runs.values() if r["status"] == "RUNNING"]
    members = [r for r in runs.values() if not str(r["name"]).startswith("grid-")]
    done = [r["name"] for r in members if r["status"] == "FINISHED"]
    assert sorted(done) == sorted(set(done)) and len(done) == 4  # one FINISHED each
    for run_id, before in finished.items():
        assert runs[run_id] == before  # not redone, not written again


# -- the cause, found through MLflow's and SQLAlchemy's wrappers ---------------------------


def test_the_cause_is_found_through_the_wrappers_and_said_in_one_line() -> None:
    import sqlalchemy.exc
    from mlflow.exceptions import MlflowException

    from harness.store.storage import reason_line, storage_error

    raw = sqlite3.OperationalError("database or disk is full")
    wrapped = sqlalchemy.exc.OperationalError("INSERT INTO tags ...", {}, raw)
    try:
        try:
            raise wrapped from raw
        except sqlalchemy.exc.OperationalError as exc:
            raise MlflowException("(raised as a result of Query-invoked autoflush; consider "
                                  "using a session.no_autoflush block)") from exc
    except MlflowException as exc:
        error = storage_error(exc, "the MLflow store /x/mlflow.db")
    assert str(error) == "the MLflow store /x/mlflow.db cannot be written: database or disk is full"
    disk = OSError(errno.ENOSPC, "No space left on device", "/x/checkpoints/c.pt")
    assert str(storage_error(disk, "the store")) == (
        "the file /x/checkpoints/c.pt cannot be written: no space left on device")
    read_only = sqlite3.OperationalError("attempt to write a readonly database")
    assert str(storage_error(read_only, "the store")) == (
        "the store cannot be written: the database is read-only")
    assert storage_error(ValueError("lr: must be > 0"), "the store") is None
    assert storage_error(sqlite3.OperationalError("database is locked"), "s") is None
    assert reason_line(f"StorageError: {error}") == str(error)
    assert reason_line("OSError: [Errno 28] No space left on device: '/x/c.pt'") == (
        "the file /x/c.pt cannot be written: no space left on device")
    assert reason_line("non-finite loss") is None


# -- a fresh store on a full disk ----------------------------------------------------------


@pytest.fixture
def full_disk(tmp_path: Path) -> Iterator[Path]:
    """The patched write, armed: the flag file exists."""
    flag = tmp_path / "disk-is-full"
    flag.touch()
    remove = install(flag)
    yield flag
    remove()


def test_a_fresh_store_on_a_full_disk_is_one_line_and_exit_1(
        fresh_home: Path, tmp_path: Path, full_disk: Path,
        capfd: pytest.CaptureFixture) -> None:
    from harness_cli.main import main

    grid = _grid(tmp_path / "g.yaml")
    for argv in (["run", "--algo", "ddpg", "--profile", "smoke", "--quiet"],
                 ["grid", str(grid), "--workers", "1", "--no-progress"]):
        assert main(argv) == 1
        err = capfd.readouterr().err
        assert "Traceback" not in err and "INFO mlflow" not in err, err
        lines = [line for line in err.splitlines() if not line.startswith("pybullet build")]
        assert lines == [f"error: the MLflow store {fresh_home / 'mlflow.db'} cannot be "
                         "created: database or disk is full"], err
        # Nothing half-built is left to take the space a store needs.
        assert not (fresh_home / "mlflow.db").exists()
        assert not list(fresh_home.glob("mlflow.db.creating-*"))


# -- harness run on a store that fills up --------------------------------------------------


@pytest.mark.parametrize("when", [None, RUN_EXISTS, RUN_LOGGED],
                         ids=["before-its-run", "once-its-run-exists", "in-training"])
def test_harness_run_on_a_full_disk_is_one_line_and_leaves_nothing_running(
        store: str, tmp_path: Path, capfd: pytest.CaptureFixture, when: str | None) -> None:
    from harness_cli.main import main

    home = Path(os.environ["HARNESS_HOME"])
    run = ["run", "--algo", "ddpg", "--profile", "smoke", "--quiet", "--episodes", "3",
           "--experiment", GRID]
    assert main([*run, "--seed", "0"]) == 0
    finished = _runs(home)
    flag = tmp_path / "disk-is-full"
    if when is None:
        flag.touch()
    remove = install(flag, when)
    capfd.readouterr()
    try:
        assert main([*run, "--seed", "1"]) == 1
    finally:
        remove()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "autoflush" not in err, err
    errors = _error_lines(err)
    assert len(errors) == 1 and ERROR.match(errors[0]), err
    runs = _runs(home)
    assert not [r for r in runs.values() if r["status"] == "RUNNING"], runs
    assert all(runs[k] == v for k, v in finished.items())
    flag.unlink()
    assert main([*run, "--seed", "1"]) == 0  # once the disk has room
    done = [r["name"] for r in _runs(home).values() if r["status"] == "FINISHED"]
    assert sorted(done) == ["ddpg-dynamic-all-s0", "ddpg-dynamic-all-s1"]


# -- a grid whose disk fills up: every process patched -------------------------------------


@pytest.mark.parametrize("total", [False, True], ids=["in-place-updates-pass", "nothing-passes"])
def test_a_grid_on_a_disk_that_fills_up(tmp_path: Path, total: bool) -> None:
    """The disk fills once the grid's first run has FINISHED: its population partner's
    end and the other population's start are refused."""
    home, grid = tmp_path / "home", _grid(tmp_path / "g.yaml")
    flag = tmp_path / "disk-is-full"
    failed = _harness(tmp_path, home, *_grid_args(grid), FULL_FLAG=str(flag),
                      FULL_WHEN=ONE_FINISHED, FULL_TOTAL="1" if total else "0")
    _check_failed_pass(failed)
    assert flag.exists()
    runs = _runs(home)
    finished = {k: v for k, v in runs.items() if v["status"] == "FINISHED"}
    assert len(finished) == 1  # the run that ended before the disk filled
    running = [r for r in runs.values() if r["status"] == "RUNNING"]
    if total:  # nothing could take their end: orphans, said so, for the next start
        assert running and f"{len(running)} left RUNNING" in _error_lines(failed.stderr)[0]
    else:  # the store could still take the ends: none RUNNING after exit
        assert not running, runs
        assert "left RUNNING" not in failed.stderr
    flag.unlink()  # room again
    rerun = _harness(tmp_path, home, *_grid_args(grid))
    _check_rerun(rerun, home, finished)
    if total:
        assert f"marked {len(running)} orphan run(s) KILLED" in rerun.stderr


# -- a real full disk: a small tmpfs -------------------------------------------------------


@pytest.fixture
def tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 16 MB tmpfs at ``tmp_path/disk`` (skipped where this machine lets no test mount)."""
    where = tmp_path / "disk"
    where.mkdir()
    try:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs",
                                  str(where)], capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        pytest.skip("cannot mount a tmpfs here")
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()[:80]}")
    yield where
    subprocess.run(["umount", "-l", str(where)], capture_output=True, timeout=30)


def _fill(disk: Path, leave_kb: int) -> Path:
    """A file that leaves ``leave_kb`` KiB free on ``disk``."""
    stat = os.statvfs(disk)
    free = stat.f_bavail * stat.f_frsize - leave_kb * 1024
    filler = disk / "filler"
    try:
        with filler.open("wb") as fh:
            while free > 0:  # written, not sparse: tmpfs counts what is written
                chunk = min(free, 1 << 20)
                fh.write(b"\0" * chunk)
                free -= chunk
    except OSError as exc:  # full a little early: what was asked for, near enough
        if exc.errno != errno.ENOSPC:
            raise
    return filler


def test_a_fresh_store_on_a_full_tmpfs_is_one_line(tmpfs: Path, tmp_path: Path) -> None:
    _fill(tmpfs, 0)
    home = tmpfs / "home"
    for args in (["run", "--algo", "ddpg", "--profile", "smoke", "--quiet"],
                 _grid_args(_grid(tmp_path / "g.yaml"))):
        proc = _harness(tmp_path, home, *args)
        assert proc.returncode == 1, proc.stderr
        lines = [x for x in proc.stderr.splitlines() if not x.startswith("pybullet build")]
        assert len(lines) == 1 and ERROR.match(lines[0]), proc.stderr
        assert not (home / "mlflow.db").exists()


def test_a_grid_on_a_tmpfs_that_fills_up(tmpfs: Path, tmp_path: Path) -> None:
    """The store made and one run FINISHED, then the disk left with 160 KiB: wherever the
    grid is stopped, one line for each failure and one for the grid; once the disk has
    room, the rerun completes and the FINISHED run is untouched. A run whose end the full
    disk could not take (sqlite needs room for its journal) is an orphan the rerun marks."""
    home, grid = tmpfs / "home", _grid(tmp_path / "g.yaml")
    first = _harness(tmp_path, home, *_grid_args(grid), "--where", "seed=0",
                     "--where", "strategy=random")
    assert first.returncode == 0, first.stderr
    finished = {k: v for k, v in _runs(home).items() if v["status"] == "FINISHED"}
    filler = _fill(tmpfs, 160)
    failed = _harness(tmp_path, home, *_grid_args(grid))
    _check_failed_pass(failed)
    filler.unlink()
    _check_rerun(_harness(tmp_path, home, *_grid_args(grid)), home, finished)
