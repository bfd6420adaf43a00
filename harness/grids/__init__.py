"""Grids: an ablation grid from its YAML to finished runs.

``grid`` (schema, validation, expansion into run specs), ``selection`` (``--study``,
``--where``), ``planning`` (what is done, what runs, in which population), ``launch``
(the driver), ``pools`` (the local process pool and Ray) and ``ownership`` (one owner
per configuration: the lock files). Nothing is imported here (a refusal stays fast).
"""
