"""The exit statuses of ``harness report`` (its ``--help``; docs/report.md).

A module of constants that imports nothing: ``reports.completeness`` and
``reports.build`` read the statuses here, and the CLI's parser reads :data:`EXIT_CODES`
through ``reports`` without a heavy import.
"""

from __future__ import annotations

EXIT_COMPLETE, EXIT_BAD_INPUT, EXIT_INCOMPLETE = 0, 2, 3
EXIT_CODES = ("exit status: 0 report written and complete (every configuration of the "
              "grid has a FINISHED run); 2 bad input, no store/experiment or no FINISHED "
              "run (nothing written); 3 report written but incomplete (the missing "
              "configurations are named on stderr and in completeness.md)")
