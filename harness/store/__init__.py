"""The store: MLflow tracking and what is kept of runs.

``tracking`` (the client, experiments, runs, ``RunTracker``), ``patient`` (a locked
store waited out), ``archive`` and ``manifest`` (exports and imports of runs) and
``fingerprint`` (the training code's hash tag). Nothing is imported here (a refusal
stays fast).
"""
