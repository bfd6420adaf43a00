"""``harness plot`` on a real store: a tiny smoke grid trained once for the module
(DDPG, random and dynamic, four seeds, 6 episodes), then :func:`reports.plot.plot` and
the CLI in a fresh process. The curves plotted are checked against a recomputation from
the store's metric history (``MlflowClient.get_metric_history``), not from the reader
the plot uses."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mlflow.tracking import MlflowClient
from scipy.stats import trim_mean

from harness.grids.grid import load_grid
from reports.plot import PlotError, plot

pytestmark = pytest.mark.slow  # trains a grid, spawns the CLI

ROOT = Path(__file__).resolve().parents[1]
GRID = {"name": "plotgrid", "profile": "smoke",
        "axes": {"algo": ["ddpg"], "strategy": ["random", "dynamic"], "reward": ["all"],
                 "seed": [0, 1, 2, 3]},
        "studies": {"table4": {"reward": ["all"]}},
        "overrides": {"episodes": 6, "eval_every": 3}}


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The grid file, its store's URI and HARNESS_HOME, trained once."""
    from harness_cli.main import main as cli_main

    root = tmp_path_factory.mktemp("plot")
    home = root / "home"
    grid = root / "g.yaml"
    grid.write_text(yaml.safe_dump(GRID))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HARNESS_HOME", str(home))
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)
        assert cli_main(["grid", str(grid), "--workers", "1", "--no-progress"]) == 0
    return {"grid": grid, "home": home, "uri": f"sqlite:///{home / 'mlflow.db'}",
            "root": root}


def history(uri: str, key: str, **tags: str) -> list[np.ndarray]:
    """Each FINISHED run's ``key`` history (by step) among the runs with ``tags``."""
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name(GRID["name"])
    query = " and ".join(f"tags.{k} = '{v}'" for k, v in tags.items())
    runs = client.search_runs([exp.experiment_id], query)
    out = []
    for run in sorted(runs, key=lambda r: r.data.tags["seed"]):
        if run.info.status != "FINISHED":
            continue
        hist = sorted(client.get_metric_history(run.info.run_id, key), key=lambda m: m.step)
        out.append(np.array([m.value for m in hist]))
    return out


def test_groups_are_the_axis_values_and_their_iqm_is_the_stores(trained: dict) -> None:
    out = trained["root"] / "by_strategy.png"
    data = plot(load_grid(trained["grid"]), "episode/return", "strategy", trained["uri"],
                out, smooth=1)
    assert [g.value for g in data.groups] == ["random", "dynamic"]  # the grid's order
    assert [(g.n_runs, g.n_strata) for g in data.groups] == [(4, 1), (4, 1)]
    for g in data.groups:
        curves = np.stack(history(trained["uri"], "episode/return", strategy=g.value))
        assert curves.shape == (4, 6)
        # IQM of 4 runs: the middle two (not the mean), per episode
        np.testing.assert_allclose(g.iqm, trim_mean(curves, 0.25, axis=0))
        assert not np.allclose(g.iqm, curves.mean(axis=0))
        assert list(g.episode) == [1, 2, 3, 4, 5, 6]
        assert np.all(g.low <= g.iqm + 1e-9) and np.all(g.iqm <= g.high + 1e-9)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_where_keeps_the_selection_and_eval_metrics_plot_per_evaluation(trained: dict
                                                                       ) -> None:
    out = trained["root"] / "sub" / "eval.pdf"
    data = plot(load_grid(trained["grid"]), "eval/return", "seed", trained["uri"], out,
                where=["strategy=dynamic"])
    assert [g.value for g in data.groups] == ["0", "1", "2", "3"]
    assert all(g.n_runs == 1 for g in data.groups)
    evals = history(trained["uri"], "eval/return", strategy="dynamic")
    for g, want in zip(data.groups, evals, strict=True):
        np.testing.assert_allclose(g.iqm, want)  # one run: its own curve, unsmoothed
        assert list(g.episode) == [3, 6]
    assert out.read_bytes()[:5] == b"%PDF-"
    # smoothing: a causal moving average of the last N episodes (fewer at the start)
    data = plot(load_grid(trained["grid"]), "episode/return", "seed", trained["uri"],
                trained["root"] / "s.png", where=["strategy=random", "seed=1"], smooth=3)
    (want,) = history(trained["uri"], "episode/return", strategy="random", seed="1")
    smoothed = [want[max(0, k - 2):k + 1].mean() for k in range(want.size)]
    np.testing.assert_allclose(data.groups[0].iqm, smoothed)


@pytest.mark.parametrize(("args", "match"), [
    (("episode/retrun", "strategy", {}), r"unknown metric 'episode/retrun'; one of: .*"
                                         r"episode/return"),
    (("episode/return", "lr", {}), r"--by lr: not an axis of grid plotgrid \(algo, "
                                   r"strategy, reward, seed\)"),
    (("episode/return", "seed", {"where": ["strategy=greedy"]}),
     r"--where 'strategy=greedy': 'greedy' is not a value of axis strategy \(random, "
     r"dynamic\)"),
    (("episode/return", "seed", {"smooth": 0}), r"--smooth 0: must be at least 1"),
    (("episode/return", "seed", {"suffix": ".svg"}), r"must end in .png or .pdf"),
])
def test_bad_input_is_refused_and_nothing_is_written(trained: dict, args: tuple,
                                                     match: str) -> None:
    metric, axis, kw = args[0], args[1], dict(args[2])
    out = trained["root"] / "refused" / f"x{kw.pop('suffix', '.png')}"
    with pytest.raises(PlotError, match=match):
        plot(load_grid(trained["grid"]), metric, axis, trained["uri"], out, **kw)
    assert not out.parent.exists()


def test_a_grid_that_never_ran_is_refused(trained: dict, tmp_path: Path) -> None:
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump({**GRID, "name": "never"}))
    with pytest.raises(PlotError, match=r"no MLflow experiment named 'never'"):
        plot(load_grid(other), "episode/return", "seed", trained["uri"], tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def cli(*args: str, home: Path, cwd: Path) -> subprocess.CompletedProcess:
    """``python -m harness_cli ...`` in a fresh process on the store at ``home``."""
    env = {**os.environ, "HARNESS_HOME": str(home),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    env.pop("MLFLOW_TRACKING_URI", None)
    return subprocess.run([sys.executable, "-m", "harness_cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def test_the_cli_in_a_fresh_process(trained: dict, tmp_path: Path) -> None:
    grid = str(trained["grid"])
    ok = cli("plot", grid, "episode/return", "--by", "strategy", "--out",
             str(tmp_path / "f.png"), home=trained["home"], cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert "plot written" in ok.stdout and "random (4 runs), dynamic (4 runs)" in ok.stdout
    assert (tmp_path / "f.png").stat().st_size > 0
    default = cli("plot", grid, "episode/success", "--by", "seed", home=trained["home"],
                  cwd=tmp_path)
    assert default.returncode == 0, default.stderr
    assert (tmp_path / "reports" / "plotgrid" / "plot_episode_success_by_seed.png").exists()
    for args, match in ((("episode/nope", "--by", "seed"), "error: unknown metric"),
                        (("episode/return", "--by", "nope"), "error: --by nope: not an axis"),
                        (("episode/return", "--by", "seed", "--where", "seed=9"),
                         "error: --where 'seed=9': '9' is not a value of axis seed")):
        bad = cli("plot", grid, *args, "--out", str(tmp_path / "bad.png"),
                  home=trained["home"], cwd=tmp_path)
        assert bad.returncode == 2 and bad.stderr.startswith(match), bad.stderr
        assert len(bad.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "bad.png").exists()
    missing = cli("plot", str(tmp_path / "nope.yaml"), "episode/return", "--by", "seed",
                  home=trained["home"], cwd=tmp_path)
    assert missing.returncode == 2 and "no such file" in missing.stderr
    empty = tmp_path / "empty_home"
    nostore = cli("plot", grid, "episode/return", "--by", "seed", home=empty, cwd=tmp_path)
    assert nostore.returncode == 2 and "no MLflow store" in nostore.stderr
    assert not empty.exists()  # reading created no store


def test_help_documents_every_option_with_its_default(tmp_path: Path) -> None:
    out = cli("plot", "--help", home=tmp_path / "h", cwd=tmp_path)
    assert out.returncode == 0
    text = " ".join(out.stdout.split())
    for option, default in (("--by AXIS", "required; no default"),
                            ("--where AXIS=VALUE", "default: every run of the grid"),
                            ("--out FILE", "default: reports/<grid name>/plot_<metric>"),
                            ("--smooth N", "default: max(5, episodes // 50)")):
        assert option in text and default in text
