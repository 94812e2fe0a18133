"""The drive line of a joint fit (target T10, MODEL.md §8).

Each recorded trial-leg gets one scalar drive level; the two CPG drives follow it along a line
whose base and direction all trials share::

    (g_app5, g_app6) = origin + offset · n(θ) + level · d(θ),   d = (cos θ, sin θ), n = (−sin θ, cos θ)

``origin_ns`` is fixed (by default the published forward drives, 0.2095 / 0.1000 nS). The
line's base is fitted only across the line (``offset_ns``): a shift along it is the same as
adding a constant to every trial's level, so fitting it too would leave the fit one direction
that the data cannot fix. ``angle_deg`` is the line's direction (0° = only g_app5 changes).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from stickjax.model.fe import FECommands
from stickjax.model.schedules import Schedule

#: Published forward drives (Knops et al. 2013, Fig. 4): the default origin of the line (nS).
PUBLISHED_FORWARD_NS = (0.2095, 0.1000)


class DriveLine(eqx.Module):
    """One point on the shared drive line: the drives of one trial-leg.

    Attributes:
        origin_ns: fixed point of the line, ``(g_app5, g_app6)`` in nS, shape ``(2,)``.
        angle_deg: direction of the line (deg; 0 = along g_app5).
        offset_ns: shift of the line across its direction (nS).
        level_ns: position of this trial-leg along the line (nS; 0 = the base).
    """

    origin_ns: Array
    angle_deg: Array
    offset_ns: Array
    level_ns: Array

    def __init__(
        self,
        origin_ns: ArrayLike = PUBLISHED_FORWARD_NS,
        angle_deg: ArrayLike = 0.0,
        offset_ns: ArrayLike = 0.0,
        level_ns: ArrayLike = 0.0,
    ):
        self.origin_ns = jnp.asarray(origin_ns, float).reshape(2)
        self.angle_deg = jnp.asarray(angle_deg, float)
        self.offset_ns = jnp.asarray(offset_ns, float)
        self.level_ns = jnp.asarray(level_ns, float)

    def drives_ns(self) -> Array:
        """``(g_app5, g_app6)`` of this point (nS), shape ``(2,)``."""
        th = jnp.deg2rad(self.angle_deg)
        d = jnp.stack([jnp.cos(th), jnp.sin(th)])
        n = jnp.stack([-jnp.sin(th), jnp.cos(th)])
        return self.origin_ns + self.offset_ns * n + self.level_ns * d

    def commands(self) -> FECommands:
        """Constant FE commands at this point."""
        g = self.drives_ns()
        return FECommands(Schedule.constant(g[0]), Schedule.constant(g[1]))


def level_of(line: DriveLine, g_app5_ns: float, g_app6_ns: float) -> float:
    """The level (nS) of the point of ``line`` nearest to the drives ``(g_app5, g_app6)``."""
    th = jnp.deg2rad(line.angle_deg)
    d = jnp.stack([jnp.cos(th), jnp.sin(th)])
    return float(jnp.dot(jnp.asarray([g_app5_ns, g_app6_ns]) - line.origin_ns, d))


__all__ = ["PUBLISHED_FORWARD_NS", "DriveLine", "level_of"]
