"""Integrating the model: :func:`~.simulate.simulate`, the integrators, the run settings and
the :class:`~.trajectory.Trajectory` with its named accessors.

May import: :mod:`stickjax.model`, diffrax. Nothing above it (analysis, fit, io, mjx, app).
"""
