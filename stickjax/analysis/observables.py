"""Gait observables of a joint-angle trace: exact versions for reporting, smooth ones for losses.

Exact (NumPy, on saved samples):
    :func:`cycle_onsets_ms`, :func:`step_period_ms`, :func:`flexion_fraction`,
    :func:`cycle_extrema_deg`, :func:`spike_times_ms`, :func:`burst_onsets_ms`.
Smooth (JAX, differentiable; tested against the exact ones in ``tests/test_observables.py``):
    :func:`smooth_flexion_time_fraction`, :func:`smooth_period_ms`, :func:`smooth_range_deg`.

"Flexion" of the FTi joint is the part of the cycle in which γ increases (γ̇ > 0); a cycle
starts at an upward crossing of γ through the middle of its range.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from stickjax.model.numerics import smooth_abs


def _crossings_up(t: np.ndarray, x: np.ndarray, level: float) -> np.ndarray:
    """Linearly interpolated times where ``x`` crosses ``level`` upwards."""
    below = x[:-1] < level
    above = x[1:] >= level
    idx = np.nonzero(below & above)[0]
    frac = (level - x[idx]) / (x[idx + 1] - x[idx])
    return t[idx] + frac * (t[idx + 1] - t[idx])


def cycle_onsets_ms(t_ms: ArrayLike, angle_deg: ArrayLike, min_amplitude_deg: float = 5.0) -> np.ndarray:
    """Upward crossings of the range midpoint (ms); empty when the angle moves less than
    ``min_amplitude_deg`` (a stationary joint has no cycles)."""
    t, x = np.asarray(t_ms, float), np.asarray(angle_deg, float)
    lo, hi = np.min(x), np.max(x)
    if hi - lo < min_amplitude_deg:
        return np.zeros(0)
    return _crossings_up(t, x, 0.5 * (lo + hi))


def step_period_ms(t_ms: ArrayLike, angle_deg: ArrayLike) -> float:
    """Mean cycle duration (ms); NaN with fewer than two cycle onsets."""
    onsets = cycle_onsets_ms(t_ms, angle_deg)
    return float(np.mean(np.diff(onsets))) if onsets.size >= 2 else float("nan")


def flexion_fraction(t_ms: ArrayLike, angle_deg: ArrayLike, velocity_deg_s: ArrayLike) -> float:
    """Share of whole cycles in which the angle increases (velocity > 0); NaN without a cycle."""
    t = np.asarray(t_ms, float)
    onsets = cycle_onsets_ms(t, angle_deg)
    if onsets.size < 2:
        return float("nan")
    inside = (t >= onsets[0]) & (t < onsets[-1])
    return float(np.mean(np.asarray(velocity_deg_s)[inside] > 0.0))


def cycle_extrema_deg(t_ms: ArrayLike, angle_deg: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Per-cycle minimum and maximum (deg) between consecutive cycle onsets."""
    t, x = np.asarray(t_ms, float), np.asarray(angle_deg, float)
    onsets = cycle_onsets_ms(t, x)
    mins, maxs = [], []
    for a, b in zip(onsets[:-1], onsets[1:]):
        seg = x[(t >= a) & (t < b)]
        if seg.size:
            mins.append(seg.min())
            maxs.append(seg.max())
    return np.asarray(mins), np.asarray(maxs)


def spike_times_ms(t_ms: ArrayLike, v_mv: ArrayLike, threshold_mv: float = -20.0) -> np.ndarray:
    """Upward crossings of ``threshold_mv`` by a spiking neuron's voltage (ms)."""
    return _crossings_up(np.asarray(t_ms, float), np.asarray(v_mv, float), threshold_mv)


def burst_onsets_ms(t_ms: ArrayLike, v_mv: ArrayLike, max_gap_ms: float = 50.0) -> np.ndarray:
    """First spike of each burst: a spike more than ``max_gap_ms`` after the previous one."""
    spikes = spike_times_ms(t_ms, v_mv)
    if spikes.size == 0:
        return spikes
    new = np.concatenate([[True], np.diff(spikes) > max_gap_ms])
    return spikes[new]


def movement_onsets_ms(t_ms: ArrayLike, velocity_deg_s: ArrayLike, min_speed_deg_s: float = 20.0) -> np.ndarray:
    """Starts of movement in the positive direction: last ``v ≤ 0 → v > 0`` crossing before the
    velocity exceeds ``min_speed_deg_s`` (so slow drifts at a plateau are not counted)."""
    t, v = np.asarray(t_ms, float), np.asarray(velocity_deg_s, float)
    fast = _crossings_up(t, v, min_speed_deg_s)
    zero = _crossings_up(t, v, 0.0)
    starts = []
    for tf in fast:
        before = zero[zero <= tf]
        if before.size and (not starts or before[-1] > starts[-1]):
            starts.append(before[-1])
    return np.asarray(starts)


# ---------------------------------------------------------------------------------------------
# Smooth versions. ``mask`` selects the steady samples (1 = use); all take uniformly spaced
# samples with spacing ``dt_ms``.


def flexion_time_fraction(velocity_deg_s: Array, mask: Array) -> Array:
    """Share of all masked samples in which the joint flexes (γ̇ > 0; holds count as time):
    what the sweeps report, and the limit of :func:`smooth_flexion_time_fraction`. T3's
    flexion fraction (:func:`flexion_fraction`) counts whole cycles only."""
    return jnp.sum(mask * (velocity_deg_s > 0)) / jnp.sum(mask)


def smooth_flexion_time_fraction(velocity_deg_s: Array, mask: Array, speed_scale_deg_s: ArrayLike = 5.0) -> Array:
    """Share of all steady time spent flexing (T3): mean of ``σ(γ̇ / scale)`` over the masked
    samples, → the exact share of γ̇ > 0 as scale → 0. Holds count as time (compare
    :func:`smooth_flexing_share_of_moving`, which leaves them out)."""
    p = jax.nn.sigmoid(velocity_deg_s / speed_scale_deg_s)
    return jnp.sum(p * mask) / jnp.sum(mask)


def smooth_range_deg(angle_deg: Array, mask: Array, temperature_deg: ArrayLike = 0.5) -> tuple[Array, Array]:
    """Smooth (min, max) of the masked samples.

    Soft-arg-max weighted means ``Σ x·softmax(±x/T)``: unlike ``T·logsumexp`` (whose bias grows
    with ``T·log(samples near the extreme)``, several degrees on a 1 ms grid) the error stays
    below about ``T`` and the result always lies inside the data range.
    """
    big = 1e3
    w_lo = jax.nn.softmax(-jnp.where(mask > 0, angle_deg, angle_deg + big) / temperature_deg)
    w_hi = jax.nn.softmax(jnp.where(mask > 0, angle_deg, angle_deg - big) / temperature_deg)
    return jnp.sum(w_lo * angle_deg), jnp.sum(w_hi * angle_deg)


def smooth_period_ms(
    angle_deg: Array,
    velocity_deg_s: Array,
    mask: Array,
    dt_ms: ArrayLike,
    temperature_deg: ArrayLike = 0.5,
    speed_eps_deg_s: ArrayLike = 1.0,
) -> Array:
    """Period from the total variation: each cycle travels ``2 (max − min)``, so
    ``T = 2 (max − min) · duration / ∫|γ̇| dt``. Exact for monotone half-cycles."""
    lo, hi = smooth_range_deg(angle_deg, mask, temperature_deg)
    duration_ms = jnp.sum(mask) * dt_ms
    travel_deg = jnp.sum(smooth_abs(velocity_deg_s, speed_eps_deg_s) * mask) * dt_ms / 1000.0
    return 2.0 * (hi - lo) * duration_ms / jnp.maximum(travel_deg, 1e-9)


def upward_midpoint_crossings(t_ms: Array, angle_deg: Array, mask: Array):
    """(crossing flags, interpolated times, min, max) of the masked samples."""
    keep = mask > 0
    lo = jnp.min(jnp.where(keep, angle_deg, jnp.inf))
    hi = jnp.max(jnp.where(keep, angle_deg, -jnp.inf))
    mid = 0.5 * (lo + hi)
    x0, x1 = angle_deg[:-1], angle_deg[1:]
    cross = keep[:-1] & keep[1:] & (x0 < mid) & (x1 >= mid)
    frac = (mid - x0) / jnp.where(cross, x1 - x0, 1.0)
    return cross, t_ms[:-1] + frac * (t_ms[1:] - t_ms[:-1]), lo, hi


def first_rise_ms(t_ms: Array, angle_deg: Array, mask: Array) -> Array:
    """Time (ms) of the first upward midpoint crossing of the masked samples (differentiable;
    +inf without one)."""
    cross, t_cross, _, _ = upward_midpoint_crossings(t_ms, angle_deg, mask)
    return jnp.min(jnp.where(cross, t_cross, jnp.inf))


def crossing_period_ms(t_ms: Array, angle_deg: Array, mask: Array, min_amplitude_deg: ArrayLike = 5.0) -> Array:
    """Mean cycle (ms) between the first and last upward midpoint crossings of the masked
    samples: the definition of :func:`step_period_ms`, in JAX.

    Differentiable almost everywhere (through the interpolated crossing times and the range);
    NaN when the angle does not oscillate (range below ``min_amplitude_deg`` or fewer than two
    crossings).
    """
    cross, t_cross, lo, hi = upward_midpoint_crossings(t_ms, angle_deg, mask)
    n = jnp.sum(cross)
    first = jnp.min(jnp.where(cross, t_cross, jnp.inf))
    last = jnp.max(jnp.where(cross, t_cross, -jnp.inf))
    oscillating = (hi - lo >= min_amplitude_deg) & (n >= 2)
    safe = jnp.where(oscillating, last - first, 1.0) / jnp.maximum(n - 1, 1)
    return jnp.where(oscillating, safe, jnp.nan)


def period_or_window_ms(t_ms: Array, angle_deg: Array, mask: Array, min_amplitude_deg: ArrayLike = 5.0) -> Array:
    """:func:`crossing_period_ms` where the angle oscillates, else the masked window's length
    (ms): finite everywhere, for a loss that must not fall off a cliff where a run stops
    oscillating.

    A run that does not oscillate within the window has a period at least as long as the
    window, so the fit's period residual stays finite and points back towards oscillation. The
    two are blended by a smoothstep in the γ range between ``min_amplitude_deg / 2`` and
    ``min_amplitude_deg``: above that the value is exactly :func:`crossing_period_ms`; below it,
    the window. With fewer than two crossings it is the window (the crossing period is then at
    most the window, so the change there is small).
    """
    cross, t_cross, lo, hi = upward_midpoint_crossings(t_ms, angle_deg, mask)
    n = jnp.sum(cross)
    first = jnp.min(jnp.where(cross, t_cross, jnp.inf))
    last = jnp.max(jnp.where(cross, t_cross, -jnp.inf))
    keep = mask > 0
    window = jnp.max(jnp.where(keep, t_ms, -jnp.inf)) - jnp.min(jnp.where(keep, t_ms, jnp.inf))
    crossing = jnp.where(n >= 2, last - first, window) / jnp.maximum(n - 1, 1)
    a = jnp.clip(2.0 * (hi - lo) / min_amplitude_deg - 1.0, 0.0, 1.0)  # 0 at half the amplitude, 1 at it
    w = jnp.where(n >= 2, a * a * (3.0 - 2.0 * a), 0.0)
    return w * crossing + (1.0 - w) * window


def smooth_flexing_share_of_moving(
    velocity_deg_s: Array, mask: Array, hold_speed_deg_s: ArrayLike = 10.0, speed_scale_deg_s: ArrayLike = 2.0
) -> Array:
    """Smooth flexing time / moving time (holds excluded): ``Σσ((γ̇ − v)/s) / (Σσ((γ̇ − v)/s) +
    Σσ((−γ̇ − v)/s))`` with dead band ``v`` and width ``s``; → the exact ratio of
    :func:`stickjax.analysis.steps.segment_steps` as ``s`` → 0."""
    flex = jnp.sum(jax.nn.sigmoid((velocity_deg_s - hold_speed_deg_s) / speed_scale_deg_s) * mask)
    ext = jnp.sum(jax.nn.sigmoid((-velocity_deg_s - hold_speed_deg_s) / speed_scale_deg_s) * mask)
    return flex / jnp.maximum(flex + ext, 1e-9)
