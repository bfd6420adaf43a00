"""`harness export` / `harness import`: a grid's runs carried to a fresh store, intact."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd
import pytest
import yaml
from mlflow.tracking import MlflowClient

from harness.store import archive
from harness.store.archive import (
    MANIFEST,
    TAG_IMPORTED_FROM,
    TAG_IMPORTED_RUN_ID,
    ArchiveError,
    import_runs,
)
from harness.store.manifest import CHECKSUM_FIELD, manifest_digest, read_manifest
from harness_cli.main import main as cli_main

pytestmark = pytest.mark.slow  # trains grids through the CLI, spawns processes

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A tiny grid trained in one store (all three algorithms) and exported."""
    base = tmp_path_factory.mktemp("archive")
    grid = base / "g.yaml"
    grid.write_text(yaml.safe_dump({
        "name": "carried", "profile": "smoke",
        "axes": {"algo": ["ddpg", "td3", "sac"], "strategy": ["dynamic"], "reward": ["all"],
                 "seed": [0]},
        "overrides": {"episodes": 3, "max_steps": 6}}))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HARNESS_HOME", str(base / "source"))
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)
        assert cli_main(["grid", str(grid), "--workers", "1", "--no-progress"]) == 0
        assert cli_main(["export", str(grid), "--out", str(base / "export"),
                         "--no-progress"]) == 0
    return {"grid": grid, "export": base / "export",
            "source": base / "source" / "mlflow.db"}


def _runs(uri: str) -> dict[str, object]:
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("carried")
    runs = client.search_runs([exp.experiment_id])
    return {r.data.tags["config_hash"]: r for r in runs
            if r.data.tags.get("harness.kind") != "grid"}


def _history(uri: str, run) -> dict[str, list[tuple[int, float, int]]]:
    client = MlflowClient(tracking_uri=uri)
    return {k: sorted((m.step, m.value, m.timestamp)
                      for m in client.get_metric_history(run.info.run_id, k))
            for k in run.data.metrics}


def _artifacts(uri: str, run) -> dict[str, str]:
    """Every artifact of ``run`` (subfolders included) by path, as its sha256."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(MlflowClient(tracking_uri=uri).download_artifacts(run.info.run_id, "", tmp))
        return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.rglob("*")) if p.is_file()}


def test_round_trip_keeps_every_run_and_a_resumed_grid_redoes_nothing(
        exported: dict[str, Path], store: str, tmp_path: Path,
        capsys: pytest.CaptureFixture) -> None:
    # The CSV copies of the tables are left out of the export (the parquet tables are
    # there) and written again by the import, byte for byte (checked with every artifact).
    exported_files = {p.name for p in exported["export"].rglob("*") if p.is_file()}
    assert {"episodes.parquet", "eval.parquet"} <= exported_files
    assert not {"episodes.csv", "eval.csv"} & exported_files
    assert cli_main(["import", str(exported["export"])]) == 0
    assert "3 run(s) created, 0 left" in capsys.readouterr().out
    source, copy = _runs(f"sqlite:///{exported['source']}"), _runs(store)
    assert sorted(copy) == sorted(source) and len(copy) == 3
    for key, old in source.items():
        new = copy[key]
        assert new.info.status == "FINISHED" and new.info.run_name == old.info.run_name
        assert (new.info.start_time, new.info.end_time) == (old.info.start_time,
                                                            old.info.end_time)
        assert new.data.params == old.data.params
        assert _history(store, new) == _history(f"sqlite:///{exported['source']}", old)
        assert new.data.tags[TAG_IMPORTED_RUN_ID] == old.info.run_id
        assert "exported" in new.data.tags[TAG_IMPORTED_FROM]
        assert "mlflow.parentRunId" not in new.data.tags  # a run of the source store
        assert _artifacts(store, new) == _artifacts(f"sqlite:///{exported['source']}", old)
        kept = {k: v for k, v in old.data.tags.items()
                if k not in ("mlflow.parentRunId", "grid_run")}
        assert {k: new.data.tags[k] for k in kept} == kept
    # A second import adds nothing; the grid on the new store has nothing left to run.
    assert cli_main(["import", str(exported["export"])]) == 0
    assert "0 run(s) created, 3 left as they were" in capsys.readouterr().out
    assert cli_main(["grid", str(exported["grid"]), "--dry-run"]) == 0
    assert "3 done, 0 to run" in capsys.readouterr().out
    # The report reads the imported runs as it read the originals.
    assert cli_main(["report", str(exported["grid"]), "--out", str(tmp_path / "rep")]) == 0
    ours = pd.read_csv(tmp_path / "rep" / "runs.csv").drop(columns="run_id")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HARNESS_HOME", str(exported["source"].parent))
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)  # the store under HARNESS_HOME
        assert cli_main(["report", str(exported["grid"]), "--out",
                         str(tmp_path / "orig")]) == 0
    theirs = pd.read_csv(tmp_path / "orig" / "runs.csv").drop(columns="run_id")
    pd.testing.assert_frame_equal(ours, theirs)
    assert (tmp_path / "rep" / "table4.csv").read_text() == (
        tmp_path / "orig" / "table4.csv").read_text()


def _damaged_copy(exported: dict[str, Path], tmp_path: Path) -> tuple[Path, Path]:
    """A copy of the export and its last run's folder: damage there must stop the import
    before the runs listed ahead of it are created."""
    copy = tmp_path / "export"
    shutil.copytree(exported["export"], copy)
    run_dir = [p for p in sorted(copy.iterdir()) if p.is_dir()][-1]
    return copy, run_dir


def _save(copy: Path, manifest: dict) -> None:
    """Write ``manifest`` with its own checksum fixed up, as a careful forger would: the
    checks behind the manifest's must still catch what was changed."""
    manifest[CHECKSUM_FIELD] = manifest_digest(manifest)
    (copy / MANIFEST).write_text(json.dumps(manifest))


def _edit_run_json(copy: Path, run_dir: Path, edit) -> None:
    """Apply ``edit`` to the run's ``run.json`` and fix up every checksum over it."""
    record = json.loads((run_dir / "run.json").read_text())
    edit(record)
    (run_dir / "run.json").write_text(json.dumps(record))
    manifest = json.loads((copy / MANIFEST).read_text())
    entry = next(e for e in manifest["runs"] if e["config_hash"] == run_dir.name)
    entry["files"]["run.json"] = hashlib.sha256((run_dir / "run.json").read_bytes()
                                                ).hexdigest()
    _save(copy, manifest)


def test_import_of_a_damaged_export_creates_nothing(exported: dict[str, Path], store: str,
                                                    tmp_path: Path) -> None:
    copy, run_dir = _damaged_copy(exported, tmp_path)
    table = run_dir / "artifacts" / "episodes.parquet"
    table.write_bytes(table.read_bytes()[:-1] + b"\0")
    with pytest.raises(ArchiveError, match=r"episodes\.parquet: sha256 differs"):
        import_runs(copy, store)
    assert not Path(store.removeprefix("sqlite:///")).exists()  # nothing created


def test_import_refuses_a_run_whose_config_is_not_its_hash(exported: dict[str, Path],
                                                           store: str, tmp_path: Path) -> None:
    copy, run_dir = _damaged_copy(exported, tmp_path)
    config = run_dir / "artifacts" / "config.yaml"
    data = yaml.safe_load(config.read_text())
    config.write_text(yaml.safe_dump(data | {"seed": 7}))  # checksum fixed up to match
    manifest = json.loads((copy / MANIFEST).read_text())
    entry = next(e for e in manifest["runs"] if e["config_hash"] == run_dir.name)
    entry["files"]["artifacts/config.yaml"] = hashlib.sha256(config.read_bytes()).hexdigest()
    _save(copy, manifest)
    with pytest.raises(ArchiveError, match=rf"config hash {run_dir.name} is not its config's"):
        import_runs(copy, store)
    assert not Path(store.removeprefix("sqlite:///")).exists()


def test_export_adds_what_the_folder_lacks_and_refuses_other_folders(
        exported: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setenv("HARNESS_HOME", str(exported["source"].parent))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # the store under HARNESS_HOME
    copy, run_dir = _damaged_copy(exported, tmp_path)
    manifest = json.loads((copy / MANIFEST).read_text())
    manifest["runs"] = [e for e in manifest["runs"] if e["config_hash"] != run_dir.name]
    _save(copy, manifest)
    # What a killed export leaves: a run renamed into place but not yet in the manifest,
    # and another one half written.
    (run_dir / "artifacts" / "episodes.parquet").write_bytes(b"half")
    (copy / f".partial-{run_dir.name}").mkdir()
    capsys.readouterr()
    assert cli_main(["export", str(exported["grid"]), "--out", str(copy),
                     "--no-progress"]) == 0
    assert "1 run(s) written, 2 there already; 3 of the grid's 3" in capsys.readouterr().out
    assert (run_dir / "run.json").is_file() and not list(copy.glob(".partial-*"))
    assert (run_dir / "artifacts" / "episodes.parquet").read_bytes() == (
        exported["export"] / run_dir.name / "artifacts" / "episodes.parquet").read_bytes()
    assert len(json.loads((copy / MANIFEST).read_text())["runs"]) == 3
    # Adding runs without their GIFs to an export that has them would mix two kinds.
    assert cli_main(["export", str(exported["grid"]), "--out", str(copy), "--no-gif",
                     "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: {copy}: its runs leave out nothing, not ['greedy_episode.gif']")
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert cli_main(["export", str(exported["grid"]), "--out", str(other),
                     "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: {other}: exists and is not an export (no manifest.json)")
    assert (other / "notes.txt").read_text() == "mine" and len(list(other.iterdir())) == 1


@pytest.mark.parametrize("hostile,fragment", [
    ("unlisted", "artifacts/notes.txt: not in the manifest"),
    ("symlink", "artifacts/link: a symbolic link"),
    ("traversal", "runs.0.config_hash: '../x' is not a config hash"),
    ("twice", "runs: {h} is listed twice"),
    ("status", "run.json: status: Input should be 'FINISHED'"),
])
def test_import_refuses_a_hostile_export_and_creates_nothing(
        exported: dict[str, Path], store: str, tmp_path: Path, hostile: str,
        fragment: str) -> None:
    copy, run_dir = _damaged_copy(exported, tmp_path)
    manifest = json.loads((copy / MANIFEST).read_text())
    if hostile == "unlisted":
        (run_dir / "artifacts" / "notes.txt").write_text("not exported")
    elif hostile == "symlink":
        (run_dir / "artifacts" / "link").symlink_to(tmp_path / "secret")
    elif hostile == "traversal":
        manifest["runs"][0]["config_hash"] = "../x"
    elif hostile == "twice":
        manifest["runs"].append(manifest["runs"][-1])
    else:
        record = json.loads((run_dir / "run.json").read_text()) | {"status": "RUNNING"}
        (run_dir / "run.json").write_text(json.dumps(record))
        entry = next(e for e in manifest["runs"] if e["config_hash"] == run_dir.name)
        entry["files"]["run.json"] = hashlib.sha256((run_dir / "run.json").read_bytes()
                                                    ).hexdigest()
    _save(copy, manifest)
    with pytest.raises(ArchiveError, match=re.escape(fragment.format(h=run_dir.name))):
        import_runs(copy, store)
    assert not Path(store.removeprefix("sqlite:///")).exists()


def test_import_command_in_a_fresh_process_names_the_problem(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    done = subprocess.run([sys.executable, "-m", "harness_cli", "import",
                           str(tmp_path / "empty")], capture_output=True, text=True,
                          cwd=ROOT, env={"HARNESS_HOME": str(tmp_path / "home"),
                                         "PATH": "/usr/bin:/bin"}, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip() == f"error: {tmp_path / 'empty'}: not an export (no manifest.json)"
    assert not (tmp_path / "home").exists()


def test_grid_export_adds_each_population_as_it_finishes(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    grid = tmp_path / "g.yaml"
    grid.write_text(yaml.safe_dump({
        "name": "carried", "profile": "smoke",
        "axes": {"algo": ["ddpg"], "strategy": ["dynamic"], "reward": ["all"],
                 "seed": [0, 1]},
        "overrides": {"episodes": 2, "max_steps": 5}}))
    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    live = tmp_path / "live"
    assert cli_main(["grid", str(grid), "--workers", "1", "--population", "1",
                     "--no-progress", "--export", str(live), "--no-gif"]) == 0
    err = capsys.readouterr().err
    # one export per population (of one run each), the second adding to the first
    assert f"export {live}: 1 run(s) written, 0 there already" in err
    assert f"export {live}: 1 run(s) written, 1 there already" in err
    # the same folder as `harness export` writes from the store afterwards
    assert cli_main(["export", str(grid), "--out", str(tmp_path / "after"), "--no-gif",
                     "--no-progress"]) == 0
    during, after = (json.loads((d / MANIFEST).read_text()) for d in (live, tmp_path / "after"))
    assert during["left_out"] == after["left_out"] == ["greedy_episode.gif"]
    assert [(r["config_hash"], r["files"]) for r in during["runs"]] == [
        (r["config_hash"], r["files"]) for r in after["runs"]]
    assert len(during["runs"]) == 2
    assert not any(name.endswith(".gif") for r in during["runs"] for name in r["files"])


def test_grid_export_refuses_a_folder_that_is_not_an_export_before_training(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "home"))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    other = tmp_path / "notes"
    other.mkdir()
    (other / "todo.txt").write_text("mine\n")
    assert cli_main(["grid", str(ROOT / "ablations" / "smoke.yaml"), "--no-progress",
                     "--export", str(other)]) == 2
    assert re.search(r"error: --export: .*notes: exists and is not an export",
                     capsys.readouterr().err)
    assert not (tmp_path / "home").exists()  # no store, no claims: nothing created
    assert sorted(p.name for p in other.iterdir()) == ["todo.txt"]


def test_grid_no_gif_without_export_is_refused_in_a_fresh_process(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "harness_cli", "grid",
                           str(ROOT / "ablations" / "smoke.yaml"), "--no-gif"],
                          capture_output=True, text=True, cwd=ROOT, timeout=120,
                          env={"HARNESS_HOME": str(tmp_path / "home"), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1] == (
        "error: --no-gif: only with --export DIR (it says what the export leaves out)")
    assert not (tmp_path / "home").exists()


@pytest.mark.parametrize("field,edit,fragment", [
    ("algo", lambda r: r["params"].update(algo="ZZZ"),
     "run.json: params.algo: 'ZZZ' is not its config.yaml's"),
    ("lr", lambda r: r["params"].pop("lr"), "run.json: params.lr: missing"),
    ("extra", lambda r: r["params"].update(backdoor="1"),
     "run.json: params: 'backdoor' is not a field of its config.yaml"),
    ("tag", lambda r: r["tags"].update(seed="9"),
     "run.json: tags.seed: '9' is not its config.yaml's '0'"),
    # A run made a grid invocation by a tag: planning would not see it, a re-import
    # would add another copy of the configuration (issue 41.5).
    ("kind", lambda r: r["tags"].update({"harness.kind": "grid"}),
     "run.json: tags.harness.kind: 'grid' contradicts its config.yaml"),
])
def test_import_refuses_run_json_that_is_not_its_config(
        exported: dict[str, Path], store: str, tmp_path: Path, field: str, edit,
        fragment: str) -> None:
    # Every checksum fixed up: only the comparison with config.yaml can see the edit.
    copy, run_dir = _damaged_copy(exported, tmp_path)
    _edit_run_json(copy, run_dir, edit)
    with pytest.raises(ArchiveError, match=re.escape(f"{run_dir.name}/{fragment}")):
        import_runs(copy, store)
    assert not Path(store.removeprefix("sqlite:///")).exists()


def test_export_signs_its_manifest_and_import_refuses_an_edited_one(
        exported: dict[str, Path], store: str, tmp_path: Path,
        capsys: pytest.CaptureFixture) -> None:
    copy, _ = _damaged_copy(exported, tmp_path)
    manifest = json.loads((copy / MANIFEST).read_text())
    assert manifest[CHECKSUM_FIELD] == manifest_digest(manifest)  # written by the export
    manifest["runs"][0]["run_name"] = "someone-else"
    (copy / MANIFEST).write_text(json.dumps(manifest))  # the checksum left as it was
    assert cli_main(["import", str(copy), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: {copy / MANIFEST}: sha256: not that of its content (edited or damaged "
        "since the export)")
    assert not Path(store.removeprefix("sqlite:///")).exists()


def test_import_of_an_export_without_a_manifest_checksum_warns_and_imports(
        exported: dict[str, Path], store: str, tmp_path: Path,
        capsys: pytest.CaptureFixture) -> None:
    # What exports written before manifests carried a checksum look like
    # (exports/standard among them).
    copy, _ = _damaged_copy(exported, tmp_path)
    manifest = json.loads((copy / MANIFEST).read_text())
    del manifest[CHECKSUM_FIELD]
    (copy / MANIFEST).write_text(json.dumps(manifest))
    assert cli_main(["import", str(copy), "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert [line for line in err.splitlines() if "warning" in line] == [
        f"warning: {copy / MANIFEST}: no sha256 of its own (written before manifests "
        "carried one); its runs' files are checked all the same"]
    assert "3 run(s) created" in out and len(_runs(store)) == 3


def test_import_refuses_a_tag_naming_a_run_that_does_not_exist(
        exported: dict[str, Path], store: str, tmp_path: Path) -> None:
    copy, run_dir = _damaged_copy(exported, tmp_path)
    _edit_run_json(copy, run_dir,
                   lambda r: r["tags"].update({"mlflow.parentRunId": "f" * 32}))
    with pytest.raises(ArchiveError, match=re.escape(
            f"{run_dir.name}/run.json: tags.mlflow.parentRunId: '{'f' * 32}' names no run "
            "of the export or of this store")):
        import_runs(copy, store)
    assert not Path(store.removeprefix("sqlite:///")).exists()
    # The same tag naming a run the store has is kept.
    assert import_runs(exported["export"], store).done
    key = run_dir.name
    parent = next(r.info.run_id for k, r in _runs(store).items() if k != key)
    _edit_run_json(copy, run_dir, lambda r: r["tags"].update({"mlflow.parentRunId": parent}))
    client = MlflowClient(tracking_uri=store)
    client.delete_run(_runs(store)[key].info.run_id)
    assert import_runs(copy, store).done == [key]
    assert _runs(store)[key].data.tags["mlflow.parentRunId"] == parent


_DIES_WRITING_SECOND_RUN = """
import os, signal, sys
from mlflow.tracking import MlflowClient
from harness_cli.main import main
real, calls = MlflowClient.log_artifacts, []
def dying(self, *args, **kwargs):
    calls.append(1)
    if len(calls) == 2:  # the second run: created, params and metrics logged
        os.kill(os.getpid(), signal.SIGKILL)
    return real(self, *args, **kwargs)
MlflowClient.log_artifacts = dying
sys.exit(main(["import", sys.argv[1], "--no-progress"]))
"""


def test_a_killed_import_leaves_no_running_run_and_a_reimport_finishes_it(
        exported: dict[str, Path], store: str, tmp_path: Path,
        capsys: pytest.CaptureFixture) -> None:
    from mlflow.entities import ViewType

    home = Path(store.removeprefix("sqlite:///")).parent
    killed = subprocess.run([sys.executable, "-c", _DIES_WRITING_SECOND_RUN,
                             str(exported["export"])], capture_output=True, text=True,
                            cwd=ROOT, timeout=300,
                            env={"HARNESS_HOME": str(home), "PATH": "/usr/bin:/bin"})
    assert killed.returncode == -9, killed.stderr
    client = MlflowClient(tracking_uri=store)
    exp = client.get_experiment_by_name("carried").experiment_id
    left = client.search_runs([exp])
    assert sorted(r.info.status for r in left) == ["FINISHED", "RUNNING"]  # what a kill leaves
    assert cli_main(["import", str(exported["export"]), "--no-progress"]) == 0
    assert "2 run(s) created, 1 left" in capsys.readouterr().out
    active = client.search_runs([exp])
    assert len(active) == 3 and {r.info.status for r in active} == {"FINISHED"}
    assert sorted(r.data.tags["config_hash"] for r in active) == sorted(_runs(store))
    assert not any("harness.importing" in r.data.tags for r in active)
    every = client.search_runs([exp], run_view_type=ViewType.ALL)
    assert "RUNNING" not in {r.info.status for r in every} and len(every) == 4


_REFUSES_LIGHTLY = """
import sys
from harness_cli.main import main
code = main(["import", sys.argv[1]])
heavy = sorted(m for m in ("torch", "mlflow", "pybullet", "pandas") if m in sys.modules)
print(" ".join(heavy) or "none")
sys.exit(code)
"""


@pytest.mark.parametrize("case", ["missing", "edited"])
def test_import_refusal_in_a_fresh_process_loads_no_heavy_module(
        exported: dict[str, Path], tmp_path: Path, case: str) -> None:
    folder = tmp_path / "gone"
    message = f"error: {folder}: not an export (no manifest.json)"
    if case == "edited":
        folder, _ = _damaged_copy(exported, tmp_path)
        manifest = json.loads((folder / MANIFEST).read_text())
        manifest["experiment"] = "other"
        (folder / MANIFEST).write_text(json.dumps(manifest))
        message = f"error: {folder / MANIFEST}: sha256: not that of its content"
    done = subprocess.run([sys.executable, "-c", _REFUSES_LIGHTLY, str(folder)],
                          capture_output=True, text=True, cwd=ROOT, timeout=60,
                          env={"HARNESS_HOME": str(tmp_path / "home"), "PATH": "/usr/bin:/bin"})
    assert done.returncode == 2
    assert done.stdout.strip() == "none"  # refused before torch, MLflow, PyBullet, pandas
    assert len(done.stderr.strip().splitlines()) == 1
    assert done.stderr.startswith(message)
    assert not (tmp_path / "home").exists()


_DIES_AFTER_ITS_LAST_RUN = """
import os, signal, sys
from mlflow.tracking import MlflowClient
from harness_cli.main import main
real = MlflowClient.delete_tag
def dying(self, run_id, key):
    if key == "harness.importing":  # every run whole, the last tag not yet removed
        os.kill(os.getpid(), signal.SIGKILL)
    return real(self, run_id, key)
MlflowClient.delete_tag = dying
sys.exit(main(["import", sys.argv[1], "--no-progress"]))
"""


def test_an_import_killed_after_a_whole_run_leaves_no_stale_importing_tag(
        exported: dict[str, Path], store: str, capsys: pytest.CaptureFixture) -> None:
    home = Path(store.removeprefix("sqlite:///")).parent
    killed = subprocess.run([sys.executable, "-c", _DIES_AFTER_ITS_LAST_RUN,
                             str(exported["export"])], capture_output=True, text=True,
                            cwd=ROOT, timeout=300,
                            env={"HARNESS_HOME": str(home), "PATH": "/usr/bin:/bin"})
    assert killed.returncode == -9, killed.stderr
    client = MlflowClient(tracking_uri=store)
    exp = client.get_experiment_by_name("carried").experiment_id
    (left,) = client.search_runs([exp])  # whole, its tag not yet removed
    assert left.info.status == "FINISHED" and "harness.importing" in left.data.tags
    assert cli_main(["import", str(exported["export"]), "--no-progress"]) == 0
    active = client.search_runs([exp])
    assert len(active) == 3 and {r.info.status for r in active} == {"FINISHED"}
    assert not any("harness.importing" in r.data.tags for r in active)
    assert left.info.run_id in {r.info.run_id for r in active}  # kept, not re-imported


def test_two_exports_into_one_folder_at_once_lose_no_run(exported: dict[str, Path],
                                                         tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    # Two grid drivers export their populations into one folder. B reads the folder's
    # manifest, then A writes a run whole, then B writes: B must not take A's run for a
    # killed export's leftover (and delete it) nor drop it from the manifest.
    uri = f"sqlite:///{exported['source']}"
    hashes = sorted(_runs(uri))
    out = tmp_path / "both"
    real = archive.check_target
    reads: list[str] = []

    def racing(experiment: str, folder: Path, left_out=()) -> object:
        manifest = real(experiment, folder, left_out)
        reads.append(str(folder))
        if len(reads) == 1:  # B has read the manifest: A exports now, from start to end
            archive.export_runs("carried", out, hashes[:1], uri, source="A")
        return manifest

    monkeypatch.setattr(archive, "check_target", racing)
    outcome = archive.export_runs("carried", out, hashes[1:], uri, source="B")
    assert (outcome.done, outcome.kept) == (hashes[1:], hashes[:1])
    assert [e.config_hash for e in read_manifest(out).runs] == hashes
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == hashes
