"""Learners: each stacks K members of one algorithm (see
:class:`~harness.training.algos.base.Learner`); ``torchrl-*``: K members of a TorchRL
``LossModule`` (:mod:`harness.training.algos.torchrl_loss`)."""

from __future__ import annotations

# (adds torchrl-crossq and torchrl-redq to FACTORIES)
from harness.training.algos import torchrl_crossq, torchrl_redq  # noqa: F401
from harness.training.algos.base import SHARED_FIELDS, Learner
from harness.training.algos.ddpg import DDPG
from harness.training.algos.sac import SAC
from harness.training.algos.td3 import TD3
from harness.training.algos.torchrl_factories import FACTORIES
from harness.training.algos.torchrl_loss import learner_class

LEARNERS: dict[str, type[Learner]] = {"ddpg": DDPG, "td3": TD3, "sac": SAC,
                                      **{name: learner_class(name) for name in FACTORIES}}

__all__ = ["LEARNERS", "SHARED_FIELDS", "Learner"]
