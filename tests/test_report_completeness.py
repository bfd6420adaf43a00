"""The grid's expected configurations against the store (``reports/completeness.py``)."""

from __future__ import annotations

import pandas as pd

from reports.completeness import Expected, check, expected_runs, stderr_lines, table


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
