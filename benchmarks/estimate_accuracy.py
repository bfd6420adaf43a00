"""The dry run's estimate against a short grid measured on this machine.

    .venv/bin/python benchmarks/estimate_accuracy.py [--workers N]

Trains the grid of ``tests/test_planning_estimate.py`` (4 DDPG runs of 12 episodes × 30
steps, one population) in a temporary ``HARNESS_HOME`` and prints the estimate
(``--dry-run``'s: the cost model × ``MACHINE_FACTOR``), the cost model alone, the measured
wall time and their ratios, with the load average before and after. The model assumes a
loaded machine (× 2); an idle or fast one (AVX512) comes in well under it. This is a
measurement, not a check: it fails only when the grid itself fails.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    home = Path(tempfile.mkdtemp(prefix="estimate-"))
    os.environ["HARNESS_HOME"] = str(home)
    os.environ.pop("MLFLOW_TRACKING_URI", None)
    from test_planning_estimate import GRID

    from harness.grids.expansion import expand
    from harness.grids.grid import parse_grid
    from harness.grids.launch import run_grid
    from harness.grids.planning import MACHINE_FACTOR, estimate_s, pack

    grid = parse_grid(GRID)
    populations = pack(grid.name, expand(grid), None, workers=args.workers)
    costs = [p.cost for p in populations]
    estimate = estimate_s(costs, workers=args.workers)
    model = estimate_s(costs, workers=args.workers, factor=1.0)
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    t0 = time.perf_counter()
    status = run_grid(GRID, workers=args.workers, progress=False)
    wall = time.perf_counter() - t0
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print(f"populations {[p.label for p in populations]}, workers {args.workers}")
    print(f"estimate {estimate:.1f} s (model {model:.1f} s × {MACHINE_FACTOR:g}), "
          f"measured {wall:.1f} s: measured / estimate {wall / estimate:.2f}, "
          f"measured / model {wall / model:.2f}")
    return status


if __name__ == "__main__":
    raise SystemExit(main())
