"""Smooth gait-phase losses of the three-joint leg against recorded stance (target T10b).

Two gait phases and the duty factor, in the step cycle that starts at touchdown
(touchdown = 0), each with an exact counterpart in
:func:`stickjax.analysis.steps.gait_phases`:

* **flexion onset**: where the FTi starts to flex (the γ minimum of each γ cycle);
* **extension onset**: where it starts to extend (the γ maximum);
* **duty factor**: the share of the cycle in stance.

The model's stance is the leg's own state: the stance margin ``β_thrFE − β`` (deg) is positive
while the leg is down (:func:`stance_margin_deg`), the definition of
:func:`stickjax.fit.heldout.model_stance`. The recorded stance comes from the trial's gait file.

How the smooth versions are made (:func:`smooth_gait_phases`):

* **touchdowns** are the upward zero crossings of the stance margin, at times interpolated
  linearly between saved samples (differentiable in the run);
* **flexion and extension onsets** are a soft arg-min and soft arg-max of γ (temperature
  ``onset_temperature_deg``) inside each γ cycle between consecutive upward midpoint crossings
  (the cycles :func:`~stickjax.analysis.observables.crossing_period_ms` counts);
* each set of event times becomes a mean phase vector ``⟨exp(2πi t/P)⟩`` with the run's
  period ``P``; an onset's phase after touchdown is the angle of ``z_onset · conj(z_touchdown)``;
* the **duty factor** is the mean of ``σ(margin/stance_gate_deg)`` over whole touchdown cycles.

A phase error enters the likelihood as the chord between unit vectors,
``|u_model − u_recorded| / (2π σ)``: smooth on the circle, and ``≈ Δφ/σ`` for small errors.
The recorded targets' scales ``σ`` come from a bootstrap over the recording's steps, as the
other likelihood terms' do (:func:`recorded_phase_data`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from stickjax.analysis.observables import upward_midpoint_crossings
from stickjax.analysis.steps import Steps, circular_mean_phase
from stickjax.io.errors import DataError

#: Fewest steps with a touchdown a trial needs for gait-phase targets.
MIN_TOUCHDOWN_STEPS = 3
#: Lower bounds of the bootstrap scales (cycles; share of the cycle): quantisation guards.
PHASE_SCALE_FLOOR = 0.005
DUTY_SCALE_FLOOR = 0.005

TWO_PI = 2.0 * np.pi


class PhaseTargets(eqx.Module):
    """Gait phases of one trial-leg (cycles after touchdown; duty factor as a share)."""

    flexion_onset_phase: Array
    extension_onset_phase: Array
    duty_factor: Array

    def as_dict(self) -> dict[str, float]:
        """Plain floats by name (for records)."""
        return {k: float(getattr(self, k)) for k in ("flexion_onset_phase", "extension_onset_phase", "duty_factor")}


class SmoothPhases(eqx.Module):
    """A run's smooth gait phases: unit phase vectors ``(cos 2πφ, sin 2πφ)`` of the onsets after
    touchdown, and the duty factor."""

    flexion_onset: Array  # shape (2,)
    extension_onset: Array  # shape (2,)
    duty_factor: Array

    def phases(self) -> PhaseTargets:
        """The phases in cycles, in ``[0, 1)`` (for reports; the losses use the vectors)."""
        angle = lambda u: jnp.mod(jnp.arctan2(u[1], u[0]) / TWO_PI, 1.0)  # noqa: E731
        return PhaseTargets(angle(self.flexion_onset), angle(self.extension_onset), self.duty_factor)


def has_stance(model) -> bool:
    """Whether the model has a stance phase (the leg does; the FE system does not)."""
    return hasattr(model, "coupling")


def stance_margin_deg(model, trajectory) -> Array | None:
    """``β_thrFE − β`` (deg) along a leg run, positive while the leg is down; ``None`` for the FE
    system, which has no stance."""
    if not has_stance(model):
        return None
    return model.coupling.beta_threshold_fe_deg - model.beta_deg(trajectory.ys)


def _unit(x: Array, y: Array) -> Array:
    """``(x, y)`` scaled to length 1, NaN-safe (gradient finite at 0)."""
    r = jnp.sqrt(x * x + y * y + 1e-12)
    return jnp.stack([x / r, y / r])


def _relative(z: Array, ref: Array) -> Array:
    """Phase vector of ``z`` relative to ``ref`` (``z · conj(ref)``), as a unit vector."""
    return _unit(z[0] * ref[0] + z[1] * ref[1], z[1] * ref[0] - z[0] * ref[1])


def _mean_vector(t_ms: Array, weight: Array, period_ms: Array) -> Array:
    theta = TWO_PI * t_ms / period_ms
    n = jnp.maximum(jnp.sum(weight), 1.0)
    return jnp.stack([jnp.sum(weight * jnp.cos(theta)), jnp.sum(weight * jnp.sin(theta))]) / n


def _soft_extremum_times(t_ms: Array, gamma_deg: Array, segment: Array, sign: float, temperature_deg: float):
    """Per segment (integer ids ``0 … n−1``), the soft arg-min (``sign = −1``) or arg-max
    (``+1``) time of γ."""
    n = t_ms.shape[0]
    score = sign * gamma_deg / temperature_deg
    top = jax.ops.segment_max(jax.lax.stop_gradient(score), segment, num_segments=n)
    w = jnp.exp(score - top[segment])
    total = jax.ops.segment_sum(w, segment, num_segments=n)
    tw = jax.ops.segment_sum(w * t_ms, segment, num_segments=n)
    return tw / jnp.maximum(total, 1e-300)


def smooth_gait_phases(
    t_ms: Array,
    gamma_deg: Array,
    stance_margin: Array,
    mask: Array,
    period_ms: Array,
    stance_gate_deg: float = 0.5,
    onset_temperature_deg: float = 0.05,
) -> SmoothPhases:
    """Smooth gait phases of a leg run (module docstring) over the masked samples.

    Args:
        t_ms: saved times (ms); gamma_deg: γ (deg); stance_margin: ``β_thrFE − β`` (deg).
        mask: 1 for the samples of the steady window.
        period_ms: the run's period (the γ crossing period, differentiable).
    """
    keep = mask > 0
    # Touchdowns: upward zero crossings of the stance margin, interpolated.
    m0, m1 = stance_margin[:-1], stance_margin[1:]
    td = keep[:-1] & keep[1:] & (m0 < 0) & (m1 >= 0)
    frac = -m0 / jnp.where(td, m1 - m0, 1.0)
    t_td = t_ms[:-1] + frac * (t_ms[1:] - t_ms[:-1])
    z_td = _mean_vector(jnp.where(td, t_td, 0.0), td.astype(t_ms.dtype), period_ms)
    # γ cycles between consecutive upward midpoint crossings; only whole ones count.
    cross, _, _, _ = upward_midpoint_crossings(t_ms, gamma_deg, mask)
    segment = jnp.concatenate([jnp.zeros(1, jnp.int32), jnp.cumsum(cross.astype(jnp.int32))])
    n_cross = jnp.sum(cross.astype(jnp.int32))
    ids = jnp.arange(t_ms.shape[0])
    whole = ((ids >= 1) & (ids < n_cross)).astype(t_ms.dtype)  # segment ids of whole cycles
    vectors = []
    for sign in (-1.0, 1.0):
        t_event = _soft_extremum_times(t_ms, gamma_deg, segment, sign, onset_temperature_deg)
        vectors.append(_relative(_mean_vector(jnp.where(whole > 0, t_event, 0.0), whole, period_ms), z_td))
    # Duty factor: the smooth stance share over whole touchdown cycles (window without gradient).
    first = jnp.min(jnp.where(td, t_td, jnp.inf))
    last = jnp.max(jnp.where(td, t_td, -jnp.inf))
    window = jax.lax.stop_gradient(((t_ms >= first) & (t_ms < last) & keep).astype(t_ms.dtype))
    window = jnp.where(last > first, window, mask)
    stance = jax.nn.sigmoid(stance_margin / stance_gate_deg)
    duty = jnp.sum(stance * window) / jnp.maximum(jnp.sum(window), 1.0)
    return SmoothPhases(vectors[0], vectors[1], duty)


def _target_vector(phase: Array) -> Array:
    return jnp.stack([jnp.cos(TWO_PI * phase), jnp.sin(TWO_PI * phase)])


def phase_residuals(model: SmoothPhases, target: PhaseTargets, noise: PhaseTargets) -> Array:
    """Weighted residuals of the gait phases (five: two per onset phase, one for the duty
    factor); ``½ Σ r²`` is their negative log-likelihood."""
    flex = (model.flexion_onset - _target_vector(target.flexion_onset_phase)) / (TWO_PI * noise.flexion_onset_phase)
    ext = (model.extension_onset - _target_vector(target.extension_onset_phase)) / (
        TWO_PI * noise.extension_onset_phase
    )
    duty = (model.duty_factor - target.duty_factor) / noise.duty_factor
    return jnp.concatenate([flex, ext, duty[None]])


def phase_terms(model: SmoothPhases, target: PhaseTargets, noise: PhaseTargets) -> dict[str, Array]:
    """The likelihood terms ``onset_phase`` (flexion and extension onsets) and ``duty_factor``."""
    r = phase_residuals(model, target, noise)
    return {"onset_phase": 0.5 * jnp.sum(jnp.square(r[:4])), "duty_factor": 0.5 * jnp.square(r[4])}


# ---------------------------------------------------------------------------------------------
# Recorded targets.


def _phase_statistics(steps: Steps, idx: np.ndarray) -> np.ndarray:
    td = steps.touchdown_phase[idx]
    duty = steps.stance_fraction[idx]
    duty = duty[np.isfinite(duty)]
    return np.asarray(
        [
            circular_mean_phase((-td) % 1.0),
            circular_mean_phase((steps.peak_phase[idx] - td) % 1.0),
            float(np.median(duty)) if duty.size else np.nan,
        ]
    )


def _circular_sd(phases: np.ndarray) -> float:
    """Circular standard deviation (cycles) of phases in cycles."""
    r = np.abs(np.mean(np.exp(2j * np.pi * phases)))
    return float(np.sqrt(-2.0 * np.log(max(r, 1e-12))) / TWO_PI)


def recorded_phase_data(label: str, steps: Steps, n_boot: int, seed: int) -> tuple[PhaseTargets, PhaseTargets]:
    """The recorded gait phases of ``steps`` (:func:`~stickjax.analysis.steps.gait_phases`) and
    their bootstrap scales over the steps.

    Raises:
        DataError: fewer than :data:`MIN_TOUCHDOWN_STEPS` steps have a touchdown (no stance flags,
            or a trial too short).
    """
    ok = np.isfinite(steps.touchdown_phase) & np.isfinite(steps.stance_fraction)
    if int(ok.sum()) < MIN_TOUCHDOWN_STEPS:
        raise DataError(
            f"{label}: {int(ok.sum())} steps with a touchdown, gait-phase terms need at least "
            f"{MIN_TOUCHDOWN_STEPS} (does the trial have a gait file with stance flags?)"
        )
    idx = np.nonzero(ok)[0]
    value = _phase_statistics(steps, idx)
    rng = np.random.default_rng(seed)
    draws = np.stack([_phase_statistics(steps, rng.choice(idx, idx.size)) for _ in range(n_boot)])
    scale = np.asarray(
        [
            max(_circular_sd(draws[:, 0]), PHASE_SCALE_FLOOR),
            max(_circular_sd(draws[:, 1]), PHASE_SCALE_FLOOR),
            max(float(np.std(draws[:, 2], ddof=1)), DUTY_SCALE_FLOOR),
        ]
    )
    f = lambda x: jnp.asarray(x, dtype=float)  # noqa: E731
    return PhaseTargets(*map(f, value)), PhaseTargets(*map(f, scale))


__all__ = [
    "DUTY_SCALE_FLOOR",
    "MIN_TOUCHDOWN_STEPS",
    "PHASE_SCALE_FLOOR",
    "PhaseTargets",
    "SmoothPhases",
    "phase_residuals",
    "phase_terms",
    "has_stance",
    "recorded_phase_data",
    "smooth_gait_phases",
    "stance_margin_deg",
]
