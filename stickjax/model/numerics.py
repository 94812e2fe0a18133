"""Smooth, NaN-safe scalar functions used wherever gradients flow.

Every function here is finite with finite derivatives for every finite input:
no ``exp`` that can overflow (``jax.nn.sigmoid`` is evaluated in a stable form),
no 0/0 at removable singularities, no ``jnp.where`` with a NaN in the untaken branch.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike


def boltzmann(v_mv: ArrayLike, v_half_mv: ArrayLike, slope_mv: ArrayLike) -> Array:
    """Boltzmann steady-state ``1 / (1 + exp((v - v_half) / slope))``.

    A negative ``slope_mv`` gives an activation curve (rising with ``v``), a positive one an
    inactivation curve, the sign convention of Rybak/Daun-type models (``m∞: -40/-6`` means
    ``v_half = -40 mV, slope = -6 mV``).
    """
    return jax.nn.sigmoid(-(jnp.asarray(v_mv) - v_half_mv) / slope_mv)


def gate(x: ArrayLike, threshold: ArrayLike, width: ArrayLike) -> Array:
    """Smooth step that rises from 0 to 1 as ``x`` passes ``threshold``; ``width`` → 0 is Heaviside."""
    return jax.nn.sigmoid((jnp.asarray(x) - threshold) / width)


def tau_cosh(v_mv: ArrayLike, tau_max_ms: ArrayLike, v_half_mv: ArrayLike, k_mv: ArrayLike) -> Array:
    """Bell-shaped time constant ``tau_max / cosh((v - v_half)/k)`` in ms.

    Written as ``2 tau_max / (e^x + e^-x)`` with ``|x|`` clipped at 60 so neither exponential
    overflows in float32; the result is then ≥ 1e-26 tau_max and never zero.
    """
    x = jnp.clip((jnp.asarray(v_mv) - v_half_mv) / k_mv, -60.0, 60.0)
    return tau_max_ms / jnp.cosh(x)


def smooth_abs(x: ArrayLike, eps: ArrayLike) -> Array:
    """``sqrt(x² + eps²) - eps``: |x| with a continuous derivative at 0."""
    x = jnp.asarray(x)
    return jnp.sqrt(x * x + eps * eps) - eps


def softmax_smooth(x: Array, temperature: ArrayLike, axis: int = -1) -> Array:
    """Smooth maximum ``T · logsumexp(x / T)``; tends to ``max`` as ``T`` → 0."""
    return temperature * jax.nn.logsumexp(x / temperature, axis=axis)


def softmin_smooth(x: Array, temperature: ArrayLike, axis: int = -1) -> Array:
    """Smooth minimum ``-T · logsumexp(-x / T)``; tends to ``min`` as ``T`` → 0."""
    return -softmax_smooth(-x, temperature, axis=axis)


def finite_or_none(x: ArrayLike | None) -> float | None:
    """A finite number as a Python float, anything else (None, NaN, ±inf) as None.

    For JSON records, where a missing measure must read ``null``, not ``NaN``. Not for use
    inside traced code.
    """
    if x is None:
        return None
    value = float(x)  # type: ignore[arg-type]
    return value if math.isfinite(value) else None
