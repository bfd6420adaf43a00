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


def interrupt_in(exc: BaseException) -> BaseException | None:
    """The :class:`Interrupted` or ``KeyboardInterrupt`` that ``exc`` is or that its
    chain holds (``__cause__``/``__context__``), else None: a library context manager
    that fails in its ``__exit__`` while the stop unwinds through it (TensorDict's
    ``to_module`` under TorchRL's vmapped critics does) raises its own error, and the
    stop is then only that error's context."""
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        if isinstance(cur, Interrupted | KeyboardInterrupt):
            return cur
        seen.add(id(cur))
        cur = cur.__cause__ or cur.__context__
    return None
