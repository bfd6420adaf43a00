"""How long a report of the full paper grid takes (cold cache).

Writes synthetic runs exactly as ``docs/mlflow_schema.md`` says (12 configurations ×
5 seeds × 5000 episodes, tags, ``episodes.parquet``, ``eval.parquet``, FINISHED) into a
temporary sqlite MLflow store, then times ``build_report`` with an empty cache, and a
second time with the cache filled. Prints ``report_speed: seconds=<s>`` last (cold).

    .venv/bin/python benchmarks/report_speed.py [--seeds 5] [--episodes 5000] [--history]

:func:`write_run` is also what the report tests use to write their runs.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parents[1]
ALGOS = ("ddpg", "td3", "sac")
CONFIGS = ([(a, s, "all") for a in ALGOS for s in ("random", "dynamic")]
           + [(a, "dynamic", r) for a in ALGOS for r in ("target_obstacle", "energy_time")])


def write_run(client: MlflowClient, experiment_id: str, workdir: Path, *, algo: str,
              strategy: str, reward: str, seed: int, returns: np.ndarray | None = None,
              reached: np.ndarray | None = None, evals: pd.DataFrame | None = None,
              status: str = "FINISHED", failure_reason: str | None = None,
              profile: str = "quick", grid: str = "", history: bool = False,
              artifact: bool = True, heartbeat: float = 0.0) -> str:
    """Write one run as ``harness/store/tracking.py`` would (tags, optionally the
    ``episode/*`` and ``eval/*`` metric histories, ``episodes.parquet`` and
    ``eval.parquet``) and leave it in ``status``. Returns the run id."""
    digest = hashlib.sha1(f"{algo}/{strategy}/{reward}/{seed}".encode()).hexdigest()
    tags = {"algo": algo, "strategy": strategy, "reward": reward, "seed": str(seed),
            "profile": profile, "config_hash": digest[:12],
            "git_commit": "abc1234", "heartbeat": str(heartbeat),
            "mlflow.runName": f"{algo}-{strategy}-{reward}-s{seed}"}
    if grid:
        tags["grid"] = grid
    if failure_reason:
        tags["failure_reason"] = failure_reason
    run_id = client.create_run(experiment_id, tags=tags).info.run_id
    if returns is not None:
        r = np.asarray(returns, dtype=float)
        n = r.size
        hit = (r > 0).astype(float) if reached is None else np.asarray(reached, dtype=float)
        eps = pd.DataFrame({
            "episode": np.arange(1, n + 1), "return": r, "success": (r > 0).astype(int),
            "reached": hit.astype(int), "collided": np.zeros(n, dtype=int),
            "d_target": np.where(hit > 0, 0.01, 0.3), "length": np.full(n, 300),
            "rate": np.linspace(1 / n, 1.0, n), "explore": np.full(n, 0.1),
            "loss_actor": np.zeros(n), "loss_critic": np.zeros(n), "r_target": r,
            "r_obstacle": np.zeros(n), "r_energy": np.zeros(n), "r_time": np.zeros(n)})
        d = workdir / run_id
        d.mkdir(parents=True)
        if artifact:
            eps.to_parquet(d / "episodes.parquet", index=False)
            client.log_artifact(run_id, str(d / "episodes.parquet"))
            if evals is not None:
                evals.to_parquet(d / "eval.parquet", index=False)
                client.log_artifact(run_id, str(d / "eval.parquet"))
        if history:
            from mlflow.entities import Metric

            pts = [Metric(f"episode/{c}", float(v), 0, int(e))
                   for c in ("return", "success", "reached")
                   for e, v in zip(eps["episode"], eps[c], strict=True)]
            if evals is not None:
                pts += [Metric(f"eval/{c}", float(v), 0, int(e))
                        for c in ("reached_rate", "success_rate", "return")
                        for e, v in zip(evals["episode"], evals[c], strict=True)]
            for i in range(0, len(pts), 1000):
                client.log_batch(run_id, metrics=pts[i:i + 1000])
    if status != "RUNNING":
        client.set_terminated(run_id, status=status)
    return run_id


def synthetic_curve(rng: np.random.Generator, n: int, start: float, end: float,
                    conv_frac: float, noise: float) -> np.ndarray:
    """A logistic learning curve from ``start`` to ``end`` centred at ``conv_frac`` of
    the run, plus Gaussian noise, capped at 200 like the harness's returns."""
    x = np.arange(n) / n
    mean = start + (end - start) / (1 + np.exp(-(x - conv_frac) * 40))
    return np.minimum(200.0, mean + rng.normal(0, noise, n))


def write_paper_grid(tracking_uri: str, root: Path, seeds: int, episodes: int,
                     history: bool) -> str:
    """The full paper grid of synthetic runs; returns the experiment name."""
    client = MlflowClient(tracking_uri=tracking_uri)
    name = "paper"
    exp = client.create_experiment(name, artifact_location=str(root / "artifacts"))
    rng = np.random.default_rng(0)
    conv = {"ddpg": 0.5, "td3": 0.3, "sac": 0.2}
    for algo, strategy, reward in CONFIGS:
        for seed in range(seeds):
            if strategy == "random":
                r = synthetic_curve(rng, episodes, -150, -100, 0.5, 60)
            else:
                end = {"all": 120, "target_obstacle": 70, "energy_time": 30}[reward]
                r = synthetic_curve(rng, episodes, -150, end, conv[algo], 30)
            ev_ep = np.arange(episodes // 10, episodes + 1, episodes // 10)
            evals = pd.DataFrame({"episode": ev_ep,
                                  "reached_rate": np.clip(ev_ep / episodes, 0, 1),
                                  "success_rate": np.clip(ev_ep / episodes, 0, 1),
                                  "return": np.interp(ev_ep - 1, np.arange(episodes), r)})
            write_run(client, exp, root / "tmp", algo=algo, strategy=strategy,
                      reward=reward, seed=seed, returns=r, evals=evals, profile="paper",
                      grid=name, history=history)
    return name


def main(argv: list[str] | None = None) -> int:
    """Set the grid up, time the report cold and warm, print the figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=5000)
    ap.add_argument("--history", action="store_true",
                    help="also log the episode/* metric history (slow setup)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from reports.build import build_report

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        uri = f"sqlite:///{root / 'mlflow.db'}"
        t0 = time.perf_counter()
        name = write_paper_grid(uri, root, args.seeds, args.episodes, args.history)
        setup = time.perf_counter() - t0
        t0 = time.perf_counter()
        pdf = build_report(name, uri, root / "out", commit="bench")
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        build_report(name, uri, root / "out", commit="bench")
        warm = time.perf_counter() - t0
        pages = len(__import__("pypdf").PdfReader(pdf).pages)
    print(f"setup: {len(CONFIGS) * args.seeds} runs x {args.episodes} episodes in {setup:.1f} s")
    print(f"report (warm cache): {warm:.2f} s; report.pdf: {pages} pages")
    print(f"report_speed: seconds={cold:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
