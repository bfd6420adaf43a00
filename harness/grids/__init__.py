"""Grids: an ablation grid from its YAML to finished runs.

``grid`` (schema, validation, expansion into run specs), ``selection`` (``--study``,
``--where``), ``request`` (one invocation: the grid loaded, selected and its arguments
checked once), ``planning`` (what is done, what runs, in which population), ``launch``
(the driver) with ``run_loop`` (the jobs on the pool, the driver's stop), ``progress``
(the progress line), ``launch_texts`` (the plan, estimate and summary texts) and
``grid_run`` (the grid run in MLflow), ``pools`` (the local process pool and Ray) and
``ray_claims`` (a Ray cluster's claim registry; the lock files of one owner per
configuration are ``harness.ownership``, below the store and training). Nothing is
imported here (a refusal stays fast).
"""
