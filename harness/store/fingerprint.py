"""A fingerprint of the code that decides a run's numbers: the ``code_hash`` tag.

A config hash names a configuration, not the code that trained it: a commit that changes
the update's floating-point path (``8a27a8f`` did) leaves every hash as it was, and a
grid resumed across it pools runs whose curves no longer agree. ``code_hash`` hashes the
training code's syntax trees, comments and docstrings left out, so a change of wording
keeps it and a change of code does not; the report lists the versions it pools.
"""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# What a run's curve depends on: the env, the whole training room (learners, rollout,
# update, exploration, replay, evaluation, env adapter, the peers), the health rules (they
# end a run), the config (defaults and profiles) and the env registry below it (the
# wrappers another env gets). A whole folder, so that
# a module split out of the loop is fingerprinted too (tests/test_fingerprint.py).
TRAINING_CODE = ("envs", "harness/training", "harness/health", "harness/config.py",
                 "harness/env_registry.py")


def _without_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return tree


def _files(root: Path, parts: tuple[str, ...]) -> list[Path]:
    out: list[Path] = []
    for part in parts:
        path = root / part
        out += sorted(path.rglob("*.py")) if path.is_dir() else [path]
    return [p for p in out if p.is_file()]


def training_code_hash(root: Path = ROOT, parts: tuple[str, ...] = TRAINING_CODE) -> str:
    """12 hex digits over the syntax trees of ``parts`` under ``root`` (paths included)."""
    digest = hashlib.sha256()
    for path in _files(root, parts):
        tree = _without_docstrings(ast.parse(path.read_text(encoding="utf-8")))
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(ast.dump(tree, include_attributes=False).encode() + b"\0")
    return digest.hexdigest()[:12]


_IMPORTED_CODE = training_code_hash()


def code_hash() -> str:
    """The training code's hash when this module was imported (as ``git_commit``: a
    long-lived worker keeps the code it imported)."""
    return _IMPORTED_CODE
