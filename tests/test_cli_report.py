"""`harness report` end to end: a real grid's runs in a real store → the report files."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import yaml
from mlflow.tracking import MlflowClient
from pypdf import PdfReader

from harness.store.fingerprint import training_code_hash
from harness_cli.main import main as cli_main

pytestmark = pytest.mark.slow  # trains a grid, builds its PDF


def _grid(path: Path, name: str) -> Path:
    path.write_text(yaml.safe_dump({
        "name": name, "profile": "smoke",
        "axes": {"algo": ["ddpg"], "strategy": ["random", "dynamic"], "reward": ["all"],
                 "seed": [0, 1]},
        "overrides": {"episodes": 3, "max_steps": 6},
    }))
    return path


def test_grid_then_report_writes_tables_figures_and_pdf(store: str, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    grid = _grid(tmp_path / "g.yaml", "clireport")
    assert cli_main(["grid", str(grid), "--workers", "1", "--no-progress"]) == 0
    out = tmp_path / "report"
    capsys.readouterr()
    assert cli_main(["report", str(grid), "--out", str(out)]) == 0  # complete
    got = capsys.readouterr()
    assert f"report written: {out / 'report.pdf'}" in got.out
    assert "report: complete: 4 of 4 configurations finished" in got.err
    table4 = (out / "table4.csv").read_text()
    assert "random" in table4 and "dynamic" in table4
    assert (out / "fig9.png").stat().st_size > 0
    text = "".join(page.extract_text() for page in PdfReader(out / "report.pdf").pages)
    assert "clireport" in text and "Table 4" in text
    # The title page names the training code the runs came from (harness/store/fingerprint.py).
    assert f"training code:     {training_code_hash()} (4 runs)\n" in (
        out / "report.md").read_text()
    # The PDF is on the grid run too, where the UI shows the grid's runs nested.
    client = MlflowClient(tracking_uri=store)
    exp_id = client.get_experiment_by_name("clireport").experiment_id
    parents = client.search_runs([exp_id], filter_string="tags.`harness.kind` = 'grid'")
    assert len(parents) == 1
    assert f"report attached to grid run {parents[0].info.run_id}" in got.out
    assert [a.path for a in client.list_artifacts(parents[0].info.run_id, "report")] == [
        "report/report.pdf"]

    # Half the grid gone (one run deleted, one FAILED): exit 3, the two named.
    client = MlflowClient(tracking_uri=store)
    exp = client.get_experiment_by_name("clireport").experiment_id
    by_name = {r.info.run_name: r for r in client.search_runs([exp])}
    gone, failed = by_name["ddpg-random-all-s1"], by_name["ddpg-dynamic-all-s0"]
    client.delete_run(gone.info.run_id)
    client.set_terminated(failed.info.run_id, status="FAILED")
    assert cli_main(["report", str(grid), "--out", str(out)]) == 3
    err = [x for x in capsys.readouterr().err.splitlines() if "INFO" not in x]
    assert err[0] == ("report: incomplete: 2 of 4 configurations missing (2 finished); "
                      "exit 3; missing:")
    assert err[1:] == [
        f"  ddpg-random-all-s1 ({gone.data.tags['config_hash']}): no run",
        f"  ddpg-dynamic-all-s0 ({failed.data.tags['config_hash']}): FAILED"]
    missing = pd.read_csv(out / "completeness.csv")
    assert list(missing["run_name"]) == ["ddpg-random-all-s1", "ddpg-dynamic-all-s0"]
    title = PdfReader(out / "report.pdf").pages[0].extract_text()
    assert "2 of 4 configurations finished, INCOMPLETE: 2 missing" in title
    assert "ddpg-random-all-s1" in title and "Completeness: 4 configurations" in title


def test_report_of_a_grid_with_no_runs_is_one_line_and_exit_2(
        store: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    grid = _grid(tmp_path / "g.yaml", "never-ran")
    db = Path(store.removeprefix("sqlite:///"))
    assert cli_main(["report", str(grid), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: no MLflow store")
    assert not db.exists()  # reading never creates a store
    # A store that holds other experiments but not this grid's: one line too.
    other = _grid(tmp_path / "other.yaml", "other")
    assert cli_main(["grid", str(other), "--workers", "1", "--no-progress"]) == 0
    capsys.readouterr()
    assert cli_main(["report", str(grid), "--out", str(tmp_path / "r")]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "INFO" not in line]
    assert len(err) == 1 and "never-ran" in err[0]
    assert cli_main(["report", str(tmp_path / "missing.yaml")]) == 2
