"""The MLflow contract in one place: where runs are stored, the names of what a run
leaves there, and how runs are listed (``docs/mlflow_schema.md``).

``harness.store.tracking`` (the one writer) and ``reports.fetch`` (the one reader) both take
their names from here, so the two cannot drift apart: no tag, metric or artifact name is
spelled anywhere else (``tests/test_contract.py`` scans the code for one). The names
follow a convention that test reads: ``TAG_*`` a tag, ``*_PREFIX`` a family of metrics
or tags, ``*_FILE``/``*_TABLE``/``*_CSV``/``*_GIF``/``*_REPORT`` an artifact.
"""

from __future__ import annotations

import os
import re
import reprlib
import signal
import tempfile
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, TYPE_CHECKING

if TYPE_CHECKING:  # mlflow is not imported to validate input (harness run, grid files)
    from mlflow.entities import Run
    from mlflow.tracking import MlflowClient

# MLflow's per-download progress bars would flood the report's and the export's output
# (MLflow reads the variable at each download).
os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

# Artifacts of a run.
EPISODES_TABLE = "episodes.parquet"
EVAL_TABLE = "eval.parquet"
EPISODES_CSV, EVAL_CSV = "episodes.csv", "eval.csv"  # the same tables, for the UI's preview
FINAL_EVAL_TABLE, FINAL_EVAL_CSV = "final_eval.parquet", "final_eval.csv"  # see FINAL_EVAL_*
#: each table's CSV copy: derived, so an export leaves it out and an import rewrites it
CSV_COPIES = {EPISODES_TABLE: EPISODES_CSV, EVAL_TABLE: EVAL_CSV,
              FINAL_EVAL_TABLE: FINAL_EVAL_CSV}
CONFIG_FILE = "config.yaml"
COMMAND_FILE = "command.txt"
GREEDY_GIF = "greedy_episode.gif"
TRACEBACK_FILE = "traceback.txt"
HEALTH_REPORT = "health.md"
#: a member's trained actor (harness/training/policy_io.py): ``policy_<which>.pt`` (a
#: ``torch.save`` of plain tensors) and ``policy_<which>.json`` (what it is, where from),
#: ``final`` at its last episode and ``best`` at its best greedy evaluation
POLICY_FILES = {w: (f"policy_{w}.pt", f"policy_{w}.json") for w in ("final", "best")}
POLICY_FORMAT = 1  # the ``format`` of the JSON
#: the columns of EVAL_TABLE (and the ``eval/<column>`` metrics): the greedy policy's
#: reached/success rates and return on the fixed evaluation scenarios, and two baselines
#: on the same scenarios, computed once per run: an arm at rest (``rest_return``) and the
#: env's guide acting alone (``guide_*``; NaN where the env has no guide)
EVAL_COLUMNS = ("episode", "reached_rate", "success_rate", "return", "rest_return",
                "guide_return", "guide_reached_rate", "guide_success_rate")
#: the final evaluation (harness/training/final_eval.py): one row per policy and scenario
#: (``policy`` in FINAL_EVAL_POLICIES, ``scenario``, the episode's outcomes), and its
#: means as metrics ``final_eval/<policy>_<stat>`` (FINAL_EVAL_STATS) and
#: ``final_eval/episodes``, logged once at the run's last episode
FINAL_EVAL_PREFIX = "final_eval/"
FINAL_EVAL_POLICIES = ("final", "best", "guide", "rest")
FINAL_EVAL_STATS = ("reached_rate", "success_rate", "return", "closest_cm")
#: what ``harness evaluate`` records on a run: the same table and means, named by what was
#: played (``evaluate/<policy>-s<scenarios>-n<episodes>.parquet``, metrics
#: ``evaluate/<policy>-s<scenarios>-n<episodes>/<stat>``)
EVALUATE_PREFIX = "evaluate/"
#: metrics logged once when a run ends (``onset/<name>``; harness/training/onsets.py)
ONSET_PREFIX = "onset/"
# Artifacts of a grid run (the parent of a `harness grid` invocation): the grid file as
# given, the plan its driver followed, its command (COMMAND_FILE), the end-of-grid table,
# and the folder of the report `harness report` attaches (``report/report.pdf``).
GRID_FILE, PLAN_FILE, SUMMARY_FILE = "grid.yaml", "plan.txt", "summary.txt"
REPORT_DIR = "report"

# Tags: identity, provenance, liveness, outcome.
TAG_RUN_NAME = "mlflow.runName"
# The configuration's own fields, each as a tag of the same name (what the UI groups by).
TAG_ALGO, TAG_STRATEGY, TAG_REWARD = "algo", "strategy", "reward"
TAG_SEED, TAG_PROFILE = "seed", "profile"
CONFIG_TAGS = (TAG_ALGO, TAG_STRATEGY, TAG_REWARD, TAG_SEED, TAG_PROFILE)
TAG_CONFIG_HASH = "config_hash"
TAG_GIT_COMMIT = "git_commit"
TAG_CODE_HASH = "code_hash"  # the training code's syntax trees (harness/store/fingerprint.py)
TAG_RESUMED_CODE_HASH = "resumed_code_hash"  # the versions that trained its later legs
# The first recomputed episode whose return differs from the stored one, on a resume.
TAG_RESUME_MISMATCH = "resume_mismatch"
TAG_GRID = "grid"
TAG_STUDIES = "studies"
TAG_HOST, TAG_PID, TAG_HEARTBEAT = "host", "pid", "heartbeat"
TAG_PROGRESS = "progress"
TAG_RESUMED = "resumed"
TAG_KILLED_REASON = "killed_reason"
TAG_FAILURE_REASON = "failure_reason"
TAG_HEALTH, TAG_HEALTH_RULES = "health", "health_rules"
HEALTHY, UNHEALTHY = "healthy", "unhealthy"  # the values of TAG_HEALTH
TAG_POPULATION, TAG_POPULATION_SIZE = "population", "population_size"
AXIS_TAG_PREFIX = "axis."  # one tag per extra grid axis: axis.<name>
TAG_PARENT_RUN = "mlflow.parentRunId"  # a member run: the grid run that created it
TAG_ROOT_RUN = "mlflow.rootRunId"  # MLflow's: the top of a run's nesting
TAG_GRID_RUN = "grid_run"  # a member run: the grid run that last trained it
TAG_RUN_KIND = "harness.kind"  # GRID_KIND on the parent run of a `harness grid` invocation
GRID_KIND = "grid"
# A run created by `harness import` (harness/store/archive.py): the export's source line
# and when it was imported, and the run's id in the store it was exported from.
TAG_IMPORTED_FROM, TAG_IMPORTED_RUN_ID = "imported_from", "imported_run_id"
# On a run while an import writes it (its config hash); removed once the run is whole.
# A run that has it and no config_hash tag is what a killed import left.
TAG_IMPORTING = "harness.importing"

# Experiment tag: MLflow 3's UI opens a model-training experiment on its runs table.
TAG_EXPERIMENT_KIND, EXPERIMENT_KIND = "mlflow.experimentKind", "custom_model_development"
# Experiment tags ``<prefix><key>``: MLflow UI's shared views (harness/store/ui_summary.py).
SHARED_VIEW_PREFIX = "mlflow.sharedViewState."

# Metric keys: ``<prefix><name>``, step = episode (1-based); summaries at step 0.
EPISODE_PREFIX, LOSS_PREFIX, LEARNER_PREFIX = "episode/", "loss/", "learner/"
EVAL_PREFIX, SUMMARY_PREFIX = "eval/", "summary/"
#: the per-episode outcomes, each a column of EPISODES_TABLE and a metric ``episode/<name>``
EPISODE_OUTCOMES = ("return", "success", "reached", "collided", "d_target", "length", "rate",
                    "explore")
LOSS_GROUPS = ("actor", "critic")  # the optimisers whose mean losses are logged: loss/<group>
#: each remedy's engagement, a share in [0, 1] per episode (docs/remedies.md, *When a
#: remedy acted*; NaN where the remedy is off): critic targets clipped (``target_clip``),
#: bootstrap targets taken from the guide's action (``bootstrap_guide``), the BC term's
#: share of the actor loss (``bc_alpha``), steps the guide led (``handover``), uniform
#: warm-up steps (``warmup_steps``)
ENGAGE_CLIP, ENGAGE_BOOTSTRAP, ENGAGE_BC = "engage_clip", "engage_bootstrap", "engage_bc"
ENGAGE_GUIDE, ENGAGE_WARMUP = "engage_guide", "engage_warmup"
ENGAGEMENT = (ENGAGE_CLIP, ENGAGE_BOOTSTRAP, ENGAGE_BC, ENGAGE_GUIDE, ENGAGE_WARMUP)
#: the learner's diagnostics (means over its updates in the episode; the engagement of
#: handover and the warm-up: over its steps) and the replay buffer's fill: columns of
#: EPISODES_TABLE and metrics ``learner/<name>``
LEARNER_DIAGNOSTICS = ("q_batch", "q_policy", "td_error", "grad_actor", "grad_critic",
                       "saturation", "entropy", *ENGAGEMENT)
LEARNER_COLUMNS = (*LEARNER_DIAGNOSTICS, "buffer_fill")
#: column of EPISODES_TABLE → its per-episode metric (``loss_actor`` → ``loss/actor``)
EPISODE_METRIC_NAMES = {**{c: EPISODE_PREFIX + c for c in EPISODE_OUTCOMES},
                        **{f"loss_{g}": LOSS_PREFIX + g for g in LOSS_GROUPS},
                        **{c: LEARNER_PREFIX + c for c in LEARNER_COLUMNS}}
RETURN_KEY = EPISODE_METRIC_NAMES["return"]  # its steps are the episodes a run has logged
EVAL_RETURN_KEY = EVAL_PREFIX + "return"  # the greedy return (an EVAL_COLUMNS metric)
# Two of the summary metrics a member logs when it ends (``summary/<name>``, step 0;
# harness/training/runner.py): the ones the grid run's summary averages.
SUMMARY_SUCCESS, SUMMARY_RETURN = "success_rate", "mean_return"
#: a run's key numbers for the MLflow UI, named to sort first (harness/store/ui_summary.py)
KEY_PREFIX = "a_summary/"
TAG_NOTE = "mlflow.note.content"  # a run's description in the MLflow UI (Markdown)


def harness_home() -> Path:
    """Folder of the local state: ``$HARNESS_HOME``, else ``./runs``."""
    return Path(os.environ.get("HARNESS_HOME", "runs")).resolve()


EXPERIMENT_NAME_MAX = 64
"""Longest experiment name (it names folders and shows in the MLflow UI's headers)."""
_EXPERIMENT_NAME = re.compile(rf"[A-Za-z0-9_-]{{1,{EXPERIMENT_NAME_MAX}}}")
ECHO_MAX = 80
"""Longest repr of an input value that an error message quotes (docs/grids.md)."""


def short(value: object, limit: int = ECHO_MAX) -> str:
    """``repr(value)`` cut to ``limit`` characters (an ellipsis marks the cut).

    Error messages quote input through this, so a hostile input (a 50 MB string, an
    expanded alias bomb) never becomes a 50 MB message; :mod:`reprlib` bounds the work
    too (a huge list is never formatted in full).
    """
    try:
        text = _REPR.repr(value)
    except Exception:  # e.g. an int too long for repr (sys.get_int_max_str_digits)
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 1] + "…"


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict, _REPR.maxtuple = 3, 8, 6, 8
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = ECHO_MAX


def check_experiment_name(name: object, field: str = "experiment") -> str:
    """``name`` if MLflow and the file system take it as an experiment name, else ValueError.

    1 to :data:`EXPERIMENT_NAME_MAX` characters of ``A-Z a-z 0-9 _ -``, matched in full
    (no trailing newline), so it can never name a path outside ``HARNESS_HOME``.
    """
    if not isinstance(name, str) or not _EXPERIMENT_NAME.fullmatch(name):
        raise ValueError(f"{field}: {short(name)} must be 1 to {EXPERIMENT_NAME_MAX} "
                         "characters of A-Z a-z 0-9 _ -")
    return name


def experiment_dir(root: Path, name: str) -> Path:
    """``root/name`` for a checked experiment name; never a path outside ``root``."""
    base = root.resolve()
    path = (base / check_experiment_name(name)).resolve()
    if not path.is_relative_to(base):  # unreachable with a checked name; kept as a guard
        raise ValueError(f"experiment: {short(name)} leads outside {base}")
    return path


def resolve_tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI`` when set (MLflow's convention), else the local sqlite store."""
    uri = os.environ.get("MLFLOW_TRACKING_URI")
    return uri if uri else f"sqlite:///{harness_home() / 'mlflow.db'}"


def is_grid_run(tags: Mapping[str, str]) -> bool:
    """Whether a run's tags mark the parent run of a ``harness grid`` invocation."""
    return tags.get(TAG_RUN_KIND) == GRID_KIND


def iter_runs(client: MlflowClient, experiment_id: str, page: int = 1000,
              grid_runs: bool = False) -> Iterator[Run]:
    """Every training run of an experiment (any status), page by page; the parent runs
    of grid invocations (tag ``harness.kind=grid``) too when ``grid_runs``."""
    token = None
    while True:
        batch = client.search_runs([experiment_id], max_results=page, page_token=token)
        yield from (r for r in batch if grid_runs or not is_grid_run(r.data.tags))
        token = batch.token
        if not token:
            return


@contextmanager
def stop_signals(handler: Callable[[int, object], object]) -> Iterator[None]:
    """``handler`` for SIGTERM and SIGINT inside the block, the previous ones restored
    after; a no-op off the main thread (Python only installs handlers there)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)


def atomic_write(path: Path, write: Callable[[IO[bytes]], object]) -> None:
    """``write(fh)`` into a temporary file beside ``path``, synced, then renamed onto it:
    a reader (or a kill) sees the old file or the new one, never half of one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def recorded_episodes(tags: Mapping[str, str]) -> int:
    """The episodes a run has sent to the store (its ``progress`` tag, set at each
    flush); 0 without one, or with a hand-edited one (no progress to show, not a crash)."""
    try:
        return int(tags.get(TAG_PROGRESS, "0") or 0)
    except ValueError:
        return 0


def code_label(tags: dict[str, str]) -> str:
    """The training code a run ran: its ``code_hash`` (``""`` when it was created before
    the tag existed), and ``X, resumed by Y`` when a resume ran other code than it was
    started with, so a run trained by two versions is not taken for one of them."""
    first = tags.get(TAG_CODE_HASH, "")
    later = [v for v in tags.get(TAG_RESUMED_CODE_HASH, "").split(",") if v and v != first]
    if not later:
        return first
    return f"{first or 'unrecorded'}, resumed by {'+'.join(later)}"
