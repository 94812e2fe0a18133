"""One summary per recorded trial-leg (stickjax.analysis.trial_leg, issue 33 item 5): every
reader of a recording takes the same segmentation, made once."""

from __future__ import annotations

import numpy as np
import pytest

import stickjax.analysis.steps as steps_module
from stickjax.analysis.trial_leg import as_summary, summarize_trial_leg
from stickjax.fit.heldout import (
    evaluation_t_end_ms,
    null_errors,
    pooled_null,
    split_half_ceiling,
    summary_of,
    trial_metrics,
)
from stickjax.fit.likelihood import LikelihoodSettings, trial_likelihood_data
from stickjax.io.recordings import synthetic_trial
from stickjax.solve.settings import RunSettings

SETTINGS = LikelihoodSettings(n_boot=100)


def _trial(period_ms: float = 800.0, seconds: float = 8.0, name: str = "Animal0_000000_00_01"):
    """A stepping γ (70° ± 30°, a slow rise and a fast fall) with stance while γ rises."""
    t = np.arange(0.0, seconds * 1000.0, 1.0)
    phase = (t / period_ms) % 1.0
    g = 40.0 + 60.0 * np.where(phase < 0.6, phase / 0.6, (1.0 - phase) / 0.4)
    return synthetic_trial(t, g, name=name, noise_deg=0.3, stance=phase < 0.6)


def test_every_reader_of_a_summary_segments_the_recording_once(monkeypatch):
    calls = []
    real = steps_module.segment_steps

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(steps_module, "segment_steps", counting)  # trial_steps calls it by this name
    trial = _trial()
    leg = summary_of(trial, SETTINGS)
    assert len(calls) == 1 and len(leg.steps) >= 8
    data = trial_likelihood_data(leg, SETTINGS)
    null = pooled_null([leg], SETTINGS)
    null_errors(null, leg, SETTINGS)
    ceiling = split_half_ceiling(leg, SETTINGS)
    run = RunSettings(transient_ms=0.0)
    assert evaluation_t_end_ms(leg, SETTINGS, run) == pytest.approx(max(7000.0, 8 * leg.summary.period_ms))
    gait = (trial.t_ms, trial.gamma_deg)  # the recording as its own "model": no model run
    metrics, _ = trial_metrics(None, None, leg, SETTINGS, run, gait=gait)
    assert len(calls) == 1  # the recording's one segmentation (the model's gait is segmented apart, by heldout)
    assert data.n_steps == len(leg.steps) and ceiling["n_steps"][0] + ceiling["n_steps"][1] == len(leg.steps)
    assert metrics["waveform_rmse_deg"] == pytest.approx(0.0, abs=1e-9)  # the recording against itself
    # the bootstrap is drawn once per (n_boot, seed)
    assert leg.bootstrap(100, 0) is leg.bootstrap(100, 0) and leg.bootstrap(100, 1) is not leg.bootstrap(100, 0)


def test_a_summary_gives_what_the_recording_gives():
    trial = _trial(name="Animal0_000000_00_02")
    leg = summary_of(trial, SETTINGS)
    a, b = trial_likelihood_data(trial, SETTINGS), trial_likelihood_data(leg, SETTINGS)
    for x, y in zip((a.targets, a.noise), (b.targets, b.noise)):
        for u, v in zip(x.__dict__.values(), y.__dict__.values()):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    assert null_errors(pooled_null([trial], SETTINGS), trial, SETTINGS) == null_errors(
        pooled_null([leg], SETTINGS), leg, SETTINGS
    )
    assert leg.gait_phases is not None and 0.0 < leg.gait_phases["duty_factor"] < 1.0


def test_a_summary_made_with_other_settings_is_made_again():
    trial = _trial(name="Animal0_000000_00_03")
    leg = summarize_trial_leg(trial, threshold_deg=15.0, n_bins=50)
    assert as_summary(leg, 15.0, 50) is leg
    other = as_summary(leg, 15.0, 20)
    assert other is not leg and other.cycles_deg.shape == (len(leg.steps), 20) and other.trial is trial
    assert summarize_trial_leg(_trial(seconds=0.5), 15.0, 50).cycles_deg.shape == (0, 50)  # no steps: no cycles
