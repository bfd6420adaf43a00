"""Pure metric functions of the report on hand-made curves (numbers worked out by hand
in the comments)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from reports import metrics
from reports.paper_claims import paper_values
from reports.tables import load_paper


def step_curve(n: int = 100, jump: int = 40, lo: float = 9.0, hi: float = 11.0) -> np.ndarray:
    """0 for the first ``jump`` episodes, then lo, hi, lo, hi, ..."""
    r = np.zeros(n)
    r[jump:] = np.where(np.arange(n - jump) % 2 == 0, lo, hi)
    return r


def test_success_and_flags():
    assert metrics.success_rate(np.array([-1.0, 2.0, 0.0, 3.0])) == 0.5  # 0 is no success
    assert math.isnan(metrics.success_rate(np.array([])))
    assert metrics.mean_flag(np.array([1, 0, 0, 1, np.nan])) == 0.5


def test_moving_average_and_window():
    np.testing.assert_allclose(metrics.moving_average(np.arange(1.0, 6.0), 2),
                               [1.5, 2.5, 3.5, 4.5])
    assert metrics.default_window(100) == 5
    assert metrics.default_window(5000) == 100
    assert metrics.default_window(3) == 3


def test_convergence_step_curve():
    # w = 5; smoothed s[36..40] = 1.8, 4, 5.8, 8, 9.8; L = 10, L0 = 0, threshold 9:
    # s[39] = 8 is the last point below 9, s[40] (episodes 41..45) lives at episode 45.
    c = metrics.convergence(step_curve())
    assert (c.status, c.direction, c.window) == ("converged", "up", 5)
    assert c.episode == 45.0
    assert c.level == pytest.approx(10.0) and c.start == 0.0
    assert c.threshold == pytest.approx(9.0)
    # after episode 45: 28 nines and 28 elevens -> std 1
    assert metrics.std_after(step_curve(), c.episode) == pytest.approx(1.0)
    # whole run: 40 zeros, 30 nines, 30 elevens: mean 6, var 24.6
    assert metrics.std_all(step_curve()) == pytest.approx(math.sqrt(24.6))
    assert metrics.convergence(step_curve(jump=50)).episode == 55.0


def test_convergence_falling_curve_is_the_mirror_image_and_a_collapse():
    # settling is found by the mirror rule, but a curve that settles below its start
    # did not converge: it collapsed there (tests/test_report_convergence.py)
    c = metrics.convergence(-step_curve())
    assert (c.status, c.direction, c.episode) == ("collapsed", "down", 45.0)


def test_convergence_explicit_window():
    # w = 10: s[39] = (0 + 5*9 + 4*11) / 10 = 8.9 < 9, s[40] = 10: episodes 41..50 -> 50
    assert metrics.convergence(step_curve(), 10).episode == 50.0


def test_convergence_edge_cases():
    flat = metrics.convergence(np.full(100, 5.0))
    assert flat.status == "flat" and math.isnan(flat.episode)
    noise = np.random.default_rng(1).normal(0.0, 10.0, 2000)
    assert metrics.convergence(noise).status == "flat"
    # rises at episode 41, then drops for the last 3 episodes: ends below the threshold
    drop = step_curve(lo=10.0, hi=10.0)
    drop[-3:] = 0.0
    c = metrics.convergence(drop)
    assert c.status == "not_converged" and math.isnan(c.episode)
    # a step inside the final 10 %: it only settles inside the window that defines L
    late = np.zeros(100)
    late[92:] = 10.0
    assert metrics.convergence(late).status == "not_converged"
    assert metrics.convergence(np.array([1.0, 2.0])).status == "too_short"
    assert math.isnan(metrics.std_after(step_curve(), float("nan")))


def test_bootstrap_two_seeds_is_their_range():
    # resampled means of [50, 60] are 50, 55, 60 with p = 1/4, 1/2, 1/4
    est, lo, hi = metrics.mean_ci(np.array([60.0, 50.0]))
    assert (est, lo, hi) == (55.0, 50.0, 60.0)
    assert metrics.mean_ci(np.array([3.0])) == (3.0, 3.0, 3.0)
    assert all(math.isnan(v) for v in metrics.mean_ci(np.array([np.nan])))


def test_bootstrap_matches_an_independent_computation():
    x = np.array([1.0, 4.0, 2.0, 8.0, 5.0])
    est, lo, hi = metrics.mean_ci(x)
    rng = np.random.default_rng(metrics.BOOTSTRAP_SEED)
    boot = x[rng.integers(0, 5, size=(metrics.N_RESAMPLES, 5))].mean(axis=1)
    assert est == 4.0
    assert (lo, hi) == tuple(np.quantile(boot, [0.025, 0.975]))
    ref = stats.bootstrap((x,), np.mean, method="percentile", n_resamples=20000,
                          rng=np.random.default_rng(0)).confidence_interval
    assert lo == pytest.approx(ref.low, abs=0.3) and hi == pytest.approx(ref.high, abs=0.3)
    assert metrics.mean_ci(x) == (est, lo, hi)  # seeded: same numbers every call


def test_bootstrap_two_samples_and_curves():
    a, b = np.array([2.0, 2.0]), np.array([1.0, 1.0])
    est, lo, hi = metrics.bootstrap_ci([a, b], lambda x, y: x.mean(1) - y.mean(1))
    assert (float(est), float(lo), float(hi)) == (1.0, 1.0, 1.0)
    curves = np.array([[0.0, 1.0, 2.0], [2.0, 3.0, 4.0]])
    est, lo, hi = metrics.bootstrap_ci([curves])
    np.testing.assert_allclose(est, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(lo, [0.0, 1.0, 2.0])
    np.testing.assert_allclose(hi, [2.0, 3.0, 4.0])


def test_paper_ranges_follow_from_its_tables():
    pv, claims = paper_values(), load_paper()["claims"]
    for key in ("success_gain", "reward_gain", "std_reduction"):
        vals = list(pv[key].values())
        assert round(min(vals), 2) == claims[key]["low"], key
        assert round(max(vals), 2) == claims[key]["high"], key
    # the x1.47-2.70 reward gain is (dynamic - random) / |random|, e.g. SAC
    assert pv["reward_gain"]["sac"] == pytest.approx((133.16 + 78.26) / 78.26)
