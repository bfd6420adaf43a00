"""MLflow experiment → tables, figures, claims, ``report.md`` and ``report.pdf``: what
``harness report FILE`` (or ``--experiment NAME``) builds, the one entry point."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import matplotlib
import pandas as pd

from reports import (
    aggregates,
    arm_tables,
    completeness,
    mechanism,
    metrics,
    pdf_report,
    readings,
    remedies,
    report_figures,
    story,
    validation,
)
from reports.completeness import Completeness
from reports.exit_codes import EXIT_COMPLETE
from reports.expected import Expected
from reports.fetch import GridData, fetch_grid
from reports.figures import (
    PDF_METADATA,
    PNG_METADATA,
    RC,
)
from reports.health_page import (
    RunHealth,
    add_run_counts,
    grid_health,
    health_series,
    health_table,
    leave_out_unhealthy,
    unhealthy_ids,
)
from reports.horizon import Horizon, horizon
from reports.paper_claims import claims_table
from reports.tables import (
    Table,
    aggregate,
    eval_table,
    excluded_table,
    run_metrics,
    runs_table,
    table4,
    table5,
    to_markdown,
    write_table,
)


def _health_line(health: dict[str, RunHealth], excluded: int | None
                 ) -> list[tuple[str, str]]:
    """The title page's health lines; ``excluded``: runs left out, None: not excluding."""
    bad = len(unhealthy_ids(health))
    tagged = sum(h.source == "tag" for h in health.values())
    how = (f"{excluded} left out of tables and claims (--exclude-unhealthy)"
           if excluded is not None else "included in tables and claims")
    return [("health", f"{bad} of {len(health)} runs unhealthy, {how}"),
            ("", f"verdicts: {tagged} from run tags, {len(health) - tagged} recomputed "
             "(docs/health.md)")]


def _duration(ms: float) -> str:
    s = int(round(ms / 1000))
    if s >= 3600:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    return f"{s // 60} min {s % 60:02d} s" if s >= 60 else f"{s} s"


def _provenance(data: GridData, command: str | None) -> list[tuple[str, str]]:
    """What the runs say of where and how long they ran (tags and MLflow times)."""
    used = data.used
    hosts = sorted(set(used["host"]) - {""})
    machines = ", ".join(hosts[:3]) + (f" and {len(hosts) - 3} more" if len(hosts) > 3
                                       else "") if hosts else "unknown (no host tags)"
    span = float(used["end_time"].max() - used["start_time"].min())
    total = float((used["end_time"] - used["start_time"]).clip(lower=0).sum())
    return [("report command", command or "not given"),
            ("wall time", f"{_duration(span)}: the first run's start to the last run's "
             "end (across sessions where the runs were trained in several)"),
            ("run time, summed", f"{_duration(total)}: each of the {len(used)} runs' own "
             "start-to-end time, added up; runs train side by side (workers, "
             "populations), so it exceeds the wall time: not how long the grid took"),
            ("runs' machines", machines)]


def code_versions(used: pd.DataFrame) -> str:
    """The ``code_hash`` values of the aggregated runs with their counts, and a warning
    when they are several: their curves come from different code. Runs trained before
    the tag existed are counted as unrecorded (their ``git_commit`` says more)."""
    counts = used["code_hash"].replace("", "unrecorded").value_counts()
    text = ", ".join(f"{h} ({n} run{'s' * (n != 1)})" for h, n in sorted(counts.items()))
    # "X, resumed by Y" is a run of two versions; "unrecorded, resumed by Y" may be one
    known = {h for h in counts.index if not h.startswith("unrecorded")}
    if len(known) > 1 or any(", resumed by " in h for h in known):
        text += ": SEVERAL VERSIONS POOLED (harness/store/fingerprint.py)"
    return text or "none"


def resumes(used: pd.DataFrame) -> str:
    """How many aggregated runs were resumed from a checkpoint, and which of them
    recomputed an episode whose return differs from the stored one (``resume_mismatch``:
    their curves join two computations that disagree)."""
    bad = used[used["resume_mismatch"] != ""]
    text = f"{int(used['resumed'].sum())} of {len(used)} runs resumed from a checkpoint"
    if len(bad):
        text += (f"; {len(bad)} RESUMED INEXACTLY (tag resume_mismatch): "
                 + ", ".join(sorted(bad["run_name"])))
    return text


def _summary(data: GridData, grid_name: str, commit: str | None, profile: str | None,
             window: int | None, health: list[tuple[str, str]],
             extra: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """The title page: (key, value) lines; an empty key continues the line above."""
    runs = data.runs
    status = runs["status"].value_counts()
    profiles = profile or ", ".join(sorted(set(runs["profile"]) - {""})) or "unknown"
    commits = ", ".join(sorted(set(data.used["git_commit"]) - {""})) or "unknown"
    versions = code_versions(data.used)
    last = int(data.used["end_time"].max())
    date = datetime.fromtimestamp(last / 1000, tz=UTC).strftime("%Y-%m-%d %H:%M UTC")
    n = lambda s: int(status.get(s, 0))  # noqa: E731
    return [
        ("grid (experiment)", grid_name), ("profile", profiles),
        ("report commit", commit or "not given"), ("runs' code commit", commits),
        ("training code", versions),
        ("resumes", resumes(data.used)),
        ("data as of", f"{date} (latest run end)"),
        ("runs", f"{len(runs)} in MLflow, {len(data.used)} aggregated"),
        ("", f"{n('FINISHED')} finished, {n('FAILED')} failed, "
         f"{n('RUNNING') + n('SCHEDULED')} unfinished, {n('KILLED')} killed"),
        ("left out", f"{len(data.excluded)} (listed at the end)"), *health, *extra,
        ("success", "share of training episodes with return > 0 (paper); split by "
         "who acted: guide-led (guide weight 1 - rate >= 0.5) / policy-led"),
        ("convergence", "a rising curve that settles; one that settles below its start "
         "has collapsed (no speed-up or std is taken from it; docs/report.md)"),
        ("reached", "share of training episodes in which the end-effector came "
         "within the target radius (4 cm) at some step"),
        ("smoothing window", f"{window or 'max(5, episodes // 50)'} episodes "
         "(moving average)"),
        ("intervals", f"95 % percentile bootstrap over seeds, {metrics.N_RESAMPLES} "
         f"resamples, seed {metrics.BOOTSTRAP_SEED}"),
    ]


def _with_horizon(tables: list[Table], h: Horizon, greedy: bool = False) -> None:
    """Each table's caption gains what it rests on (:meth:`reports.horizon.Horizon.caption`)."""
    for t in tables:
        t.caption = f"{t.caption}; {h.caption(greedy)}"


def _health_counts(data: GridData, health: dict[str, RunHealth]) -> tuple[int, ...]:
    """(unhealthy, judged, unhealthy dynamic-strategy, unhealthy random-strategy)."""
    bad = unhealthy_ids(health)
    strategy = dict(zip(data.runs["run_id"], data.runs["strategy"], strict=True))
    return (len(bad), len(health), sum(strategy.get(r) == "dynamic" for r in bad),
            sum(strategy.get(r) == "random" for r in bad))


def _block(pairs: list[tuple[str, str]]) -> list[str]:
    """The (key, value) lines as the fixed-width block of ``report.md``."""
    return [f"{k + ':' if k else '':<19}{v}".rstrip() for k, v in pairs]


def _markdown(grid_name: str, summary: list[tuple[str, str]], tables: list[Table],
              complete: Table, figures: list[str],
              told: list[tuple[str, str]] | None = None) -> str:
    parts = [f"# Report: {grid_name}", ""]
    if told:  # a keyed paragraph a bullet, its continuation lines under it
        parts += ["## What the runs say", "", *(f"- **{k}.** {v}" if k else f"  - {v}"
                                               for k, v in told), ""]
    parts += ["```", *_block(summary), "```", "", to_markdown(complete)]
    for t in tables[:2]:
        parts += [to_markdown(t)]
    parts += figures  # the figures drawn, a line for each not (report_figures)
    parts += [to_markdown(t) for t in tables[2:]]
    parts += ["![Learner health](health.png)", ""]
    return "\n".join(parts)


@dataclass
class Report:
    """What :func:`make_report` wrote: the PDF's path, and the grid's completeness
    (None when no expected configurations were given)."""

    pdf: Path
    completeness: Completeness | None

    @property
    def exit_code(self) -> int:
        """:data:`~reports.exit_codes.EXIT_COMPLETE`, or
        :data:`~reports.exit_codes.EXIT_INCOMPLETE` when something is missing."""
        return self.completeness.exit_code if self.completeness else EXIT_COMPLETE


def build_report(grid_name: str, tracking_uri: str, out_dir: Path, **kw) -> Path:
    """:func:`make_report`, returning the path of ``report.pdf`` only."""
    return make_report(grid_name, tracking_uri, out_dir, **kw).pdf


def make_report(grid_name: str, tracking_uri: str, out_dir: Path, *,
                cache_dir: Path | None = None, commit: str | None = None,
                profile: str | None = None, window: int | None = None,
                exclude_unhealthy: bool = False,
                expected: Sequence[Expected] | None = None,
                command: str | None = None) -> Report:
    """Build the report of experiment ``grid_name`` into ``out_dir``.

    Writes Table 4, Table 5, the claims, the greedy evaluation, the run lists and the
    completeness table as ``.md``/``.tex``/``.csv``; Figures 9 and 10 as PNG and PDF;
    ``report.md`` and ``report.pdf`` (:func:`reports.pdf_report.write`).
    ``cache_dir`` (default ``out_dir/.cache``) caches the curves of FINISHED runs;
    ``window`` overrides the smoothing window. The health page (table and
    ``health.{png,pdf}``) judges every FINISHED run; ``exclude_unhealthy`` leaves
    the unhealthy ones out of the tables, claims and Figures 9-10. ``expected`` (the
    grid's configurations, :func:`reports.expected.expected_runs`) is checked
    against the store: the report then names what is missing. ``command`` is shown on
    the title page. Raises ``ValueError`` when the experiment is missing or has no
    FINISHED run with episodes (with ``exclude_unhealthy``: no healthy one)."""
    out_dir = Path(out_dir)
    data = fetch_grid(grid_name, tracking_uri, Path(cache_dir or out_dir / ".cache"),
                      expected=expected)
    if data.used.empty:
        listed = ", ".join(f"{r.run_name} ({r.status})" for r in data.runs.itertuples())
        raise ValueError(f"experiment {grid_name!r} has no FINISHED run to report"
                         + (f"; runs: {listed}" if listed else ""))
    health = grid_health(data)
    htable = health_table(data, health)
    done = completeness.check(expected, data.runs, unhealthy_ids(health)) \
        if expected is not None else None
    excluded = leave_out_unhealthy(data, health) if exclude_unhealthy else None
    if data.used.empty:
        raise ValueError(f"every FINISHED run of {grid_name!r} is unhealthy: nothing to "
                         "aggregate with --exclude-unhealthy")
    out_dir.mkdir(parents=True, exist_ok=True)
    per_run = run_metrics(data, window)
    among = arm_tables.paper_ids(data)
    paper = per_run if among is None else per_run[per_run["run_id"].isin(among)]
    agg = aggregate(paper)
    claims = claims_table(paper)
    add_run_counts(claims, paper, data, health, exclude_unhealthy, among=among)
    tables = [table4(agg), table5(agg), claims, eval_table(agg),
              runs_table(data, per_run), excluded_table(data), htable]
    complete = completeness.table(done)
    # few-seeds aggregates (of the paper's runs), axis tables, claims under each reading
    few = aggregates.report_tables(data, paper, per_run)
    arms = arm_tables.other_arms(data, per_run, health, exclude_unhealthy)
    by_reading = readings.claims_by_reading(data, per_run, health, exclude_unhealthy)
    extra = [*few, *arms, *([by_reading] if by_reading is not None else [])]
    # onsets and greedy vs guide vs rest of every run; the remedies page where they exist
    frame = mechanism.run_frame(data, per_run)
    mech, cures = mechanism.report_tables(frame), remedies.report_tables(data, frame, health)
    # what each table rests on: the paper's runs (Tables 4-5, claims, few seeds), or all
    h_paper = horizon(paper, data.params)
    h_all = horizon(frame, data.params, mechanism.config_keys(frame))
    _with_horizon([*tables[:3], *few[:2]], h_paper)
    _with_horizon([*few[2:], *arms, *([by_reading] if by_reading is not None else [])],
                  h_all)
    _with_horizon([tables[3], *mech, *cures], h_all, greedy=True)
    for t in [*tables, complete, *extra, *mech, *cures]:
        write_table(t, out_dir)
    told = story.story(claims, agg, frame[frame["run_id"].isin(paper["run_id"])],
                       h_paper, len(per_run), _health_counts(data, health),
                       exclude_unhealthy, done)
    horizons = [("horizon", h_all.caption()),
                ("greedy evaluation", "the policy alone, no guide, no noise: "
                 + "; ".join(x for x in (h_all.greedy(), h_all.final()) if x))]
    summary = _summary(data, grid_name, commit, profile, window,
                       _health_line(health, excluded),
                       [*completeness.summary(done), *_provenance(data, command),
                        *horizons])
    with matplotlib.rc_context(RC):  # ours vs SB3, only where the grid has sb3-* runs
        val_md, val_section = validation.page(data, out_dir, window)
    figures = report_figures.plan(data, per_run, paper, agg, health_series(data, health),
                                  h_paper.caption(), h_all.caption())
    (out_dir / "report.md").write_text(_markdown(grid_name, summary, tables, complete,
                                                 figures.markdown(), told)
                                       + "".join("\n" + to_markdown(t)
                                                 for t in [*extra, *mech, *cures])
                                       + val_md)
    pdf_path = out_dir / "report.pdf"
    with matplotlib.rc_context(RC):
        for name, fig in figures.render(window).items():
            fig.savefig(out_dir / f"{name}.png", dpi=110, metadata=PNG_METADATA)
            fig.savefig(out_dir / f"{name}.pdf", metadata=PDF_METADATA)
        for stem in figures.absent:  # not drawn: no file left from an earlier build
            for ext in ("png", "pdf"):
                (out_dir / f"{stem}.{ext}").unlink(missing_ok=True)
        pdf_report.write(pdf_path, pdf_report.Contents(
            grid_name, summary, tables, complete, extra,
            {title: p for title, p in figures.curves.values()}, figures.health,
            report_figures.HEALTH_TITLE, window, val_section, mech, cures,
            figures.notes, (figures.arms_title, figures.arms) if figures.arms else None,
            told, h_paper.caption(), h_all.caption()))
    return Report(pdf_path, done)
