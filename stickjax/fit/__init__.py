"""Fitting and sweeping: dotted parameter addresses (:mod:`.param_paths`), reversible
constraints, the differentiable losses, :func:`~.fit.fit` and :func:`~.sweep.sweep`.

May import: :mod:`stickjax.model`, :mod:`stickjax.solve`, :mod:`stickjax.analysis` and from
:mod:`stickjax.io` only ``recordings`` and ``errors``. Nothing above it (mjx, app, ``io.schema``).

Note: ``stickjax.fit`` as an attribute of the top-level package is the function
:func:`stickjax.fit`; import the modules with ``from stickjax.fit.losses import ...``.
"""
