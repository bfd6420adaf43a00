"""One id, accepted everywhere (issue 40.1): every form of a run's id that harness prints
— in the grid's summary and dry-run plan, the report's run table, the run's description
in the MLflow UI, ``harness evaluate``'s lines and an ambiguous reference's refusal — names
that run in ``harness replay``, ``harness evaluate`` and ``harness plot --where run=``.

A tiny smoke grid (DDPG, two seeds, 4 episodes) is trained once for the module on a real
MLflow sqlite store; the forms are collected from what each of those prints, not from the
store, and checked against the store's ids. The CLI's look-up without MLflow
(:mod:`harness_cli.lookup`) and ``policy_replay.find_run`` must agree, refusals included.
"""

from __future__ import annotations

import contextlib
import io
import re
import shutil
from pathlib import Path

import pytest
import yaml
from mlflow.tracking import MlflowClient

from harness.contract import TAG_CONFIG_HASH
from harness.grids.grid import expand, load_grid
from harness.training.policy_io import PolicyError
from harness.training.policy_replay import find_run
from harness_cli import lookup
from harness_cli.common import Refused
from harness_cli.main import main

pytestmark = pytest.mark.slow  # trains a grid

GRID = {"name": "idgrid", "profile": "smoke",
        "axes": {"algo": ["ddpg"], "strategy": ["dynamic"], "reward": ["all"],
                 "seed": [0, 1]},
        "studies": {"table4": {"reward": ["all"]}},
        "overrides": {"episodes": 4, "eval_every": 2}}
NOTE = "mlflow.note.content"  # the run page's description (harness.store.ui_summary)


def _printed(*argv: str) -> str:
    """What ``harness <argv>`` prints on stdout, in this process (exit 0)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(list(argv)) == 0, argv
    return out.getvalue()


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The grid file, its store (URI, HARNESS_HOME) and what ``harness grid`` printed."""
    root = tmp_path_factory.mktemp("ids")
    home = root / "home"
    grid = root / "g.yaml"
    grid.write_text(yaml.safe_dump(GRID))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HARNESS_HOME", str(home))
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)
        summary = _printed("grid", str(grid), "--workers", "1", "--no-progress")
        plan = _printed("grid", str(grid), "--dry-run")
    uri = f"sqlite:///{home / 'mlflow.db'}"
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name(GRID["name"])
    runs = {r.info.run_id: r for r in client.search_runs([exp.experiment_id])
            if TAG_CONFIG_HASH in r.data.tags}
    assert len(runs) == 2
    return {"grid": grid, "home": home, "uri": uri, "root": root, "runs": runs,
            "summary": summary, "plan": plan}


@pytest.fixture
def at_home(trained: dict, monkeypatch: pytest.MonkeyPatch) -> dict:
    """The module's store as this test's HARNESS_HOME."""
    monkeypatch.setenv("HARNESS_HOME", str(trained["home"]))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return trained


def printed_forms(trained: dict, capsys: pytest.CaptureFixture) -> dict[str, set[str]]:
    """Each id form harness prints, as printed, → where it was printed."""
    forms: dict[str, set[str]] = {}

    def add(form: str, where: str) -> None:
        forms.setdefault(form, set()).add(where)

    # `harness grid`'s summary table: run name and config hash, then the count line
    rows = [line.split() for line in trained["summary"].splitlines()]
    head = next(i for i, r in enumerate(rows) if r[:2] == ["run", "config_hash"])
    for row in rows[head + 2:head + 4]:
        add(row[0], "grid summary")
        add(row[1], "grid summary")
    # `harness grid --dry-run`'s plan: run name, config hash and the full MLflow run id
    for line in trained["plan"].splitlines():
        if "done (FINISHED)" in line:
            cells = line.split()
            add(cells[0], "dry-run plan")
            add(cells[1], "dry-run plan")
            add(cells[-1], "dry-run plan")
    # the report's run table (reports.tables.runs_table, the report's "Runs aggregated")
    from reports.fetch import fetch_grid
    from reports.tables import run_metrics, runs_table

    data = fetch_grid(GRID["name"], trained["uri"])
    table = runs_table(data, run_metrics(data)).display
    for name, rid in zip(table["Run"], table["Run id"], strict=True):
        add(name, "report run table")
        add(rid, "report run table")
    # the run page's description in the MLflow UI: **name** ... (config hash `…`)
    for run in trained["runs"].values():
        note = run.data.tags[NOTE]
        add(re.search(r"\*\*(.+?)\*\*", note).group(1), "UI description")
        add(re.search(r"config hash `([0-9a-f]+)`", note).group(1), "UI description")
    # `harness evaluate GRID`'s lines: the 8-character id and the run name
    capsys.readouterr()
    assert main(["evaluate", str(trained["grid"]), "--dry", "--episodes", "1"]) == 0
    for line in capsys.readouterr().out.splitlines():
        rid, name = line.split(":")[0].split()
        add(rid, "evaluate")
        add(name, "evaluate")
    return forms


def which_run(trained: dict, form: str) -> str:
    """The run id a printed form stands for, by the store (not by the look-up)."""
    named = [i for i, r in trained["runs"].items()
             if form in (i, i[:8], r.info.run_name, r.data.tags[TAG_CONFIG_HASH])]
    assert len(named) == 1, form
    return named[0]


def test_every_printed_form_names_its_run_in_replay_evaluate_and_plot(
        at_home: dict, capsys: pytest.CaptureFixture) -> None:
    trained = at_home
    forms = printed_forms(trained, capsys)
    # what each place prints: all four forms, for both runs
    assert {w for ws in forms.values() for w in ws} == {
        "grid summary", "dry-run plan", "report run table", "UI description", "evaluate"}
    for rid, run in trained["runs"].items():
        for form in (rid, rid[:8], run.info.run_name, run.data.tags[TAG_CONFIG_HASH]):
            assert form in forms, (form, sorted(forms))
    client = MlflowClient(trained["uri"])
    grid = str(trained["grid"])
    for form, where in sorted(forms.items()):
        rid = which_run(trained, form)
        name = trained["runs"][rid].info.run_name
        what = f"{form} (printed by {', '.join(sorted(where))})"
        assert lookup.resolve_run(trained["uri"], form) == rid, what  # without MLflow
        assert find_run(client, form).info.run_id == rid, what  # with it
        capsys.readouterr()
        assert main(["replay", form, "--episodes", "1"]) == 0, what
        assert capsys.readouterr().out.startswith(f"run {rid} ({name}), final policy"), what
        assert main(["evaluate", form, "--dry", "--episodes", "1"]) == 0, what
        assert capsys.readouterr().out.startswith(f"{rid[:8]} {name}: "), what
        out = trained["root"] / "plots" / f"{form}.png"
        assert main(["plot", grid, "episode/return", "--by", "seed", "--where",
                     f"run={form}", "--out", str(out)]) == 0, what
        line = capsys.readouterr().out
        seed = trained["runs"][rid].data.tags["seed"]
        assert f": {seed} (1 runs); runs {rid[:8]} ({name}))" in line, (what, line)
        assert out.stat().st_size > 0


def test_plot_where_run_combines_with_the_axes_and_refuses_what_it_cannot_plot(
        at_home: dict, capsys: pytest.CaptureFixture) -> None:
    trained = at_home
    grid = str(trained["grid"])
    (a, b) = sorted(trained["runs"], key=lambda i: trained["runs"][i].data.tags["seed"])
    out = trained["root"] / "both.png"
    capsys.readouterr()
    assert main(["plot", grid, "eval/return", "--by", "seed", "--where", f"run={a[:8]}",
                 "--where", f"run={b[:8]}", "--out", str(out)]) == 0
    assert "0 (1 runs), 1 (1 runs); runs " in capsys.readouterr().out
    # an axis selection that keeps neither named run: nothing to plot
    assert main(["plot", grid, "eval/return", "--by", "seed", "--where", f"run={a[:8]}",
                 "--where", "seed=1", "--out", str(out)]) == 2
    assert "has no FINISHED run in the selection --where seed=1" in capsys.readouterr().err

    def refused(ref: str) -> str:
        bad = trained["root"] / "refused.png"
        assert main(["plot", grid, "episode/return", "--by", "seed", "--where",
                     f"run={ref}", "--out", str(bad)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
        assert not bad.exists()
        return err

    assert "run 'feedbeef': no training run has this id" in refused("feedbeef")
    assert "not a run id, run name or config-hash prefix" in refused("x'y")


def test_an_ambiguous_reference_is_refused_naming_the_candidates(
        trained: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    from harness.training.runner import train

    home = tmp_path / "home"  # a copy of the store, plus seed 0's configuration again
    shutil.copytree(trained["home"], home)
    monkeypatch.setenv("HARNESS_HOME", str(home))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    uri = f"sqlite:///{home / 'mlflow.db'}"
    spec = next(s for s in expand(load_grid(trained["grid"])) if s.config.seed == 0)
    twin = train(spec.config, experiment="other")
    assert twin.status == "FINISHED"
    first = next(i for i, r in trained["runs"].items() if r.data.tags["seed"] == "0")
    client = MlflowClient(uri)
    one, two = sorted([(GRID["name"], first), ("other", twin.run_id)])
    for ref in (spec.run_name, spec.config_hash, spec.config_hash[:5]):
        match = (rf"^run '{ref}': ambiguous, 2 runs match \({one[1][:8]} \({spec.run_name} "
                 rf"in {one[0]}\), {two[1][:8]} \({spec.run_name} in {two[0]}\)\); give a "
                 r"run id, a longer prefix or --experiment$")
        with pytest.raises(Refused, match=match) as fast:
            lookup.resolve_run(uri, ref)
        with pytest.raises(PolicyError, match=match) as slow:
            find_run(client, ref)
        assert str(fast.value) == str(slow.value)  # the same words without MLflow
        for command in (["replay", ref], ["evaluate", ref, "--dry"]):
            capsys.readouterr()
            assert main(command) == 2
            err = capsys.readouterr().err
            assert err == f"error: {fast.value}\n"  # one line
        # in one experiment, or by a longer form, it is one run again
        assert lookup.resolve_run(uri, ref, "other") == twin.run_id
        assert find_run(client, ref, GRID["name"]).info.run_id == first
    assert lookup.resolve_run(uri, twin.run_id[:8]) == twin.run_id
    # plot looks in the grid's experiment only: the name is the grid's run there
    assert main(["plot", str(trained["grid"]), "episode/return", "--by", "seed", "--where",
                 f"run={spec.run_name}", "--out", str(tmp_path / "p.png")]) == 0
    assert main(["plot", str(trained["grid"]), "episode/return", "--by", "seed", "--where",
                 f"run={twin.run_id[:8]}", "--out", str(tmp_path / "q.png")]) == 2
    assert "no training run has this id" in capsys.readouterr().err


@pytest.mark.parametrize(("ref", "experiment"), [
    ("feedbeef", None), ("0" * 32, None), ("x' OR '1'='1", None), ("ddpg", None),
    ("ddpg-dynamic-all-s0", "nope"), ("ddpg-dynamic-all-s1", "idgrid"), ("", None)])
def test_the_lookup_without_mlflow_agrees_with_find_run(trained: dict, ref: str,
                                                        experiment: str | None) -> None:
    client = MlflowClient(trained["uri"])
    try:
        want: str | None = find_run(client, ref, experiment).info.run_id
    except PolicyError as exc:
        want = str(exc)
    try:
        got: str | None = lookup.resolve_run(trained["uri"], ref, experiment)
    except Refused as exc:
        got = str(exc)
    assert got == want


def test_a_store_the_lookup_cannot_read_is_asked_of_mlflow(
        at_home: dict, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
        ) -> None:
    @contextlib.contextmanager
    def unreadable(_uri: str):
        yield None

    monkeypatch.setattr(lookup, "_reading", unreadable)  # as for a tracking server
    rid = next(iter(at_home["runs"]))
    assert lookup.resolve_run(at_home["uri"], rid[:8]) is None
    capsys.readouterr()
    assert main(["replay", rid[:8], "--episodes", "1"]) == 0
    assert capsys.readouterr().out.startswith(f"run {rid} ")
    assert main(["plot", str(at_home["grid"]), "episode/return", "--by", "seed", "--where",
                 f"run={rid[:8]}", "--out", str(at_home["root"] / "mlflow.png")]) == 0
    assert f"runs {rid[:8]} (" in capsys.readouterr().out
    assert main(["replay", "feedbeef"]) == 2
    assert "no training run has this id" in capsys.readouterr().err
