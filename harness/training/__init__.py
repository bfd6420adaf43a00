"""Training: one population of runs from its configs to MLflow.

The runner (``runner``: ``train_population``, ``train``) drives the ``trainer`` over the
stacked members (``ensemble``, ``algos``) in their envs (``population_env``,
``env_adapter``; the id lookup is ``harness.env_registry``, below the config), with
exploration, the replay buffer, evaluation, onset detection, the per-episode
``recorder`` and the ``checkpoint``; ``peers`` runs stable-baselines3 under the same
protocol. Nothing is imported here (a refusal stays fast).
"""
