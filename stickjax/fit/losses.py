"""Differentiable losses on FE-system trajectories (built from the smooth observables)."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array

from stickjax.analysis.observables import (
    first_rise_ms,
    period_or_window_ms,
    smooth_flexing_share_of_moving,
    smooth_flexion_time_fraction,
    smooth_period_ms,
    smooth_range_deg,
    upward_midpoint_crossings,
)
from stickjax.analysis.trial_leg import rise_aligned_cycle  # noqa: F401  (its home; fit.losses.rise_aligned_cycle stays)
from stickjax.solve.trajectory import Trajectory


class FEGaitMetrics(eqx.Module):
    """Smooth gait metrics of the FTi joint over the steady window."""

    period_ms: Array
    flexion_time_fraction: Array
    fti_min_deg: Array
    fti_max_deg: Array


def smooth_fe_metrics(
    trajectory: Trajectory, transient_ms: float, dt_ms: float, speed_scale_deg_s: float = 5.0
) -> FEGaitMetrics:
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
        flexion_time_fraction=smooth_flexion_time_fraction(omega, mask, speed_scale_deg_s),
        fti_min_deg=lo,
        fti_max_deg=hi,
    )


def squared_error(value: Array, target: float, scale: float) -> Array:
    """``((value − target)/scale)²``: scale is the error that counts as one unit of loss."""
    return jnp.square((value - target) / scale)


def hinge_below(value: Array, bound: float, scale: float) -> Array:
    """Penalty ``(max(0, bound − value)/scale)²`` for a lower bound."""
    return jnp.square(jnp.maximum(bound - value, 0.0) / scale)


# ---------------------------------------------------------------------------------------------
# Losses against recorded gait (used by :func:`stickjax.fit`).


def model_cycle_deg(
    trajectory: Trajectory,
    transient_ms: float,
    period_ms: Array,
    n_bins: int,
    n_cycles: int,
    n_used: Array | None = None,
) -> Array:
    """Mean γ cycle (deg) on ``n_bins`` phases, folded with ``period_ms`` over ``n_cycles``
    cycles (only the first ``n_used`` of them, where given: a batch of trials shares the static
    ``n_cycles`` while each folds over as many cycles as its own period allows).

    Phase 0 is the first upward midpoint crossing of γ after ``transient_ms`` (the mid-point of
    the rise, a sharp event), so the cycle is aligned like :func:`rise_aligned_cycle`.
    Differentiable in the trajectory and in ``period_ms`` (linear interpolation between saved
    samples and through the crossing time).
    """
    mask = (trajectory.ts_ms >= transient_ms).astype(trajectory.ts_ms.dtype)
    t0 = first_rise_ms(trajectory.ts_ms, trajectory.fti_deg, mask)
    t0 = jnp.where(jnp.isfinite(t0), t0, transient_ms)
    phase = jnp.arange(n_bins) / n_bins
    times = t0 + (phase[None, :] + jnp.arange(n_cycles)[:, None]) * period_ms
    cycles = jnp.interp(times.reshape(-1), trajectory.ts_ms, trajectory.fti_deg).reshape(n_cycles, n_bins)
    if n_used is None:
        return jnp.mean(cycles, axis=0)
    w = (jnp.arange(n_cycles) < n_used).astype(cycles.dtype)
    return jnp.sum(w[:, None] * cycles, axis=0) / jnp.sum(w)


def waveform_error(cycle_deg: Array, target_deg: Array) -> Array:
    """Mean squared difference (deg²) of two rise-aligned cycles on the same phase grid."""
    return jnp.mean(jnp.square(cycle_deg - target_deg))


def savgol_velocity_deg_s(angle_deg: Array, dt_ms: float, window_ms: float) -> tuple[Array, Array]:
    """dγ/dt (deg/s) by the Savitzky–Golay quadratic of :func:`stickjax.analysis.steps.segment_steps`, as
    a (differentiable) convolution; returns the velocity and a mask of the samples at least half
    a window from both ends (where the estimate is valid)."""
    from scipy.signal import savgol_coeffs

    n = int(round(window_ms / dt_ms)) // 2 * 2 + 1
    n = max(n, 5)
    kernel = jnp.asarray(savgol_coeffs(n, 2, deriv=1, delta=dt_ms, use="conv"))
    v = jnp.convolve(angle_deg, kernel, mode="same") * 1000.0
    idx = jnp.arange(angle_deg.shape[0])
    valid = (idx >= n // 2) & (idx < angle_deg.shape[0] - n // 2)
    return v, valid


class FitGaitMetrics(eqx.Module):
    """Smooth FTi gait metrics with the definitions used against recorded data (T10)."""

    period_ms: Array
    flexing_fraction: Array
    fti_min_deg: Array
    fti_max_deg: Array


def fit_gait_metrics(
    trajectory: Trajectory,
    transient_ms: float,
    dt_ms: float,
    hold_speed_deg_s: float = 10.0,
    speed_scale_deg_s: float = 1.0,
    range_temperature_deg: float = 0.1,
    velocity_window_ms: float = 40.0,
) -> FitGaitMetrics:
    """The metrics a fit to recorded data matches: soft γ range, smooth *flexing* fraction
    (dead band ``hold_speed_deg_s``, :func:`~stickjax.analysis.observables.smooth_flexing_share_of_moving`), and
    the midpoint-crossing period
    (:func:`~stickjax.analysis.observables.crossing_period_ms`; unlike the total-variation period it stays
    exact when γ overshoots). Where the run stops oscillating the period is the window's length
    (:func:`~stickjax.analysis.observables.period_or_window_ms`), so the loss stays finite there."""
    mask = (trajectory.ts_ms >= transient_ms).astype(trajectory.ts_ms.dtype)
    gamma = trajectory.fti_deg
    lo, hi = smooth_range_deg(gamma, mask, range_temperature_deg)
    velocity, valid = savgol_velocity_deg_s(gamma, dt_ms, velocity_window_ms)
    # The flexing fraction counts whole cycles only (first to last upward midpoint crossing), as
    # the step segmentation of recorded data does; the window edges carry no gradient.
    cross, t_cross, _, _ = upward_midpoint_crossings(trajectory.ts_ms, gamma, mask)
    first = jnp.min(jnp.where(cross, t_cross, jnp.inf))
    last = jnp.max(jnp.where(cross, t_cross, -jnp.inf))
    ts = trajectory.ts_ms
    whole = jax.lax.stop_gradient(((ts >= first) & (ts < last)).astype(ts.dtype))
    whole = jnp.where(last > first, whole, mask)  # fewer than two crossings: the whole window
    return FitGaitMetrics(
        period_ms=period_or_window_ms(trajectory.ts_ms, gamma, mask),
        flexing_fraction=smooth_flexing_share_of_moving(velocity, whole * valid, hold_speed_deg_s, speed_scale_deg_s),
        fti_min_deg=lo,
        fti_max_deg=hi,
    )


class GaitTargets(eqx.Module):
    """What a fit matches: medians over the steps of recorded trials (see
    :func:`stickjax.analysis.steps.summarize_steps`) and their phase-averaged γ cycle, re-phased by
    :func:`rise_aligned_cycle`."""

    period_ms: Array
    flexing_fraction: Array
    fti_min_deg: Array
    fti_max_deg: Array
    cycle_deg: Array  # mean γ cycle, phase 0 = upward midpoint crossing, shape (n_bins,)


class LossWeights(eqx.Module):
    """Weights of the loss terms and the error that counts as one unit of each.

    The angle-range term is ``((min − min*)/s)² + ((max − max*)/s)²``; the gait-phase terms are
    period and flexing fraction; the waveform term is the phase-aligned mean squared γ error
    over ``waveform_scale_deg²``.
    """

    angle_range: float = 1.0
    period: float = 1.0
    flexing_fraction: float = 1.0
    waveform: float = 1.0
    angle_scale_deg: float = 2.0
    period_scale_ms: float = 20.0
    flexing_scale: float = 0.02
    waveform_scale_deg: float = 1.0
    hold_speed_deg_s: float = 10.0  # dead band of the flexing fraction (slower = holding)
    flexing_speed_scale_deg_s: float = 1.0  # sigmoid width of the smooth flexing fraction
    range_temperature_deg: float = 0.1  # softness of the smooth γ min and max

    def __check_init__(self):
        scales = ("angle_scale_deg", "period_scale_ms", "flexing_scale", "waveform_scale_deg")
        widths = ("flexing_speed_scale_deg_s", "range_temperature_deg")
        bad = [k for k in scales + widths if not getattr(self, k) > 0]
        if bad:
            raise ValueError(f"{', '.join(bad)} must be > 0")
        negative = [
            f.name for f in dataclasses.fields(self) if f.name not in scales + widths and getattr(self, f.name) < 0
        ]
        if negative:
            raise ValueError(f"{', '.join(negative)} must be >= 0")


def gait_loss_terms(
    trajectory: Trajectory,
    target: GaitTargets,
    weights: LossWeights,
    transient_ms: float,
    dt_ms: float,
    n_cycles: int,
) -> dict[str, Array]:
    """Weighted loss terms of one run against one target: ``angle_range``, ``period``,
    ``flexing_fraction``, ``waveform``."""
    m = fit_gait_metrics(
        trajectory,
        transient_ms,
        dt_ms,
        weights.hold_speed_deg_s,
        weights.flexing_speed_scale_deg_s,
        weights.range_temperature_deg,
    )
    w = weights
    cycle = model_cycle_deg(trajectory, transient_ms, m.period_ms, target.cycle_deg.shape[0], n_cycles)
    return {
        "angle_range": w.angle_range
        * (
            squared_error(m.fti_min_deg, target.fti_min_deg, w.angle_scale_deg)
            + squared_error(m.fti_max_deg, target.fti_max_deg, w.angle_scale_deg)
        ),
        "period": w.period * squared_error(m.period_ms, target.period_ms, w.period_scale_ms),
        "flexing_fraction": w.flexing_fraction
        * squared_error(m.flexing_fraction, target.flexing_fraction, w.flexing_scale),
        "waveform": w.waveform * waveform_error(cycle, target.cycle_deg) / w.waveform_scale_deg**2,
    }
