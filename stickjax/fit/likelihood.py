"""A loss that is a likelihood: Gaussian negative log-likelihood of a run given a recorded trial.

Each summary the fit matches — the median step period, flexing fraction, γ minimum and maximum,
and the phase-averaged γ cycle — is compared with the recording in units of its own sampling
error, estimated by a bootstrap over the recording's steps (:func:`trial_likelihood_data`): the
steps are drawn with replacement, the medians and the rise-aligned mean cycle are recomputed,
and each statistic's standard deviation over the draws is its scale. No scale is set by hand.

The negative log-likelihood of a run (:func:`nll_terms`, constants dropped) is::

    ½ Σ_scalar ((m − m*)/σ)²  +  ½ (n_eff / n_bins) Σ_bins ((c_b − c*_b)/σ_b)²

The cycle's bins are strongly correlated (neighbouring phases move together), so the waveform
term counts ``n_eff`` independent values, the participation ratio ``n_bins² / ‖R‖²_F`` of the
bootstrap correlation matrix ``R`` of the bins, rather than ``n_bins``.

With ``gait_phase = true`` (the leg only), two more terms compare the run's gait phases with
the recorded stance (target T10b, :mod:`stickjax.fit.gait_phase_loss`): ``onset_phase`` (the
flexion and extension onsets after touchdown) and ``duty_factor``, each in units of its own
bootstrap scale.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array
from pydantic import Field
from pydantic.dataclasses import dataclass

from stickjax.analysis.trial_leg import TrialLegSummary, as_summary, step_cycles
from stickjax.fit.gait_phase_loss import (
    PhaseTargets,
    phase_residuals,
    phase_terms,
    recorded_phase_data,
    smooth_gait_phases,
)
from stickjax.fit.losses import GaitTargets, fit_gait_metrics, model_cycle_deg
from stickjax.io.errors import DataError
from stickjax.io.recordings import RecordedTrial
from stickjax.solve.settings import STRICT
from stickjax.solve.trajectory import Trajectory

#: Fewest complete steps a trial needs for the bootstrap (and for a median to mean anything).
MIN_STEPS = 3
#: Lower bounds of the bootstrap scales: quantisation guards only (a bootstrap of a handful of
#: identical values would otherwise give 0). Each fit record says where one bound.
SCALE_FLOOR = {"fti_min_deg": 0.05, "fti_max_deg": 0.05, "cycle_deg": 0.05, "flexing_fraction": 0.002}


@dataclass(frozen=True, config=STRICT)
class LikelihoodSettings:
    """How recorded trials become likelihood data, and the smooth metrics of a run.

    ``hold_speed_deg_s``, ``flexing_speed_scale_deg_s`` and ``range_temperature_deg`` are those
    of :func:`stickjax.fit.losses.fit_gait_metrics`; ``n_boot`` draws of the steps (seeded by
    ``seed``) give the scales. ``gait_phase`` adds the gait-phase terms (the leg against the
    recorded stance, :mod:`stickjax.fit.gait_phase_loss`), with the stance gate's width
    ``stance_gate_deg`` (in β) and the onsets' soft arg-min temperature ``onset_temperature_deg``.
    """

    n_bins: Annotated[int, Field(ge=8)] = 50
    n_boot: Annotated[int, Field(ge=50)] = 1000
    seed: Annotated[int, Field(ge=0)] = 0
    step_threshold_deg: Annotated[float, Field(gt=0)] = 15.0
    hold_speed_deg_s: Annotated[float, Field(ge=0)] = 10.0
    flexing_speed_scale_deg_s: Annotated[float, Field(gt=0)] = 1.0
    range_temperature_deg: Annotated[float, Field(gt=0)] = 0.1
    gait_phase: bool = False
    stance_gate_deg: Annotated[float, Field(gt=0)] = 0.5
    onset_temperature_deg: Annotated[float, Field(gt=0)] = 0.05


class TargetNoise(eqx.Module):
    """Bootstrap standard errors of a trial's targets (same units as :class:`GaitTargets`) and
    the effective number of independent bins of its cycle."""

    period_ms: Array
    flexing_fraction: Array
    fti_min_deg: Array
    fti_max_deg: Array
    cycle_deg: Array  # per bin, shape (n_bins,)
    waveform_n_eff: Array


@dataclasses.dataclass(frozen=True)
class TrialData:
    """One recorded trial-leg as a fit sees it: its targets, their scales, and where they came
    from. ``condition`` is the recorded covariate (``flat``, ``stair 8 mm`` …)."""

    label: str
    targets: GaitTargets
    noise: TargetNoise
    n_steps: int
    condition: str
    floored: tuple[str, ...]  # scales raised to SCALE_FLOOR
    #: recorded gait phases and their scales (``gait_phase = true`` only)
    phases: tuple[PhaseTargets, PhaseTargets] | None = None

    def scales(self) -> dict[str, float | list[float]]:
        """The scales, for the fit record."""
        n = self.noise
        extra = {}
        if self.phases is not None:
            extra = {f"{k}_scale": float(v) for k, v in self.phases[1].as_dict().items()}
            extra |= {f"recorded_{k}": float(v) for k, v in self.phases[0].as_dict().items()}
        return {
            **extra,
            "period_ms": float(n.period_ms),
            "flexing_fraction": float(n.flexing_fraction),
            "fti_min_deg": float(n.fti_min_deg),
            "fti_max_deg": float(n.fti_max_deg),
            "cycle_deg_median": float(np.median(np.asarray(n.cycle_deg))),
            "waveform_n_eff": float(n.waveform_n_eff),
            "floored": list(self.floored),
        }


def condition_of(name: str) -> str:
    """The walkway of a Dürr-lab trial from its name (``Animal12_110415_24_27`` → ``stair 24 mm``)."""
    parts = name.split("_")
    if len(parts) >= 2 and parts[-2].isdigit():
        height = int(parts[-2])
        return "flat" if height == 0 else f"stair {height} mm"
    return "unknown"


def trial_likelihood_data(
    trial: RecordedTrial | TrialLegSummary, settings: LikelihoodSettings | None = None
) -> TrialData:
    """Targets of one trial-leg and their bootstrap scales, from its
    :class:`~stickjax.analysis.trial_leg.TrialLegSummary` (made here from a recording).

    Raises:
        DataError: the trial has fewer than :data:`MIN_STEPS` complete steps, or, with
            ``gait_phase``, too few steps with a touchdown (no stance flags).
    """
    s = settings or LikelihoodSettings()
    leg = as_summary(trial, s.step_threshold_deg, s.n_bins)
    steps = leg.steps
    if len(steps) < MIN_STEPS:
        raise DataError(
            f"{leg.label}: {len(steps)} complete steps found (threshold {s.step_threshold_deg:g}°), "
            f"a fit needs at least {MIN_STEPS}: the trial is too short for the step segmentation"
        )
    n = len(steps)
    scalars, cycle = leg.statistics(np.arange(n))
    boot = leg.bootstrap(s.n_boot, s.seed)
    sc, cycle_sd, n_eff = boot.scalars_sd, boot.cycle_sd_deg, boot.waveform_n_eff
    period_floor = leg.trial.dt_ms / np.sqrt(12.0)  # a period is known to one frame
    floors = np.asarray(
        [period_floor, SCALE_FLOOR["flexing_fraction"], SCALE_FLOOR["fti_min_deg"], SCALE_FLOOR["fti_max_deg"]]
    )
    names = ("period_ms", "flexing_fraction", "fti_min_deg", "fti_max_deg")
    floored = [k for k, v, f in zip(names, sc, floors) if not v >= f]
    if np.any(~(cycle_sd >= SCALE_FLOOR["cycle_deg"])):
        floored.append("cycle_deg")
    sc = np.maximum(np.nan_to_num(sc), floors)
    cycle_sd = np.maximum(np.nan_to_num(cycle_sd), SCALE_FLOOR["cycle_deg"])
    f = lambda x: jnp.asarray(x, dtype=float)  # noqa: E731
    return TrialData(
        label=leg.label,
        targets=GaitTargets(f(scalars[0]), f(scalars[1]), f(scalars[2]), f(scalars[3]), f(cycle)),
        noise=TargetNoise(f(sc[0]), f(sc[1]), f(sc[2]), f(sc[3]), f(cycle_sd), f(n_eff)),
        n_steps=n,
        condition=condition_of(leg.trial.name),
        floored=tuple(floored),
        phases=recorded_phase_data(leg.label, steps, s.n_boot, s.seed) if s.gait_phase else None,
    )


def nll_terms(
    trajectory: Trajectory,
    target: GaitTargets,
    noise: TargetNoise,
    settings: LikelihoodSettings,
    transient_ms: float,
    dt_ms: float,
    n_cycles: int,
    n_used: Array | None = None,
    stance_margin_deg: Array | None = None,
    phases: tuple[PhaseTargets, PhaseTargets] | None = None,
) -> dict[str, Array]:
    """Negative log-likelihood terms of one run given one trial-leg (module docstring); the
    model cycle folds over ``n_used`` of ``n_cycles`` periods. With ``settings.gait_phase``,
    ``stance_margin_deg`` (the leg's ``β_thrFE − β``,
    :func:`~stickjax.fit.gait_phase_loss.stance_margin_deg`) and ``phases`` (the recorded gait
    phases and their scales, :attr:`TrialData.phases`) give the gait-phase terms."""
    s = settings
    m = fit_gait_metrics(
        trajectory, transient_ms, dt_ms, s.hold_speed_deg_s, s.flexing_speed_scale_deg_s, s.range_temperature_deg
    )
    cycle = model_cycle_deg(trajectory, transient_ms, m.period_ms, target.cycle_deg.shape[0], n_cycles, n_used)
    z2 = lambda v, t, sd: jnp.square((v - t) / sd)  # noqa: E731
    n_bins = target.cycle_deg.shape[0]
    terms = {
        "angle_range": 0.5
        * (
            z2(m.fti_min_deg, target.fti_min_deg, noise.fti_min_deg)
            + z2(m.fti_max_deg, target.fti_max_deg, noise.fti_max_deg)
        ),
        "period": 0.5 * z2(m.period_ms, target.period_ms, noise.period_ms),
        "flexing_fraction": 0.5 * z2(m.flexing_fraction, target.flexing_fraction, noise.flexing_fraction),
        "waveform": 0.5 * (noise.waveform_n_eff / n_bins) * jnp.sum(z2(cycle, target.cycle_deg, noise.cycle_deg)),
    }
    smooth = _smooth_phases(trajectory, s, transient_ms, m, stance_margin_deg, phases)
    if smooth is not None and phases is not None:
        terms.update(phase_terms(smooth, *phases))
    return terms


def _smooth_phases(trajectory, settings, transient_ms, metrics, stance_margin_deg, phases):
    """The run's smooth gait phases when the settings ask for them (else ``None``)."""
    if not settings.gait_phase:
        return None
    if stance_margin_deg is None or phases is None:
        raise ValueError(
            "likelihood.gait_phase needs the leg's stance (system = 'leg') and recorded gait phases "
            "(trial data made with gait_phase = true)"
        )
    mask = (trajectory.ts_ms >= transient_ms).astype(trajectory.ts_ms.dtype)
    return smooth_gait_phases(
        trajectory.ts_ms,
        trajectory.fti_deg,
        stance_margin_deg,
        mask,
        metrics.period_ms,
        settings.stance_gate_deg,
        settings.onset_temperature_deg,
    )


def nll_residuals(
    trajectory: Trajectory,
    target: GaitTargets,
    noise: TargetNoise,
    settings: LikelihoodSettings,
    transient_ms: float,
    dt_ms: float,
    n_cycles: int,
    n_used: Array | None = None,
    stance_margin_deg: Array | None = None,
    phases: tuple[PhaseTargets, PhaseTargets] | None = None,
) -> Array:
    """The weighted residuals ``r`` of :func:`nll_terms`: ``½ Σ r² = Σ terms``. Their Jacobian
    gives the Gauss–Newton approximation ``JᵀJ`` of the Hessian (:mod:`stickjax.fit.uncertainty`)."""
    s = settings
    m = fit_gait_metrics(
        trajectory, transient_ms, dt_ms, s.hold_speed_deg_s, s.flexing_speed_scale_deg_s, s.range_temperature_deg
    )
    cycle = model_cycle_deg(trajectory, transient_ms, m.period_ms, target.cycle_deg.shape[0], n_cycles, n_used)
    n_bins = target.cycle_deg.shape[0]
    scalars = jnp.stack(
        [
            (m.fti_min_deg - target.fti_min_deg) / noise.fti_min_deg,
            (m.fti_max_deg - target.fti_max_deg) / noise.fti_max_deg,
            (m.period_ms - target.period_ms) / noise.period_ms,
            (m.flexing_fraction - target.flexing_fraction) / noise.flexing_fraction,
        ]
    )
    waveform = jnp.sqrt(noise.waveform_n_eff / n_bins) * (cycle - target.cycle_deg) / noise.cycle_deg
    smooth = _smooth_phases(trajectory, s, transient_ms, m, stance_margin_deg, phases)
    extra = [] if smooth is None or phases is None else [phase_residuals(smooth, *phases)]
    return jnp.concatenate([scalars, waveform, *extra])


__all__ = [
    "MIN_STEPS",
    "SCALE_FLOOR",
    "LikelihoodSettings",
    "TargetNoise",
    "TrialData",
    "condition_of",
    "nll_residuals",
    "nll_terms",
    "step_cycles",
    "trial_likelihood_data",
]
