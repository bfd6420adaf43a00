"""Hostile input on the command line, each in a fresh ``harness`` process: exit 2, one
line on stderr, nothing recorded, no path outside HARNESS_HOME (docs/grids.md, "Input
limits"; docs/training.md)."""

from __future__ import annotations

import os
import subprocess
import sys
import types
import typing
from pathlib import Path
from typing import Any

import pytest
import torch
from pydantic import ValidationError

from harness.config import RunConfig, make_config
from harness.training.checkpointing import checkpoint
from harness.training.runner import train

pytestmark = pytest.mark.slow  # spawns processes, trains runs

REPO = Path(__file__).resolve().parent.parent


def _types(annotation: Any) -> set[Any]:
    """The plain types of a field's annotation (through Annotated and unions)."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _types(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return {t for arg in typing.get_args(annotation) for t in _types(arg)}
    return {annotation}
SMOKE_RUN = ["run", "--algo", "td3", "--profile", "smoke", "--quiet"]


def _env(tmp_path: Path) -> dict[str, str]:
    home = tmp_path / "h" / "home"
    return {**os.environ, "HARNESS_HOME": str(home),
            "MLFLOW_TRACKING_URI": f"sqlite:///{home / 'mlflow.db'}"}


def _harness(argv: list[str], tmp_path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "harness_cli", *argv], cwd=REPO,
                          env=_env(tmp_path), capture_output=True, text=True, timeout=120)


RUN_CASES = [
    # (id, argv after SMOKE_RUN, the one stderr line's start)
    ("episodes-1e12", ["--episodes", "1000000000000"],
     "error: episodes: Input should be less than or equal to 1000000"),
    ("seed-2**32", ["--seed", "4294967296"], "error: seed: Input should be less than 4294967296"),
    ("device-banana", ["--device", "banana"], "error: device: String should match pattern"),
    ("lr-inf", ["--set", "lr=.inf"], "error: lr: Input should be a finite number"),
    ("experiment-escape", ["--experiment", "../../escape"],
     "error: experiment: '../../escape' must be 1 to 64 characters of A-Z a-z 0-9 _ -"),
    ("experiment-newline", ["--experiment", "adhoc\n"], r"error: experiment: 'adhoc\n' must be"),
    ("experiment-too-long", ["--experiment", "e" * 65], "error: experiment: 'eeeeeeeeee"),
    ("set-alias", ["--set", "env_options=&a {dt: 0.03}"],
     "error: --set env_options: line 1, column 1: invalid YAML: anchors and aliases"),
    ("env-option-bogus", ["--set", "env_options={bogus_kw: 1}"],
     "error: env_options: unknown env option 'bogus_kw'"),
    ("odd-sac-batch", ["--set", "batch_size=7", "--algo", "sac"],
     "error: batch_size: SAC needs an even batch, got 7"),
    # An env id is looked up in gymnasium's registry, never imported ("this" would print
    # the Zen of Python; stdout is checked to be empty).
    ("env-module-id", ["--set", "env=this:Foo-v0"],
     "error: env: 'this:Foo-v0' has the form module:Id, which would import a module"),
    ("env-unregistered", ["--set", "env=NoSuchEnv-v0"],
     "error: env: 'NoSuchEnv-v0' cannot be made: not a registered gymnasium id"),
    ("env-path", ["--set", "env=../x y"], "error: env: '../x y' is not a gymnasium id"),
    # Strict types: a boolean is not a number, an integer field takes no float or text.
    ("batch-true", ["--set", "batch_size=true"],
     "error: batch_size: Input should be a valid integer (got True)"),
    ("hidden-true", ["--set", "hidden=true"],
     "error: hidden: Input should be a valid integer (got True)"),
    ("hidden-float", ["--set", "hidden=64.0"],
     "error: hidden: Input should be a valid integer (got 64.0)"),
    ("hidden-text", ["--set", "hidden='64'"],
     "error: hidden: Input should be a valid integer (got '64')"),
    ("lr-true", ["--set", "lr=true"], "error: lr: Input should be a number, not a boolean"),
    ("lr-text", ["--set", "lr=fast"], "error: lr: Input should be a valid number (got 'fast')"),
    ("gif-1", ["--set", "gif=1"], "error: gif: Input should be a valid boolean (got 1)"),
    # Bounds a user could mean; each is in the field's description.
    ("hidden-1e20", ["--set", "hidden=1e20"], "error: hidden: Input should be a valid integer"),
    ("hidden-10**20", ["--set", "hidden=100000000000000000000"],
     "error: hidden: Input should be less than or equal to 4096"),
    ("batch-over-buffer", ["--set", "batch_size=4000"],
     "error: batch_size: 4000 is more than buffer_size 2000"),
    ("buffer-10**15", ["--set", "buffer_size=1000000000000000"],
     "error: buffer_size: Input should be less than or equal to 10000000"),
    ("eval-episodes-10**9", ["--set", "eval_episodes=1000000000"],
     "error: eval_episodes: Input should be less than or equal to 1000"),
    ("threads-100000", ["--set", "threads=100000"],
     f"error: threads: 100000 is more than this machine's {os.cpu_count()} cores"),
    ("updates-10**6", ["--set", "updates_per_step=1000000"],
     "error: updates_per_step: Input should be less than or equal to 100"),
    ("alpha-min-over-max", ["--algo", "sac", "--set", "alpha_min=2", "--set", "alpha_max=1"],
     "error: alpha_min: 2.0 is more than alpha_max 1.0"),
    ("env-options-too-many", ["--set", "env_options={" + ", ".join(
        f"k{i}: 1" for i in range(65)) + "}"], "error: env_options: Dictionary should have "
     "at most 64 items"),
]


@pytest.mark.parametrize("argv,start", [(a, s) for _, a, s in RUN_CASES],
                         ids=[i for i, _, _ in RUN_CASES])
def test_harness_run_refuses_hostile_input_in_one_line_and_records_nothing(
        argv: list[str], start: str, tmp_path: Path) -> None:
    done = _harness([*SMOKE_RUN, *argv], tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(start), done.stderr
    assert len(lines[0]) <= len("error: ") + 300 and done.stdout == ""
    assert not (tmp_path / "h").exists()  # no store, artifacts or checkpoints, inside or out


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_harness_run_refuses_a_cuda_device_where_there_is_none(tmp_path: Path) -> None:
    done = _harness([*SMOKE_RUN, "--device", "cuda"], tmp_path)
    assert done.returncode == 2
    assert done.stderr == "error: device: 'cuda' requested but CUDA is not available\n"
    assert not (tmp_path / "h").exists()


def test_harness_run_validates_before_importing_torch_or_mlflow(tmp_path: Path) -> None:
    cases = [[*SMOKE_RUN, *argv] for _, argv, _ in RUN_CASES]
    code = ("import sys; from harness_cli.main import main; "
            f"codes = [main(a) for a in {cases!r}]; "
            "print(codes, sorted(m for m in ('torch', 'mlflow') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=_env(tmp_path),
                          capture_output=True, text=True, timeout=120)
    assert done.stdout.strip() == f"{[2] * len(cases)} []", done.stderr


def test_harness_grid_refuses_hostile_files_in_a_fresh_process(tmp_path: Path) -> None:
    smoke = (REPO / "ablations" / "smoke.yaml").read_text()
    assert "overrides: {}" in smoke
    files = {
        "env-module.yaml": (smoke.replace("overrides: {}", "overrides: {env: 'this:Foo-v0'}"),
                            "overrides.env: 'this:Foo-v0' has the form module:Id"),
        "env-axis-module.yaml": (smoke.replace("axes:\n", "axes:\n  env: ['os:Foo-v0']\n"),
                                 "axes.env[0]: 'os:Foo-v0' has the form module:Id"),
        "hidden-true.yaml": (smoke.replace("overrides: {}", "overrides: {hidden: true}"),
                             "overrides.hidden: Input should be a valid integer (got True)"),
        "name-newline.yaml": (smoke.replace("name: smoke", 'name: "smoke\\n"'),
                              r"name: 'smoke\n' must match [a-z0-9_-]{1,64}"),
        "bomb.yaml": (smoke.replace("name: smoke", 'a: &a ["lol", "lol"]\nname: *a'),
                      "line 4, column 4: invalid YAML: anchors and aliases"),
        "dup.yaml": (smoke + "profile: quick\n", "duplicate key 'profile' (first on line 5)"),
    }
    for name, (text, fragment) in files.items():
        path = tmp_path / name
        path.write_text(text)
        done = _harness(["grid", str(path)], tmp_path)
        assert done.returncode == 2, done.stderr
        assert done.stderr.startswith(f"error: {path}: ") and fragment in done.stderr
        assert len(done.stderr.splitlines()) == 1 and done.stdout == ""
        assert not (tmp_path / "h").exists()


@pytest.mark.parametrize(("argv", "line"), [
    (["--workers", "0"], "error: --workers: must be at least 1 (got 0)"),
    (["--workers", "100000"], f"error: --workers: 100000 is more than {2 * (os.cpu_count() or 1)} "
     f"(twice this machine's {os.cpu_count() or 1} cores)"),
    (["--workers", "100000", "--backend", "ray"],
     "error: --workers: 100000 is more than 1024 (the cap of the ray backend)"),
], ids=["zero", "local-cap", "ray-cap"])
def test_harness_grid_caps_workers_in_one_line_and_creates_nothing(
        argv: list[str], line: str, tmp_path: Path) -> None:
    done = _harness(["grid", str(REPO / "ablations" / "smoke.yaml"), *argv], tmp_path)
    assert (done.returncode, done.stderr, done.stdout) == (2, line + "\n", "")
    assert not (tmp_path / "h").exists()


NUMBERS = [name for name, field in RunConfig.model_fields.items()
           if int in _types(field.annotation) or float in _types(field.annotation)]


@pytest.mark.parametrize("name", NUMBERS)
def test_every_number_is_strict_and_bounded_in_its_description(name: str) -> None:
    """A boolean is refused by every numeric field, and each has an upper bound (or
    threads' core count) that its description states."""
    with pytest.raises(ValidationError, match=rf"^1 validation error for RunConfig\n{name}\n"):
        make_config("sac", "smoke", **{name: True})
    field = RunConfig.model_fields[name]
    upper = [b for m in field.metadata for b in (getattr(m, "le", None),
                                                 getattr(m, "lt", None)) if b is not None]
    description = field.description or ""
    if name == "threads":
        assert "os.cpu_count()" in description
    elif name == "seed":
        assert upper == [2**32] and "2**32 - 1" in description
    else:
        assert len(upper) == 1, name
        assert f"{upper[0]:,}" in description or str(upper[0]) in description, description


def test_an_experiment_name_never_leads_outside_harness_home(store: str) -> None:
    config = make_config("td3", "smoke")
    for name in ("../escape", "a/../../b", "/tmp/abs", "x\n", "", "e" * 65):
        with pytest.raises(ValueError, match=r"^experiment: .* must be 1 to 64 characters"):
            checkpoint.checkpoint_path(name, config)
        with pytest.raises(ValueError, match=r"^experiment: .* must be 1 to 64 characters"):
            train(config, experiment=name)
    assert not Path(store.removeprefix("sqlite:///")).parent.exists()
