"""The store: MLflow tracking and what is kept of runs.

``tracking`` is the writer's import surface over ``client`` (the patient client,
experiments), ``runs`` (listing, status, orphans; ``liveness``), ``commit``, ``grid_run``,
``ui_links``, ``run_tracker`` (``RunTracker``) and ``restore``; ``patient`` (a locked
store waited out), ``storage`` (a store that cannot be written, said in one line),
``archive`` and ``manifest`` (exports and imports of runs) and ``fingerprint`` (the
training code's hash tag). Nothing is imported here (a refusal stays fast).
"""
