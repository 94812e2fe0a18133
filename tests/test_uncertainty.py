"""The Laplace approximation (:mod:`stickjax.fit.uncertainty`) on losses whose answer is known,
and on a small joint fit through the job."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from stickjax.fit.constraints import Bounded, Positive
from stickjax.fit.uncertainty import Z90, labels, laplace, name_direction

A = np.asarray([[4.0, 1.8, 0.0], [1.8, 1.0, 0.0], [0.0, 0.0, 25.0]])  # a strong correlation between a and b
L_CHOL = np.linalg.cholesky(A).T  # A = Lᵀ L


def _quadratic(centre):
    def residuals(free):
        z = jnp.stack([free["a"], free["b"], free["lvl"][0]])
        return jnp.asarray(L_CHOL) @ (z - jnp.asarray(centre))

    def loss(free):
        r = residuals(free)
        return 0.5 * jnp.sum(r * r), {}

    return loss, residuals


def test_a_quadratic_loss_gives_its_own_covariance_intervals_and_directions():
    centre = np.asarray([np.log(3.0), np.log(0.5), 0.2])
    loss, residuals = _quadratic(centre)
    free = {"a": jnp.asarray(centre[0]), "b": jnp.asarray(centre[1]), "lvl": jnp.asarray([centre[2]])}
    cons = {"a": Positive(), "b": Positive(), "lvl": Bounded(-1.0, 1.0)}
    rec = laplace(loss, residuals, free, cons, ["t0"], priors={"a": 0.25})
    cov = np.linalg.inv(A)
    assert rec["names"] == ["a", "b", "lvl[t0]"] and rec["covariance_from"] == "hessian"
    np.testing.assert_allclose(rec["hessian_eigenvalues"], rec["gauss_newton_eigenvalues"], rtol=1e-10)
    np.testing.assert_allclose([rec["values"][n]["se_free"] for n in rec["names"]], np.sqrt(np.diag(cov)), rtol=1e-10)
    r = cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])
    assert rec["correlation"][0][1] == pytest.approx(r)
    a = rec["values"]["a"]  # ln-normal: the interval is exp(z ± 1.645 σ), the SE x·σ
    assert a["value"] == pytest.approx(3.0) and a["se"] == pytest.approx(3.0 * np.sqrt(cov[0, 0]))
    np.testing.assert_allclose(a["interval_90"], 3.0 * np.exp([-Z90 * np.sqrt(cov[0, 0]), Z90 * np.sqrt(cov[0, 0])]))
    lo, hi = rec["values"]["lvl[t0]"]["interval_90"]
    assert -1.0 < lo < 0.2 < hi < 1.0  # inside its bounds
    # The stiffest direction is the third value alone; the sloppiest mixes a and b with opposite signs.
    ident = rec["identifiability"]
    assert ident["stiffest"].endswith("logit lvl[t0]")
    assert "ln a" in ident["sloppiest"] and "ln b" in ident["sloppiest"] and "−" in ident["sloppiest"]
    # a's prior (σ = 0.25) is part of the loss here only as a label: the data-only σ is then the
    # marginal σ of (A − 1/0.25² e₁e₁ᵀ)⁻¹, which is not positive definite → conditional.
    pub = rec["published_values"]["a"]
    assert pub["prior_sd_log"] == 0.25 and "conditional" in pub["data_only_sd_kind"]


def test_a_flat_direction_is_refused():
    def residuals(free):
        return jnp.stack([free["a"] + free["b"] - 1.0])  # only a + b is determined

    def loss(free):
        r = residuals(free)
        return 0.5 * jnp.sum(r * r), {}

    free = {"a": jnp.asarray(0.5), "b": jnp.asarray(0.5)}
    with pytest.raises(RuntimeError, match="flat"):
        laplace(loss, residuals, free, {"a": Positive(), "b": Positive()}, [])


def test_directions_are_named_by_their_largest_components():
    assert name_direction(np.asarray([0.7, -0.7, 0.05]), ["ln a", "ln b", "ln c"]) == "+0.70 ln a −0.70 ln b"
    assert name_direction(np.asarray([-0.1, -0.99]), ["x", "y"]) == "+0.99 y"


def test_labels_name_a_per_leg_vector_by_its_legs_not_by_the_trials():
    """Two trial-legs and two legs: the per-leg offset is labelled by leg, not taken for a
    per-trial value because it has as many entries as there are trial-legs."""
    free = {"drive.level_ns": np.zeros(2), "measurement.offset_deg": np.zeros(2), "springs.k": np.zeros(())}
    trials = ["00_32:RM", "00_32:LM"]
    assert labels(free, trials, {"measurement.offset_deg": ["LM", "RM"]}) == [
        "drive.level_ns[00_32:RM]", "drive.level_ns[00_32:LM]",
        "measurement.offset_deg[LM]", "measurement.offset_deg[RM]", "springs.k",
    ]  # fmt: skip
    assert labels(free, trials)[2] == "measurement.offset_deg[00_32:RM]"  # why the names are needed
    with pytest.raises(ValueError, match="2 values, but 1 entry names"):
        labels(free, trials, {"measurement.offset_deg": ["LM"]})


def test_the_profile_interval_is_read_where_the_rise_crosses_the_90_percent_threshold():
    """stickjax.fit.profile (the fit job's profiles and studies/profile_likelihood.py): between
    the optimum (rise 0) and the profile points, linear in the rise; an end the points never
    reach is None, with the farthest value sampled there."""
    from stickjax.fit.profile import CHI2_1_90, interval_90

    half = CHI2_1_90 / 2  # 1.353
    points = [
        {"z": -1.0, "value": 9.0, "profile_rise": 0.5 * half},
        {"z": -2.0, "value": 8.0, "profile_rise": 1.5 * half},  # crosses half-way from 9 to 8
        {"z": 1.0, "value": 11.0, "profile_rise": 0.2},
        {"z": 2.0, "value": 12.0, "profile_rise": 0.9},  # never reaches it
    ]
    got = interval_90(10.0, points)
    assert got["lower"] == pytest.approx(8.5) and got["upper"] is None and got["upper_beyond"] == 12.0
