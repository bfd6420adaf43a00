"""Run identity over everything committed: each exported run's config hashes to its id.

Every ``exports/<study>/<config_hash>/artifacts/config.yaml`` is the config a run trained
under; rebuilt as a :class:`RunConfig` today, it must hash to the folder's name and to the
manifest's entry. A change to the identity rule (a field added, a default moved, a reading
re-hashed) that would give a committed run a new id, and so retrain it or orphan its
export, fails here, naming the study and the run.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from harness.config import RunConfig

ROOT = Path(__file__).resolve().parents[1]
STUDIES = sorted(p.parent for p in (ROOT / "exports").glob("*/manifest.json"))


def _rehash(config_yaml: Path) -> str:
    return RunConfig(**yaml.safe_load(config_yaml.read_text())).config_hash()


def test_every_committed_study_is_covered() -> None:
    assert len(STUDIES) >= 8, [s.name for s in STUDIES]


@pytest.mark.parametrize("study", STUDIES, ids=[s.name for s in STUDIES])
def test_every_exported_config_hashes_to_its_run(study: Path) -> None:
    manifest = json.loads((study / "manifest.json").read_text())
    wrong = []
    for entry in manifest["runs"]:
        config = study / entry["config_hash"] / "artifacts" / "config.yaml"
        got = _rehash(config)
        if got != entry["config_hash"]:
            wrong.append(f"{entry['run_name']}: {entry['config_hash']} -> {got}")
    assert not wrong, f"{study.name}: {len(wrong)} of {len(manifest['runs'])} runs: {wrong[:3]}"
    assert len(manifest["runs"]) > 0


def test_a_moved_default_would_be_caught(tmp_path: Path) -> None:
    study = STUDIES[0]
    entry = json.loads((study / "manifest.json").read_text())["runs"][0]
    fields = yaml.safe_load((study / entry["config_hash"] / "artifacts/config.yaml").read_text())
    fields["gamma"] = 0.98  # what a moved default would make of the stored config
    edited = tmp_path / "config.yaml"
    edited.write_text(yaml.safe_dump(fields))
    assert _rehash(edited) != entry["config_hash"]


@pytest.mark.parametrize("options", [{"arm": "dynamic"}, {"physics_hz": 240}, {}],
                         ids=["arm", "physics_hz", "empty"])
def test_an_env_option_at_its_default_hashes_as_left_out(options: dict) -> None:
    from harness.config import make_config

    plain = make_config("td3", "standard", seed=0)
    assert make_config("td3", "standard", seed=0,
                       env_options=options).config_hash() == plain.config_hash()
    off = make_config("td3", "standard", seed=0, env_options={"arm": "kinematic"})
    assert off.config_hash() != plain.config_hash()
