"""`harness report` end to end: a real grid's runs in a real store → the report files."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from pypdf import PdfReader

from harness.cli import main as cli_main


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
    assert cli_main(["report", str(grid), "--out", str(out)]) == 0
    assert f"report written: {out / 'report.pdf'}" in capsys.readouterr().out
    table4 = (out / "table4.csv").read_text()
    assert "random" in table4 and "dynamic" in table4
    assert (out / "fig9.png").stat().st_size > 0
    text = "".join(page.extract_text() for page in PdfReader(out / "report.pdf").pages)
    assert "clireport" in text and "Table 4" in text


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
