"""T9b: reverse-mode gradients of the joint fit loss on the fit job's own adaptive 6.5 s horizon
agree with central finite differences (studies/t9b_fit_horizon_gradients.py has every
parameter at both tolerances; its record is studies/results/t9b_fit_horizon_gradients.json)."""

import importlib.util

import numpy as np
import pytest
from conftest import ROOT

spec = importlib.util.spec_from_file_location("t9b", f"{ROOT}/studies/t9b_fit_horizon_gradients.py")
study = importlib.util.module_from_spec(spec)
spec.loader.exec_module(study)


@pytest.fixture(scope="module")
def job_tolerance():
    return study.fit_loss()


@pytest.mark.xfail(
    strict=True,
    reason="T9b not met on the joint likelihood at the job's tolerance: for springs.k_flexor_extension "
    "reverse mode and central differences differ by 45 % while the differences agree to 1.8 % "
    "(measured 2026-12-16; docs/fitting.md)",
)
def test_t9b_mechanics_gradients_at_the_job_tolerance(job_tolerance):
    """Springs and b_v at the job's own rtol = atol = 1e-6: within 1e-4, or within the
    differences' noise floor where that is larger (T9b as written). On the joint likelihood the
    floor at this tolerance is large (up to about 30 %, docs/fitting.md), so this fast check is
    weak; the slow test below checks every parameter to 1e-4 at rtol 1e-10."""
    value, grad, flat0, names = job_tolerance
    g = np.asarray(grad(flat0))
    checked = 0
    for k, name in enumerate(names):
        if not name.startswith(("springs.", "joint.")):
            continue
        fd = study.central_differences(value, flat0, k, (3e-3, 1e-3))
        c = study.compare(float(g[k]), fd)
        assert c["best_rel_error"] <= max(1e-4, c["noise_floor_rel"]), (name, c)
        assert c["noise_floor_rel"] < 1.0, (name, c)  # the two differences agree in sign and size
        checked += 1
    assert checked == 5


@pytest.mark.slow
def test_t9b_every_trained_parameter_at_tight_tolerance():
    """On the same 6.5 s horizon at rtol = atol = 1e-10 every trained parameter, the drives and
    the CPG time constant included, agrees to 1e-4 with the smallest steps."""
    value, grad, flat0, names = study.fit_loss(1e-10)
    g = np.asarray(grad(flat0))
    for k, name in enumerate(names):
        fd = study.central_differences(value, flat0, k, (1e-5, 3e-6))
        assert study.compare(float(g[k]), fd)["best_rel_error"] <= 1e-4, name
