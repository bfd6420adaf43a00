"""``harness grid --where AXIS=VALUE`` (and with ``--study``): which runs, refusals."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from harness.grids.grid import GridError, expand, load_grid, parse_grid
from harness.grids.selection import describe, parse_selection

REPO = Path(__file__).resolve().parent.parent
STANDARD = REPO / "ablations" / "standard.yaml"


pytestmark = pytest.mark.usefixtures("fresh_home")  # a store that does not exist yet


def test_where_keeps_the_runs_of_its_values_with_the_whole_grids_hashes_and_studies() -> None:
    grid = load_grid(STANDARD)
    whole = {s.config_hash: s for s in expand(grid)}
    chosen = parse_selection(grid, ["table4"], ["algo=td3", "strategy=random"]).specs(grid)
    assert [s.run_name for s in chosen] == [
        f"td3-random-all-s{i}-r_time_far=equation" for i in range(5)]
    assert all(whole[s.config_hash].studies == s.studies for s in chosen)  # nothing renamed
    assert "r_time_far" in chosen[0].studies  # seeds 0-2 are in the readings study too
    # one axis's values are alternatives; different axes must all hold
    two_seeds = parse_selection(grid, (), ["seed=0", "seed=1", "algo=ddpg"]).specs(grid)
    assert {(s.config.algo, s.config.seed) for s in two_seeds} == {("ddpg", 0), ("ddpg", 1)}
    assert len(two_seeds) == 2 * (4 + 2)  # per seed: 4 runs of Tables 4-5, 2 of the readings
    # an axis that does not apply to an algorithm matches none of its values
    tuned = parse_selection(grid, (), ["sac_alpha=tuned"]).specs(grid)
    assert len(tuned) == 6 and {s.config.algo for s in tuned} == {"sac"}


def test_where_reads_numbers_and_booleans_as_the_axis_holds_them() -> None:
    data = yaml.safe_load((REPO / "ablations" / "smoke.yaml").read_text())
    data["axes"]["lr"] = [4e-4, 1e-3]
    grid = parse_grid(data)
    chosen = parse_selection(grid, (), ["lr=0.0004"]).specs(grid)
    assert chosen and all(s.config.lr == 4e-4 for s in chosen)
    assert parse_selection(grid, (), ["lr=4e-4"]).specs(grid) == chosen
    assert describe(parse_selection(grid, ["table4"], ["lr=1e-3", "seed=0"])) == (
        "--study table4 --where lr=0.001 --where seed=0")


@pytest.mark.parametrize("where,message", [
    (["algo"], r"^--where 'algo': expected AXIS=VALUE, e\.g\. algo=sac$"),
    (["=sac"], r"^--where '=sac': expected AXIS=VALUE"),
    (["lr=1e-3"], r"^--where 'lr=1e-3': 'lr' is not an axis of grid standard \(algo, "
                  r"strategy, reward, seed, r_time_far, sac_alpha\)$"),
    (["seed=9"], r"^--where 'seed=9': '9' is not a value of axis seed \(0, 1, 2, 3, 4\)$"),
    (["algo=SAC"], r"^--where 'algo=SAC': 'SAC' is not a value of axis algo"),
])
def test_a_bad_where_is_one_line_naming_it(where: list[str], message: str) -> None:
    with pytest.raises(GridError, match=message):
        parse_selection(load_grid(STANDARD), (), where)


def test_a_selection_that_keeps_nothing_is_refused() -> None:
    with pytest.raises(GridError, match=r"^--study table5 --where strategy=random: no run "
                                        r"of grid standard is selected$"):
        parse_selection(load_grid(STANDARD), ["table5"], ["strategy=random"])


def test_where_with_a_checkpointed_population_takes_its_mates(
        fresh_home: Path, capsys: pytest.CaptureFixture) -> None:
    from harness_cli.main import main

    specs = expand(load_grid(STANDARD))
    mine = next(s for s in specs if s.config.algo == "td3" and s.config.seed == 4)
    mate = next(s for s in specs if s.config.algo == "td3" and s.config.seed == 0)
    folder = fresh_home / "checkpoints" / "standard" / "pop-0123456789ab"
    folder.mkdir(parents=True)
    (folder / "members.txt").write_text(f"{mine.config_hash}\n{mate.config_hash}\n")
    (folder / "checkpoint.pt").write_bytes(b"")
    argv = ["grid", str(STANDARD), "--where", "algo=td3", "--where", "seed=4", "--dry-run"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "grid standard: 5 runs: 0 done, 5 to run" in out  # seed 4's 4 runs + the mate
    assert mate.run_name in out


@pytest.mark.slow
def test_the_cli_refuses_a_bad_where_in_a_fresh_process_and_creates_nothing(
        fresh_home: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "harness_cli", "grid", str(STANDARD), "--where", "algo=ppo"],
        capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr == ("error: --where 'algo=ppo': 'ppo' is not a value of axis algo "
                           "(ddpg, td3, sac)\n")
    assert not fresh_home.exists()
    proc = subprocess.run(
        [sys.executable, "-m", "harness_cli", "grid", str(STANDARD), "--dry-run",
         "--where", "algo=ddpg", "--where", "strategy=random", "--study", "table4"],
        capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "grid standard: 5 runs: 0 done, 5 to run" in proc.stdout
    assert not fresh_home.exists()  # a dry run reads; it creates no store
