"""The MLflow contract is spelled once: no tag, metric or artifact name of it stands as a
string literal outside ``harness/contract.py`` (in ``harness``, ``reports``,
``harness_cli`` or ``envs``), so a writer and a reader cannot drift apart.

What counts as a name of the contract, read from ``harness.contract`` itself:

- a metric or tag prefix (the ``*_PREFIX`` constants, and MLflow's ``mlflow.`` tags):
  any literal that starts with one and reads as a name (``"eval/return"``, the
  ``"axis."`` of ``f"axis.{name}"``);
- an artifact name (the ``*_FILE``, ``*_TABLE``, ``*_CSV``, ``*_GIF`` and ``*_REPORT``
  constants and :data:`~harness.contract.POLICY_FILES`): any literal equal to one;
- a tag name (the ``TAG_*`` constants): a literal equal to one where a tag is meant
  (``tags.get("health")``, ``RunTag("grid", …)``, ``set_tag(run, "heartbeat", …)``,
  the keys of a dict of tags, a filter's ``tags.`…```). Elsewhere the same word may mean
  something else: the report's run table has columns named after the tags it reads, and
  its columns are the report's own (``reports.fetch.RUN_COLUMNS``).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from harness import contract

ROOT = Path(__file__).resolve().parent.parent
SCANNED = ("harness", "reports", "harness_cli", "envs")
CONTRACT = ROOT / "harness" / "contract.py"
_ARTIFACT_SUFFIXES = ("_FILE", "_TABLE", "_CSV", "_GIF", "_REPORT")
_TAG_CALLS = {"RunTag": 0, "set_tag": 1, "delete_tag": 1, "set_experiment_tag": 1}
_FILTER_TAG = re.compile(r"tags\.`([^`{}]+)`")
_NAME = re.compile(r"[\w./*-]*")
# Literals that the figure modules' owner keeps for now (reported, to be moved).
KNOWN: set[tuple[str, str]] = set()


def _constants() -> dict[str, object]:
    return {k: v for k, v in vars(contract).items() if k.isupper()}


def _prefixes() -> tuple[str, ...]:
    found = {v for k, v in _constants().items() if k.endswith("_PREFIX") and isinstance(v, str)}
    return tuple(sorted(found | {"mlflow."}))


def _artifacts() -> set[str]:
    names = {v for k, v in _constants().items()
             if k.endswith(_ARTIFACT_SUFFIXES) and isinstance(v, str)}
    return names | {n for pair in contract.POLICY_FILES.values() for n in pair}


def _tags() -> set[str]:
    return {v for k, v in _constants().items() if k.startswith("TAG_") and isinstance(v, str)}


def _docstrings(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)):
            out.add(id(body[0].value))
    return out


def _is_tags(node: ast.AST) -> bool:
    """An expression that holds tags: its source names ``tags`` (``run.data.tags``)."""
    return "tags" in ast.unparse(node).lower()


def _tag_positions(tree: ast.AST) -> set[int]:
    """The ids of the string constants that stand where a tag's name is meant."""
    out: set[int] = set()

    def keys(d: ast.AST) -> None:
        if isinstance(d, ast.Dict):
            out.update(id(k) for k in d.keys if k is not None)
        elif isinstance(d, ast.DictComp):
            out.add(id(d.key))

    for node in ast.walk(tree):
        if isinstance(node, ast.Subscript) and _is_tags(node.value):
            out.add(id(node.slice))
        elif isinstance(node, ast.Compare) and any(_is_tags(c) for c in node.comparators):
            out.add(id(node.left))
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if (isinstance(func, ast.Attribute) and name in ("get", "pop")
                    and _is_tags(func.value) and node.args):
                out.add(id(node.args[0]))
            if name in _TAG_CALLS and len(node.args) > _TAG_CALLS[name]:
                out.add(id(node.args[_TAG_CALLS[name]]))
            if name in ("set_tags", "log_batch"):
                for arg in node.args:
                    keys(arg)
            for kw in node.keywords:
                if kw.arg and "tags" in kw.arg:
                    keys(kw.value)
                    for elt in getattr(kw.value, "elts", ()):
                        keys(elt)
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any("tags" in ast.unparse(t).lower() for t in targets) and node.value:
                keys(node.value)
        elif isinstance(node, ast.FunctionDef) and "tags" in node.name:
            for sub in ast.walk(node):
                if isinstance(sub, ast.Return) and sub.value is not None:
                    keys(sub.value)
    return out


def offenders(path: Path, text: str | None = None) -> list[str]:
    """``line: literal (why)`` for each name of the contract spelled in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8") if text is None else text)
    skip, at_tag = _docstrings(tree), _tag_positions(tree)
    prefixes, artifacts, tags = _prefixes(), _artifacts(), _tags()
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Constant) and isinstance(node.value, str)) or id(node) in skip:
            continue
        s = node.value
        why = ("a metric or tag prefix" if s.startswith(prefixes) and _NAME.fullmatch(s)
               else "an artifact name" if s in artifacts
               else "a tag name" if id(node) in at_tag and s in tags
               else "a tag name in a filter" if any(t in tags for t in _FILTER_TAG.findall(s))
               else None)
        if why:
            found.append(f"{node.lineno}: {s!r} ({why})")
    return sorted(found, key=lambda line: int(line.split(":")[0]))


def _scanned() -> list[Path]:
    return [p for part in SCANNED for p in sorted((ROOT / part).rglob("*.py")) if p != CONTRACT]


@pytest.mark.parametrize("snippet,literal", [
    ('KEY = "eval/return"', "'eval/return'"),
    ('x = f"axis.{name}"', "'axis.'"),
    ('run.data.tags.get("mlflow.runName")', "'mlflow.runName'"),
    ('log_text(run, text, "plan.txt")', "'plan.txt'"),
    ('if tags.get("health") == "unhealthy": pass', "'health'"),
    ('client.set_tag(run, "heartbeat", now)', "'heartbeat'"),
    ('RunTag("grid", name)', "'grid'"),
    ('def tags(self):\n    return {"health": "healthy"}', "'health'"),
    ('start(extra_tags={"population": key})', "'population'"),
    ('q = f"tags.`config_hash` = \'{h}\'"', "tags.`config_hash`"),
])
def test_the_scan_finds_each_kind_of_literal(tmp_path: Path, snippet: str,
                                             literal: str) -> None:
    found = offenders(tmp_path / "x.py", snippet)
    assert len(found) == 1 and literal in found[0], found


def test_the_scan_leaves_other_words_alone(tmp_path: Path) -> None:
    text = ('"""Reads the eval/return metric."""\nrows["health"] = runs["config_hash"]\n'
            'help_text = "episode/*, loss/* (per episode)"\nname = "grid"\n')
    assert offenders(tmp_path / "x.py", text) == []


def test_no_name_of_the_contract_is_spelled_outside_it() -> None:
    found = {f"{p.relative_to(ROOT)}:{line}" for p in _scanned() for line in offenders(p)}
    known = {f"{f}:{line}" for f, line in KNOWN}
    assert sorted(found - known) == []


def test_the_mlflow_tags_of_the_contract_are_mlflow_s_own() -> None:
    from mlflow.utils import mlflow_tags

    assert contract.TAG_RUN_NAME == mlflow_tags.MLFLOW_RUN_NAME
    assert contract.TAG_PARENT_RUN == mlflow_tags.MLFLOW_PARENT_RUN_ID
    assert contract.TAG_NOTE == mlflow_tags.MLFLOW_RUN_NOTE
