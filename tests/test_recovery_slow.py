"""Parameter recovery with the real fit job (slow: a full joint fit, `make test-slow`).

The joint fit job of ``configs/fit_fti.toml`` — its shared parameters and priors, the per-trial
drive levels, the likelihood, run settings and optimiser — is run through
:func:`stickjax.app.jobs.run_fit` on its synthetic reference (``--synthetic-if-missing``: the
calibrated FE system with the shared parameters moved, one run per trial-leg at its own drive
level, resampled at 200 Hz, 0.5° noise, the recordings' 20 Hz low-pass). Every positive shared
parameter is moved by at least 10 % (``synthetic.truth_factors``), and the fit starts from the
unmoved values; the priors sit at the start, so they pull against the truth.
"""

import pytest
from conftest import ROOT

from stickjax.app.jobs import run_fit
from stickjax.io.job_files import load_fit_job

TRUTH_FACTORS = {
    "springs.k_extensor_extension": 1.12,
    "springs.k_flexor_extension": 0.89,
    "springs.k_extensor_flexion": 1.10,
    "springs.k_flexor_flexion": 0.90,
    "joint.viscosity_b_v_g_per_s": 1.11,
    "cpg.tau_h_max_ms": 1.15,
}


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="the joint fit job does not recover its synthetic truth (2026-12-16: errors up to 15.5 %, "
    "tau_h_max not moved; the run stopped early, in 225 s) — see the uncertainty issue",
)
def test_the_fit_job_recovers_its_synthetic_truth_from_10_percent_away(tmp_path):
    factors = ", ".join(f'"{p}" = {f}' for p, f in TRUTH_FACTORS.items())
    job = load_fit_job(
        f"{ROOT}/configs/fit_fti.toml", [f"synthetic.truth_factors={{ {factors} }}", "fit.steps=80", "fit.profile=[]"]
    )
    assert set(TRUTH_FACTORS) == {p for p in job.spec.shared if not p.startswith("drive.")}
    record = run_fit(job, data=tmp_path / "no-data", synthetic_if_missing=True, progress=False, log=lambda s: None)
    rec = record.record
    assert rec["synthetic"]
    errors = rec["recovery_error_frac"]
    print("recovery errors:", {p: round(e, 4) for p, e in errors.items()}, rec["recovery_error_abs"])
    assert max(errors.values()) < 0.05, errors
