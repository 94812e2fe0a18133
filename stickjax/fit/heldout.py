"""Prediction of held-out trial-legs and its yardsticks (target T10, MODEL.md §8).

* :func:`trial_metrics` — a model against one recorded trial-leg, with the exact step
  segmentation of both (:mod:`stickjax.analysis.evaluation`) and the phase-aligned waveform
  RMSE (both mean cycles re-phased to their upward midpoint crossing);
  :func:`evaluation_runs` makes the runs of many trial-legs in one batch (one model, one set of
  commands per trial-leg), for :func:`trial_metrics`' ``gait=``.
* :func:`pooled_null` — the null prediction: the pooled summary of the training trial-legs
  (medians over all their steps, and their pooled mean cycle).
* :func:`split_half_ceiling` — how well a recording predicts itself: its even against its odd
  steps.
* :func:`t10_verdict` — T10 as written: range within 5° at both ends, flexing fraction within
  0.05, waveform RMSE at most 1.5× the fitted trials' own mean, and better than the null on each.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from stickjax.analysis.evaluation import T10_FLEXION, T10_RANGE_DEG, compare
from stickjax.analysis.steps import Steps, concat_steps, gait_phases, phase_difference, segment_steps, summarize_steps
from stickjax.analysis.trial_leg import TrialLegSummary, as_summary, rise_aligned_cycle, step_cycles
from stickjax.fit.likelihood import LikelihoodSettings
from stickjax.fit.measurement import on_recording_angle
from stickjax.io.recordings import RecordedTrial
from stickjax.model.numerics import finite_or_none
from stickjax.solve.settings import RunSettings

#: T10: the held-out waveform RMSE may be at most this multiple of the fitted trials' mean.
T10_WAVEFORM_RATIO = 1.5
#: T10b: the flexion-onset phase (cycles) and the duty factor must be within these.
T10B_PHASE = 0.05
T10B_DUTY = 0.05


def model_stance(model, ys) -> np.ndarray | None:
    """The leg's stance flags (β below β_thrFE, leg down) along a run; ``None`` for the FE
    system, which has no stance."""
    if not hasattr(model, "coupling"):
        return None
    return _leg_down(model, model.beta_deg(ys))


def _leg_down(model, beta_deg) -> np.ndarray:
    return np.asarray(beta_deg) < float(model.coupling.beta_threshold_fe_deg)


def mean_cycle(t_ms: np.ndarray, gamma_deg: np.ndarray, steps: Steps, n_bins: int) -> np.ndarray:
    """Rise-aligned mean γ cycle of ``steps`` (deg, ``n_bins`` phases)."""
    return rise_aligned_cycle(step_cycles(t_ms, gamma_deg, steps, n_bins).mean(axis=0))


def waveform_rmse_deg(a: np.ndarray, b: np.ndarray) -> float:
    """RMS difference (deg) of two rise-aligned cycles on the same phase grid."""
    return float(np.sqrt(np.mean(np.square(np.asarray(a) - np.asarray(b)))))


#: A recorded trial-leg, or its summary made once (:mod:`stickjax.analysis.trial_leg`).
TrialLeg = RecordedTrial | TrialLegSummary


def summary_of(trial: TrialLeg, settings: LikelihoodSettings) -> TrialLegSummary:
    """The trial-leg's summary at the likelihood's segmentation settings (made here from a
    recording; a summary made already is used as it is)."""
    return as_summary(trial, settings.step_threshold_deg, settings.n_bins)


def _t_end_ms(period_ms: float, run: RunSettings) -> float:
    return run.transient_ms + max(7000.0, 8 * period_ms)


def evaluation_t_end_ms(trial: TrialLeg, settings: LikelihoodSettings, run: RunSettings) -> float:
    """How long a trial-leg's evaluation run is: the transient plus eight recorded periods (at
    least 7 s)."""
    return _t_end_ms(summary_of(trial, settings).summary.period_ms, run)


def evaluation_runs(
    model, commands: Sequence[Any], trials: Sequence[TrialLeg], settings: LikelihoodSettings, run: RunSettings
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The evaluation runs of many trial-legs as one ``vmap`` over their commands (one run at a
    time is slow on a GPU): per trial-leg ``(t_ms, γ_deg, stance)`` from the transient to its
    own :func:`evaluation_t_end_ms` (``stance`` is ``None`` for the FE system).
    ``RuntimeError`` naming the trial-leg when a run fails."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from stickjax.solve.simulate import simulate

    ends = [evaluation_t_end_ms(tr, settings, run) for tr in trials]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *commands)

    @eqx.filter_jit
    def batch(cmds):
        def one(c):
            traj = simulate(model, c, t1_ms=max(ends), rtol=run.rtol, atol=run.atol)
            beta = model.beta_deg(traj.ys) if hasattr(model, "coupling") else traj.fti_deg
            return traj.ts_ms, traj.fti_deg, beta, traj.ok

        return jax.vmap(one)(cmds)

    ts, gs, betas, ok = (np.asarray(x) for x in batch(stacked))
    out = []
    for i, (tr, end) in enumerate(zip(trials, ends)):
        if not ok[i]:
            raise RuntimeError(f"{tr.label}: the evaluation run failed")
        keep = (ts[i] >= run.transient_ms) & (ts[i] <= end)
        stance = None
        if hasattr(model, "coupling"):
            stance = _leg_down(model, betas[i][keep])
        out.append((ts[i][keep], gs[i][keep], stance))
    return out


def _model_run(model, commands, t_end_ms: float, run: RunSettings) -> tuple[np.ndarray, np.ndarray, Any]:
    """One evaluation run after the transient: ``(t_ms, γ_deg, stance or None)``."""
    from stickjax.solve.simulate import simulate

    traj = simulate(model, commands, t1_ms=t_end_ms, rtol=run.rtol, atol=run.atol)
    if not bool(traj.ok):
        raise RuntimeError(f"the model run failed (diffrax result code {int(traj.result_code)})")
    t = np.asarray(traj.ts_ms)
    keep = t >= run.transient_ms
    stance = model_stance(model, traj.ys)
    return t[keep], np.asarray(traj.fti_deg)[keep], None if stance is None else stance[keep]


def trial_metrics(
    model,
    commands,
    trial: TrialLeg,
    settings: LikelihoodSettings,
    run: RunSettings,
    *,
    gait: tuple | None = None,
    measurement: tuple[float, float] | None = None,
) -> tuple[dict, dict]:
    """T10 errors of a model against one recorded trial-leg, and the arrays of its figure.

    The model runs for :func:`evaluation_t_end_ms`; ``gait`` = ``(t_ms, γ_deg[, stance])``
    after the transient, made already (:func:`evaluation_runs`), skips that run.
    ``measurement`` = ``(offset_deg, gain)`` of the trial-leg's leg puts the model's γ on the
    recording's scale first (:func:`stickjax.fit.measurement.on_recording_angle`). Where both
    the model (the leg) and the recording (a gait file) have stance, the T10b errors are added:
    ``flexion_onset_phase_error`` and ``extension_onset_phase_error`` (cycles, on the circle)
    and ``duty_factor_error``.
    """
    leg = summary_of(trial, settings)
    rec = leg.summary
    if gait is None:
        gait = _model_run(model, commands, _t_end_ms(rec.period_ms, run), run)
    t, g = gait[0], on_recording_angle(gait[1], measurement)
    stance = gait[2] if len(gait) > 2 else None
    mod_steps = segment_steps(t, g, stance, threshold_deg=settings.step_threshold_deg)
    mod = summarize_steps(mod_steps)
    metrics = {"trial": leg.label, "synthetic": leg.trial.synthetic, **compare(mod, rec)}
    if stance is not None and leg.gait_phases is not None:
        metrics.update(phase_errors(gait_phases(mod_steps), leg.gait_phases))
    rec_cycle = leg.mean_cycle_deg
    arrays: dict[str, np.ndarray] = {"model_t_ms": t, "model_gamma_deg": g, "recorded_cycle_deg": rec_cycle}
    if stance is not None:
        arrays["model_stance"] = np.asarray(stance, np.int8)
    arrays["recorded_cycle_lo_deg"], arrays["recorded_cycle_hi_deg"] = np.percentile(
        leg.aligned_cycles_deg, [10, 90], axis=0
    )
    if len(mod_steps) >= 1:
        arrays["model_cycle_deg"] = mean_cycle(t, g, mod_steps, settings.n_bins)
        metrics["waveform_rmse_deg"] = waveform_rmse_deg(arrays["model_cycle_deg"], rec_cycle)
    else:
        metrics["waveform_rmse_deg"] = None
    return metrics, arrays


def phase_errors(model: dict[str, float], recorded: dict[str, float], prefix: str = "") -> dict[str, Any]:
    """T10b's errors of gait phases (:func:`stickjax.analysis.steps.gait_phases`) against the
    recorded ones: phases on the circle (cycles), the duty factor as a plain difference."""
    out: dict[str, Any] = {
        f"{prefix}flexion_onset_phase_error": phase_difference(
            model["flexion_onset_phase"], recorded["flexion_onset_phase"]
        ),
        f"{prefix}extension_onset_phase_error": phase_difference(
            model["extension_onset_phase"], recorded["extension_onset_phase"]
        ),
        f"{prefix}duty_factor_error": abs(model["duty_factor"] - recorded["duty_factor"]),
    }
    if not prefix:
        out["gait_phases"] = {"model": plain(model), "recorded": plain(recorded)}
    return out


def pooled_null(trials: Sequence[TrialLeg], settings: LikelihoodSettings) -> dict[str, Any]:
    """The null prediction: medians over all steps of the training trial-legs, and the mean of
    all their rise-aligned step cycles; with stance flags on every one, their pooled gait
    phases (T10b's null)."""
    legs = [summary_of(tr, settings) for tr in trials]
    cat = lambda name: np.concatenate([getattr(leg.steps, name) for leg in legs])  # noqa: E731
    cycles = np.concatenate([leg.cycles_deg for leg in legs])
    period = cat("end_ms") - cat("start_ms")
    return {
        "trials": [leg.label for leg in legs],
        "n_steps": int(period.size),
        "period_ms": float(np.median(period)),
        "flexing_fraction": float(np.nanmedian(cat("flexing_fraction"))),
        "fti_min_deg": float(np.median(cat("min_deg"))),
        "fti_max_deg": float(np.median(cat("max_deg"))),
        "cycle_deg": rise_aligned_cycle(cycles.mean(axis=0)).tolist(),
        **(
            {"gait_phases": gait_phases(concat_steps([leg.steps for leg in legs]))}
            if all(leg.trial.stance is not None for leg in legs)
            else {}
        ),
    }


def leg_nulls(trials: Sequence[TrialLeg], settings: LikelihoodSettings) -> dict[str, dict[str, Any]]:
    """Each leg's null: :func:`pooled_null` of that leg's trial-legs alone. A fit with per-leg
    values (the measurement model) gives its held-out trial-leg its leg's values, so its null
    gets the same information (issue 33's held-out rule)."""
    from stickjax.fit.measurement import leg_of

    legs = sorted({leg_of(t.label) for t in trials})
    return {leg: pooled_null([t for t in trials if leg_of(t.label) == leg], settings) for leg in legs}


def null_errors(null: dict[str, Any], trial: TrialLeg, settings: LikelihoodSettings) -> dict[str, Any]:
    """The T10 errors of the null prediction on a recorded trial-leg."""
    leg = summary_of(trial, settings)
    rec = leg.summary
    lo, hi = null["fti_min_deg"] - rec.fti_min_deg, null["fti_max_deg"] - rec.fti_max_deg
    cycle = leg.mean_cycle_deg
    return {
        "null_fti_range_error_deg": max(abs(lo), abs(hi)),
        "null_fti_min_error_deg": lo,
        "null_fti_max_error_deg": hi,
        "null_flexing_fraction_error": abs(null["flexing_fraction"] - rec.flexing_fraction),
        "null_waveform_rmse_deg": waveform_rmse_deg(np.asarray(null["cycle_deg"]), cycle),
        "null_period_error_frac": abs(null["period_ms"] - rec.period_ms) / rec.period_ms,
        **(
            phase_errors(null["gait_phases"], leg.gait_phases, prefix="null_")
            if "gait_phases" in null and leg.gait_phases is not None
            else {}
        ),
    }


def split_half_ceiling(trial: TrialLeg, settings: LikelihoodSettings) -> dict[str, Any]:
    """The recording against itself: the summary and mean cycle of its even steps against
    those of its odd steps (the best any prediction can be expected to do)."""
    leg = summary_of(trial, settings)
    steps = leg.steps
    idx = np.arange(len(steps))
    halves = []
    for sel in (idx % 2 == 0, idx % 2 == 1):
        lo, hi, flex = (float(np.nanmedian(x[sel])) for x in (steps.min_deg, steps.max_deg, steps.flexing_fraction))
        halves.append((lo, hi, flex, leg.mean_cycle_of(sel)))
    (a_lo, a_hi, a_f, a_c), (b_lo, b_hi, b_f, b_c) = halves
    return {
        "n_steps": [int(np.sum(idx % 2 == 0)), int(np.sum(idx % 2 == 1))],
        "fti_range_error_deg": max(abs(a_lo - b_lo), abs(a_hi - b_hi)),
        "flexing_fraction_error": abs(a_f - b_f),
        "waveform_rmse_deg": waveform_rmse_deg(a_c, b_c),
    }


def t10_verdict(metrics: dict[str, Any], train_waveform_rmse_deg: float) -> dict[str, bool]:
    """Each clause of T10 (MODEL.md §8) on a held-out metrics record with its null errors."""
    m = metrics

    def le(a, b):
        return a is not None and b is not None and a <= b

    def lt(a, b):
        return a is not None and b is not None and a < b

    lo, hi = m.get("fti_min_error_deg"), m.get("fti_max_error_deg")
    out = {
        "fti_range_both_ends": lo is not None
        and hi is not None
        and abs(lo) <= T10_RANGE_DEG
        and abs(hi) <= T10_RANGE_DEG,
        "flexing_fraction": le(m.get("flexing_fraction_error"), T10_FLEXION),
        "waveform_vs_train": le(m.get("waveform_rmse_deg"), T10_WAVEFORM_RATIO * train_waveform_rmse_deg),
        "range_better_than_null": lt(m.get("fti_range_error_deg"), m.get("null_fti_range_error_deg")),
        "flexing_better_than_null": lt(m.get("flexing_fraction_error"), m.get("null_flexing_fraction_error")),
        "waveform_better_than_null": lt(m.get("waveform_rmse_deg"), m.get("null_waveform_rmse_deg")),
    }
    out["all"] = all(out.values())
    return out


def t10b_verdict(metrics: dict[str, Any]) -> dict[str, bool] | None:
    """Each clause of T10b (MODEL.md §8), or ``None`` where there are no gait phases (the FE
    system, or a trial-leg without a gait file)."""
    m = metrics
    if "flexion_onset_phase_error" not in m or "null_flexion_onset_phase_error" not in m:
        return None

    def lt(a, b):
        return a is not None and b is not None and np.isfinite(a) and np.isfinite(b) and a < b

    phase, duty = m["flexion_onset_phase_error"], m["duty_factor_error"]
    out = {
        "flexion_onset_phase": bool(np.isfinite(phase) and phase <= T10B_PHASE),
        "duty_factor": bool(np.isfinite(duty) and duty <= T10B_DUTY),
        "phase_better_than_null": lt(phase, m["null_flexion_onset_phase_error"]),
        "duty_better_than_null": lt(duty, m["null_duty_factor_error"]),
    }
    out["all"] = all(out.values())
    return out


def plain(d: dict[str, Any]) -> dict[str, Any]:
    """Floats of a metrics record as JSON-safe values (NaN → None)."""
    return {k: finite_or_none(v) if isinstance(v, float) else v for k, v in d.items()}


__all__ = [
    "T10B_DUTY",
    "T10B_PHASE",
    "T10_WAVEFORM_RATIO",
    "model_stance",
    "phase_errors",
    "t10b_verdict",
    "leg_nulls",
    "mean_cycle",
    "null_errors",
    "plain",
    "pooled_null",
    "split_half_ceiling",
    "summary_of",
    "t10_verdict",
    "trial_metrics",
    "waveform_rmse_deg",
]
