"""Reports: MLflow runs of a grid → the paper's tables, figures and claims, as a PDF.

Stages: :mod:`reports.fetch` (MLflow → tidy frames, cached) → :mod:`reports.metrics`
(pure per-curve metrics, bootstrap) → :mod:`reports.tables` / :mod:`reports.paper_claims` /
:mod:`reports.figures` / :mod:`reports.completeness` → :mod:`reports.build`
(``build_report``, ``make_report``), :mod:`reports.pdf_report` (the PDF).
``build_report`` and ``make_report`` are imported lazily so that ``reports.metrics`` stays
light; the exit statuses live in :mod:`reports.exit_codes` (a module of constants the
stages import, named here for the CLI's parser).
"""

from __future__ import annotations

from typing import Any

from reports.exit_codes import EXIT_BAD_INPUT, EXIT_CODES, EXIT_COMPLETE, EXIT_INCOMPLETE

_LAZY = ("build_report", "make_report")
__all__ = [*_LAZY, "EXIT_BAD_INPUT", "EXIT_CODES", "EXIT_COMPLETE", "EXIT_INCOMPLETE"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from reports import build

        return getattr(build, name)
    raise AttributeError(f"module 'reports' has no attribute {name!r}")
