"""Parameter recovery (slow: about 5 min on a 2-core CPU; `make test-slow`).

Model-generated data with noise: the calibrated FE system with seven parameters moved by
4-8 % is simulated, resampled at 200 Hz, given 0.5° Gaussian noise and the recordings' 20 Hz
low-pass, then fitted from the unmoved values. Every fitted value must lie within 5 % of the
truth.
"""

import numpy as np
import pytest
from conftest import FORWARD, commands

import stickjax as sj
from stickjax.fit import fit as F
from stickjax.fit import param_paths as paths
from stickjax.io import recordings as d

TRUTH_FACTORS = {
    "springs.k_extensor_extension": 1.08,
    "springs.k_flexor_extension": 0.93,
    "springs.k_extensor_flexion": 1.07,
    "springs.k_flexor_flexion": 0.94,
    "joint.viscosity_b_v_g_per_s": 1.06,
    "commands.g_app5_ns": 0.96,
    "commands.g_app6_ns": 1.05,
}


@pytest.mark.slow
def test_fit_recovers_true_parameters_within_5_percent(fe_model):
    subject = paths.Subject(fe_model, commands(*FORWARD))
    start = paths.get_values(subject, list(TRUTH_FACTORS))
    truth = {p: start[p] * f for p, f in TRUTH_FACTORS.items()}
    true_subject = paths.set_values(subject, truth)
    tr = sj.simulate(true_subject.model, true_subject.commands, t1_ms=8000.0)
    t = np.asarray(tr.ts_ms)
    keep = t >= 2000.0
    trial = d.synthetic_trial(t[keep], np.asarray(tr.fti_deg)[keep], noise_deg=0.5, seed=0)
    target = F.targets_from_trial(trial)
    options = F.FitOptions(
        steps=80,
        n_starts=3,
        run=sj.RunSettings(t_end_ms=4500.0, transient_ms=2000.0),
        learning_rate=0.03,
        lr_decay=0.97,
        patience=30,
    )
    res = F.fit(fe_model, commands(*FORWARD), target, options=options, trial_labels=[trial.label], progress=False)
    errors = {p: abs(float(np.ravel(res.params[p])[0]) / float(np.ravel(truth[p])[0]) - 1.0) for p in TRUTH_FACTORS}
    print("recovery errors:", {p: round(e, 4) for p, e in errors.items()})
    assert not res.failed
    assert max(errors.values()) < 0.05, errors
    # and the start really was off by more than that for most parameters
    assert sum(abs(f - 1.0) > 0.05 for f in TRUTH_FACTORS.values()) >= 5
