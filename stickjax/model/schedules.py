"""Piecewise-constant command schedules (g_sf, g_sb, g_app5, g_app6, freeze; MODEL.md section 5)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike


class Schedule(eqx.Module):
    """A command that holds ``values[i]`` on ``[times_ms[i-1], times_ms[i])``.

    ``values`` has one more entry than ``times_ms``; a constant command has no switch times.
    The switch times are returned by :meth:`jump_times_ms` so that :func:`stickjax.solve.simulate`
    can announce them to the step-size controller instead of stepping blindly over them.

    Attributes:
        times_ms: switch times, strictly increasing, shape ``(n,)``.
        values: command values, shape ``(n + 1,)``, units those of the command (e.g. nS).
    """

    times_ms: Array
    values: Array

    def __init__(self, values: ArrayLike, times_ms: ArrayLike = ()):
        times = np.asarray(times_ms, dtype=float).reshape(-1) if not isinstance(times_ms, jnp.ndarray) else times_ms
        vals = jnp.asarray(values, dtype=float).reshape(-1)
        if vals.shape[0] != jnp.shape(times)[0] + 1:
            raise ValueError(
                f"a schedule needs one more value than switch times; got {vals.shape[0]} values "
                f"and {jnp.shape(times)[0]} times"
            )
        if isinstance(times, np.ndarray):
            if np.any(~np.isfinite(times)):
                raise ValueError(f"schedule switch times must be finite, got {times.tolist()}")
            if np.any(np.diff(times) <= 0):
                raise ValueError(f"schedule switch times must increase strictly, got {times.tolist()}")
        self.times_ms = jnp.asarray(times, dtype=float)
        self.values = vals

    @classmethod
    def constant(cls, value: ArrayLike) -> Schedule:
        """A command that never changes."""
        return cls(jnp.reshape(jnp.asarray(value, dtype=float), (1,)))

    def __call__(self, t_ms: ArrayLike) -> Array:
        """The command value at time ``t_ms`` (right-continuous at the switch times).

        The index is the count of switch times at or before ``t_ms`` (``searchsorted`` with
        ``side="right"`` for strictly increasing times), written with comparisons and a sum:
        a schedule has few switch times, and ``searchsorted``'s default lowers to a ``scan``,
        which the numba and cuda backends cannot write out."""
        t = jnp.asarray(t_ms)
        index = jnp.sum(self.times_ms <= t[..., None], axis=-1)
        return self.values[index]

    def jump_times_ms(self) -> Array:
        """Switch times to announce to the solver."""
        return self.times_ms
