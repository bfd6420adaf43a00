"""The stop signal as an exception, shared by the training loop and the worker pools.

Kept apart from :mod:`harness.training.runner` (which imports torch) so that a pool
worker can catch it before training has been imported.
"""

from __future__ import annotations


class Interrupted(BaseException):
    """SIGTERM/SIGINT arrived: running members end KILLED, the checkpoint kept.

    A BaseException, like KeyboardInterrupt: library code that catches ``Exception``
    (MLflow's store re-wraps errors) must not turn a stop into a failure.
    """
