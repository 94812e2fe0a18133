"""The edge where files become objects.

* ``errors``: :class:`~.errors.ConfigError` and :class:`~.errors.DataError`.
* ``recordings``: loading and checking recorded trials (no analysis). Imports nothing of
  stickjax but ``errors``.
* ``params``: parameter files with per-value provenance (a closed vocabulary). Imports only
  :mod:`stickjax.model` and ``errors``.
* ``overrides``: ``--set key=value`` on a parsed job file.
* ``schema``: the one validated (pydantic) schema of every job file — scenario, fit, sweep and
  replay — turned into the option objects of :mod:`stickjax.solve`, :mod:`stickjax.fit` and
  :mod:`stickjax.mjx`. It sits above those layers; ``job_files`` turns a validated file into job objects. Only
  :mod:`stickjax.app` (and the lazy ``stickjax.load_scenario``) import these two.

This ``__init__`` imports nothing, so the lower layers can use ``recordings`` and ``params``
without pulling in the schema.
"""
