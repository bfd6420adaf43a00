"""The paper's tables from the paper's studies, and the claims under each reading.

A grid that varies a reading (``r_time_far: [equation, prose]``, ``docs/readings.md``)
runs Table 4's configurations once per reading. Pooled into one Table 4, the runs would
mix an Eq. 11 arm with a prose one, so when a grid names the studies ``table4`` and
``table5`` (``ablations/standard.yaml``), Tables 4-5, the claims, Figures 9-10 and the
few-seeds tables use the runs of those studies only. Every other study whose runs differ
on an extra axis gets the claims re-checked once per value of that axis
(:func:`claims_by_reading`), beside its axis table (:mod:`reports.aggregates`).
"""

from __future__ import annotations

import pandas as pd

from harness.contract import AXIS_TAG_PREFIX
from reports.aggregates import _studies, in_study, study_axes, with_tags
from reports.fetch import GridData
from reports.health_page import RunHealth, add_run_counts
from reports.paper_claims import claims_table
from reports.tables import Table

#: the studies whose runs make the paper's tables, when a grid names them
PAPER_STUDIES = ("table4", "table5")
TABLE_NAME = "claims_by_reading"


def paper_ids(runs: pd.DataFrame) -> set[str] | None:
    """Run ids (of ``runs``, every status) in a study of :data:`PAPER_STUDIES`; ``None``
    when no run belongs to one (the grid does not name them: every run is the paper's)."""
    member = runs["studies"].map(lambda v: any(s in PAPER_STUDIES for s in _studies(v)))
    return set(runs.loc[member, "run_id"]) if member.any() else None


def claims_by_reading(data: GridData, per_run: pd.DataFrame,
                      health: dict[str, RunHealth], excluded: bool) -> Table | None:
    """The claims re-checked on the runs of each study outside :data:`PAPER_STUDIES`, once
    per value of each extra axis that varies in it (e.g. study ``r_time_far``:
    ``equation`` and ``prose``, each over its own seeds). A claim row whose
    configurations the study does not have is left out (the study was not built for
    it); ``None`` when no such study exists."""
    tagged = with_tags(per_run, data.runs)
    every = data.runs
    data_parts, disp_parts = [], []
    for study, axis in study_axes(tagged):
        if study in PAPER_STUDIES:
            continue
        runs = in_study(tagged, study)
        for value in sorted(v for v in runs[axis].unique() if v != ""):
            subset = runs[runs[axis] == value]
            table = claims_table(subset, skip_missing=True)
            if table.data.empty:  # the study has no configurations a claim compares
                continue
            mine = in_study(every, study)  # every status: the unhealthy left out count
            among = set(mine.loc[mine[axis] == value, "run_id"])
            add_run_counts(table, subset, data, health, excluded, among=among)
            reading = f"{axis.removeprefix(AXIS_TAG_PREFIX)} = {value}"
            data_parts.append(table.data.assign(study=study, reading=reading))
            shown = table.display.copy()
            shown.insert(0, "Reading", reading)
            shown.insert(0, "Study", study)
            disp_parts.append(shown)
    if not data_parts:
        return None
    return Table(TABLE_NAME, "Headline claims under each reading: the runs of "
                 "each readings study, one value of its axis at a time (notes and gains as "
                 "in the claims table)",
                 pd.concat(data_parts, ignore_index=True),
                 pd.concat(disp_parts, ignore_index=True))
