"""`code_hash`: the training code's fingerprint keeps wording edits, not code edits."""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd

from harness.store.fingerprint import ROOT, TRAINING_CODE, training_code_hash
from reports.build import code_versions


def _copy(tmp_path: Path) -> Path:
    root = tmp_path / "code"
    for part in TRAINING_CODE:
        src = ROOT / part
        if src.is_dir():
            shutil.copytree(src, root / part, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            (root / part).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, root / part)
    return root


def test_wording_keeps_the_hash_and_code_changes_it(tmp_path: Path) -> None:
    root = _copy(tmp_path)
    base = training_code_hash(root)
    assert base == training_code_hash(ROOT)  # the copy is the code
    rewards = root / "envs" / "rewards.py"
    text = rewards.read_text()
    rewards.write_text('"""Reworded."""\n# a new comment\n' + text.split('"""', 2)[2])
    assert training_code_hash(root) == base
    algo = root / "harness" / "training" / "algos" / "td3.py"
    algo.write_text(algo.read_text() + "\n_EXTRA = 1\n")
    assert training_code_hash(root) != base


def test_every_module_a_run_imports_is_fingerprinted() -> None:
    """A module the training path imports, at any depth, decides numbers unless it only
    records them: each one is in TRAINING_CODE (a module split out of the loop and left
    out would let its changes keep the code hash)."""
    from tests.test_layout import _modules, import_graph

    modules = _modules()
    graph = import_graph(modules)
    seen, todo = set(), ["harness.training.runner", "harness.training.trainer"]
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo += graph.get(name, ())
    covered = {p.resolve() for part in TRAINING_CODE for p in
               ((ROOT / part).rglob("*.py") if (ROOT / part).is_dir() else [ROOT / part])}
    records = ("harness.store.", "harness.contract", "harness.strict_yaml", "harness.interrupts",
               "harness.ownership")
    missing = sorted(n for n in seen if modules[n].resolve() not in covered
                     and not n.startswith(records) and modules[n].name != "__init__.py")
    assert missing == []
    assert (ROOT / "harness/training/rollout.py").resolve() in covered


def test_the_title_page_warns_when_runs_of_several_code_versions_are_pooled() -> None:
    one = pd.DataFrame({"code_hash": ["aaa", "aaa"]})
    assert code_versions(one) == "aaa (2 runs)"
    assert code_versions(pd.DataFrame({"code_hash": ["aaa", ""]})) == (
        "aaa (1 run), unrecorded (1 run)")  # one known version: nothing to warn of
    mixed = pd.DataFrame({"code_hash": ["aaa", "bbb", "", "aaa"]})
    assert code_versions(mixed) == ("aaa (2 runs), bbb (1 run), unrecorded (1 run): "
                                    "SEVERAL VERSIONS POOLED (harness/store/fingerprint.py)")


def test_the_commit_is_read_in_a_linked_worktree_too(tmp_path: Path) -> None:
    from harness.store.tracking import _read_commit

    common = tmp_path / "main.git"
    (common / "refs" / "heads").mkdir(parents=True)
    (common / "refs" / "heads" / "study").write_text("a" * 40 + "\n")
    gitdir = common / "worktrees" / "run"
    gitdir.mkdir(parents=True)
    (gitdir / "commondir").write_text("../..\n")
    (gitdir / "HEAD").write_text("ref: refs/heads/study\n")
    tree = tmp_path / "run"
    tree.mkdir()
    (tree / ".git").write_text(f"gitdir: {gitdir}\n")
    assert _read_commit(tree) == "a" * 40  # a frozen worktree's runs were "unknown"
    (gitdir / "HEAD").write_text("b" * 40 + "\n")  # detached, as `git worktree --detach`
    assert _read_commit(tree) == "b" * 40


def test_a_run_resumed_by_other_code_is_shown_as_two_versions(store: str) -> None:
    from mlflow.tracking import MlflowClient

    from harness.config import RunConfig
    from harness.contract import code_label
    from harness.store.fingerprint import code_hash
    from harness.store.tracking import RunTracker

    config = RunConfig(profile="smoke", algo="td3")
    first = RunTracker.start(config, "legs", tracking_uri=store)
    first.finish("KILLED", reason="stopped")
    client = MlflowClient(store)
    client.set_tag(first.run_id, "code_hash", "aaaaaaaaaaaa")  # started by older code
    again = RunTracker.start(config, "legs", tracking_uri=store, resume_run_id=first.run_id)
    again.finish("FINISHED")
    tags = client.get_run(first.run_id).data.tags
    assert tags["resumed_code_hash"] == code_hash()
    assert code_label(tags) == f"aaaaaaaaaaaa, resumed by {code_hash()}"
    assert code_versions(pd.DataFrame({"code_hash": [code_label(tags)]})).endswith(
        "SEVERAL VERSIONS POOLED (harness/store/fingerprint.py)")
    # resumed by the code it started with: one version, as if never stopped
    client.set_tag(first.run_id, "code_hash", code_hash())
    assert code_label(client.get_run(first.run_id).data.tags) == code_hash()
    # started before the tag existed: unknown first leg, not a second known version
    assert code_label({"resumed_code_hash": "bbbbbbbbbbbb"}) == (
        "unrecorded, resumed by bbbbbbbbbbbb")
    assert "SEVERAL" not in code_versions(pd.DataFrame(
        {"code_hash": ["unrecorded, resumed by bbbbbbbbbbbb", "bbbbbbbbbbbb"]}))
