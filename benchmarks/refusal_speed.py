"""Wall time of a refusal: each command on bad input, in a fresh process, median of 3.

    .venv/bin/python benchmarks/refusal_speed.py

Each case runs ``python -m harness_cli …`` in a fresh interpreter (what a user's shell
does) and checks that it exits 2 with one ``error:`` line and changed nothing; the table
gives the median wall and CPU time of 3 runs and PASS where the median wall time is under
1 s (issue 40.5). Two kinds of case: with ``HARNESS_HOME`` in a temporary folder that
does not exist (the refusal must create nothing), and on a small real store built first
(a grid of one smoke run, and the same configuration again under ``harness run``, so a
run name names two runs): refusals that open the store (an unknown or ambiguous run,
a grid that never ran, an unknown metric); the store's files must be byte for byte as
they were. The figures are wall time: on a loaded machine they grow with the load (say
the load with them); ``os.getloadavg()`` is printed first and last.
"""

from __future__ import annotations

import hashlib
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
LIMIT_S = 1.0  # a refusal takes less (issue 40.5)
TINY = ("name: tiny\nprofile: smoke\naxes:\n  algo: [ddpg]\n  strategy: [dynamic]\n"
        "  reward: [all]\n  seed: [0]\noverrides: {episodes: 2}\n")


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
        "grid (unknown field)": ["grid", str(_grid(tmp, "badfield", "overrides: {nosuch: 1}"))],
        "plot (no store)": ["plot", smoke, "episode/return", "--by", "seed"],
        "replay (no store)": ["replay", "3ebb203d"],
    }


def _grid(tmp: Path, name: str, extra: str = "") -> Path:
    """A grid file ``name`` of one smoke run (``extra``: YAML lines replacing the tiny
    grid's overrides)."""
    path = tmp / f"{name}.yaml"
    text = TINY.replace("name: tiny", f"name: {name}")
    path.write_text(text.replace("overrides: {episodes: 2}", extra) if extra else text)
    return path


def _store_cases(tmp: Path) -> dict[str, list[str]]:
    """Command lines refused on the store :func:`_build_store` made."""
    tiny, never = str(tmp / "tiny.yaml"), str(_grid(tmp, "never"))
    return {
        "replay (unknown id)": ["replay", "feedbeef"],
        "replay (ambiguous name)": ["replay", "ddpg-dynamic-all-s0"],
        "replay (no such --experiment)": ["replay", "ddpg-dynamic-all-s0", "--experiment",
                                          "nope"],
        "evaluate (unknown id)": ["evaluate", "feedbeef"],
        "evaluate (grid never ran)": ["evaluate", never],
        "plot (unknown metric)": ["plot", tiny, "episode/retrun", "--by", "seed"],
        "plot (not an axis)": ["plot", tiny, "episode/return", "--by", "lr"],
        "plot (grid never ran)": ["plot", never, "episode/return", "--by", "seed"],
        "plot --where run=unknown": ["plot", tiny, "episode/return", "--by", "seed",
                                     "--where", "run=feedbeef"],
        "report (grid never ran)": ["report", never],
        "report --experiment nope": ["report", "--experiment", "nope"],
        "export (grid never ran)": ["export", never, "--out", str(tmp / "out")],
    }


def _harness(args: list[str], home: Path) -> subprocess.CompletedProcess:
    env = {"HARNESS_HOME": str(home), "PATH": os.environ.get("PATH", "/usr/bin:/bin")}
    return subprocess.run([sys.executable, "-m", "harness_cli", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)


def _build_store(tmp: Path) -> Path:
    """A real store: grid ``tiny`` (one smoke run, 2 episodes) and the same configuration
    under ``harness run`` in experiment ``twin``; its HARNESS_HOME."""
    home = tmp / "store"
    for args in (["grid", str(_grid(tmp, "tiny")), "--workers", "1", "--no-progress"],
                 ["run", "--algo", "ddpg", "--profile", "smoke", "--episodes", "2",
                  "--quiet", "--experiment", "twin"]):
        done = _harness(args, home)
        if done.returncode != 0:
            raise SystemExit(f"{args}: exit {done.returncode}: {done.stderr[-500:]}")
    return home


def _snapshot(home: Path) -> dict[str, str]:
    """Every file under ``home`` and the SHA-256 of its bytes."""
    return {str(p.relative_to(home)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(home.rglob("*")) if p.is_file()}


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _once(args: list[str], home: Path, before: dict[str, str] | None
          ) -> tuple[float, float, str]:
    """Wall and CPU seconds and the error line of one refusal of ``harness <args>``;
    ``before``: the store's files as they must stay (None: ``home`` must not appear)."""
    start, cpu = time.perf_counter(), _cpu()
    done = _harness(args, home)
    wall = time.perf_counter() - start
    lines = done.stderr.strip().splitlines()
    if done.returncode != 2 or len(lines) != 1 or not lines[0].startswith("error: "):
        raise SystemExit(f"{args}: exit {done.returncode}, stderr {done.stderr[-300:]!r}")
    if before is None and home.exists():
        raise SystemExit(f"{args}: created {home}")
    if before is not None and _snapshot(home) != before:
        raise SystemExit(f"{args}: changed the store under {home}")
    return wall, _cpu() - cpu, lines[0]


def main() -> None:
    """Print each refusal's median wall time, PASS under :data:`LIMIT_S`; exit 1 if one
    is slower."""
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    slow = []
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        store = _build_store(tmp)
        before = _snapshot(store)
        cases = [(c, a, tmp / "home", None) for c, a in _cases(tmp).items()]
        cases += [(c, a, store, before) for c, a in _store_cases(tmp).items()]
        print(f"{'refusal':31s} {'store':5s} {'wall median':>11s} {'min':>5s} {'max':>5s} "
              f"{'CPU':>5s}  < {LIMIT_S:.0f} s  error line")
        for case, args, home, snap in cases:
            runs = [_once(args, home, snap) for _ in range(REPEATS)]
            walls, cpus = [r[0] for r in runs], [r[1] for r in runs]
            wall = statistics.median(walls)
            verdict = "PASS" if wall < LIMIT_S else "FAIL"
            if verdict == "FAIL":
                slow.append(case)
            print(f"{case:31s} {'yes' if snap else 'no':5s} {wall:9.2f} s {min(walls):5.2f} "
                  f"{max(walls):5.2f} {statistics.median(cpus):5.2f}  {verdict:6s} "
                  f"{runs[0][2][:70]}")
    print(f"load average {os.getloadavg()[0]:.1f}; "
          + (f"{len(slow)} slower than {LIMIT_S:.0f} s: {', '.join(slow)}" if slow
             else f"every refusal under {LIMIT_S:.0f} s"))
    if slow:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
