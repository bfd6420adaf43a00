"""Reports: MLflow runs of a grid → the paper's tables, figures and claims, as a PDF.

Stages: :mod:`reports.fetch` (MLflow → tidy frames, cached) → :mod:`reports.metrics`
(pure per-curve metrics, bootstrap) → :mod:`reports.tables` / :mod:`reports.paper_claims` /
:mod:`reports.figures` / :mod:`reports.completeness` → :mod:`reports.build`
(``build_report``, ``make_report``, ``main``), :mod:`reports.pdf_report` (the PDF).
``build_report`` and ``main`` are imported lazily so that ``reports.metrics`` stays light.
"""

from __future__ import annotations

from typing import Any

__all__ = ["build_report", "make_report", "main"]

#: exit statuses of ``harness report`` and ``python -m reports.build --grid`` (their
#: ``--help``; docs/report.md). Here, so that the CLI's parser needs no heavy import.
EXIT_COMPLETE, EXIT_BAD_INPUT, EXIT_INCOMPLETE = 0, 2, 3
EXIT_CODES = ("exit status: 0 report written and complete (every configuration of the "
              "grid has a FINISHED run); 2 bad input, no store/experiment or no FINISHED "
              "run (nothing written); 3 report written but incomplete (the missing "
              "configurations are named on stderr and in completeness.md)")


def __getattr__(name: str) -> Any:
    if name in __all__:
        from reports import build

        return getattr(build, name)
    raise AttributeError(f"module 'reports' has no attribute {name!r}")
