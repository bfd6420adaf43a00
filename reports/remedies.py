"""The remedies page: which remedy lets the greedy policy reach the target alone.

Shown when some run of the grid has a remedy on (``docs/remedies.md``): a field of
``harness.config.REMEDY_DEFAULTS`` off its default in the run's params, or strategy
``handover``; the grid's name plays no part. Each guided run (strategy other than
``random``) is labelled by its remedies (:func:`remedy_of`: ``none``, ``layernorm``,
``bc``, ``bc_fade``, ``target_clip``, ``bootstrap_guide``, ``warmup``,
``noise_after_blend``, ``handover``, several joined by ``+``; an algorithm that is a
remedy of another, :data:`ALGO_ARMS`, e.g. ``redq``, is that one's arm). Per remedy ×
algorithm:

- ``remedies``: at the last evaluation, the greedy policy's reached % and return against
  the IK guide alone and the arm at rest; training success (all, guide-led, policy-led:
  :func:`reports.metrics.success_split`); health; and the verdict;
- ``remedies_onsets``: the onsets of :mod:`reports.mechanism`;
- ``remedies_verdicts``: one line per remedy, *the policy learns to reach the target
  alone: yes / no* (:data:`RULE`), and whether it *succeeds alone*, the paper's success
  (:data:`SUCCESS_RULE`): a policy can reach the target and still end below rest.

An arm whose runs never acted (:mod:`reports.engagement`: its remedy never engaged, or
its returns equal the no-remedy run's) says *did not act* in place of a verdict: it is no
test of its remedy; one that acted in some seeds only says in how many.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pandas as pd

from reports import engagement
from reports.engagement import DID_NOT_ACT, ArmActed
from reports.fetch import GridData
from reports.health_page import UNHEALTHY, RunHealth
from reports.mechanism import groups, mean_cell, onset_stats, side_by_side_stats
from reports.remedy_labels import ALGO_ARMS, base_algos, has_remedies, remedy_labels, remedy_of
from reports.tables import ALGOS, LABELS, NA, Table, fmt_ci

__all__ = ["ALGO_ARMS", "base_algos", "has_guided_remedies", "has_remedies", "remedy_labels",
           "remedy_of", "remedies_table", "onsets_table", "report_tables", "verdict",
           "verdicts_table"]

#: the remedies in the order of the remedies grid's studies
ORDER = ("none", "layernorm", "bc", "bc_fade", "target_clip", "bootstrap_guide", "warmup",
         "noise_after_blend", "handover", "redq", "crossq")
#: the greedy policy's reached % (last evaluation, mean over seeds) at which it learns
REACH = 50.0
RULE = ("yes when the greedy policy reaches the target in at least half of the "
        "evaluation episodes at the last evaluation (mean over seeds >= 50 %)")
#: reaching is not succeeding: an arm can pass through the target and still end below the
#: arm at rest; the second verdict reads the paper's success (``envs.rewards.succeeded``)
SUCCESS_RULE = ("yes when the greedy policy succeeds (the paper's success: a positive "
                "return) in at least half of the evaluation episodes at the last evaluation "
                "(mean over seeds >= 50 %)")
YES, NO, NOT_MEASURED = "yes", "no", "n/a (no evaluation)"
#: the verdicts table's two verdict columns, by verb
VERDICT_COLUMNS = {"learns": "The policy learns to reach the target alone",
                   "succeeds": "The policy succeeds alone"}
OUTCOME = (("eval_reached_last_pct", "Greedy reached %", 1),
           ("eval_success_last_pct", "Greedy success %", 1),
           ("eval_return_last", "Greedy return", 1),
           ("guide_reached_pct", "Guide alone reached %", 1),
           ("guide_return", "Guide alone return", 1),
           ("rest_return", "Rest return", 1))
TRAINING = (("success_pct", "Training success %", 1),
            ("success_guide_pct", "Success % guide-led", 1),
            ("success_policy_pct", "Success % policy-led", 1))
#: an arm's runs (remedy, runs) → whether they acted (:func:`reports.engagement.arm_acted`)
Judge = Callable[[str, pd.DataFrame], ArmActed | None]


def verdict(mean_pct: float) -> str:
    """:data:`RULE` (or :data:`SUCCESS_RULE`) on the mean over seeds of the last
    evaluation's reached (succeeded) %."""
    if math.isnan(mean_pct):
        return NOT_MEASURED
    return YES if mean_pct >= REACH else NO


def _health_cell(grp: pd.DataFrame, health: dict[str, RunHealth]) -> tuple[int, int, str]:
    """``(unhealthy runs, those of them that end above rest, the cell)``: a run is tagged
    unhealthy once a rule fires, so a run that later recovers (its last greedy return
    above the arm at rest's) is named as such."""
    is_bad = grp["run_id"].map(lambda r: r in health and health[r].verdict == UNHEALTHY)
    bad = [health[r] for r in grp.loc[is_bad, "run_id"]]
    rules = sorted({rule for h in bad for rule in h.rules})
    mine = grp[is_bad]
    recovered = int((mine["eval_return_last"] > mine["rest_return"]).sum())
    cell = f"{len(bad)}/{len(grp)} unhealthy" + (f" ({', '.join(rules)})" if rules else "")
    if recovered:
        cell += f"; {recovered} of them end above rest"
    return len(bad), recovered, cell


def _remedy_rank(label: str) -> tuple[int, str]:
    return (ORDER.index(label), "") if label in ORDER else (len(ORDER), label)


def _guided(frame: pd.DataFrame, labels: pd.Series) -> pd.DataFrame:
    out = frame.assign(remedy=labels, algo=base_algos(frame["algo"]))
    return out[out["strategy"] != "random"]


def has_guided_remedies(frame: pd.DataFrame, labels: pd.Series) -> bool:
    """Whether a guided run of ``frame`` has a remedy on (``labels``: its
    :func:`remedy_labels`): the remedies page and figure are shown. Random-strategy runs
    are on neither: a validation grid's CrossQ is an arm of SAC on no guided run."""
    return has_remedies(_guided(frame, labels)["remedy"])


def _keys(frame: pd.DataFrame) -> list[str]:
    return ["algo", *(["reward"] if frame["reward"].nunique() > 1 else [])]


def _rows(frame: pd.DataFrame) -> list[tuple[str, tuple, pd.DataFrame]]:
    """(remedy, key values, runs) in remedy order, then the paper's order."""
    keys = _keys(frame)
    out = []
    for remedy in sorted(frame["remedy"].unique(), key=_remedy_rank):
        mine = frame[frame["remedy"] == remedy]
        out += [(remedy, values, grp) for values, grp in groups(mine, keys)]
    return out


def _key_cells(keys: list[str], remedy: str, values: tuple) -> tuple[dict, dict]:
    data = {"remedy": remedy, **dict(zip(keys, values, strict=True))}
    disp = {"Remedy": remedy, **{k.capitalize() if k != "algo" else "Algorithm":
                                 LABELS.get(v, v) for k, v in zip(keys, values, strict=True)}}
    return data, disp


def _acted_cells(acted: ArmActed | None, grp: pd.DataFrame) -> tuple[dict, dict]:
    """The data and display cells of an arm's *Acted* and *Engagement %* columns."""
    shares = 100 * grp.get("engagement", pd.Series(math.nan, index=grp.index)).to_numpy(float)
    (est, lo, hi), cell = mean_cell(shares, 1)  # NA where no run recorded it
    data = {"n_acted": acted.acted if acted else math.nan,
            "n_did_not_act": acted.did_not if acted else math.nan,
            "acted": acted.cell() if acted else NA,
            "engagement_pct": est, "engagement_pct_lo": lo, "engagement_pct_hi": hi}
    return data, {"Acted": data["acted"], "Engagement %": cell}


def remedies_table(frame: pd.DataFrame, health: dict[str, RunHealth],
                   acted: Judge | None = None) -> Table:
    """Per remedy × algorithm: the last evaluation's greedy policy vs guide alone vs
    rest, training success (all, by who acted), health, whether the remedy acted and
    its engagement, and the verdict (``frame``: :func:`reports.mechanism.run_frame` with
    a ``remedy`` column, guided runs only, and ``engagement``, each run's mean
    engagement, :func:`reports.engagement.mean_engagement`; ``acted``: None marks
    nothing)."""
    keys = _keys(frame)
    data_rows, disp_rows = [], []
    for remedy, values, grp in _rows(frame):
        data, disp = _key_cells(keys, remedy, values)
        out_d, out_s = side_by_side_stats(grp, OUTCOME)
        train_d, train_s = side_by_side_stats(grp, TRAINING)
        n_bad, n_recovered, hcell = _health_cell(grp, health)
        arm = acted(remedy, grp) if acted else None
        act_d, act_s = _acted_cells(arm, grp)
        idle = arm is not None and arm.none_acted
        says = DID_NOT_ACT if idle else verdict(out_d["eval_reached_last_pct"])
        succeeds = DID_NOT_ACT if idle else verdict(out_d["eval_success_last_pct"])
        data_rows.append({**data, "n_runs": len(grp), **out_d, **train_d,
                          "n_unhealthy": n_bad, "n_unhealthy_above_rest": n_recovered,
                          **act_d, "learns": says, "succeeds": succeeds})
        disp_rows.append({**disp, "Runs": str(len(grp)), **out_s, **train_s,
                          "Health": hcell, **act_s, "Learns to reach alone": says,
                          "Succeeds alone": succeeds})
    return Table("remedies", "Remedies: the greedy policy at the last evaluation against "
                 "the IK guide alone and the arm at rest, training success, health, "
                 "whether the remedy acted and its engagement (docs/remedies.md); mean "
                 f"[95 % CI] over seeds. Learns to reach alone: {RULE}. Succeeds alone: "
                 f"{SUCCESS_RULE}. Acted: {engagement.RULE}",
                 pd.DataFrame(data_rows), pd.DataFrame(disp_rows))


def onsets_table(frame: pd.DataFrame) -> Table:
    """Per remedy × algorithm: the onsets (:func:`reports.mechanism.onset_stats`)."""
    keys = _keys(frame)
    data_rows, disp_rows = [], []
    for remedy, values, grp in _rows(frame):
        data, disp = _key_cells(keys, remedy, values)
        on_d, on_s = onset_stats(grp)
        data_rows.append({**data, "n_runs": len(grp), **on_d})
        disp_rows.append({**disp, "Runs": str(len(grp)), **on_s})
    return Table("remedies_onsets", "Remedies: the onsets per remedy and algorithm, mean "
                 "[95 % CI] over the runs where each happened (k/n runs)",
                 pd.DataFrame(data_rows), pd.DataFrame(disp_rows))


def _algo_verdict(est: float, lo: float, n: int, arm: ArmActed | None) -> tuple[str, str]:
    """An algorithm's verdict in the verdicts table and its cell's tail: ``did not act``
    for an arm none of whose runs acted, else :func:`verdict` (and in how many seeds it
    acted, when not in all)."""
    if not n:
        return NA, ""
    if arm is not None and arm.none_acted:
        return DID_NOT_ACT, arm.cell().removeprefix(DID_NOT_ACT)
    says = verdict(est)
    tail = " (whole interval >= 50 %)" if says == YES and lo >= REACH else ""
    if arm is not None and arm.acted < arm.n:
        tail += f"; {arm.cell()}"
    return says, tail


def verdicts_table(frame: pd.DataFrame, acted: Judge | None = None) -> Table:
    """One row per remedy: *learns to reach the target alone* yes (for which
    algorithms) / no, with each algorithm's greedy reached % [95 % CI] and its verdict.
    A remedy is ``yes`` when it is for at least one algorithm; an algorithm whose arm did
    not act (``acted``) is no test of it and is named apart."""
    algos = [a for a in ALGOS if a in set(frame["algo"])]
    algos += sorted(set(frame["algo"]) - set(algos))
    data_rows, disp_rows = [], []
    for remedy in sorted(frame["remedy"].unique(), key=_remedy_rank):
        mine = frame[frame["remedy"] == remedy]
        data: dict = {"remedy": remedy}
        disp: dict = {"Remedy": remedy}
        arms = {a: acted(remedy, mine[mine["algo"] == a]) if acted else None for a in algos}
        for algo, arm in arms.items():
            data[f"{algo}_acted"] = arm.cell() if arm and arm.n else NA
        for column, name, verb in (("eval_reached_last_pct", "reached", "learns"),
                                   ("eval_success_last_pct", "success", "succeeds")):
            yes, idle = [], []
            for algo in algos:
                runs = mine[mine["algo"] == algo]
                (est, lo, hi), _ = mean_cell(runs[column].to_numpy(float), 1)
                says, tail = _algo_verdict(est, lo, len(runs), arms[algo])
                label = LABELS.get(algo, algo)
                yes += [label] if says == YES else []
                idle += [label] if says == DID_NOT_ACT else []
                data |= {f"{algo}_{name}_pct": est, f"{algo}_{name}_pct_lo": lo,
                         f"{algo}_{name}_pct_hi": hi, f"{algo}_{verb}": says}
                data[f"{algo}_{name}_interval_clears"] = "whole interval" in tail
                data[f"{algo}_n_runs"] = len(runs)
                disp[f"{label}: greedy {name} % (runs)"] = (
                    f"{fmt_ci(est, lo, hi)} ({len(runs)}): {says}{tail}" if len(runs) else NA)
            measured = [data[f"{a}_{verb}"] for a in algos if data[f"{a}_{verb}"] in (YES, NO)]
            data[verb] = (YES if yes else NO if measured else DID_NOT_ACT if idle
                          else NOT_MEASURED)
            shown = f"yes ({', '.join(yes)})" if yes else data[verb]
            if idle:
                shown += f" ({', '.join(idle)})" if data[verb] == DID_NOT_ACT else (
                    f"; {DID_NOT_ACT}: {', '.join(idle)}")
            disp[VERDICT_COLUMNS[verb]] = shown
        data_rows.append(data)
        disp_rows.append(disp)
    return Table("remedies_verdicts", f"Remedies: the verdicts (learns to reach: {RULE}; "
                 f"succeeds: {SUCCESS_RULE}; the interval is the 95 % bootstrap CI over "
                 f"seeds; did not act: {engagement.RULE})",
                 pd.DataFrame(data_rows), pd.DataFrame(disp_rows))


def report_tables(data: GridData, frame: pd.DataFrame, health: dict[str, RunHealth]
                  ) -> list[Table]:
    """The remedies page's tables (verdicts, outcomes, onsets), or none without
    :func:`has_guided_remedies`; each arm judged by whether it acted
    (:mod:`reports.engagement`). ``frame``: :func:`reports.mechanism.run_frame`."""
    labels = remedy_labels(data, frame)
    if not has_guided_remedies(frame, labels):
        return []
    guided = _guided(frame, labels)
    guided = guided.assign(engagement=[engagement.mean_engagement(data.episodes[r], m)
                                       for r, m in zip(guided["run_id"], guided["remedy"],
                                                       strict=True)])
    keys = _keys(guided)
    bases = engagement.baseline_ids(guided, keys)

    def acted(remedy: str, runs: pd.DataFrame) -> ArmActed | None:
        return engagement.arm_acted(data, runs, remedy, keys, bases)

    return [verdicts_table(guided, acted), remedies_table(guided, health, acted),
            onsets_table(guided)]
