"""Target T10b's exact gait phases (flexion-onset phase from touchdown, duty factor) and their
held-out errors against the null, on model runs of the leg."""

from pathlib import Path

import equinox as eqx
import numpy as np
import pytest
from conftest import ROOT

import stickjax as sj
from stickjax.analysis.steps import circular_mean_phase, gait_phases, phase_difference, segment_steps
from stickjax.fit.heldout import model_stance, null_errors, pooled_null, t10b_verdict, trial_metrics
from stickjax.fit.likelihood import LikelihoodSettings
from stickjax.io.recordings import synthetic_trial
from stickjax.model.leg import LegCommands
from stickjax.solve.settings import RunSettings

RUN = RunSettings(t_end_ms=9000.0, transient_ms=2000.0)


def test_circular_phases():
    assert phase_difference(circular_mean_phase(np.asarray([0.95, 0.05])), 0.0) < 1e-12  # wraps at 1
    assert circular_mean_phase(np.asarray([0.2, 0.3, np.nan])) == pytest.approx(0.25)
    assert np.isnan(circular_mean_phase(np.asarray([np.nan])))
    assert phase_difference(0.98, 0.03) == pytest.approx(0.05)
    assert phase_difference(0.2, 0.7) == pytest.approx(0.5)


@pytest.fixture(scope="module")
def leg_runs():
    """The calibrated leg at two FE drives: (model, commands, t, γ, stance) per run."""
    leg, _ = sj.load_params(Path(ROOT) / "configs/params/leg.toml", "leg")
    out = []
    for g5 in (0.2095, 0.2195):
        cmd = eqx.tree_at(lambda c: c.g_app5_ns, LegCommands.forward(), sj.Schedule.constant(g5))
        tr = sj.simulate(leg, cmd, t1_ms=RUN.t_end_ms)
        t = np.asarray(tr.ts_ms)
        keep = t >= RUN.transient_ms
        out.append((leg, cmd, t[keep], np.asarray(tr.fti_deg)[keep], model_stance(leg, tr.ys)[keep]))
    return out


def test_the_legs_gait_phases_are_measured_from_its_stance(leg_runs):
    leg, _, t, g, stance = leg_runs[0]
    steps = segment_steps(t, g, stance)
    ph = gait_phases(steps)
    assert ph["n_steps_with_touchdown"] >= 8
    assert 0.3 < ph["duty_factor"] < 0.8  # stance is a large share of the cycle
    assert np.isfinite(ph["flexion_onset_phase"]) and np.isfinite(ph["extension_onset_phase"])
    # the duty factor is the stance share of time over whole steps
    first, last = np.searchsorted(t, steps.start_ms[0]), np.searchsorted(t, steps.end_ms[-1])
    assert ph["duty_factor"] == pytest.approx(np.mean(stance[first:last]), abs=0.02)
    assert gait_phases(segment_steps(t, g))["duty_factor"] != ph["duty_factor"]  # NaN without stance


def test_heldout_gait_phase_errors_and_their_null(leg_runs):
    """A model-made trial-leg with stance flags: the model that made it predicts its gait
    phases to the error of the noise and the low-pass (about 0.01 cycles); the null (the
    other run's pooled phases) and the verdict are computed. (The leg's gait phases hardly
    move with the FE drive, so here the null does as well; no claim on that.)"""
    trials = [
        synthetic_trial(t, g, name=f"leg_{i}", stance=s, noise_deg=0.3, seed=i)
        for i, (_, _, t, g, s) in enumerate(leg_runs)
    ]
    settings = LikelihoodSettings()
    leg, cmd, t, g, stance = leg_runs[1]
    metrics, arrays = trial_metrics(leg, cmd, trials[1], settings, RUN, gait=(t, g, stance))
    assert metrics["flexion_onset_phase_error"] < 0.02 and metrics["duty_factor_error"] < 0.02
    assert set(metrics["gait_phases"]) == {"model", "recorded"} and "model_stance" in arrays
    null = pooled_null(trials[:1], settings)
    assert "gait_phases" in null
    metrics.update(null_errors(null, trials[1], settings))
    assert {"null_flexion_onset_phase_error", "null_duty_factor_error"} <= set(metrics)
    verdict = t10b_verdict(metrics)
    assert verdict is not None and verdict["flexion_onset_phase"] and verdict["duty_factor"]
    # the FE system has no stance: no T10b
    fe_metrics, _ = trial_metrics(leg, cmd, trials[1], settings, RUN, gait=(t, g))
    assert "flexion_onset_phase_error" not in fe_metrics and t10b_verdict(fe_metrics) is None


def test_the_cv_table_shows_t10b_where_it_was_measured():
    from stickjax.app.cv_job import markdown_table

    base = {k: 0.1 for k in ("fti_min_error_deg", "fti_max_error_deg", "null_fti_range_error_deg",
                             "flexing_fraction_error", "null_flexing_fraction_error", "waveform_rmse_deg",
                             "train_waveform_rmse_deg", "null_waveform_rmse_deg", "ceiling_waveform_rmse_deg",
                             "period_error_frac")}  # fmt: skip
    fe_row = {"held_out": "a:RM", **base, "t10_met": False, "t10b_met": None}
    assert "T10b" not in markdown_table([fe_row])
    leg_row = {**fe_row, "flexion_onset_phase_error": 0.031, "null_flexion_onset_phase_error": 0.02,
               "duty_factor_error": 0.04, "null_duty_factor_error": 0.05, "t10b_met": False}  # fmt: skip
    table = markdown_table([leg_row])
    assert "T10b met" in table and "| a:RM | 0.031 | 0.020 | 0.040 | 0.050 | no |" in table


def test_a_leg_fits_figures_show_its_stance_and_the_touchdown_cycle(leg_runs, tmp_path):
    from stickjax.app.fit_plots import fit_figures

    leg, cmd, t, g, stance = leg_runs[0]
    trial = synthetic_trial(t, g, name="leg_0", stance=stance)
    metrics, arrays = trial_metrics(leg, cmd, trial, LikelihoodSettings(), RUN, gait=(t, g, stance))
    names = fit_figures(tmp_path, [("fit", metrics, arrays, trial)], [[1.0], [0.5]], 0)
    assert "touchdown_cycle.png" in names and (tmp_path / "touchdown_cycle.png").stat().st_size > 10_000
