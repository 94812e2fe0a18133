"""The measurement model of a joint fit (issue 33, variant b): how the recorded FTi angle relates
to the model's joint angle γ, per leg.

A marker-based angle is not the joint's true angle: the markers sit off the joint's axis, and
the video is a projection. With ``JointSpec(per_leg=MEASUREMENT)`` each leg (LM, RM) gets its
own offset and gain, shared by every trial-leg of that leg::

    γ_recorded ≈ PIVOT_DEG + gain · (γ_model − PIVOT_DEG) + offset_deg

The model's γ is mapped onto the recording's scale before it is compared with it, in the
angle's values only: the γ minimum, maximum and phase-averaged cycle. Timing (the period, the
flexing fraction, the gait phases) does not depend on the gain or the offset. The pivot is a
fixed angle near the middle of the recorded range, so that the gain does not move the offset's
meaning.

The residuals are written on the model's side, so that the recording's bootstrap scales stay
what they are: ``(PIVOT + g (m − PIVOT) + o − t) / σ``. In the code this is done on the targets'
side, ``(m − t') / (σ / g)`` with ``t' = PIVOT + (t − o − PIVOT) / g``, which is the same number.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from stickjax.fit.constraints import Bounded, Constraint
from stickjax.fit.likelihood import TargetNoise, TrialData
from stickjax.fit.losses import GaitTargets

#: the recorded angle's offset from the model's γ, degrees (one per leg)
OFFSET = "measurement.offset_deg"
#: the recorded angle's gain about :data:`PIVOT_DEG` (one per leg, dimensionless)
GAIN = "measurement.gain"
#: the angle the gain scales about, degrees: near the middle of the recorded flat trials'
#: ranges (about 50–130°)
PIVOT_DEG = 90.0
#: variant b: both, in these bounds (an offset of ± 30° and a gain of 1/2 to 2 are generous for
#: marker placement; a value at a bound says the data want more)
MEASUREMENT: Mapping[str, Constraint] = {OFFSET: Bounded(-30.0, 30.0), GAIN: Bounded(0.5, 2.0)}
#: the values of the published structure (no measurement model): the start of every fit
NEUTRAL = {OFFSET: 0.0, GAIN: 1.0}


def leg_of(label: str) -> str:
    """The leg of a trial-leg label (``Animal12_110415_00_32:LM`` → ``LM``; a synthetic
    trial's ``… (synthetic)`` suffix is no part of it)."""
    if ":" not in label:
        raise ValueError(f"trial-leg label {label!r} names no leg (expected '<trial>:<leg>')")
    return label.rsplit(":", 1)[1].split()[0]


def legs_of(data: Sequence[TrialData]) -> tuple[tuple[str, ...], np.ndarray]:
    """The legs the trial-legs ``data`` come from, sorted, and each trial-leg's index into them."""
    names = [leg_of(d.label) for d in data]
    legs = tuple(sorted(set(names)))
    return legs, np.asarray([legs.index(n) for n in names], np.int32)


def check_per_leg(per_leg: Mapping[str, Constraint]) -> None:
    """Raise ``ValueError`` for a per-leg path other than the measurement model's."""
    stray = sorted(set(per_leg) - set(MEASUREMENT))
    if stray:
        raise ValueError(
            f"{', '.join(stray)}: only the measurement model ({OFFSET}, {GAIN}) is per leg; per-leg "
            "mechanics are not built yet"
        )


def targets_on_model_scale(
    targets: GaitTargets, noise: TargetNoise, offset_deg: Array, gain: Array
) -> tuple[GaitTargets, TargetNoise]:
    """One trial-leg's targets and scales mapped onto the model's angle (the module docstring):
    ``t' = PIVOT + (t − offset − PIVOT) / gain`` and ``σ' = σ / gain`` for the γ minimum, maximum
    and cycle; the rest unchanged."""
    back = lambda t: PIVOT_DEG + (t - offset_deg - PIVOT_DEG) / gain  # noqa: E731
    t = GaitTargets(
        period_ms=targets.period_ms,
        flexing_fraction=targets.flexing_fraction,
        fti_min_deg=back(targets.fti_min_deg),
        fti_max_deg=back(targets.fti_max_deg),
        cycle_deg=back(targets.cycle_deg),
    )
    n = TargetNoise(
        period_ms=noise.period_ms,
        flexing_fraction=noise.flexing_fraction,
        fti_min_deg=noise.fti_min_deg / gain,
        fti_max_deg=noise.fti_max_deg / gain,
        cycle_deg=noise.cycle_deg / gain,
        waveform_n_eff=noise.waveform_n_eff,
    )
    return t, n


def per_trial_measurement(values: Mapping[str, Array], index: Array) -> tuple[Array, Array]:
    """Each trial-leg's (offset, gain) from the per-leg ``values`` (absent: the neutral ones)."""
    n = index.shape[0]
    offset = values[OFFSET][index] if OFFSET in values else jnp.full((n,), NEUTRAL[OFFSET])
    gain = values[GAIN][index] if GAIN in values else jnp.full((n,), NEUTRAL[GAIN])
    return offset, gain


def leg_measurement(per_leg: Mapping[str, Mapping[str, float]], label: str) -> tuple[float, float] | None:
    """The (offset_deg, gain) of the leg of trial-leg ``label`` in a fit record's ``per_leg``
    (``None`` when the fit had no measurement model; the neutral value of a path it left out).

    Raises:
        ValueError: the fit has a measurement model but fitted no trial-leg of this leg.
    """
    if not per_leg:
        return None
    leg = leg_of(label)
    missing = [p for p, legs in per_leg.items() if leg not in legs]
    if missing:
        fitted = sorted({k for legs in per_leg.values() for k in legs})
        raise ValueError(
            f"{label}: the fit's measurement model has no value for leg {leg} (it fitted legs {', '.join(fitted)})"
        )
    return (
        float(per_leg[OFFSET][leg]) if OFFSET in per_leg else NEUTRAL[OFFSET],
        float(per_leg[GAIN][leg]) if GAIN in per_leg else NEUTRAL[GAIN],
    )


def on_recording_angle(gamma_deg: np.ndarray, measurement: tuple[float, float] | None) -> np.ndarray:
    """The model's γ (degrees) on the recording's scale: ``PIVOT + gain (γ − PIVOT) + offset``
    (unchanged for ``None``)."""
    if measurement is None:
        return np.asarray(gamma_deg)
    offset, gain = measurement
    return PIVOT_DEG + gain * (np.asarray(gamma_deg) - PIVOT_DEG) + offset


__all__ = [
    "GAIN",
    "MEASUREMENT",
    "NEUTRAL",
    "OFFSET",
    "PIVOT_DEG",
    "check_per_leg",
    "leg_measurement",
    "leg_of",
    "legs_of",
    "on_recording_angle",
    "targets_on_model_scale",
    "per_trial_measurement",
]
