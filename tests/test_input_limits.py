"""Hostile input on the command line, each in a fresh ``harness`` process: exit 2, one
line on stderr, nothing recorded, no path outside HARNESS_HOME (docs/grids.md, "Input
limits"; docs/training.md)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from harness import checkpoint
from harness.config import make_config
from harness.train import train

REPO = Path(__file__).resolve().parent.parent
SMOKE_RUN = ["run", "--algo", "td3", "--profile", "smoke", "--quiet"]


def _env(tmp_path: Path) -> dict[str, str]:
    home = tmp_path / "h" / "home"
    return {**os.environ, "HARNESS_HOME": str(home),
            "MLFLOW_TRACKING_URI": f"sqlite:///{home / 'mlflow.db'}"}


def _harness(argv: list[str], tmp_path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "harness.cli", *argv], cwd=REPO,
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
    code = ("import sys; from harness.cli import main; "
            f"codes = [main(a) for a in {cases!r}]; "
            "print(codes, sorted(m for m in ('torch', 'mlflow') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=_env(tmp_path),
                          capture_output=True, text=True, timeout=120)
    assert done.stdout.strip() == f"{[2] * len(cases)} []", done.stderr


def test_harness_grid_refuses_hostile_files_in_a_fresh_process(tmp_path: Path) -> None:
    smoke = (REPO / "ablations" / "smoke.yaml").read_text()
    files = {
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
        assert len(done.stderr.splitlines()) == 1
        assert not (tmp_path / "h").exists()


def test_an_experiment_name_never_leads_outside_harness_home(store: str) -> None:
    config = make_config("td3", "smoke")
    for name in ("../escape", "a/../../b", "/tmp/abs", "x\n", "", "e" * 65):
        with pytest.raises(ValueError, match=r"^experiment: .* must be 1 to 64 characters"):
            checkpoint.checkpoint_path(name, config)
        with pytest.raises(ValueError, match=r"^experiment: .* must be 1 to 64 characters"):
            train(config, experiment=name)
    assert not Path(store.removeprefix("sqlite:///")).parent.exists()
