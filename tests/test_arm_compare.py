"""The arm comparison's agreement rule on constructed runs (reports/arm_compare.py)."""

from __future__ import annotations

import math

import pandas as pd

from reports.arm_compare import compare


def _runs(saturation: list[float], reached: list[float], collapsed: list[bool]) -> pd.DataFrame:
    n = len(saturation)
    return pd.DataFrame({
        "algo": ["td3"] * n, "remedy": ["none"] * n, "seed": list(range(n)),
        "saturation": saturation, "q_over_cap": [20.0] * n, "success_pct": [5.0] * n,
        "eval_reached_last_pct": reached, "eval_success_last_pct": [0.0] * n,
        "collapsed": collapsed, "unhealthy": [True] * n})


def test_arms_with_the_same_outcomes_agree_whatever_the_magnitudes() -> None:
    table, agree = compare({"dynamic": _runs([3, 4, 3], [0, 0, 0], [True] * 3),
                            "kinematic": _runs([5, 9, 7], [0, 33.3, 0], [True] * 3)})
    assert agree and list(table.display["Arms agree"]) == ["yes", "yes"]
    assert list(table.display["Saturation (episode)"])[0] == "3 [3, 4] (3/3)"


def test_a_different_count_or_verdict_is_a_disagreement_named_by_its_outcome() -> None:
    table, agree = compare({
        "dynamic": _runs([3, 4, 3], [0, 0, 0], [True, True, True]),
        "kinematic": _runs([3, math.nan, 3], [100, 100, 0], [True, False, False])})
    assert not agree
    assert table.display["Arms agree"].iloc[0] == "no: saturation, reach, collapsed"


def test_only_the_seeds_both_arms_have_are_compared() -> None:
    table, _ = compare({"dynamic": _runs([3, 4, 3], [0, 0, 0], [True] * 3),
                        "kinematic": _runs([3], [0], [True])})
    assert list(table.display["Seeds"]) == ["1", "1"]
