"""Differentiable losses on FE-system trajectories (built from the smooth observables)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from .observables import smooth_flexion_fraction, smooth_period_ms, smooth_range_deg
from .trajectory import Trajectory


class FEGaitMetrics(eqx.Module):
    """Smooth gait metrics of the FTi joint over the steady window."""

    period_ms: Array
    flexion_fraction: Array
    fti_min_deg: Array
    fti_max_deg: Array


def smooth_fe_metrics(trajectory: Trajectory, transient_ms: float, dt_ms: float) -> FEGaitMetrics:
    """Smooth period, flexion fraction and γ range after ``transient_ms``.

    Args:
        trajectory: a run saved on a uniform grid of spacing ``dt_ms`` (ms).
        transient_ms: samples before this time are ignored.
    """
    mask = (trajectory.ts_ms >= transient_ms).astype(trajectory.ts_ms.dtype)
    gamma, omega = trajectory.fti_deg, trajectory.fti_velocity_deg_s
    lo, hi = smooth_range_deg(gamma, mask)
    return FEGaitMetrics(
        period_ms=smooth_period_ms(gamma, omega, mask, dt_ms),
        flexion_fraction=smooth_flexion_fraction(omega, mask),
        fti_min_deg=lo,
        fti_max_deg=hi,
    )


def squared_error(value: Array, target: float, scale: float) -> Array:
    """``((value − target)/scale)²``: scale is the error that counts as one unit of loss."""
    return jnp.square((value - target) / scale)


def hinge_below(value: Array, bound: float, scale: float) -> Array:
    """Penalty ``(max(0, bound − value)/scale)²`` for a lower bound."""
    return jnp.square(jnp.maximum(bound - value, 0.0) / scale)
