"""Tiny pure metric functions on per-episode arrays (no MLflow, no pandas, no I/O).

Everything here takes NumPy arrays and returns numbers or arrays, so it can be tested
on hand-made curves. The definitions (SPEC §6) are written down in ``docs/report.md``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import trim_mean

#: Seed of every bootstrap: a regenerated report is identical byte for byte.
BOOTSTRAP_SEED = 20240607
#: Number of bootstrap resamples.
N_RESAMPLES = 2000


def success_rate(returns: np.ndarray) -> float:
    """Share of episodes whose return is > 0 (the paper's success metric); NaN if empty."""
    r = np.asarray(returns, dtype=float)
    return float(np.mean(r > 0)) if r.size else float("nan")


def mean_flag(flags: np.ndarray) -> float:
    """Share of episodes whose 0/1 flag is set (e.g. ``reached``); NaN if empty."""
    f = np.asarray(flags, dtype=float)
    f = f[~np.isnan(f)]
    return float(np.mean(f > 0.5)) if f.size else float("nan")


#: the guide's weight (1 − rate) from which a training episode counts as guide-led
GUIDE_CUT = 0.5


def success_split(returns: np.ndarray, rate: np.ndarray, cut: float = GUIDE_CUT
                  ) -> tuple[float, float, float]:
    """Training success split by who acted: ``(guide-led, policy-led, guide share)``.

    An episode is guide-led when the guide's weight ``1 − rate`` is ≥ ``cut`` (the blend
    is ``rate · action + (1 − rate) · Δq``, SPEC §4) and policy-led otherwise. Returns
    the success rate (:func:`success_rate`) over each group (NaN for an empty one) and
    the share of episodes that were guide-led; episodes without a rate are in neither."""
    r = np.asarray(returns, dtype=float)
    w = 1.0 - np.asarray(rate, dtype=float)
    known = ~np.isnan(w)
    guide = known & (w >= cut)
    policy = known & (w < cut)
    share = float(np.mean(guide[known])) if known.any() else float("nan")
    return success_rate(r[guide]), success_rate(r[policy]), share


def default_window(n: int) -> int:
    """Default moving-average window for a curve of ``n`` episodes: ``max(5, n // 50)``,
    never longer than the curve itself."""
    return max(1, min(n, max(5, n // 50)))


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Causal ("valid") moving average: element ``k`` is the mean of ``x[k : k + window]``,
    i.e. the smoothed value at episode ``k + window`` (1-based). Length ``n - window + 1``."""
    x = np.asarray(x, dtype=float)
    w = int(window)
    if w < 1 or w > x.size:
        raise ValueError(f"window {w} must lie in [1, {x.size}]")
    c = np.concatenate(([0.0], np.cumsum(x)))
    return (c[w:] - c[:-w]) / w


@dataclass(frozen=True)
class Convergence:
    """Where a return curve settles (see :func:`convergence`).

    ``episode`` is 1-based: where a ``converged`` curve settled (its convergence
    episode) or a ``collapsed`` one settled (its collapse episode); NaN otherwise.
    ``status`` is one of ``converged``, ``collapsed``, ``not_converged``, ``flat`` or
    ``too_short``; ``direction`` is ``up``, ``down`` or ``flat``; ``level`` is L,
    ``start`` is L0 and ``threshold`` is L − band·(L − L0)."""

    episode: float
    status: str
    direction: str
    level: float
    start: float
    threshold: float
    window: int


def convergence(
    returns: np.ndarray,
    window: int | None = None,
    *,
    tail: float = 0.1,
    band: float = 0.1,
    flat_tol: float = 3.0,
    margin: float = 0.1,
) -> Convergence:
    """Convergence episode of a return curve (SPEC §6 decision, ``docs/report.md``).

    The curve is smoothed with :func:`moving_average` (``window`` defaults to
    :func:`default_window`). L is the mean of the smoothed curve over its last ``tail``
    share of points, L0 its first value, and the threshold is ``L − band·(L − L0)``.
    The settling episode is the first episode after which the smoothed curve never
    again crosses back over the threshold: never below it for a rising curve (L > L0),
    never above it for a falling one (L < L0, the mirror image).

    Only an improvement is a convergence: a rising curve that settles is
    ``converged`` (the paper's "the maximum ... stabilized"), a falling one that settles
    is ``collapsed`` (``episode`` is where it settled, ``level`` the low level it settled
    at). A curve whose total change ``|L − L0|`` is at most ``margin`` times the range
    (max − min) of its smoothed curve, or within ``flat_tol`` standard errors of a
    moving average (the std of the last ``tail`` share of raw returns over √window),
    has no trend to settle (``flat``, NaN): neither converged nor collapsed. A curve
    that only settles inside the tail window that defines L, or ends on the wrong side
    of the threshold, is ``not_converged`` (NaN); fewer than two smoothed points is
    ``too_short`` (NaN).
    """
    r = np.asarray(returns, dtype=float)
    n = r.size
    w = default_window(n) if window is None else min(int(window), n)
    nan = float("nan")
    if n == 0 or n - w + 1 < 2:
        return Convergence(nan, "too_short", "flat", nan, nan, nan, w)
    s = moving_average(r, w)
    m = s.size
    k = max(1, int(np.ceil(tail * m)))
    level = float(np.mean(s[-k:]))
    start = float(s[0])
    threshold = level - band * (level - start)
    span = abs(level - start)
    noise = float(np.std(r[-max(1, int(np.ceil(tail * n))):])) / np.sqrt(w)
    if (span <= flat_tol * noise or span <= 1e-9 * max(1.0, abs(level))
            or span <= margin * float(np.ptp(s))):
        return Convergence(nan, "flat", "flat", level, start, threshold, w)
    rising = level > start
    bad = s < threshold if rising else s > threshold
    direction = "up" if rising else "down"
    if bad[-1]:
        return Convergence(nan, "not_converged", direction, level, start, threshold, w)
    idx = np.flatnonzero(bad)
    first_good = int(idx[-1]) + 1 if idx.size else 0
    if first_good >= m - k:
        return Convergence(nan, "not_converged", direction, level, start, threshold, w)
    # smoothed index j is the mean of episodes j+1 .. j+w (1-based): it lives at episode j+w
    return Convergence(float(first_good + w), "converged" if rising else "collapsed",
                       direction, level, start, threshold, w)


def std_after(returns: np.ndarray, episode: float) -> float:
    """Population standard deviation of the returns from ``episode`` (1-based) on;
    NaN when ``episode`` is NaN or fewer than two episodes remain."""
    r = np.asarray(returns, dtype=float)
    if np.isnan(episode):
        return float("nan")
    rest = r[int(episode) - 1:]
    return float(np.std(rest)) if rest.size >= 2 else float("nan")


def std_all(returns: np.ndarray) -> float:
    """Population standard deviation of all returns; NaN with fewer than two."""
    r = np.asarray(returns, dtype=float)
    return float(np.std(r)) if r.size >= 2 else float("nan")


Statistic = Callable[..., np.ndarray]


def mean_stat(x: np.ndarray) -> np.ndarray:
    """Mean over axis 1 (the sample axis of a resampled batch), ignoring NaN."""
    with np.errstate(all="ignore"):
        cnt = np.sum(~np.isnan(x), axis=1)
        tot = np.nansum(x, axis=1)
        return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)


def bootstrap_ci(
    samples: Sequence[np.ndarray],
    statistic: Statistic = mean_stat,
    *,
    confidence: float = 0.95,
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded percentile bootstrap over one or more independent samples.

    Each sample is an array whose first axis is the unit resampled (seeds); further axes
    (e.g. episodes) are carried along. ``statistic(*batches)`` receives each sample with
    a leading resample axis (shape ``(B, n_i, ...)``) and reduces axis 1, returning
    shape ``(B, ...)``. Returns ``(estimate, low, high)``: the statistic on the data and
    the ``confidence`` percentile interval, ignoring resamples where it is NaN. A fresh
    ``numpy.random.default_rng(seed)`` per call keeps results order-independent and
    reproducible. An empty sample gives NaN throughout.
    """
    arrs = [np.asarray(s, dtype=float) for s in samples]
    if any(a.shape[0] == 0 for a in arrs):
        nan = np.asarray(np.nan)
        return nan, nan.copy(), nan.copy()
    with np.errstate(all="ignore"):
        est = np.asarray(statistic(*[a[None] for a in arrs]))[0]
        rng = np.random.default_rng(seed)
        batches = [a[rng.integers(0, a.shape[0], size=(n_resamples, a.shape[0]))]
                   for a in arrs]
        boot = np.asarray(statistic(*batches), dtype=float)
    alpha = (1.0 - confidence) / 2.0
    valid = ~np.isnan(boot)
    if not valid.any():
        nan = np.full(np.shape(est), np.nan)
        return est, nan, nan.copy()
    if valid.all():  # fast path: np.nanquantile loops in Python over the other axes
        low, high = np.quantile(boot, [alpha, 1.0 - alpha], axis=0)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            low, high = np.nanquantile(boot, [alpha, 1.0 - alpha], axis=0)
    return est, low, high


def mean_ci(values: np.ndarray) -> tuple[float, float, float]:
    """Mean over seeds (NaN ignored) and its 95 % bootstrap interval, as floats."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    est, low, high = bootstrap_ci([v])
    return float(est), float(low), float(high)


def iqm_stat(*batches: np.ndarray) -> np.ndarray:
    """Interquartile mean over axis 1 of one resampled batch ``(B, n, ...)`` or of
    several strata (batches concatenated along axis 1, as rliable's ``aggregate_iqm``
    flattens runs × tasks) → ``(B, ...)``: ``scipy.stats.trim_mean(x, 0.25, axis=1)``,
    which cuts ``int(0.25 n)`` values off each end (n = 4: the middle two; n = 5: the
    middle three; n < 4: the plain mean)."""
    x = batches[0] if len(batches) == 1 else np.concatenate(batches, axis=1)
    return np.asarray(trim_mean(x, 0.25, axis=1), dtype=float)


def iqm_band(strata: Sequence[np.ndarray], *, n_resamples: int = N_RESAMPLES,
             seed: int = BOOTSTRAP_SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM over the runs of all ``strata`` and its 95 % stratified percentile bootstrap
    interval (Agarwal et al. 2021; rliable's ``get_interval_estimates`` with
    ``aggregate_iqm``): each stratum (a configuration, an array ``(runs, ...)``) is
    resampled on its own, the IQM is taken over the pooled resample. Extra axes (the
    episodes of a curve) are carried along: ``(estimate, low, high)`` have their shape.
    The one implementation of the report's IQM bands (figures, ``harness plot``);
    checked against rliable's own numbers in ``tests/test_report_iqm.py``."""
    return bootstrap_ci(list(strata), iqm_stat, n_resamples=n_resamples, seed=seed)
