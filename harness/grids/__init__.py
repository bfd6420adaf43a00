"""Grids: an ablation grid from its YAML to finished runs.

``grid`` (schema, validation, expansion into run specs), ``selection`` (``--study``,
``--where``), ``planning`` (what is done, what runs, in which population), ``launch``
(the driver), ``pools`` (the local process pool and Ray) and ``ray_claims`` (a Ray
cluster's claim registry; the lock files of one owner per configuration are
``harness.ownership``, below the store and training). Nothing is imported here (a
refusal stays fast).
"""
