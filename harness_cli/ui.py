"""``harness ui``: the MLflow UI on the project's store, on 127.0.0.1."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from harness.contract import (
    AXIS_TAG_PREFIX,
    FINAL_EVAL_PREFIX,
    SHARED_VIEW_PREFIX,
    SUMMARY_PREFIX,
    SUMMARY_SUCCESS,
    TAG_ALGO,
    TAG_HEALTH,
    TAG_NOTE,
    TAG_REWARD,
    TAG_SEED,
    TAG_STRATEGY,
)
from harness_cli.common import ENVIRONMENT, add_command

if TYPE_CHECKING:
    from mlflow.entities import Experiment
    from mlflow.tracking import MlflowClient

    from harness.grids.grid import Grid

# -- the study view: the link `harness ui` and `harness grid` print ------------------------
#: MLflow 3's UI opens on its GenAI pages unless the URL names the model-training workflow
#: (the experiment's ``mlflow.experimentKind`` tag only steers a click from the list).
WORKFLOW_QUERY = "workflowType=machine_learning"
#: the shared view the link opens (experiment tag ``mlflow.sharedViewState.study``)
STUDY_VIEW_KEY = "study"
#: a configuration: the tags a group of seeds shares (with the grid's extra axes)
CONFIG_TAGS = (TAG_ALGO, TAG_STRATEGY, TAG_REWARD)
#: after the configuration: the final greedy evaluation (the actor alone, at the last
#: episode: reach, success, return) and the training success rate
KEY_METRICS = (f"{FINAL_EVAL_PREFIX}final_reached_rate", f"{FINAL_EVAL_PREFIX}final_success_rate",
               f"{FINAL_EVAL_PREFIX}final_return", SUMMARY_PREFIX + SUMMARY_SUCCESS)


RUN_NAME_COLUMN = "attributes.`Run Name`"


def _tag_col(name: str) -> str:
    return f"tags.`{name}`"


def study_columns(extra_axes: Iterable[str] = ()) -> list[str]:
    """The runs table's columns, in order: algo, strategy, reward, seed, the grid's extra
    axes (the remedy fields that vary: tags ``axis.<name>``), health, the final greedy
    reach / success / return and the training success."""
    return [*(_tag_col(t) for t in (*CONFIG_TAGS, TAG_SEED)),
            *(_tag_col(AXIS_TAG_PREFIX + a) for a in extra_axes),
            _tag_col(TAG_HEALTH),
            *(f"metrics.`{m}`" for m in KEY_METRICS)]


def _width(column: str) -> int:
    """A column's width in pixels: its header readable, the key columns on one screen."""
    if column.startswith("metrics."):
        return 130
    return {_tag_col(TAG_SEED): 50, _tag_col(TAG_ALGO): 65, _tag_col(TAG_STRATEGY): 80,
            _tag_col(TAG_REWARD): 105, _tag_col(TAG_HEALTH): 75}.get(column, 110)


def study_view(extra_axes: Iterable[str] = ()) -> dict[str, Any]:
    """MLflow's shared view state of the study: the key columns, the runs grouped by
    configuration (the seeds of one configuration in one group, their mean shown), every
    run in the charts, empty charts hidden."""
    extra = list(extra_axes)
    columns = study_columns(extra)
    return {"selectedColumns": columns, "columnOrder": columns,
            "columnWidths": {c: _width(c) for c in columns} | {RUN_NAME_COLUMN: 280},
            "groupBy": {"aggregateFunction": "average",
                        "groupByKeys": [{"mode": "tag", "groupByData": t} for t in
                                        (*CONFIG_TAGS, *(AXIS_TAG_PREFIX + a for a in extra))]},
            "runsHiddenMode": "SHOW_ALL", "hideEmptyCharts": True,
            "orderByKey": "attributes.start_time", "orderByAsc": False}


def varying_axes(mlflow_client: MlflowClient, experiment_id: str) -> list[str]:
    """The extra axes (``axis.<name>`` tags) that take more than one value among the
    experiment's runs, sorted."""
    values: dict[str, set[str]] = {}
    for run in mlflow_client.search_runs([experiment_id], max_results=5000):
        for key, value in run.data.tags.items():
            if key.startswith(AXIS_TAG_PREFIX):
                values.setdefault(key[len(AXIS_TAG_PREFIX):], set()).add(value)
    return sorted(k for k, v in values.items() if len(v) > 1)


def study_link(base: str, mlflow_client: MlflowClient, experiment: Experiment,
               extra_axes: Iterable[str] | None = None) -> str:
    """The URL of ``experiment``'s runs in the model-training view, on the study view
    (its shared-view tag written first when missing or stale); ``extra_axes`` default:
    those that vary among its runs."""
    if extra_axes is None:
        extra_axes = varying_axes(mlflow_client, experiment.experiment_id)
    state = json.dumps(study_view(extra_axes), separators=(",", ":"))
    tag = SHARED_VIEW_PREFIX + STUDY_VIEW_KEY
    if experiment.tags.get(tag) != state:
        mlflow_client.set_experiment_tag(experiment.experiment_id, tag, state)
    return (f"{base}/#/experiments/{experiment.experiment_id}/runs?{WORKFLOW_QUERY}"
            f"&viewStateShareKey={STUDY_VIEW_KEY}")


def study_links(base: str, tracking_uri: str) -> list[tuple[str, str]]:
    """(experiment name, :func:`study_link`) for every experiment of the store with a run,
    the most recently active first."""
    from harness.store.client import client

    mlflow_client = client(tracking_uri)
    out = []
    for exp in mlflow_client.search_experiments(order_by=["last_update_time DESC"]):
        if mlflow_client.search_runs([exp.experiment_id], max_results=1):
            out.append((exp.name, study_link(base, mlflow_client, exp)))
    return out


def ui_base(tracking_uri: str, port: int = 5000) -> str:
    """The UI's address: a tracking server's own, else ``harness ui``'s on 127.0.0.1."""
    if tracking_uri.startswith(("http://", "https://")):
        return tracking_uri.rstrip("/")
    return f"http://127.0.0.1:{port}"


def _grid_description(grid: Any, grid_file: str) -> str:
    """The experiment's description written by ``harness grid``: the grid, its axes and
    studies, and what the study view shows."""
    axes = grid.axes.model_dump()
    shown = " × ".join(f"{k} {{{', '.join(map(str, v))}}}" for k, v in axes.items())
    studies = "; ".join(f"`{n}`" + (" (" + ", ".join(
        f"{k} {{{', '.join(map(str, v))}}}" for k, v in st.model_dump(exclude_none=True).items()
        if isinstance(v, list)) + ")") for n, st in grid.studies.items())
    return (f"**{grid.name}**: `harness grid {grid_file}`, profile `{grid.profile}`, axes "
            f"{shown}; studies {studies}. Each invocation is a parent run "
            f"`grid-{grid.name}-<time>` with its member runs (one per configuration and "
            "seed). The study view (`harness ui` prints its link): the runs grouped by "
            "configuration (the mean over seeds), columns algo, strategy, reward, seed, "
            "the axes that vary, health, the final greedy reach / success / return "
            "(`final_eval/final_*`, the actor alone at the last episode) and the training "
            "success (`summary/success_rate`). `harness report` builds the PDF report.\n")


def grid_link(grid: Grid, grid_file: str, create: bool = True) -> str | None:
    """The study link of ``grid`` (read from ``grid_file``; its experiment created,
    described and given the study view first when ``create``); None where it cannot be
    had (no store yet and not ``create``, a store that refuses): the grid's own errors
    say why."""
    try:
        from harness.contract import resolve_tracking_uri
        from harness.grids.checks import extras
        from harness.store.client import (
            client,
            ensure_experiment,
            experiment_description,
            store_exists,
        )

        uri = resolve_tracking_uri()
        if not create and not store_exists(uri):
            return None
        mlflow_client = client(uri)
        if create:
            exp_id = ensure_experiment(grid.name, uri)
        else:
            found = mlflow_client.get_experiment_by_name(grid.name)
            if found is None:
                return None
            exp_id = found.experiment_id
        exp = mlflow_client.get_experiment(exp_id)
        note = exp.tags.get(TAG_NOTE, "")
        ours = (experiment_description(grid.name), _grid_description(grid, grid_file))
        if note != ours[1] and (not note or note in ours[:1] or note.startswith(
                f"**{grid.name}**: `harness grid ")):  # not a description of the user's
            mlflow_client.set_experiment_tag(exp_id, TAG_NOTE, ours[1])
        varying = [k for k, v in extras(grid.axes).items() if len(v) > 1]
        return study_link(ui_base(uri), mlflow_client, exp, varying)
    except Exception:  # noqa: BLE001 - the link is a courtesy; the launcher reports errors
        return None


def print_grid_link(grid: Grid, grid_file: str, create: bool) -> None:
    """Print ``grid``'s study link in the MLflow UI (``harness grid`` does once its
    refusals are past, and at its end); nothing where there is none (:func:`grid_link`)."""
    link = grid_link(grid, grid_file, create)
    if link is not None:
        where = "" if "//127.0.0.1:" not in link else " (start it with `harness ui`)"
        print(f"the study in the MLflow UI{where}: {link}", flush=True)


def cmd_ui(args: argparse.Namespace) -> int:
    """Serve the MLflow UI until Ctrl-C or SIGTERM; the server's exit status."""
    from harness.contract import resolve_tracking_uri
    from harness.store.client import client, sqlite_path, store_exists

    uri = resolve_tracking_uri()
    db = sqlite_path(uri)
    if db is not None and not db.exists():  # created by the harness, not by MLflow's
        client(uri)  # server, so its Default experiment keeps its artifacts inside it
    cmd = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri,
           "--host", "127.0.0.1", "--port", str(args.port), "--workers", "1"]
    if db is not None:  # the artifacts of experiments the UI creates: inside the store
        cmd += ["--default-artifact-root", (db.parent / "artifacts").as_uri()]
    base = f"http://127.0.0.1:{args.port}"
    print(f"MLflow UI on {base} for {uri}", file=sys.stderr)
    if store_exists(uri):  # each experiment's runs (not MLflow 3's GenAI overview)
        for name, url in study_links(base, uri):
            print(f"  {name}: {url}", file=sys.stderr)
    # The server (and its workers) in a process group of their own, stopped as a group on
    # SIGTERM/SIGINT: nothing is left listening when `harness ui` ends.
    # One request worker (--workers 1) and no job runner: MLflow 3's runs GenAI jobs
    # (scorers, trace roll-ups) in a pool of processes of ~280 MB each, which the
    # harness's training runs never use.
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    server = subprocess.Popen(cmd, start_new_session=True, env=env)

    def stop(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt(signum)

    signal.signal(signal.SIGTERM, stop)
    try:
        return server.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        _stop_group(server)


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGTERM the process group of ``proc``, then SIGKILL whatever is left of it."""
    for sig, grace in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:  # the group is empty: done
            break
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            pass
        time.sleep(0.2)  # the server's workers leave after their master


def register(sub: Any) -> None:
    """Add ``ui`` to the ``harness`` parser's subcommands."""
    ui = add_command(sub, "ui", "open the MLflow UI on the project's store (127.0.0.1)",
                     "Serve the MLflow UI on 127.0.0.1 for the store and print each "
                     "experiment's runs table; Ctrl-C (or SIGTERM) stops the server and its "
                     "workers.",
                     "exit statuses:\n  0  stopped by Ctrl-C or SIGTERM\n  N  the MLflow "
                     "server's own exit status\n\n" + ENVIRONMENT)
    ui.add_argument("--port", type=int, default=5000, help="port on 127.0.0.1")
    ui.set_defaults(func=cmd_ui)
