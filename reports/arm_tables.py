"""Which runs the paper's tables read, and the tables of a grid's other remedy arms.

Table 4, Table 5, the claims and Figures 9-10 aggregate the runs of the paper's method
(:func:`paper_ids`). In a grid where every run has a remedy (the sound-learner grid,
``ablations/sound.yaml``) they are the main arm's (the remedy most runs have), and
:func:`other_arms` gives Table 4 and the claims again for each other arm.
"""

from __future__ import annotations

import pandas as pd

from reports import readings, remedies
from reports.fetch import GridData
from reports.health_page import RunHealth, add_run_counts
from reports.paper_claims import claims_table
from reports.tables import Table, aggregate, table4


def paper_ids(data: GridData) -> set[str] | None:
    """The runs the paper's tables, claims and Figures 9-10 aggregate: those of the
    studies ``table4``/``table5`` (:func:`reports.readings.paper_ids`); in a grid without
    them, the runs of the paper's method, every remedy off, when some run has one on (a
    remedies grid: its arms are compared on the remedies page, not pooled into Table 4's
    dynamic row); else ``None``, every run."""
    ids = readings.paper_ids(data.runs)
    if ids is not None:
        return ids
    labels = remedies.remedy_labels(data, data.runs)
    if not remedies.has_remedies(labels):
        return None
    if (labels == "none").any():
        return set(data.runs.loc[labels == "none", "run_id"])
    # Every run has a remedy (a grid asking Table 4 again under a sound learner): the
    # tables are its main arm's, the arm most runs have (the others: other_arms).
    return set(data.runs.loc[labels == main_arm(labels), "run_id"])


def main_arm(labels: pd.Series) -> str:
    """The remedy most runs have (ties: the first in name order)."""
    counts = labels.value_counts()
    return sorted(counts[counts == counts.max()].index)[0]


def other_arms(data: GridData, per_run: pd.DataFrame, health: dict[str, RunHealth],
                exclude_unhealthy: bool) -> list[Table]:
    """In a grid where every run has a remedy: Table 4 and the claims again for each
    other arm (``table4_<arm>``, ``claims_<arm>``), the main arm's being the report's."""
    labels = remedies.remedy_labels(data, per_run)
    if not remedies.has_remedies(labels) or (labels == "none").any() or \
            readings.paper_ids(data.runs) is not None:
        return []
    main, out = main_arm(labels), []
    for arm in sorted(set(labels) - {main}):
        runs = per_run[labels == arm]
        t4, claims = table4(aggregate(runs)), claims_table(runs, skip_missing=True)
        add_run_counts(claims, runs, data, health, exclude_unhealthy,
                       among=set(runs["run_id"]))
        slug = arm.replace("+", "_")
        out += [Table(f"table4_{slug}", f"{t4.caption}, arm {arm}", t4.data, t4.display),
                Table(f"claims_{slug}", f"{claims.caption}, arm {arm}", claims.data,
                      claims.display)]
    return out
