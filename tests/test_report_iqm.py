"""The report's IQM and its stratified bootstrap interval (:func:`reports.metrics.iqm_band`,
the one implementation behind the figures' bands and ``harness plot``), against the
numbers rliable itself gives on the same score matrices.

The pinned numbers came from rliable 1.2.0 (arch 7.2.0, numpy 2.4.6, scipy 1.17.1,
pandas 2.3.3: rliable does not import with pandas 3) in a throwaway venv::

    from numpy.random import RandomState
    from rliable import library as rly, metrics
    est, ci = rly.get_interval_estimates(
        {"x": SCORES}, lambda s: np.array([metrics.aggregate_iqm(s)]),
        reps=50000, random_state=RandomState(1234))

rliable is not a dependency: this test runs without it. Its bootstrap draws with arch's
generator, ours with numpy's, so the interval agrees up to Monte-Carlo error (the
resampled IQM takes few distinct values here, so both land on the same ones).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import trim_mean

from reports import aggregates, metrics

#: 6 runs × 3 tasks (strata), fixed by hand
SCORES = np.array([[0.10, 1.20, 3.0], [0.40, 0.90, 2.0], [0.35, 1.50, 2.5],
                   [0.80, 0.20, 4.0], [0.05, 1.10, 3.5], [0.60, 0.70, 1.0]])
#: one task, 8 runs
ONE = np.array([3.0, 1.0, 4.0, 1.5, 5.0, 9.0, 2.0, 6.0])
RLIABLE = {"scores": (1.02, 0.76, 1.34), "one": (3.5, 1.75, 6.0)}


def test_iqm_and_interval_match_rliable_on_a_stratified_matrix() -> None:
    est, lo, hi = metrics.iqm_band([SCORES[:, j] for j in range(3)], n_resamples=50000)
    want = RLIABLE["scores"]
    assert float(est) == pytest.approx(want[0], abs=1e-12)  # the IQM is exact
    # of the pooled 18 scores (the middle 9), not a mean of per-task IQMs (0.98)
    assert float(est) != pytest.approx(np.mean([trim_mean(c, 0.25) for c in SCORES.T]))
    assert float(lo) == pytest.approx(want[1], abs=0.02)
    assert float(hi) == pytest.approx(want[2], abs=0.02)


def test_iqm_and_interval_match_rliable_on_one_task() -> None:
    est, lo, hi = metrics.iqm_band([ONE], n_resamples=50000)
    want = RLIABLE["one"]
    assert float(est) == pytest.approx(want[0], abs=1e-12)
    assert (float(lo), float(hi)) == pytest.approx(want[1:], abs=0.1)


def test_a_stratified_resample_keeps_each_stratum_its_size() -> None:
    # strata of very different levels: an unstratified resample could draw only the
    # high one and give an IQM above every low/high mix; a stratified one cannot
    low, high = np.zeros(4), np.full(4, 10.0)
    est, lo, hi = metrics.iqm_band([low, high], n_resamples=2000)
    assert (float(est), float(lo), float(hi)) == (5.0, 5.0, 5.0)


def test_a_band_over_episodes_is_the_pointwise_interval() -> None:
    rng = np.random.default_rng(0)
    curves = rng.normal(size=(5, 7))  # 5 runs × 7 episodes
    est, lo, hi = metrics.iqm_band([curves], n_resamples=500)
    assert est.shape == lo.shape == hi.shape == (7,)
    for t in range(7):  # the same resampled runs at every episode: the same interval
        e, a, b = metrics.iqm_band([curves[:, t]], n_resamples=500)
        assert (est[t], lo[t], hi[t]) == (float(e), float(a), float(b))
    assert np.all(lo <= est) and np.all(est <= hi)


def test_the_tables_iqm_is_the_same_function() -> None:
    assert aggregates.iqm_stat is metrics.iqm_stat
    assert aggregates.iqm(SCORES.ravel()) == pytest.approx(RLIABLE["scores"][0])
