"""Dotted parameter paths into ``(model, commands)``, shared by :func:`stickjax.fit` and
:func:`stickjax.sweep`.

``commands.g_app5_ns`` addresses a constant command schedule's value; ``drive.level_ns`` (and
``drive.angle_deg``, ``drive.offset_ns``) a point on the drive line of a joint fit
(:class:`~stickjax.fit.drive.DriveLine`); any other path is a key of the parameter file, e.g.
``springs.k_extensor_extension`` or ``joint.viscosity_b_v_g_per_s`` (for the leg
``fe.springs.k_extensor_extension``: the leg's parameter file nests the FE system under ``fe``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from stickjax.fit.drive import DriveLine
from stickjax.model.fe import FECommands, FESystem
from stickjax.model.leg import Leg, LegCommands
from stickjax.model.schedules import Schedule
from stickjax.solve.settings import RunSettings


class Subject(eqx.Module):
    """What a fit or a sweep changes: the model and its (constant) commands.

    With a ``drive`` line, the line's point replaces the two drives of ``commands``.
    """

    model: FESystem | Leg
    commands: FECommands | LegCommands
    drive: DriveLine | None = None

    def effective_commands(self) -> FECommands | LegCommands:
        """The commands a run uses: the drive line's point where there is one (for the leg, its
        FE drives inside the leg's other commands)."""
        if self.drive is None:
            return self.commands
        drives = self.drive.commands()
        if isinstance(self.commands, LegCommands):
            return eqx.tree_at(
                lambda c: (c.g_app5_ns, c.g_app6_ns), self.commands, (drives.g_app5_ns, drives.g_app6_ns)
            )
        return drives

    def run(self, settings: RunSettings):
        """:func:`stickjax.simulate` of this model and these commands under ``settings``."""
        from stickjax.solve.simulate import simulate

        return simulate(self.model, self.effective_commands(), **settings.simulate_kwargs())


def locate(subject: Subject, path: str):
    """The array leaf at a dotted ``path``: ``commands.<name>`` is a command schedule's
    ``values``; any other path is a key of the parameter file (``springs.k_extensor_extension``)."""
    obj: Any = subject.model
    parts = path.split(".")
    if parts[0] == "commands":
        obj, parts = subject.commands, parts[1:]
    elif parts[0] == "drive":
        if subject.drive is None:
            raise ValueError(f"'{path}' needs a drive line (a joint fit's subject)")
        obj, parts = subject.drive, parts[1:]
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
    """:func:`locate`, checking that the leaf is a floating array."""
    obj = locate(subject, path)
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
    return eqx.tree_at(lambda s: [locate(s, p) for p in paths], subject, leaves)


__all__ = ["Subject", "get_values", "set_values", "locate"]
