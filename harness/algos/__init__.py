"""Learners: each stacks K members of one algorithm (see :class:`~harness.algos.base.Learner`)."""

from __future__ import annotations

from harness.algos.base import SHARED_FIELDS, Learner
from harness.algos.ddpg import DDPG
from harness.algos.sac import SAC
from harness.algos.td3 import TD3

LEARNERS: dict[str, type[Learner]] = {"ddpg": DDPG, "td3": TD3, "sac": SAC}

__all__ = ["LEARNERS", "SHARED_FIELDS", "Learner"]
