"""The grid's expected configurations against the store (``reports/completeness.py``)."""

from __future__ import annotations

import pandas as pd
import pytest

from reports.completeness import check, stderr_lines, table
from reports.expected import Expected, expected_runs


def runs(*rows: tuple[str, str, str, str, str]) -> pd.DataFrame:
    cols = ["run_id", "run_name", "config_hash", "status", "failure_reason"]
    frame = pd.DataFrame(rows, columns=cols)
    return frame.assign(start_time=range(len(frame)))


EXPECTED = [Expected("a-s0", "h0"), Expected("a-s1", "h1"), Expected("a-s2", "h2")]


def test_missing_configurations_are_named_with_what_the_store_holds() -> None:
    store = runs(("r0", "a-s0", "h0", "FINISHED", ""),
                 ("r1", "a-s1", "h1", "KILLED", ""),
                 ("r2", "a-s1", "h1", "FAILED", "nan_loss"),
                 ("r3", "other", "hx", "FINISHED", ""))
    c = check(EXPECTED, store, unhealthy={"r0"})
    assert (c.expected, c.finished, c.complete, c.exit_code) == (3, 1, False, 3)
    assert [(m.run_name, m.config_hash, m.in_store) for m in c.missing] == [
        ("a-s1", "h1", "FAILED (nan_loss), 2 attempts"), ("a-s2", "h2", "no run")]
    assert c.unhealthy == ["a-s0"] and c.failed == 2 and c.outside == 1
    t = table(c)
    assert t.caption == "Completeness: 3 configurations expected, 1 finished, 2 missing"
    assert list(t.data["config_hash"]) == ["h1", "h2"]
    err = stderr_lines(c, limit=1)
    assert err[0].startswith("report: incomplete: 2 of 3 configurations missing")
    assert err[1:] == ["  a-s1 (h1): FAILED (nan_loss), 2 attempts",
                       "  ... and 1 more (completeness.md)"]


def test_a_finished_run_of_every_configuration_is_complete() -> None:
    store = runs(*((f"r{i}", e.run_name, e.config_hash, "FINISHED", "")
                   for i, e in enumerate(EXPECTED)))
    c = check(EXPECTED, store)
    assert c.complete and c.exit_code == 0 and c.finished == 3
    assert stderr_lines(c) == ["report: complete: 3 of 3 configurations finished"]


def test_expected_runs_are_the_grids_expansion() -> None:
    grid = {"name": "g", "profile": "smoke",
            "axes": {"algo": ["ddpg"], "strategy": ["random", "dynamic"],
                     "reward": ["all"], "seed": [0, 1]}}
    got = expected_runs(grid)
    assert [e.run_name for e in got] == ["ddpg-random-all-s0", "ddpg-random-all-s1",
                                         "ddpg-dynamic-all-s0", "ddpg-dynamic-all-s1"]
    assert len({e.config_hash for e in got}) == 4


@pytest.mark.slow
def test_the_grid_labels_runs_that_an_earlier_grid_made(store: str, tmp_path) -> None:
    """A run made by a grid without an extra axis is counted, by its config hash, in the
    study of a later grid that adds the axis at its default value; a run the later grid
    does not expand to keeps its tags."""
    import yaml
    from mlflow.tracking import MlflowClient

    from harness.grids.launch import run_grid
    from reports.fetch import list_runs

    first = {"name": "relabel", "profile": "smoke",
             "axes": {"algo": ["ddpg"], "strategy": ["dynamic"], "reward": ["all"],
                      "seed": [0, 1]},
             "overrides": {"episodes": 2, "max_steps": 8}}
    path = tmp_path / "first.yaml"
    path.write_text(yaml.safe_dump(first, sort_keys=False))
    assert run_grid(path, workers=1, progress=False) == 0
    later = {**first, "axes": {**first["axes"], "seed": [0],
                               "r_time_far": ["equation", "prose"]},
             "studies": {"readings": {}, "table4": {"r_time_far": ["equation"]}}}
    expected = expected_runs(later)
    client = MlflowClient(tracking_uri=store)
    runs = list_runs(client, "relabel", expected=expected).set_index("run_name")
    kept = runs.loc["ddpg-dynamic-all-s0"]
    assert (kept["note"], kept["studies"], kept["axis.r_time_far"]) == (
        "", "readings,table4", "equation")
    outside = runs.loc["ddpg-dynamic-all-s1"]
    assert (outside["note"], outside["studies"], outside["axis.r_time_far"]) == (
        "", "full", "")
    # Without the grid the tags written at run time are all there is.
    bare = list_runs(client, "relabel").set_index("run_name")
    assert bare.loc["ddpg-dynamic-all-s0", "studies"] == "full"
    assert "axis.r_time_far" not in bare.columns
