"""Per-leg mechanics with partial pooling (issue 33, variant c): each leg's value of a pooled path
is the shared value times exp(σ η_leg), with η ~ N(0, 1) and σ half-normal."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, commands, model_trial
from pydantic import ValidationError

from stickjax.fit import pooling
from stickjax.fit.constraints import Bounded, Positive
from stickjax.fit.drive import DriveLine
from stickjax.fit.joint import JointOptions, JointSpec, joint_fit
from stickjax.fit.likelihood import LikelihoodSettings, trial_likelihood_data
from stickjax.fit.param_paths import Subject, get_values, set_values
from stickjax.io.fit_schema import FitTable
from stickjax.solve.settings import RunSettings

K = "springs.k_extensor_extension"
LEVEL = {"drive.level_ns": Bounded(-0.1, 0.1)}
RM_FACTOR = 1.3  # the right leg's extensor spring is 30 % stiffer than the left one's


def test_each_legs_value_is_the_shared_one_times_its_factor_and_the_priors_are_residuals():
    free = {pooling.SIGMA: jnp.log(0.2), pooling.eta_key(K): jnp.asarray([-0.5, 1.5])}
    values = pooling.per_trial_values(free, (K,), {K: 100.0}, jnp.asarray([1, 0, 1]))
    np.testing.assert_allclose(np.asarray(values[K]), 100.0 * np.exp(0.2 * np.asarray([1.5, -0.5, 1.5])), rtol=1e-12)
    r = pooling.prior_residuals(free, (K,), 0.25)
    # ½ Σ r² = ½ Σ η² + ½ (σ / sd)²: the standard normal and the half-normal, up to constants
    assert 0.5 * sum(float(jnp.sum(x**2)) for x in r) == pytest.approx(0.5 * (0.25 + 2.25) + 0.5 * 0.8**2, rel=1e-12)
    assert pooling.per_trial_values(free, (), {K: 1.0}, jnp.asarray([0])) == {}
    assert pooling.prior_residuals(free, (), 0.25) == []


def test_a_record_names_each_legs_value_and_gives_back_its_free_values():
    free = {pooling.SIGMA: np.log(0.2), pooling.eta_key(K): np.asarray([-0.5, 1.5])}
    rec = pooling.record(free, (K,), 0.25, {K: 100.0}, ("LM", "RM"))
    assert rec["sd"] == 0.25 and rec["sigma"] == pytest.approx(0.2)
    assert rec["values"][K]["RM"] == pytest.approx(100.0 * np.exp(0.3)) and rec["eta"][K] == {"LM": -0.5, "RM": 1.5}
    back = pooling.free_of_record(rec)
    for k, v in free.items():
        np.testing.assert_allclose(np.asarray(back[k]), v, rtol=1e-12)
    assert pooling.leg_values(rec, "LM") == {K: pytest.approx(100.0 * np.exp(-0.1))}
    with pytest.raises(ValueError, match="no value for leg LF"):
        pooling.leg_values(rec, "LF")
    assert pooling.leg_values({}, "LM") == {} and pooling.record(free, (), 0.25, {}, ("LM",)) == {}


def test_only_shared_mechanics_are_pooled():
    with pytest.raises(ValueError, match="must be shared trained values"):
        JointSpec(shared={}, per_trial=LEVEL, pooled=(K,)).check()
    with pytest.raises(ValueError, match="pool mechanics only"):
        JointSpec(
            shared={"drive.angle_deg": Bounded(-90.0, 90.0)}, per_trial=LEVEL, pooled=("drive.angle_deg",)
        ).check()
    with pytest.raises(ValueError, match="pooling_sd must be > 0"):
        JointSpec(shared={K: Positive()}, per_trial=LEVEL, pooled=(K,), pooling_sd=0.0).check()
    with pytest.raises(ValidationError, match="not in fit.shared"):
        FitTable(shared=["joint.viscosity_b_v_g_per_s"], pooled=[K])
    with pytest.raises(ValidationError, match="pooling_sd"):
        FitTable(shared=[K], pooled=[K], pooling_sd=-1.0)
    assert FitTable(shared=[K], pooled=[K]).pooling_sd == pooling.DEFAULT_SD


@pytest.fixture(scope="module")
def two_legs(fe_model):
    """One model-made trial of each middle leg, the right leg's extensor spring 1.3× the left's
    (data made by variant c), as likelihood data; the values each leg was made with."""
    settings = LikelihoodSettings(n_boot=100)
    base = Subject(fe_model, commands(*FORWARD))
    k0 = float(get_values(base, [K])[K])
    made = {"LM": k0, "RM": RM_FACTOR * k0}
    legs = {}
    for i, (leg, k) in enumerate(made.items()):
        model = set_values(base, {K: k}).model
        trial = dataclasses.replace(model_trial(model, commands(*FORWARD), 6500.0, "model_00", seed=i), leg=leg)
        legs[leg] = trial_likelihood_data(trial, settings)
    return legs, made


def test_a_pooled_fit_recovers_each_legs_spring_from_data_made_by_variant_c(fe_model, two_legs):
    """Levenberg–Marquardt on the shared spring (under the published value's prior), the legs'
    deviations, their spread and the two drive levels, from the calibrated value for both legs:
    each leg's spring comes out at the value it was made with, and each trial-leg runs with its
    own leg's value."""
    data, made = two_legs
    options = JointOptions(
        run=RunSettings(t_end_ms=5000.0, transient_ms=1500.0, rtol=1e-5, atol=1e-5),
        likelihood=LikelihoodSettings(n_boot=100), method="lm", n_starts=1, steps=8, screen_points=0,
    )  # fmt: skip
    spec = JointSpec(shared={K: Positive()}, per_trial=LEVEL, pooled=(K,), priors={K: 0.25})
    subject = Subject(fe_model, commands(*FORWARD), DriveLine(FORWARD, angle_deg=0.0))
    result = joint_fit(subject, [data["LM"], data["RM"]], spec, options, levels0=[0.0, 0.0], progress=False)
    values = result.pooling["values"][K]
    assert set(values) == {"LM", "RM"}
    for leg, k in made.items():
        assert values[leg] == pytest.approx(k, rel=0.03), (leg, values, made)
    # at the start both legs had the calibrated value: the fit moved the right leg's by 30 %
    assert values["RM"] / values["LM"] == pytest.approx(RM_FACTOR, rel=0.03)
    for i, leg in enumerate(("LM", "RM")):
        assert float(get_values(result.trial_subject(i), [K])[K]) == pytest.approx(values[leg], rel=1e-9)
        assert float(get_values(result.leg_subject(leg), [K])[K]) == pytest.approx(values[leg], rel=1e-9)
    rec = result.to_json()
    assert rec["pooling"]["sigma"] > 0 and set(rec["pooling"]["eta"][K]) == {"LM", "RM"}
    # the published value's prior acts on the shared (population) value, once; the legs'
    # deviations and their spread have their own priors
    eta, sigma = np.asarray(list(rec["pooling"]["eta"][K].values())), rec["pooling"]["sigma"]
    shift = (np.log(rec["shared"][K]) - np.log(made["LM"])) / 0.25
    expected = 0.5 * shift**2 + 0.5 * np.sum(eta**2) + 0.5 * (sigma / pooling.DEFAULT_SD) ** 2
    assert rec["prior_nll"] == pytest.approx(expected, rel=1e-9)
    history = [row[0] for row in rec["loss_history"] if row[0] is not None]
    assert history[-1] < 0.1 * history[0], history


def test_the_laplace_step_names_the_legs_deviations_and_their_coordinate():
    """The Laplace record of a fit with pooled values (a quadratic loss, no runs): each leg's η
    by name, trained as itself, and σ as ln σ; the intervals follow from the curvature."""
    from stickjax.fit.uncertainty import laplace

    constraints = {K: Positive(), **pooling.constraints((K,))}
    free = {K: jnp.log(2700.0), pooling.SIGMA: jnp.log(0.25), pooling.eta_key(K): jnp.asarray([0.3, -0.3])}

    def residuals(z):  # each free value's own unit-curvature residual about the point above
        return jnp.concatenate([jnp.reshape(z[k] - free[k], -1) for k in sorted(z)])

    rec = laplace(
        lambda z: (0.5 * jnp.sum(residuals(z) ** 2), {}), residuals, free, constraints, ["T:LM", "T:RM"],
        entries={pooling.eta_key(K): ["LM", "RM"]},
    )  # fmt: skip
    eta_lm = rec["values"][f"{pooling.eta_key(K)}[LM]"]
    assert eta_lm["coordinate"] == "x" and eta_lm["value"] == pytest.approx(0.3)
    assert eta_lm["interval_90"] == pytest.approx([0.3 - 1.6449, 0.3 + 1.6449], abs=1e-3)  # unit curvature
    assert rec["values"][pooling.SIGMA]["coordinate"] == "ln x"
