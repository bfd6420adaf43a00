"""Extra grid axes: any hashed RunConfig field, or an env option as ``env.<name>``."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from harness.config import make_config
from harness.grids.grid import GridError, RunSpec, expand, grid_axis_fields, parse_grid
from harness_cli.main import main as _cli_main
from harness_cli.main import main as cli_main


def main_grid(argv: list[str]) -> int:
    """``harness grid ARGV`` through the console entry point."""
    return _cli_main(["grid", *argv])

GRIDS = Path(__file__).resolve().parent.parent / "ablations"


pytestmark = pytest.mark.usefixtures("fresh_home")  # a store that does not exist yet


def _grid(axes: dict | None = None, studies: dict | None = None,
          overrides: dict | None = None) -> dict:
    """A small grid (2 algos × 1 × 1 × 2 seeds) plus ``axes``, as YAML would give it."""
    data = {"name": "x", "profile": "smoke",
            "axes": {"algo": ["td3", "sac"], "strategy": ["dynamic"], "reward": ["all"],
                     "seed": [0, 1], **(axes or {})}}
    if studies is not None:
        data["studies"] = studies
    if overrides is not None:
        data["overrides"] = overrides
    return yaml.safe_load(yaml.safe_dump(data, sort_keys=False))


# --------------------------------------------------------------------------- expansion


def test_reading_axis_is_the_cartesian_product_in_axis_order() -> None:
    grid = parse_grid(_grid({"r_time_far": ["equation", "prose"]}))
    assert grid_axis_fields(grid) == ["r_time_far"]
    runs = expand(grid)
    assert [r.run_name for r in runs] == [
        "td3-dynamic-all-s0-r_time_far=equation", "td3-dynamic-all-s0-r_time_far=prose",
        "td3-dynamic-all-s1-r_time_far=equation", "td3-dynamic-all-s1-r_time_far=prose",
        "sac-dynamic-all-s0-r_time_far=equation", "sac-dynamic-all-s0-r_time_far=prose",
        "sac-dynamic-all-s1-r_time_far=equation", "sac-dynamic-all-s1-r_time_far=prose",
    ]
    assert [r.config.r_time_far for r in runs] == ["equation", "prose"] * 4
    assert [r.axis_values for r in runs[:2]] == [{"r_time_far": "equation"},
                                                 {"r_time_far": "prose"}]
    assert all(isinstance(r, RunSpec) and r.axes == ("r_time_far",) for r in runs)


def test_axis_at_its_default_is_the_run_without_the_axis() -> None:
    plain = expand(parse_grid(_grid()))
    with_axis = expand(parse_grid(_grid({"r_time_far": ["equation", "prose"]})))
    equation = [r for r in with_axis if r.config.r_time_far == "equation"]
    assert [r.config_hash for r in equation] == [r.config_hash for r in plain]
    assert [r.run_name for r in plain] == ["td3-dynamic-all-s0", "td3-dynamic-all-s1",
                                           "sac-dynamic-all-s0", "sac-dynamic-all-s1"]
    assert all(r.axis_values == {} for r in plain)
    assert len({r.config_hash for r in with_axis}) == 8


def test_any_field_and_env_option_as_axes_yaml_floats_included() -> None:
    # YAML reads 4e-4 as a string: RunConfig converts it like a float.
    grid = parse_grid(_grid({"lr": ["4e-4", 1.0e-3], "env.guide_gain": [0.3, 0.5]}))
    assert grid_axis_fields(grid) == ["lr", "env.guide_gain"]
    runs = expand(grid)
    assert len(runs) == 2 * 2 * 2 * 2
    first = runs[0]
    assert first.config.lr == 4e-4 and first.config.env_options == {"guide_gain": 0.3}
    assert first.run_name == "td3-dynamic-all-s0-lr=0.0004-env.guide_gain=0.3"
    assert first.axis_values == {"lr": "0.0004", "env.guide_gain": "0.3"}
    assert [(r.config.lr, r.config.env_options["guide_gain"]) for r in runs[:4]] == [
        (4e-4, 0.3), (4e-4, 0.5), (1e-3, 0.3), (1e-3, 0.5)]  # the last axis fastest
    assert first.config == make_config("td3", "smoke", seed=0, lr=4e-4,
                                       env_options={"guide_gain": 0.3})


def test_env_axis_merges_with_override_env_options() -> None:
    runs = expand(parse_grid(_grid({"env.guide_gain": [0.3]},
                                   overrides={"env_options": {"guide_damping": 0.1}})))
    assert all(r.config.env_options == {"guide_damping": 0.1, "guide_gain": 0.3} for r in runs)


def test_algo_only_axis_deduplicates_other_algorithms() -> None:
    runs = expand(parse_grid(_grid({"sac_alpha": ["fixed", "tuned"]})))
    assert [r.run_name for r in runs] == [
        "td3-dynamic-all-s0", "td3-dynamic-all-s1",
        "sac-dynamic-all-s0-sac_alpha=fixed", "sac-dynamic-all-s0-sac_alpha=tuned",
        "sac-dynamic-all-s1-sac_alpha=fixed", "sac-dynamic-all-s1-sac_alpha=tuned",
    ]
    assert runs[0].axis_values == {}  # sac_alpha means nothing to TD3
    assert runs[3].axis_values == {"sac_alpha": "tuned"}


def test_studies_slice_extra_axes() -> None:
    data = _grid({"r_time_far": ["equation", "prose"], "lr": [4e-4, 1e-3]},
                 studies={"readings": {"lr": [4e-4]}, "lr": {"r_time_far": ["equation"],
                                                             "algo": ["td3"]}})
    runs = expand(parse_grid(data))
    got = {(r.config.algo, r.config.seed, r.config.r_time_far, r.config.lr): r.studies
           for r in runs}
    assert len(got) == len(runs) == 2 * 2 * 2 + 2  # readings 8, lr adds td3 × 1e-3 × 2 seeds
    assert got["td3", 0, "equation", 4e-4] == ("readings", "lr")
    assert got["sac", 1, "prose", 4e-4] == ("readings",)
    assert got["td3", 1, "equation", 1e-3] == ("lr",)


def test_combination_of_env_axes_that_only_work_together() -> None:
    runs = expand(parse_grid(_grid({"env.dt": [0.03], "env.physics_hz": [100]})))
    assert {tuple(r.config.env_options.items()) for r in runs} == {(("dt", 0.03),
                                                                   ("physics_hz", 100))}


def test_validation_builds_no_pybullet_world(monkeypatch: pytest.MonkeyPatch) -> None:
    import envs.sim

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("a PyBullet world was built while loading a grid")

    monkeypatch.setattr(envs.sim.Sim, "__init__", refuse)
    expand(parse_grid(_grid({"env.guide_gain": [0.3, 0.5]})))
    with pytest.raises(GridError, match=r"^axes\.env\.guide_gain\[1\]: guide_gain must be"):
        parse_grid(_grid({"env.guide_gain": [0.3, -0.5]}))


# --------------------------------------------------------------------------- malformed


BAD: list[tuple[str, dict, str]] = [
    ("bad-value", _grid({"lr": [4e-4, -1]}), "axes.lr[1]: Input should be greater than 0"),
    ("bad-literal", _grid({"r_time_far": ["equation", "proze"]}),
     "axes.r_time_far[1]: Input should be 'equation' or 'prose' (got 'proze')"),
    ("duplicate-after-conversion", _grid({"lr": [0.001, "1e-3"]}),
     "axes.lr[1]: duplicate value 0.001 (already at [0])"),
    ("empty", _grid({"lr": []}), "axes.lr: must not be empty"),
    ("not-a-list", _grid({"lr": 0.001}), "axes.lr: Input should be a valid list (got 0.001)"),
    ("unknown-field", _grid({"learning_rate": [0.1]}), "axes.learning_rate: unknown key"),
    ("unhashed-field", _grid({"threads": [1, 2]}),
     "axes.threads: does not change what a run computes"),
    ("profile-axis", _grid({"profile": ["quick"]}), "axes.profile: is set by the grid's profile"),
    ("env-options-axis", _grid({"env_options": [{}]}), "axes.env_options: give each env option"),
    ("bogus-env-option", _grid({"env.guide_gian": [0.3]}),
     "axes.env.guide_gian: unknown env option 'guide_gian'"),
    ("env-option-of-a-field", _grid({"env.max_steps": [5]}),
     "axes.env.max_steps: is set by the RunConfig field 'max_steps'; use axes.max_steps"),
    ("env-render-mode", _grid({"env.render_mode": ["rgb_array"]}),
     "axes.env.render_mode: is set by the harness"),
    ("bad-env-value", _grid({"env.guide_gain": [0.3, 0.0]}),
     "axes.env.guide_gain[1]: guide_gain must be a finite number > 0, got 0.0"),
    ("bad-env-type", _grid({"env.randomize_target": ["yes"]}),
     "axes.env.randomize_target[0]: randomize_target must be a bool, got 'yes'"),
    ("sac-odd-batch", _grid({"batch_size": [8, 9]}),
     "axes.batch_size[1]: batch_size: SAC needs an even batch, got 9"),
    ("bad-combination", _grid({"env.dt": [0.05, 0.03], "env.physics_hz": [240, 100]}),
     "axes: the combination algo=td3, strategy=dynamic, reward=all, seed=0, env.dt=0.03, "
     "env.physics_hz=240 is invalid: dt * physics_hz must be a whole number"),
    ("axis-also-overridden", _grid({"lr": [4e-4]}, overrides={"lr": 1e-3}),
     "overrides.lr: is on axes.lr; give it in one place"),
    ("env-axis-also-overridden",
     _grid({"env.guide_gain": [0.3]}, overrides={"env_options": {"guide_gain": 0.4}}),
     "overrides.env_options.guide_gain: is on axes.env.guide_gain; give it in one place"),
    ("bogus-env-override", _grid(overrides={"env_options": {"guide_gian": 0.4}}),
     "overrides.env_options.guide_gian: unknown env option 'guide_gian'"),
    ("sac-odd-batch-override", _grid(overrides={"batch_size": 9}),
     "overrides: batch_size: SAC needs an even batch, got 9"),
    ("study-off-extra-axis", _grid({"lr": [4e-4, 1e-3]}, studies={"a": {"lr": [2e-3]}}),
     "studies.a.lr[0]: 0.002 is not on axes.lr (0.0004, 0.001)"),
    ("study-on-missing-axis", _grid({"lr": [4e-4]}, studies={"a": {"hidden": [8]}}),
     "studies.a.hidden: is not an axis of this grid (algo, strategy, reward, seed, lr)"),
    ("study-unknown-key", _grid(studies={"a": {"hiden": [8]}}), "studies.a.hiden: unknown key"),
]


@pytest.mark.parametrize("data,fragment", [(d, f) for _, d, f in BAD], ids=[i for i, _, _ in BAD])
def test_malformed_axes_are_refused_before_mlflow(
    data: dict, fragment: str, tmp_path: Path, fresh_home: Path, capsys: pytest.CaptureFixture
) -> None:
    with pytest.raises(GridError, match=r"^<x>: "):
        parse_grid(data, "<x>")
    path = tmp_path / "x.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    for call in (lambda: main_grid([str(path)]), lambda: main_grid([str(path), "--dry-run"]),
                 lambda: cli_main(["grid", str(path), "--workers", "2"])):
        assert call() == 2
        out, err = capsys.readouterr()
        lines = err.splitlines()
        assert len(lines) == 1, err
        assert lines[0].startswith(f"error: {path}: {fragment}"), lines[0]
        assert out == ""
    assert not fresh_home.exists()  # no sqlite db, no artifacts, no checkpoints
