"""The commands that only read the store (report, plot, export, replay) refuse a missing
one with one line, through ``harness_cli.common.existing_store``, and create nothing."""

from __future__ import annotations

from pathlib import Path

import pytest

from harness_cli.main import main

SMOKE = Path(__file__).resolve().parent.parent / "ablations" / "smoke.yaml"


@pytest.mark.parametrize("argv,then", [
    (["report", str(SMOKE)], f"run the grid first (harness grid {SMOKE})"),
    (["plot", str(SMOKE), "episode/return", "--by", "algo"],
     f"run the grid first (harness grid {SMOKE})"),
    (["export", str(SMOKE), "--out", "{out}"], "nothing to export"),
    (["replay", "0123456789abcdef0123456789abcdef"], "nothing to replay"),
])
def test_a_reading_command_refuses_a_missing_store_and_creates_nothing(
        fresh_home: Path, tmp_path: Path, capsys: pytest.CaptureFixture, argv: list[str],
        then: str) -> None:
    out = tmp_path / "out"
    argv = [a.replace("{out}", str(out)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: no MLflow store at sqlite:///{fresh_home / 'mlflow.db'}: {then}"]
    assert not fresh_home.exists() and not out.exists()
