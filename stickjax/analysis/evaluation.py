"""Compare a model's FTi gait with a recorded trial, with the same step definitions for both.

Both traces are cut into flexion-onset-to-flexion-onset steps by
:func:`stickjax.analysis.steps.segment_steps`, and summarised by medians
(:func:`stickjax.analysis.steps.summarize_steps`). The errors are those of target T10 (MODEL.md §8):

* ``fti_range_error_deg`` = max(|min γ error|, |max γ error|) of the median per-step extremes,
* ``period_error_frac`` = |model period − recorded period| / recorded period,
* ``flexing_fraction_error`` = |model − recorded flexing fraction| (flexing time over moving time, see
  :class:`stickjax.analysis.steps.Steps`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from stickjax.analysis.steps import GaitSummary, phase_average, segment_steps, summarize_steps, trial_steps
from stickjax.io.recordings import RecordedTrial
from stickjax.model.fe import FECommands, FESystem
from stickjax.model.numerics import finite_or_none
from stickjax.solve.simulate import simulate

#: T10 tolerances (MODEL.md §8).
T10_RANGE_DEG = 5.0
T10_PERIOD_FRAC = 0.10
T10_FLEXION = 0.05


def simulate_gait(
    model: FESystem,
    commands: FECommands,
    *,
    transient_ms: float = 2000.0,
    t_end_ms: float = 9000.0,
    threshold_deg: float = 15.0,
    **simulate_kwargs: Any,
) -> tuple[np.ndarray, np.ndarray, GaitSummary]:
    """Run the model and summarise its steps after ``transient_ms``.

    Returns ``(t_ms, gamma_deg, summary)`` of the steady part; raises ``RuntimeError`` when the
    solver fails.
    """
    traj = simulate(model, commands, t1_ms=t_end_ms, **simulate_kwargs)
    if not bool(traj.ok):
        raise RuntimeError(f"the model run failed (diffrax result code {int(traj.result_code)})")
    t = np.asarray(traj.ts_ms)
    keep = t >= transient_ms
    t, g = t[keep], np.asarray(traj.fti_deg)[keep]
    return t, g, summarize_steps(segment_steps(t, g, threshold_deg=threshold_deg))


def _err(a: float, b: float) -> float | None:
    return finite_or_none(abs(a - b))


def compare(model: GaitSummary, recorded: GaitSummary) -> dict[str, Any]:
    """Errors of a model summary against a recorded one, and ``summary_met``: whether each is
    within T10's bounds (range, flexing fraction) and the period within
    ``T10_PERIOD_FRAC``. This is the in-sample summary of a run against a trial; the T10
    verdict itself (held-out trial-legs, with the waveform clauses) is ``t10_met``, written by
    :func:`stickjax.fit.heldout.t10_verdict`."""
    range_err = None
    e_lo, e_hi = _err(model.fti_min_deg, recorded.fti_min_deg), _err(model.fti_max_deg, recorded.fti_max_deg)
    if e_lo is not None and e_hi is not None:
        range_err = max(e_lo, e_hi)
    period_err = _err(model.period_ms, recorded.period_ms)
    period_frac = period_err / recorded.period_ms if period_err is not None else None
    flex_err = _err(model.flexing_fraction, recorded.flexing_fraction)
    return {
        "fti_range_error_deg": range_err,
        "fti_min_error_deg": None if e_lo is None else model.fti_min_deg - recorded.fti_min_deg,
        "fti_max_error_deg": None if e_hi is None else model.fti_max_deg - recorded.fti_max_deg,
        "period_error_frac": period_frac,
        "flexing_fraction_error": flex_err,
        "summary_met": {
            "fti_range": range_err is not None and range_err <= T10_RANGE_DEG,
            "period": period_frac is not None and period_frac <= T10_PERIOD_FRAC,
            "flexing_fraction": flex_err is not None and flex_err <= T10_FLEXION,
        },
        "model": model.as_dict(),
        "recorded": recorded.as_dict(),
    }


def evaluate_trial(
    model: FESystem,
    commands: FECommands,
    trial: RecordedTrial,
    *,
    transient_ms: float = 2000.0,
    threshold_deg: float = 15.0,
    n_steps: int = 8,
    **simulate_kwargs: Any,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Metrics of the model against one trial, and the arrays a figure needs.

    The model runs for ``transient_ms`` plus ``n_steps`` recorded periods (at least 7 s).
    """
    rec_steps = trial_steps(trial, threshold_deg=threshold_deg)
    rec = summarize_steps(rec_steps)
    if rec.n_steps == 0:
        raise ValueError(f"{trial.label}: no complete step found (threshold {threshold_deg}°)")
    t_end = transient_ms + max(7000.0, n_steps * rec.period_ms)
    t, g, mod = simulate_gait(
        model, commands, transient_ms=transient_ms, t_end_ms=t_end, threshold_deg=threshold_deg, **simulate_kwargs
    )
    metrics = {"trial": trial.label, "source": list(trial.source), "synthetic": trial.synthetic, **compare(mod, rec)}
    arrays: dict[str, np.ndarray] = {"model_t_ms": t, "model_gamma_deg": g}
    _, arrays["recorded_cycle_deg"], arrays["recorded_cycle_std_deg"] = phase_average(
        trial.t_ms, trial.gamma_deg, rec_steps
    )
    mod_steps = segment_steps(t, g, threshold_deg=threshold_deg)
    if len(mod_steps):
        arrays["phase"], arrays["model_cycle_deg"], arrays["model_cycle_std_deg"] = phase_average(t, g, mod_steps)
    return metrics, arrays


__all__ = ["T10_FLEXION", "T10_PERIOD_FRAC", "T10_RANGE_DEG", "compare", "evaluate_trial", "simulate_gait"]
