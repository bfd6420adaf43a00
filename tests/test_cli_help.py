"""``--help`` of every command documents every option, its default, the exit statuses
and the environment variables; ``harness fields`` lists the run-config fields."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from harness.config import PROFILES, RunConfig
from harness_cli.main import _parser

REPO = Path(__file__).resolve().parent.parent


def _commands() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_command_has_a_description_and_every_option_a_help() -> None:
    commands = _commands()
    assert {"run", "grid", "report", "export", "import", "ui", "fields"} <= set(commands)
    for name, parser in commands.items():
        assert parser.description, name
        for action in parser._actions:
            if action.help == argparse.SUPPRESS:  # internal (--command)
                continue
            assert action.help and action.help.strip(), (name, action.option_strings)


@pytest.mark.parametrize("command", ["run", "grid", "report", "export", "import", "ui",
                                     "fields"])
def test_help_in_a_fresh_process_shows_options_defaults_exits_and_environment(
        command: str) -> None:
    out = subprocess.run([sys.executable, "-m", "harness_cli", command, "--help"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for action in _commands()[command]._actions:
        for option in action.option_strings:
            if action.help != argparse.SUPPRESS:
                assert option in text, (command, option)
    assert "HARNESS_HOME" in text and "MLFLOW_TRACKING_URI" in text
    assert "exit" in text.lower()


def test_run_help_lists_the_profiles_with_budgets_and_states_defaults() -> None:
    text = _commands()["run"].format_help()
    for name in PROFILES:
        assert f"  {name} " in text
    assert "5000 episodes x 300 steps, width 256, batch 256" in text  # paper (Table 3)
    assert "(default: quick)" in text and "(default: 0)" in text  # --profile, --seed
    assert "harness fields" in text  # --set says where its fields are listed
    grid = _commands()["grid"].format_help()
    assert "(default: local)" in grid and "(default: 120.0)" in grid


def test_fields_lists_every_run_config_field_with_its_default(
        capsys: pytest.CaptureFixture) -> None:
    from harness_cli.main import main

    assert main(["fields", "--profile", "quick"]) == 0
    out = capsys.readouterr().out
    for name in RunConfig.model_fields:
        assert f"\n{name} = " in f"\n{out}", name
    assert "episodes = 200\n" in out and "max_steps = 30\n" in out  # the quick budget
    assert "MAX_EPISODES" in out  # the field's description
