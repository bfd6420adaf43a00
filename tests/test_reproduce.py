"""reports/reproduce.py: two exports' curves of one config hash, bit for bit."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from reports.reproduce import compare, first_difference, main


def _export(folder: Path, curves: dict[str, list[float]]) -> Path:
    runs = []
    for key, returns in curves.items():
        art = folder / key / "artifacts"
        art.mkdir(parents=True)
        pd.DataFrame({"episode": range(1, len(returns) + 1), "return": returns,
                      "success": [0.0] * len(returns)}).to_parquet(art / "episodes.parquet")
        runs.append({"config_hash": key, "run_name": f"run-{key}"})
    (folder / "manifest.json").write_text(json.dumps({"runs": runs}))
    return folder


def test_equal_curves_reproduce_and_the_first_difference_is_named(tmp_path: Path) -> None:
    old = _export(tmp_path / "old", {"aaa": [-1.0, -2.0, -3.0], "bbb": [1.0, 2.0],
                                     "ccc": [5.0]})
    new = _export(tmp_path / "new", {"aaa": [-1.0, -2.0, -3.0], "bbb": [1.0, 2.0000001],
                                     "ddd": [0.0]})
    table = compare(old, new)
    assert list(table["config_hash"]) == ["aaa", "bbb"]  # only the shared hashes
    assert list(table["identical"]) == [True, False]
    assert table["first_difference"].iloc[1] == "episode 2, return: 2.0 vs 2.0000001"
    assert main([str(old), str(new)]) == 1
    assert main([str(old), str(old)]) == 0


def test_nan_equals_nan_and_lengths_must_match() -> None:
    a = pd.DataFrame({"episode": [1, 2], "return": [1.0, float("nan")]})
    assert first_difference(a, a.copy()) is None
    assert first_difference(a, a.iloc[:1]) == "2 against 1 episodes"
