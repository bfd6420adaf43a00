"""Wall time of a refusal: each command on bad input, in a fresh process, median of 3.

    .venv/bin/python benchmarks/refusal_speed.py

Each case runs ``python -m harness_cli …`` in a fresh interpreter (what a user's shell
does) with ``HARNESS_HOME`` in a temporary folder, checks that it exits 2 with one
``error:`` line and created nothing, and prints the median wall and CPU time of 3 runs. The
figures are wall time: on a loaded machine they grow with the load (say the load with
them); ``os.getloadavg()`` is printed first.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 3


def _cases(tmp: Path) -> dict[str, list[str]]:
    """Command lines with bad input, by the command they exercise."""
    edited = tmp / "edited"
    edited.mkdir()
    (edited / "manifest.json").write_text(json.dumps(
        {"format": "harness-export/1", "experiment": "x", "runs": [], "sha256": "0" * 64}))
    smoke = str(ROOT / "ablations" / "smoke.yaml")
    cuda7 = tmp / "cuda7.yaml"
    cuda7.write_text((ROOT / "ablations" / "smoke.yaml").read_text().replace(
        "overrides: {}", "overrides: {device: 'cuda:7'}"))
    huge = tmp / "huge.yaml"  # 10,000 runs, one over the cap's refusal: 10,001 runs
    huge.write_text("name: huge\nprofile: smoke\naxes:\n  algo: [ddpg]\n  strategy: [random]\n"
                    "  reward: [all]\n  seed: [" + ", ".join(map(str, range(10_001))) + "]\n")
    return {
        "grid (missing file)": ["grid", str(tmp / "nope.yaml")],
        "grid --stale-after -1": ["grid", smoke, "--stale-after", "-1"],
        "grid --stale-after nan": ["grid", smoke, "--stale-after", "nan"],
        "grid --stale-after 0": ["grid", smoke, "--stale-after", "0"],
        "grid --stale-after 1": ["grid", smoke, "--stale-after", "1"],
        "grid --export /proc/x": ["grid", smoke, "--export", "/proc/x"],
        "grid device cuda:7": ["grid", str(cuda7)],
        "grid of 10,001 runs": ["grid", str(huge)],
        "run --set device=cuda": ["run", "--algo", "ddpg", "--set", "device=cuda"],
        "run (unknown field)": ["run", "--algo", "ddpg", "--set", "nosuchfield=1"],
        "import (missing folder)": ["import", str(tmp / "nope")],
        "import (edited manifest)": ["import", str(edited)],
        "report (missing file)": ["report", str(tmp / "nope.yaml")],
    }


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _once(args: list[str], home: Path) -> tuple[float, float]:
    """Wall and CPU seconds of one refusal of ``harness <args>``."""
    env = {"HARNESS_HOME": str(home), "PATH": os.environ.get("PATH", "/usr/bin:/bin")}
    start, cpu = time.perf_counter(), _cpu()
    done = subprocess.run([sys.executable, "-m", "harness_cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    wall = time.perf_counter() - start
    lines = done.stderr.strip().splitlines()
    if done.returncode != 2 or not lines or not lines[-1].startswith("error: "):
        raise SystemExit(f"{args}: exit {done.returncode}, stderr {done.stderr[-300:]!r}")
    if home.exists():
        raise SystemExit(f"{args}: created {home}")
    return wall, _cpu() - cpu


def main() -> None:
    """Print the median wall time of each refusal."""
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        for name, args in _cases(Path(tmp)).items():
            runs = [_once(args, Path(tmp) / "home") for _ in range(REPEATS)]
            walls, cpus = [w for w, _ in runs], [c for _, c in runs]
            print(f"{name:26s} wall median {statistics.median(walls):.2f} s "
                  f"(min {min(walls):.2f}, max {max(walls):.2f}), "
                  f"CPU median {statistics.median(cpus):.2f} s")


if __name__ == "__main__":
    main()
