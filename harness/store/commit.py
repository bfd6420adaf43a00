"""The commit of the running code, read from the checkout's git files (a linked worktree
included) when this module is imported, and the source tags MLflow's UI shows."""

from __future__ import annotations

from pathlib import Path

from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT, MLFLOW_SOURCE_NAME, MLFLOW_SOURCE_TYPE


def git_commit() -> str:
    """Commit of the running code (read when this module was imported: a long-lived worker
    keeps the code it imported even if the checkout moves on), or ``unknown``."""
    return _IMPORTED_COMMIT


def read_commit(root: Path | None = None) -> str:
    """HEAD's commit of the checkout at ``root`` (default: this code's), read from the
    files; a linked worktree (its ``.git`` a file naming its git dir) included."""
    head = (root or Path(__file__).resolve().parents[2]) / ".git"
    try:
        if head.is_file():  # a worktree: "gitdir: <dir>", refs live in its common dir
            head = (head.parent / head.read_text().strip().removeprefix("gitdir: ")).resolve()
        common = head
        if (head / "commondir").is_file():
            common = (head / (head / "commondir").read_text().strip()).resolve()
        ref = (head / "HEAD").read_text().strip()
        if ref.startswith("ref: "):
            ref_path = common / ref[5:]
            if ref_path.exists():
                return ref_path.read_text().strip()
            packed = (common / "packed-refs").read_text().splitlines()
            return next(line.split()[0] for line in packed if line.endswith(ref[5:]))
        return ref
    except (OSError, StopIteration):
        return "unknown"


_IMPORTED_COMMIT = read_commit()


def source_tags(command: str | None) -> dict[str, str]:
    """The tags MLflow's UI shows as a run's Source and its Git commit."""
    return {MLFLOW_SOURCE_TYPE: "LOCAL",
            MLFLOW_SOURCE_NAME: (command or "harness")[:500],
            MLFLOW_GIT_COMMIT: git_commit()}

