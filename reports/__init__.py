"""Reports: MLflow runs of a grid → the paper's tables, figures and claims, as a PDF.

Stages: :mod:`reports.fetch` (MLflow → tidy frames, cached) → :mod:`reports.metrics`
(pure per-curve metrics, bootstrap) → :mod:`reports.tables` / :mod:`reports.claims` /
:mod:`reports.figures` → :mod:`reports.build` (``build_report``, ``main``).
``build_report`` and ``main`` are imported lazily so that ``reports.metrics`` stays light.
"""

from __future__ import annotations

from typing import Any

__all__ = ["build_report", "main"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from reports import build

        return getattr(build, name)
    raise AttributeError(f"module 'reports' has no attribute {name!r}")
