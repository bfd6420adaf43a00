"""What harness prints besides its results (issue 40.5-6): progress lines without a
terminal for import and export, no PyBullet banner, the whole list of metrics in plot's
refusal, which profile ``harness fields`` shows, the MLflow UI started with one worker and
no job runner, and ``make`` without its recipes' echo and with a missing grid's error once.

The import/export and banner tests train a tiny smoke grid once for the module (slow);
the others are pure."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from harness_cli import plot as plot_cli
from harness_cli.common import RunBar
from harness_cli.main import main

ROOT = Path(__file__).resolve().parents[1]
GRID = {"name": "outgrid", "profile": "smoke",
        "axes": {"algo": ["ddpg"], "strategy": ["random", "dynamic"], "reward": ["all"],
                 "seed": [0]},
        "studies": {"table4": {"reward": ["all"]}},
        "overrides": {"episodes": 3}}
BANNER = "pybullet build time"


def harness(*args: str, home: Path, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    """``python -m harness_cli ...`` in a fresh process, stdout and stderr piped."""
    env = {**os.environ, "HARNESS_HOME": str(home),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    env.pop("MLFLOW_TRACKING_URI", None)
    return subprocess.run([sys.executable, "-m", "harness_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A grid of two smoke runs trained once: the grid file and HARNESS_HOME."""
    root = tmp_path_factory.mktemp("out")
    grid = root / "g.yaml"
    grid.write_text(yaml.safe_dump(GRID))
    done = harness("grid", str(grid), "--workers", "1", home=root / "home")
    assert done.returncode == 0, done.stderr[-2000:]
    assert BANNER not in done.stdout + done.stderr
    return {"grid": grid, "home": root / "home", "root": root}


@pytest.mark.slow
def test_export_and_import_print_lines_not_a_bar_without_a_terminal(trained: dict) -> None:
    out = trained["root"] / "export"
    exported = harness("export", str(trained["grid"]), "--out", str(out),
                       home=trained["home"])
    assert exported.returncode == 0, exported.stderr
    text = exported.stdout + exported.stderr
    assert "\r" not in text
    lines = exported.stderr.splitlines()
    # the first run at once, then (every 15 s, not reached here) the last with the total
    assert lines[0].startswith("export outgrid: 1/2 runs (50%), elapsed "), lines
    assert ", ETA " in lines[0]
    assert lines[-1].startswith("export outgrid: 2 runs in all, in "), lines
    assert exported.stdout.splitlines()[-1] == (
        f"export {out}: 2 run(s) written, 0 there already; 2 of the grid's 2 configurations")

    fresh = trained["root"] / "fresh"
    imported = harness("import", str(out), home=fresh)
    assert imported.returncode == 0, imported.stderr
    assert "\r" not in imported.stdout + imported.stderr
    lines = imported.stderr.splitlines()
    assert lines[0].startswith(f"import {out}: 1/2 runs (50%), elapsed "), lines
    assert lines[-1].startswith(f"import {out}: 2 runs in all, in "), lines
    assert imported.stdout.splitlines()[-1].startswith(f"import {out}: 2 run(s) created")
    # --no-progress: the result line alone
    again = harness("export", str(trained["grid"]), "--out", str(trained["root"] / "e2"),
                    "--no-progress", home=trained["home"])
    assert again.returncode == 0 and again.stderr == "", again.stderr


@pytest.mark.slow
def test_replay_evaluate_and_run_print_no_pybullet_banner(trained: dict) -> None:
    for args in (["replay", "ddpg-dynamic-all-s0", "--episodes", "1"],
                 ["evaluate", "ddpg-random-all-s0", "--dry", "--episodes", "1"],
                 ["evaluate", str(trained["grid"]), "--dry", "--episodes", "1"],
                 ["run", "--algo", "ddpg", "--profile", "smoke", "--episodes", "2",
                  "--quiet", "--experiment", "banner"]):
        done = harness(*args, home=trained["home"])
        assert done.returncode == 0, (args, done.stderr[-2000:])
        assert BANNER not in done.stdout + done.stderr, args
        assert done.stdout.strip(), args


def test_run_bar_prints_the_first_run_then_at_most_every_period_then_the_total(
        capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [1000.0]
    monkeypatch.setattr("harness_cli.common.time.time", lambda: clock[0])
    bar = RunBar("import x", False, total=4, every_s=15.0)
    for step in (1.0, 5.0, 12.0, 3.0):  # at 1 s, 6 s, 18 s, 21 s
        clock[0] += step
        bar.tick("run")
    bar.close()
    assert capsys.readouterr().err.splitlines() == [
        "import x: 1/4 runs (25%), elapsed 1s, ETA 3s",
        "import x: 3/4 runs (75%), elapsed 18s, ETA 6s",
        "import x: 4 runs in all, in 21s"]
    quiet = RunBar("import x", True, total=4)
    quiet.tick("run")
    quiet.close()
    nothing = RunBar("import x", False, total=4)
    nothing.close()  # no run done: no line (an error before the first prints alone)
    assert capsys.readouterr().err == ""


def test_plot_refuses_an_unknown_metric_with_the_whole_list(
        tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
        ) -> None:
    from reports.plot import METRICS

    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "h"))
    assert plot_cli.known_metrics() == sorted(METRICS)  # the list, without reports.plot
    assert main(["plot", str(ROOT / "ablations" / "smoke.yaml"), "episode/retrun", "--by",
                 "seed"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: unknown metric 'episode/retrun'; one of: {', '.join(sorted(METRICS))}\n"
    assert "…" not in err and len(err) > 300
    assert not (tmp_path / "h").exists()


@pytest.mark.parametrize(("metric", "axis", "where", "smooth", "out"), [
    ("x" * 100, "seed", [], None, "f.png"),
    ("episode/return", "lr", [], None, "f.png"),
    ("episode/return", "seed", [], 0, "f.png"),
    ("episode/return", "seed", [], None, "f.svg"),
    ("episode/return", "seed", ["strategy=greedy"], None, "f.png"),
    ("episode/return", "seed", ["nope=1"], None, "f.png"),
    ("episode/return", "seed", ["seed"], None, "f.png"),
    ("episode/return", "seed", ["seed=0"], None, "f.png"),
    ("eval/return", "algo", [], 3, "f.pdf"),
])
def test_plot_checks_without_reports_refuse_as_reports_does(
        metric: str, axis: str, where: list[str], smooth: int | None, out: str) -> None:
    from harness.grids.grid import load_grid
    from reports.plot import PlotError, check_args

    grid = load_grid(ROOT / "ablations" / "smoke.yaml")
    try:
        check_args(grid, metric, axis, where, smooth, Path(out))
        want = None
    except PlotError as exc:
        want = str(exc)
    assert plot_cli.precheck(grid, metric, axis, where, smooth, Path(out)) == want


def test_plot_where_run_is_told_apart_from_the_axes() -> None:
    assert plot_cli.split_where(["run=3ebb203d", "seed=0", " run = x ", "runs=1"]) == (
        ["3ebb203d", "x"], ["seed=0", "runs=1"])


def test_fields_says_which_profile_it_shows_and_defaults_to_runs(
        capsys: pytest.CaptureFixture) -> None:
    assert main(["fields"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("# profile quick (harness run's default;")
    assert "\nprofile = 'quick'\n" in out and "\nepisodes = 200\n" in out
    assert main(["fields", "--profile", "paper"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("# profile paper (harness run --profile paper;")
    assert "\nprofile = 'paper'\n" in out and "\nepisodes = 5000\n" in out


def test_ui_starts_one_worker_and_no_job_runner(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
        ) -> None:
    started: dict[str, Any] = {}

    class Server:
        pid = -1

        def __init__(self, cmd: list[str], **kw: Any) -> None:
            started.update(cmd=cmd, **kw)

        def wait(self, timeout: float | None = None) -> int:
            return 0

    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "h"))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setattr("harness_cli.ui.subprocess.Popen", Server)
    monkeypatch.setattr("harness_cli.ui._stop_group", lambda proc: None)
    assert main(["ui", "--port", "5999"]) == 0
    cmd = started["cmd"]
    assert cmd[cmd.index("--workers") + 1] == "1"
    assert started["env"]["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] == "false"
    assert started["start_new_session"] is True


def _make(*args: str, home: Path) -> subprocess.CompletedProcess:
    # STAMP= : no install step (the environment is there); HARNESS_HOME: nothing in runs/
    return subprocess.run(["make", "--no-print-directory", *args, "STAMP=",
                           f"HARNESS_HOME={home}"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.skipif(shutil.which("make") is None, reason="no make here")
@pytest.mark.parametrize("target", ["report", "ablations"])
def test_make_echoes_no_recipe_and_a_missing_grid_errs_once(target: str,
                                                            tmp_path: Path) -> None:
    done = _make(target, "GRID=nonexistent.yaml", home=tmp_path / "h")
    assert done.returncode == 2
    assert done.stdout == ""  # no recipe echoed
    errors = [line for line in done.stderr.splitlines() if line.startswith("error: ")]
    assert errors == ["error: nonexistent.yaml: no such file"], done.stderr
    assert not (tmp_path / "h").exists()
    dry = _make("-n", target, "GRID=nonexistent.yaml", home=tmp_path / "h")
    assert "harness report nonexistent.yaml" in dry.stdout  # make -n still tells


@pytest.mark.slow
def test_report_and_export_refuse_a_grid_that_never_ran_as_their_cores_do(
        trained: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    from harness.store.archive import ArchiveError, export_runs
    from reports.build import make_report

    monkeypatch.setenv("HARNESS_HOME", str(trained["home"]))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    uri = f"sqlite:///{trained['home'] / 'mlflow.db'}"
    never = tmp_path / "never.yaml"
    never.write_text(yaml.safe_dump({**GRID, "name": "never"}))
    with pytest.raises(ValueError) as core:
        make_report("never", uri, tmp_path / "r")
    for argv in (["report", str(never)], ["report", "--experiment", "never"]):
        capsys.readouterr()
        assert main(argv) == 2
        assert capsys.readouterr().err == f"error: {core.value}\n"
    with pytest.raises(ArchiveError) as core:
        export_runs("never", tmp_path / "e", ["0" * 12], uri, source="test")
    assert main(["export", str(never), "--out", str(tmp_path / "e")]) == 2
    assert capsys.readouterr().err == f"error: {core.value}\n"
    assert not (tmp_path / "r").exists() and not (tmp_path / "e").exists()
