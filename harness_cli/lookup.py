"""Look-ups in a local sqlite store before MLflow is imported, so that a refusal of an
unknown run or experiment takes well under a second (importing MLflow alone takes two or
more; ``benchmarks/refusal_speed.py``).

Each reads the store's own tables (``experiments``, ``runs``, ``tags``) read-only with
:mod:`sqlite3` and answers as MLflow would, or gives None where it cannot answer (another
kind of store, a table it does not know, a locked or damaged file): the caller then asks
MLflow, whose answer is the authority. :func:`resolve_run` follows the rules of
``harness.training.policy_replay.find_run`` (tests/test_id_forms.py checks they agree);
its refusals are find_run's, word for word.
"""

from __future__ import annotations

import re
import sqlite3
from collections.abc import Iterator
from contextlib import closing, contextmanager
from dataclasses import dataclass

from harness.contract import (
    GRID_KIND,
    TAG_CONFIG_HASH,
    TAG_RUN_KIND,
    TAG_RUN_NAME,
    short,
)
from harness_cli.common import Refused, sqlite_file

# find_run's forms of a reference (harness/training/policy_replay.py)
_REF = re.compile(r"[A-Za-z0-9_.,=+-]{1,250}")
_RUN_ID = re.compile(r"[0-9a-f]{32}")
_HASH_PREFIX = re.compile(r"[0-9a-f]{1,12}")
_RUN_ID_PREFIX = re.compile(r"[0-9a-f]{8,31}")
_ACTIVE = "active"


@dataclass(frozen=True)
class Candidate:
    """A training run a reference may name: its id, name and experiment's name."""

    run_id: str
    run_name: str
    experiment: str


@contextmanager
def _reading(uri: str) -> Iterator[sqlite3.Connection | None]:
    """A read-only connection to the store of ``uri``; None for a store not a local sqlite
    file, or one that does not open."""
    db = sqlite_file(uri)
    if db is None or not db.is_file():
        yield None
        return
    try:
        con = sqlite3.connect(f"{db.as_uri()}?mode=ro", uri=True, timeout=5.0)
    except sqlite3.Error:
        yield None
        return
    with closing(con):
        yield con


def experiment_exists(uri: str, name: str) -> bool | None:
    """Whether the store has an experiment ``name`` (of any lifecycle stage, as
    ``MlflowClient.get_experiment_by_name`` finds it); None: ask MLflow."""
    with _reading(uri) as con:
        if con is None:
            return None
        try:
            row = con.execute("SELECT 1 FROM experiments WHERE name = ?", (name,)).fetchone()
        except sqlite3.Error:
            return None
    return row is not None


def finished_runs(uri: str, experiment: str) -> int | None:
    """How many active FINISHED training runs (not a grid's parent run) ``experiment``
    holds: 0 when it does not exist; None: ask MLflow."""
    with _reading(uri) as con:
        if con is None:
            return None
        try:
            (count,) = con.execute(
                "SELECT COUNT(*) FROM runs r JOIN experiments e "
                "ON r.experiment_id = e.experiment_id WHERE e.name = ? "
                "AND r.status = 'FINISHED' AND r.lifecycle_stage = ? AND NOT EXISTS "
                "(SELECT 1 FROM tags t WHERE t.run_uuid = r.run_uuid AND t.key = ? "
                "AND t.value = ?)", (experiment, _ACTIVE, TAG_RUN_KIND, GRID_KIND)).fetchone()
        except sqlite3.Error:
            return None
    return int(count)


def resolve_run(uri: str, ref: str, experiment: str | None = None) -> str | None:
    """The full id of the one training run ``ref`` names (in ``experiment`` only, when
    given), by find_run's rules: its run id or a prefix of it of 8 characters or more,
    its name or a prefix of its config hash. :class:`Refused` with find_run's message for
    a reference of no run, of several, or a missing ``experiment``; None: ask MLflow."""
    if not _REF.fullmatch(ref):
        raise Refused(f"run {short(ref)}: not a run id, run name or config-hash prefix")
    with _reading(uri) as con:
        if con is None:
            return None
        try:
            found = _candidates(con, ref, experiment)
        except sqlite3.Error:
            return None
    if found is None:
        raise Refused(f"--experiment {short(experiment or '')}: no such experiment")
    if not found:
        raise Refused(f"run {short(ref)}: no training run has this id (or id prefix), "
                      "name or config-hash prefix")
    if len(found) > 1:
        raise Refused(ambiguous(ref, found))
    return found[0].run_id


def ambiguous(ref: str, found: list[Candidate]) -> str:
    """The refusal of a reference that names several runs, each named by its 8-character
    id, run name and experiment (sorted: the same words whoever found them)."""
    which = ", ".join(f"{c.run_id[:8]} ({c.run_name} in {c.experiment})"
                      for c in sorted(found, key=lambda c: (c.experiment, c.run_name,
                                                            c.run_id)))
    return (f"run {short(ref)}: ambiguous, {len(found)} runs match ({which}); give a run "
            "id, a longer prefix or --experiment")


def _candidates(con: sqlite3.Connection, ref: str, experiment: str | None
                ) -> list[Candidate] | None:
    """The training runs ``ref`` names (None: no experiment ``experiment``)."""
    if experiment is not None:
        rows = con.execute("SELECT experiment_id, name FROM experiments WHERE name = ?",
                           (experiment,)).fetchall()
        if not rows:
            return None
    else:
        rows = con.execute("SELECT experiment_id, name FROM experiments "
                           "WHERE lifecycle_stage = ?", (_ACTIVE,)).fetchall()
    names = {exp_id: name for exp_id, name in rows}
    ids = ",".join("?" * len(names)) or "NULL"
    select = ("SELECT r.run_uuid, r.name, r.experiment_id FROM runs r "
              f"WHERE r.experiment_id IN ({ids}) AND ")
    grid_run = ("EXISTS (SELECT 1 FROM tags g WHERE g.run_uuid = r.run_uuid AND g.key = ? "
                "AND g.value = ?)")
    if _RUN_ID.fullmatch(ref):  # the full id: that run whatever it is (MLflow's get_run)
        row = con.execute(select + "r.run_uuid = ?", (*names, ref)).fetchone()
        if row is not None:
            return [Candidate(row[0], row[1] or "", names[row[2]])]
    tagged = ("r.lifecycle_stage = ? AND NOT " + grid_run + " AND EXISTS (SELECT 1 FROM "
              "tags t WHERE t.run_uuid = r.run_uuid AND t.key = ? AND ")
    found: dict[str, tuple] = {}
    queries = [(tagged + "t.value = ?)", (TAG_RUN_NAME, ref))]
    if _HASH_PREFIX.fullmatch(ref):
        queries.append((tagged + "substr(t.value, 1, ?) = ?)",
                        (TAG_CONFIG_HASH, len(ref), ref)))
    if _RUN_ID_PREFIX.fullmatch(ref):  # the 8-character ids the report and summaries print
        queries.append(("r.lifecycle_stage = ? AND NOT " + grid_run
                        + " AND substr(r.run_uuid, 1, ?) = ?", (len(ref), ref)))
    for where, args in queries:
        for row in con.execute(select + where,
                               (*names, _ACTIVE, TAG_RUN_KIND, GRID_KIND, *args)):
            found[row[0]] = row
    return [Candidate(i, name or "", names[exp]) for i, name, exp in found.values()]
