"""A run's remedy arm, the label the remedies page, its figure and the arm tables group
runs by (``docs/remedies.md``): its remedies (:func:`remedy_of`), or for an algorithm
that is itself a remedy of another (:data:`ALGO_ARMS`) that algorithm's arm."""

from __future__ import annotations

import pandas as pd

from harness.config import REMEDY_DEFAULTS, RunConfig
from reports.fetch import GridData
from reports.health_page import run_config

#: algorithms run as a remedy of another: algo → (its arm's label, the algorithm whose
#: arm it is). REDQ and CrossQ are SAC (its tanh-Gaussian actor, α tuned) with another
#: critic: an ensemble-min target, batch-renormalised critics without targets
#: (harness/training/algos/torchrl_redq.py, torchrl_crossq.py; docs/remedies.md)
ALGO_ARMS = {"torchrl-redq": ("redq", "sac"), "torchrl-crossq": ("crossq", "sac")}


def remedy_of(config: RunConfig) -> str:
    """The run's remedies as one label (``none`` when every remedy is off)."""
    off = {k: getattr(config, k) for k, d in REMEDY_DEFAULTS.items()
           if getattr(config, k) != d}
    names = []
    for key, value in off.items():
        if key == "bc_fade":  # named with bc_alpha, the term it weighs
            continue
        if key == "bc_alpha":
            name = "bc_fade" if off.get("bc_fade") else "bc"
            names.append(name if value == 2.5 else f"{name}(alpha={value:g})")
        elif key == "critic_norm":
            names.append(str(value))
        elif key == "warmup_steps":
            names.append("warmup")
        else:
            names.append(key if value is True else f"{key}={value}")
    if config.strategy == "handover":
        names.append("handover")
    if config.algo in ALGO_ARMS:
        names.insert(0, ALGO_ARMS[config.algo][0])
    return "+".join(names) or "none"


def base_algos(algos: pd.Series) -> pd.Series:
    """Each run's algorithm as the remedies page groups it: an :data:`ALGO_ARMS`
    algorithm as the one whose arm it is, every other as it is."""
    return algos.map(lambda a: ALGO_ARMS[a][1] if a in ALGO_ARMS else a)


def remedy_labels(data: GridData, frame: pd.DataFrame) -> pd.Series:
    """Each run's :func:`remedy_of` (its config rebuilt from its params), by row."""
    runs = data.runs.set_index("run_id")
    return pd.Series([remedy_of(run_config(data.params.get(rid, {}), runs.loc[rid]))
                      for rid in frame["run_id"]], index=frame.index, dtype=object)


def has_remedies(labels: pd.Series) -> bool:
    """Whether any run has a remedy on (the page is shown)."""
    return bool((labels != "none").any())
