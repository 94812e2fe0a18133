"""Dotted parameter paths into ``(model, commands)``, shared by :func:`stickjax.fit` and
:func:`stickjax.sweep`.

``commands.g_app5_ns`` addresses a constant command schedule's value; any other path is a key
of the parameter file, e.g. ``springs.k_extensor_extension`` or ``joint.viscosity_b_v_g_per_s``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .fe_system import FECommands, FESystem
from .schedules import Schedule


class Subject(eqx.Module):
    """What a fit or a sweep changes: the model and its (constant) commands."""

    model: FESystem
    commands: FECommands

    def run(self, options: Any):
        """:func:`stickjax.simulate` with the run settings of a fit or sweep ``options``
        (``t_end_ms``, ``save_dt_ms``, ``rtol``, ``atol``, ``max_steps``, ``solver``)."""
        from .simulate import simulate

        return simulate(
            self.model,
            self.commands,
            t1_ms=options.t_end_ms,
            save_dt_ms=options.save_dt_ms,
            rtol=options.rtol,
            atol=options.atol,
            max_steps=options.max_steps,
            solver=options.solver,
        )


def _locate(subject: Subject, path: str):
    """The array leaf at a dotted ``path``: ``commands.<name>`` is a command schedule's
    ``values``; any other path is a key of the parameter file (``springs.k_extensor_extension``)."""
    obj: Any = subject.model
    parts = path.split(".")
    if parts[0] == "commands":
        obj, parts = subject.commands, parts[1:]
    for part in parts:
        if not hasattr(obj, part) or part.startswith("_"):
            raise ValueError(f"unknown parameter path '{path}' (no '{part}')")
        obj = getattr(obj, part)
    if isinstance(obj, Schedule):
        if hasattr(obj.values, "shape") and obj.values.shape[0] != 1:
            raise ValueError(f"'{path}' is a schedule with switches; only constant commands can be fitted")
        obj = obj.values
    return obj


def _resolve(subject: Subject, path: str):
    """:func:`_locate`, checking that the leaf is a floating array."""
    obj = _locate(subject, path)
    if not eqx.is_inexact_array(obj):
        raise ValueError(f"'{path}' is not an array parameter")
    return obj


def get_values(subject: Subject, paths: Sequence[str]) -> dict[str, np.ndarray]:
    """Current values of the parameters at ``paths``."""
    return {p: np.asarray(_resolve(subject, p)) for p in paths}


def set_values(subject: Subject, values: Mapping[str, Any]) -> Subject:
    """A copy of ``subject`` with the leaves at the given paths replaced (shapes kept)."""
    paths = list(values)
    leaves = [jnp.broadcast_to(jnp.asarray(values[p], float), _resolve(subject, p).shape) for p in paths]
    return eqx.tree_at(lambda s: [_locate(s, p) for p in paths], subject, leaves)


__all__ = ["Subject", "get_values", "set_values"]
