"""The harness: a run's config (``config``), the MLflow contract (``contract``) and four
rooms: ``training`` (one population of runs), ``grids`` (an ablation grid to runs),
``store`` (MLflow, exports) and ``health`` (the learner's health rules). The command
line is ``harness_cli``, above this package and ``reports``."""
