"""RunConfig's field groups: every field in one group; what is not hashed and what the
members of a population share follow from the groups."""

from __future__ import annotations

import os

from harness.config import FIELD_GROUPS, MEMBER_SHARED, NOT_HASHED, RunConfig, make_config


def test_every_field_is_in_exactly_one_group() -> None:
    grouped = [f for fields in FIELD_GROUPS.values() for f in fields]
    assert sorted(grouped) == sorted(RunConfig.model_fields)  # none left out, none twice


def test_the_execution_group_is_what_the_hash_leaves_out() -> None:
    assert NOT_HASHED == set(FIELD_GROUPS["execution"])
    base = make_config("td3", "smoke")
    for field, value in {"device": "auto", "checkpoint_every": 7, "gif": True,
                         "threads": os.cpu_count() or 1}.items():
        assert make_config("td3", "smoke", **{field: value}).config_hash() == \
            base.config_hash(), field
    assert make_config("td3", "smoke", lr=1e-3).config_hash() != base.config_hash()


def test_the_shared_groups_are_the_fields_a_population_checks() -> None:
    from harness.training.algos.base import SHARED_FIELDS

    assert set(MEMBER_SHARED) == set(SHARED_FIELDS)
    assert not set(MEMBER_SHARED) & {*FIELD_GROUPS["run"], *FIELD_GROUPS["env"],
                                     *FIELD_GROUPS["exploration"]}


def test_more_than_one_update_a_step_is_refused_for_our_learners() -> None:
    """The loop makes one update a frame: asking for more must not silently get one."""
    import pytest

    from harness.config import make_config

    for algo in ("ddpg", "td3", "sac"):
        with pytest.raises(ValueError, match=rf"updates_per_step: {algo} makes one update an "
                           r"env step \(the paper's Algorithm 1\); got 2"):
            make_config(algo, "smoke", updates_per_step=2)
        assert make_config(algo, "smoke", updates_per_step=1).updates_per_step == 1
