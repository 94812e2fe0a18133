"""Profile likelihoods (:mod:`stickjax.fit.profile`): on a linear least-squares problem the
profile with the other value re-optimised is exactly the Laplace parabola, while holding the
other value fixed is steeper; the 90 % interval is read where the rise crosses χ²₁(0.90)/2."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from stickjax.fit.constraints import Unbounded
from stickjax.fit.joint import JointOptions
from stickjax.fit.profile import THRESHOLD_90, profile_value

# r = A x − y: two correlated values (a, b), Gaussian, so the Laplace approximation is exact
A = np.array([[1.0, 0.8], [0.3, 1.0], [1.0, -0.2], [0.5, 0.5]])
Y = np.array([1.0, 2.0, 0.5, 1.5])


def _linear(free, args, static):
    del static
    return jnp.asarray(A) @ jnp.stack([free["a"], free["b"]]) - args


def test_the_profile_of_a_gaussian_problem_is_the_laplace_parabola():
    x_hat = np.linalg.lstsq(A, Y, rcond=None)[0]
    loss_hat = 0.5 * float(np.sum((A @ x_hat - Y) ** 2))
    se_a = float(np.sqrt(np.linalg.inv(A.T @ A)[0, 0]))
    options = JointOptions(method="lm", lm_jacobian="forward", profile_z=(-2.0, -1.0, 1.0, 2.0), profile_steps=20)
    free_hat = {"a": jnp.asarray(x_hat[0]), "b": jnp.asarray(x_hat[1])}
    seen = []  # the progress bar's hook: each point as it is done
    rec = profile_value("a", free_hat, loss_hat, Unbounded(), jnp.asarray(Y), None, options, step_free=se_a,
                        residual_fn=_linear, on_point=seen.append)  # fmt: skip
    assert rec["step_from"] == "laplace" and rec["converged"] == 4 and rec["below_optimum"] == []
    assert seen == rec["points"]
    for r in rec["points"]:
        assert r["profile_rise"] == pytest.approx(0.5 * r["z"] ** 2, rel=1e-6, abs=1e-9)
        assert r["value"] == pytest.approx(x_hat[0] + r["z"] * se_a)
        b_held = float(0.5 * np.sum((A @ np.array([r["value"], x_hat[1]]) - Y) ** 2)) - loss_hat
        assert b_held > 1.2 * r["profile_rise"]  # holding b instead would make the profile too steep
    # the rise crosses 1.353 between z = 1 and 2 on each side; linear interpolation of z²/2 there
    w = (THRESHOLD_90 - 0.5) / 1.5
    lo, hi = rec["interval_90"]["lower"], rec["interval_90"]["upper"]
    assert lo == pytest.approx(x_hat[0] - (1 + w) * se_a) and hi == pytest.approx(x_hat[0] + (1 + w) * se_a)


def test_a_profile_of_a_value_that_is_not_a_shared_scalar_is_refused():
    with pytest.raises(ValueError, match="not a shared scalar"):
        profile_value("c", {"a": jnp.asarray(1.0)}, 0.0, Unbounded(), None, None, JointOptions(method="lm"))


def test_a_job_file_profiles_shared_values_whatever_its_method_and_refuses_others():
    from conftest import ROOT

    from stickjax.io.errors import ConfigError
    from stickjax.io.job_files import load_fit_job

    cfg = f"{ROOT}/configs/fit_fti.toml"
    for method in ("lm", "adam", "cmaes"):  # the profiles re-optimise by LM whatever fitted
        job = load_fit_job(cfg, [f'fit.method="{method}"', 'fit.profile=["cpg.tau_h_max_ms"]'])
        assert job.options.profile == ("cpg.tau_h_max_ms",)
    with pytest.raises(ConfigError, match=r"fit.profile names \['muscles.tau_ms'\], which are not in fit.shared"):
        load_fit_job(cfg, ['fit.profile=["muscles.tau_ms"]'])
