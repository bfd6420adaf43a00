"""Algorithm builders: each returns an :class:`~harness.algos.base.Algorithm`."""

from __future__ import annotations

from collections.abc import Callable

from harness.algos import ddpg, sac, td3
from harness.algos.base import Algorithm

BUILDERS: dict[str, Callable[..., Algorithm]] = {
    "ddpg": ddpg.build,
    "td3": td3.build,
    "sac": sac.build,
}

__all__ = ["Algorithm", "BUILDERS"]
