"""The ``harness`` command line, above both ``harness`` and ``reports``.

:mod:`harness_cli.main` builds the parser (``python -m harness_cli``; the ``harness``
console script); each command lives in a module of its own that registers its
subparser. Nothing is imported here: a refused argument must stay fast
(``benchmarks/refusal_speed.py``).
"""
