"""Learners: each stacks K members of one algorithm (see
:class:`~harness.training.algos.base.Learner`)."""

from __future__ import annotations

from harness.training.algos.base import SHARED_FIELDS, Learner
from harness.training.algos.ddpg import DDPG
from harness.training.algos.sac import SAC
from harness.training.algos.td3 import TD3

LEARNERS: dict[str, type[Learner]] = {"ddpg": DDPG, "td3": TD3, "sac": SAC}

__all__ = ["LEARNERS", "SHARED_FIELDS", "Learner"]
