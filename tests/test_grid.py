"""Grid schema, expansion and the CLI's refusal of malformed grids (nothing touched)."""

from __future__ import annotations

import collections
import tempfile
from pathlib import Path

import pytest
import yaml

from harness.config import PROFILES, RunConfig
from harness.grids.grid import Grid, GridError, expand, load_grid, parse_grid
from harness.grids.selection import parse_selection
from harness_cli.main import main as _cli_main
from harness_cli.main import main as cli_main


def torch_cuda_available() -> bool:
    import torch

    return torch.cuda.is_available()


def main_grid(argv: list[str]) -> int:
    """``harness grid ARGV`` through the console entry point."""
    return _cli_main(["grid", *argv])

REPO = Path(__file__).resolve().parent.parent
GRIDS = REPO / "ablations"


pytestmark = pytest.mark.usefixtures("fresh_home")  # a store that does not exist yet


def _base() -> dict:
    return yaml.safe_load((GRIDS / "smoke.yaml").read_text())


# --------------------------------------------------------------------------- expansion


@pytest.mark.parametrize("name,seeds,profile", [("smoke", 1, "smoke"), ("quick", 3, "quick"),
                                                ("paper", 5, "paper")])
def test_shipped_grids_expand_to_12_runs_per_seed(name: str, seeds: int, profile: str) -> None:
    grid = load_grid(GRIDS / f"{name}.yaml")
    assert grid.name == name and grid.profile == profile
    assert set(grid.studies) == {"table4", "table5"}
    runs = expand(grid)
    assert len(runs) == 12 * seeds  # 6 (Table 4) + 9 (Table 5) - 3 shared, per seed
    assert len({r.config_hash for r in runs}) == len(runs)
    assert {r.config.seed for r in runs} == set(range(seeds))
    assert all(r.config.profile == profile for r in runs)
    assert all(r.config.episodes == PROFILES[profile].get("episodes", 5000) for r in runs)


def test_study_membership_is_recorded() -> None:
    runs = expand(load_grid(GRIDS / "paper.yaml"))
    members = collections.Counter(s for r in runs for s in r.studies)
    assert members == {"table4": 6 * 5, "table5": 9 * 5}
    shared = [r for r in runs if r.studies == ("table4", "table5")]
    assert len(shared) == 3 * 5
    assert {(r.config.strategy, r.config.reward) for r in shared} == {("dynamic", "all")}
    t4 = {(r.config.algo, r.config.strategy, r.config.reward) for r in runs
          if "table4" in r.studies}
    assert t4 == {(a, s, "all") for a in ("ddpg", "td3", "sac") for s in ("random", "dynamic")}
    t5 = {(r.config.algo, r.config.strategy, r.config.reward) for r in runs
          if "table5" in r.studies}
    assert t5 == {(a, "dynamic", w) for a in ("ddpg", "td3", "sac")
                  for w in ("all", "target_obstacle", "energy_time")}


def test_a_study_alone_is_its_runs_with_their_hashes_and_all_their_studies(
        fresh_home: Path, capsys: pytest.CaptureFixture) -> None:
    grid = load_grid(GRIDS / "standard.yaml")
    whole = {r.config_hash: r for r in expand(grid)}
    table5 = parse_selection(grid, ["table5"]).specs(grid)
    assert len(table5) == 45 and all("table5" in r.studies for r in table5)
    assert all(whole[r.config_hash].studies == r.studies for r in table5)  # nothing renamed
    assert len(parse_selection(grid, ["table5", "sac_alpha"]).specs(grid)) == 45 + 9  # 3 in t5
    assert main_grid([str(GRIDS / "standard.yaml"), "--study", "table5", "--dry-run"]) == 0
    assert "grid standard: 45 runs: 0 done, 45 to run" in capsys.readouterr().out
    assert main_grid([str(GRIDS / "standard.yaml"), "--study", "table6"]) == 2
    assert capsys.readouterr().err == ("error: --study 'table6': not a study of grid "
                                       "standard (table4, table5, r_time_far, sac_alpha)\n")
    assert not fresh_home.exists()


def test_a_study_alone_resumes_a_checkpointed_population_whole(
        fresh_home: Path, capsys: pytest.CaptureFixture) -> None:
    grid = load_grid(GRIDS / "standard.yaml")
    specs = expand(grid)
    mine = next(s for s in specs if s.studies == ("table5",))
    other = next(s for s in specs if "table5" not in s.studies and s.config.algo
                 == mine.config.algo)
    folder = fresh_home / "checkpoints" / "standard" / "pop-0123456789ab"
    folder.mkdir(parents=True)
    (folder / "members.txt").write_text(f"{mine.config_hash}\n{other.config_hash}\n")
    (folder / "checkpoint.pt").write_bytes(b"")
    assert main_grid([str(GRIDS / "standard.yaml"), "--study", "table5", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "grid standard: 46 runs: 0 done, 46 to run" in out  # table5's 45 + its mate
    assert other.run_name in out


def test_overrides_reach_every_run_and_change_the_hash() -> None:
    data = _base()
    plain = expand(parse_grid(data))
    data["overrides"] = {"episodes": 7, "max_steps": 5}
    tuned = expand(parse_grid(data))
    assert all(r.config.episodes == 7 and r.config.max_steps == 5 for r in tuned)
    assert {r.config_hash for r in plain}.isdisjoint({r.config_hash for r in tuned})
    # Fields outside the hash (threads, device, ...) keep the identity of a run.
    data["overrides"] = {"episodes": 7, "max_steps": 5, "threads": 2}
    assert [r.config_hash for r in expand(parse_grid(data))] == [r.config_hash for r in tuned]


def test_expansion_is_deterministic_and_matches_make_config() -> None:
    data = _base() | {"axes": {"algo": ["sac", "td3"], "strategy": ["dynamic"],
                               "reward": ["all"], "seed": [3, 1]},
                      "studies": {"a": {"seed": [1]}, "b": {}}}
    runs = expand(parse_grid(data))
    assert [r.run_name for r in runs] == ["sac-dynamic-all-s1", "td3-dynamic-all-s1",
                                          "sac-dynamic-all-s3", "td3-dynamic-all-s3"]
    assert [r.studies for r in runs] == [("a", "b"), ("a", "b"), ("b",), ("b",)]
    assert isinstance(runs[0].config, RunConfig)
    assert runs == expand(parse_grid(data))


def test_default_study_is_the_full_product() -> None:
    data = _base()
    del data["studies"]
    runs = expand(parse_grid(data))
    assert len(runs) == 3 * 2 * 3 and all(r.studies == ("full",) for r in runs)


def test_grid_object_is_frozen_and_rejects_extra_fields() -> None:
    grid = parse_grid(_base())
    assert isinstance(grid, Grid)
    with pytest.raises(GridError, match=r"^<x>: axes\.colour: unknown key$"):
        parse_grid(_base() | {"axes": _base()["axes"] | {"colour": ["red"]}}, "<x>")


# --------------------------------------------------------------------------- malformed


def _with(path: str, value: object) -> dict:
    """The smoke grid with one key (dotted path) set, or deleted when value is ...."""
    data = _base()
    *parents, last = path.split(".")
    cur = data
    for part in parents:
        cur = cur[part]
    if value is ...:
        del cur[last]
    else:
        cur[last] = value
    return data


def _bomb(levels: int = 9) -> str:
    """The billion-laughs YAML: ``levels`` anchors, each nine aliases of the one before."""
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    names = "abcdefghijklmnop"
    for prev, cur in zip(names[:levels - 1], names[1:levels], strict=True):
        lines.append(f"{cur}: &{cur} [" + ", ".join([f"*{prev}"] * 9) + "]")
    return "\n".join(lines) + f"\nname: *{names[levels - 1]}\n"


BOMB = "profile: smoke\n" + _bomb()

BAD: list[tuple[str, object, str]] = [
    # (id, grid data or raw text, fragment that the one error line must contain)
    ("unknown-algo", _with("axes.algo", ["ddpg", "ppo"]),
     "axes.algo[1]: 'ppo' is not one of ddpg, td3, sac"),
    ("unknown-reward", _with("axes.reward", ["all", "speed"]),
     "axes.reward[1]: 'speed' is not one of all, target_obstacle, energy_time"),
    ("unknown-strategy", _with("axes.strategy", ["greedy"]), "axes.strategy[0]: 'greedy'"),
    ("empty-axis", _with("axes.seed", []), "axes.seed: must not be empty"),
    ("zero-budget", _with("overrides", {"episodes": 0}),
     "overrides.episodes: Input should be greater than 0"),
    ("negative-lr", _with("overrides", {"lr": -1.0}), "overrides.lr: Input should be greater"),
    ("unknown-override", _with("overrides", {"epsiodes": 3}),
     "overrides.epsiodes: unknown RunConfig field"),
    ("override-of-axis", _with("overrides", {"seed": 3}), "overrides.seed: is set by"),
    ("wrong-type-seed", _with("axes.seed", ["zero"]), "axes.seed[0]: Input should be a valid int"),
    ("wrong-type-axis", _with("axes.algo", "ddpg"), "axes.algo: Input should be a valid list"),
    ("wrong-type-override", _with("overrides", {"gif": "sometimes"}), "overrides.gif:"),
    ("negative-seed", _with("axes.seed", [-1]), "axes.seed[0]: Input should be greater than"),
    ("duplicate-seed", _with("axes.seed", [0, 1, 0]), "axes.seed[2]: duplicate value 0"),
    ("duplicate-algo", _with("axes.algo", ["sac", "sac"]), "axes.algo[1]: duplicate value 'sac'"),
    ("unknown-key", _with("colour", "red"), "colour: unknown key"),
    ("missing-axes", _with("axes", ...), "axes: required key is missing"),
    ("unknown-profile", _with("profile", "huge"),
     "profile: 'huge' is not one of smoke, quick, standard, paper"),
    ("bad-name", _with("name", "My Grid"), "name: 'My Grid' must match [a-z0-9_-]{1,64}"),
    ("study-off-axis", _with("studies.table5", {"strategy": ["random"], "seed": [0, 9]}),
     "studies.table5.seed[1]: 9 is not on axes.seed (0)"),
    ("study-unknown-value", _with("studies.table4", {"reward": ["al"]}),
     "studies.table4.reward[0]: 'al' is not one of"),
    ("study-unknown-key", _with("studies.table4", {"rewards": ["all"]}),
     "studies.table4.rewards: unknown key"),
    ("no-studies", _with("studies", {}), "studies: at least one study is needed"),
    # Matched in full: "t4,t5" would be two studies in the comma-joined studies tag.
    ("study-name-comma", _with("studies", {"t4,t5": {}}),
     "studies.t4,t5: a study name must match [A-Za-z0-9_-]{1,64}"),
    ("study-name-newline", _with("studies", {"t4\n": {}}),
     "a study name must match [A-Za-z0-9_-]{1,64}"),
    ("study-name-too-long", _with("studies", {"t" * 65: {}}), "a study name must match"),
    ("top-level-list", "- name: smoke\n- profile: smoke\n", "top level: expected a mapping"),
    ("empty-file", "", "top level: expected a mapping of grid keys, got an empty file"),
    ("yaml-syntax", "name: smoke\naxes:\n  algo: [ddpg, td3\n  seed: [0]\n",
     "line 4, column 7: invalid YAML: "),  # libyaml's or PyYAML's wording
    ("yaml-python-tag", "name: !!python/object/apply:os.system [ls]\n", "line 1, column 7"),
    # Input limits (docs/grids.md): every value checked before any run, nothing echoed long.
    ("name-too-long", _with("name", "a" * 600), "name: 'aaaaaaaaa"),
    ("name-trailing-newline", _with("name", "smoke\n"), r"name: 'smoke\n' must match"),
    ("seed-2**32", _with("axes.seed", [0, 2**32]),
     "axes.seed[1]: Input should be less than 4294967296"),
    ("study-seed-2**32", _with("studies.table4", {"seed": [2**32]}),
     "studies.table4.seed[0]: Input should be less than 4294967296"),
    ("device-banana", _with("overrides", {"device": "banana"}),
     "overrides.device: String should match pattern"),
    ("lr-inf", _with("overrides", {"lr": float("inf")}),
     "overrides.lr: Input should be a finite number"),
    ("lr-nan", _with("overrides", {"lr": float("nan")}),
     "overrides.lr: Input should be a finite number"),
    ("env-option-bogus", _with("overrides", {"env_options": {"bogus_kw": 1}}),
     "overrides.env_options.bogus_kw: unknown env option 'bogus_kw'"),
    ("odd-sac-batch-second-algo",
     _with("overrides", {"batch_size": 7}) | {"axes": _base()["axes"] | {"algo": ["ddpg", "sac"]}},
     "overrides: batch_size: SAC needs an even batch, got 7"),
    ("episodes-absurd", _with("overrides", {"episodes": 10**12}),
     "overrides.episodes: Input should be less than or equal to 1000000"),
    ("max-steps-absurd", _with("overrides", {"max_steps": 10**12}),
     "overrides.max_steps: Input should be less than or equal to 100000"),
    # Strict types and bounds (docs/grids.md, "Input limits"); an env id is never imported.
    ("hidden-true", _with("overrides", {"hidden": True}),
     "overrides.hidden: Input should be a valid integer (got True)"),
    ("hidden-wide", _with("overrides", {"hidden": 10**20}),
     "overrides.hidden: Input should be less than or equal to 4096"),
    ("lr-true", _with("overrides", {"lr": True}),
     "overrides.lr: Input should be a number, not a boolean"),
    ("batch-over-buffer", _with("overrides", {"batch_size": 64, "buffer_size": 32}),
     "overrides: batch_size: 64 is more than buffer_size 32"),
    ("eval-episodes-absurd", _with("overrides", {"eval_episodes": 10**9}),
     "overrides.eval_episodes: Input should be less than or equal to 1000"),
    ("env-module-id", _with("overrides", {"env": "this:Foo-v0"}),
     "overrides.env: 'this:Foo-v0' has the form module:Id, which would import a module"),
    ("too-many-runs", _with("axes.seed", list(range(2000))),
     "studies.table4: the grid expands to more than 10,000 runs"),
    ("long-value-not-echoed", _with("profile", "x" * 100_000), "profile: 'xxxxxxxx"),
    ("long-key-not-echoed", _with("x" * 100_000, 1), "xxxxxxxx"),
    ("yaml-alias-bomb", BOMB, "line 2, column 4: invalid YAML: anchors and aliases"),
    ("yaml-anchor", "name: &n smoke\n", "line 1, column 7: invalid YAML: anchors and aliases"),
    ("yaml-duplicate-key", "name: smoke\nprofile: smoke\nname: quick\n",
     "line 3, column 1: invalid YAML: duplicate key 'name' (first on line 1)"),
    ("yaml-duplicate-nested-key", "axes: {algo: [ddpg], seed: [0], algo: [td3]}\n",
     "line 1, column 33: invalid YAML: duplicate key 'algo' (first on line 1)"),
    ("yaml-huge-int", "name: smoke\naxes: {seed: [" + "9" * 100_000 + "]}\n",
     "line 2, column 15: invalid YAML: integer literal of 100000 characters"),
    ("yaml-deep", "name: " + "[" * 40 + "]" * 40 + "\n",
     "invalid YAML: nested deeper than 32 levels"),
    ("yaml-very-deep", "name: " + "[" * 5000 + "]" * 5000 + "\n", "invalid YAML: "),
    ("yaml-many-values", "name: [" + "1," * 30_000 + "1]\n",
     "invalid YAML: more than 20,000 values"),
]


@pytest.mark.parametrize("data,fragment", [(d, f) for _, d, f in BAD], ids=[i for i, _, _ in BAD])
def test_malformed_grid_is_refused_before_mlflow(
    data: object, fragment: str, tmp_path: Path, fresh_home: Path, capsys: pytest.CaptureFixture
) -> None:
    path = tmp_path / "x.yaml"
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    calls = [lambda: main_grid([str(path)]), lambda: main_grid([str(path), "--dry-run"]),
             lambda: cli_main(["grid", str(path), "--workers", "2"])]
    for call in calls:
        assert call() == 2
        out, err = capsys.readouterr()
        lines = err.splitlines()
        assert len(lines) == 1, err
        assert lines[0].startswith(f"error: {path}: "), lines[0]
        assert fragment in lines[0], lines[0]
        assert len(lines[0]) <= len(f"error: {path}: ") + 300  # input is never echoed long
        assert out == ""
    assert not fresh_home.exists()  # no sqlite db, no artifacts, no checkpoints


def test_missing_file(tmp_path: Path, fresh_home: Path, capsys: pytest.CaptureFixture) -> None:
    missing = tmp_path / "nope.yaml"
    assert main_grid([str(missing)]) == 2
    assert capsys.readouterr().err == f"error: {missing}: no such file\n"
    assert not fresh_home.exists()


@pytest.mark.parametrize("argv", [["--workers", "0"], ["--workers", "two"],
                                  ["--backend", "slurm"], ["--stale-after", "0"],
                                  ["--stale-after", "-1"], ["--stale-after", "nan"],
                                  ["--stale-after", "29.9"], ["--export", "/proc/x"],
                                  ["--export", "/etc/hostname"], ["--max-hours", "0"],
                                  ["--max-hours", "nan"], ["--max-hours", "-2"]])
def test_bad_arguments(argv: list[str], fresh_home: Path, capsys: pytest.CaptureFixture) -> None:
    assert main_grid([str(GRIDS / "smoke.yaml"), *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith("error: ")
    assert any(word in err for word in ("workers", "backend", "stale-after", "export",
                                        "max-hours"))
    if argv[0] == "--stale-after" and argv[1] != "two":
        assert err.startswith("error: --stale-after: must be a number of seconds of at least "
                              "30, the runs' heartbeat interval (got ")
    if argv[0] == "--export":
        assert err.startswith(f"error: --export: {argv[1]!r} ")
    assert not fresh_home.exists()


def test_cuda_is_refused_without_importing_torch_where_no_gpu_driver_is() -> None:
    import subprocess
    import sys

    code = ("import sys\nfrom harness.config import check_device\n"
            "try:\n    check_device('cuda:7')\nexcept ValueError as e:\n    print(e)\n"
            "print(check_device('auto'), 'torch' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    if any(Path(p).exists() for p in ("/proc/driver/nvidia/version", "/dev/nvidiactl",
                                      "/dev/kfd")):
        pytest.skip("this machine has a GPU driver")
    assert done.stdout.splitlines() == [
        "device: 'cuda:7' requested but CUDA is not available", "cpu False"]


# --------------------------------------------------------------------------- input limits


@pytest.mark.parametrize("kind", ["50MB-comment", "50MB-list-under-unknown-key"])
def test_a_file_over_the_size_limit_is_refused_before_it_is_read(
        kind: str, tmp_path: Path, fresh_home: Path, capsys: pytest.CaptureFixture,
        monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "big.yaml"
    with path.open("w") as fh:
        fh.write((GRIDS / "smoke.yaml").read_text())
        fh.write("# " + "x" * 50_000_000 if kind == "50MB-comment"
                 else "junk: [" + "1, " * 16_700_000 + "1]")
    opened: list[str] = []
    real_open = Path.open

    def spy_open(self: Path, *args: object, **kwargs: object) -> object:
        if self == path:
            opened.append(str(self))
        return real_open(self, *args, **kwargs)

    monkeypatch.setattr(Path, "open", spy_open)
    assert main_grid([str(path)]) == 2
    assert opened == []  # refused from its size: the file was never opened
    assert capsys.readouterr().err == (f"error: {path}: file of {path.stat().st_size:,} bytes; "
                                       "a grid file may hold at most 1,000,000\n")
    assert not fresh_home.exists()


def test_a_stream_is_read_no_further_than_the_limit() -> None:
    # /dev/zero reports size 0 and never ends: only MAX_BYTES + 1 bytes are read.
    with pytest.raises(GridError, match=r"^/dev/zero: more than 1,000,000 bytes"):
        load_grid("/dev/zero")


def test_the_alias_bomb_is_refused_at_its_first_anchor() -> None:
    # The position in the message is the first anchor's: nothing past it was expanded
    # (benchmarks/refusal_speed.py times refusals; no test times the machine).
    for text in (BOMB, _bomb() + "profile: smoke\n"):
        path = Path(tempfile.mkdtemp()) / "bomb.yaml"
        path.write_text(text)
        with pytest.raises(GridError, match=r"line 1, column 4: invalid YAML: anchors and "
                           r"aliases|line 2, column 4: invalid YAML: anchors and aliases"):
            load_grid(path)


@pytest.mark.skipif(torch_cuda_available(), reason="this machine has CUDA")
def test_a_cuda_device_is_refused_where_there_is_none() -> None:
    with pytest.raises(GridError, match=r"^<x>: overrides.device: 'cuda' requested but CUDA is "
                       "not available$"):
        parse_grid(_with("overrides", {"device": "cuda"}), "<x>")
    assert parse_grid(_with("overrides", {"device": "auto"}), "<x>")  # auto falls back to cpu


def test_one_walk_loads_the_grid_selects_and_checks_the_arguments_once(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    """``harness grid FILE --dry-run``: the file is read, the selection parsed and the
    arguments checked once; the launcher takes the request built from them."""
    from harness.grids import grid as grid_module
    from harness.grids import request

    calls: collections.Counter[str] = collections.Counter()

    def counted(name: str, real):  # noqa: ANN001, ANN202
        def call(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
            calls[name] += 1
            return real(*args, **kwargs)
        return call

    monkeypatch.setattr(grid_module, "load_grid", counted("load", grid_module.load_grid))
    monkeypatch.setattr(request, "parse_selection", counted("select",
                                                            request.parse_selection))
    monkeypatch.setattr(request, "check_arguments", counted("check",
                                                            request.check_arguments))
    assert main_grid([str(GRIDS / "smoke.yaml"), "--dry-run", "--study", "table4"]) == 0
    assert "would start" in capsys.readouterr().out
    assert calls == {"load": 1, "select": 1, "check": 1}
