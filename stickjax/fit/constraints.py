"""Reversible constraints: how a fit trains a value in free (unconstrained) coordinates.

:class:`Positive` trains ``log x``; :class:`Bounded` trains ``logit`` of the value's position in
its interval; :class:`Unbounded` trains the value itself. ``from_free(to_free(x)) == x``; ``check`` raises a ``ValueError`` naming the path.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Positive:
    """``x > 0`` trained as ``z = log x``: one optimiser step moves ``x`` by a relative amount."""

    def to_free(self, x):
        return jnp.log(x)

    def from_free(self, z):
        return jnp.exp(z)

    def check(self, path: str, x: np.ndarray) -> None:
        if np.any(~(x > 0)):
            raise ValueError(f"'{path}' must be > 0 to train with Positive(), got {x.tolist()}")


@dataclasses.dataclass(frozen=True)
class Bounded:
    """``lower < x < upper`` trained as ``z = logit((x − lower)/(upper − lower))``."""

    lower: float
    upper: float

    def __post_init__(self):
        if not self.lower < self.upper:
            raise ValueError(f"Bounded needs lower < upper, got {self.lower}, {self.upper}")

    def to_free(self, x):
        u = (x - self.lower) / (self.upper - self.lower)
        return jnp.log(u) - jnp.log1p(-u)

    def from_free(self, z):
        return self.lower + (self.upper - self.lower) * jax.nn.sigmoid(z)

    def check(self, path: str, x: np.ndarray) -> None:
        if np.any(~((x > self.lower) & (x < self.upper))):
            raise ValueError(f"'{path}' must lie in ({self.lower}, {self.upper}), got {x.tolist()}")


@dataclasses.dataclass(frozen=True)
class Unbounded:
    """A real value trained as itself (the standardised deviations η)."""

    def to_free(self, x):
        return jnp.asarray(x)

    def from_free(self, z):
        return z

    def check(self, path: str, x: np.ndarray) -> None:
        if not np.all(np.isfinite(x)):
            raise ValueError(f"'{path}' must be finite, got {np.asarray(x).tolist()}")


Constraint = Positive | Bounded | Unbounded

__all__ = ["Bounded", "Constraint", "Positive", "Unbounded"]
