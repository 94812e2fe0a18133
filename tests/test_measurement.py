"""The measurement model of a joint fit (issue 33, variant b): a γ offset and gain per leg."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, ROOT, commands, model_trial

from stickjax.fit.constraints import Bounded
from stickjax.fit.drive import DriveLine
from stickjax.fit.joint import JointOptions, JointSpec, joint_fit
from stickjax.fit.likelihood import LikelihoodSettings, trial_likelihood_data
from stickjax.fit.measurement import (
    GAIN,
    MEASUREMENT,
    OFFSET,
    PIVOT_DEG,
    leg_of,
    legs_of,
    targets_on_model_scale,
)
from stickjax.fit.param_paths import Subject
from stickjax.solve.settings import RunSettings

LEVEL = {"drive.level_ns": Bounded(-0.1, 0.1)}


@pytest.fixture(scope="module")
def two_legs(fe_model):
    """One trial of the model's two middle legs (different noise), as likelihood data; the
    left leg's recorded angle is 10° above the model's (a marker placed off the joint)."""
    settings = LikelihoodSettings(n_boot=100)
    legs = {}
    for i, leg in enumerate(("LM", "RM")):
        trial = model_trial(fe_model, commands(*FORWARD), 6500.0, "model_00", seed=i)
        trial = dataclasses.replace(trial, leg=leg)
        if leg == "LM":
            trial = dataclasses.replace(trial, gamma_deg=trial.gamma_deg + 10.0)
        legs[leg] = trial_likelihood_data(trial, settings)
    return legs


def test_the_targets_move_onto_the_models_scale_and_the_residual_is_the_models(two_legs):
    d = two_legs["RM"]
    same, noise = targets_on_model_scale(d.targets, d.noise, jnp.asarray(0.0), jnp.asarray(1.0))
    for a, b in zip(jax.tree.leaves((same, noise)), jax.tree.leaves((d.targets, d.noise))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-12)
    o, g = jnp.asarray(4.0), jnp.asarray(1.3)
    t, n = targets_on_model_scale(d.targets, d.noise, o, g)
    # (m − t') / σ' is the model's angle on the recording's scale against the recording
    m = jnp.asarray(70.0)
    direct = (PIVOT_DEG + g * (m - PIVOT_DEG) + o - d.targets.fti_min_deg) / d.noise.fti_min_deg
    assert float((m - t.fti_min_deg) / n.fti_min_deg) == pytest.approx(float(direct), rel=1e-12)
    assert float(t.period_ms) == float(d.targets.period_ms)  # timing is no angle
    assert float(n.flexing_fraction) == float(d.noise.flexing_fraction)


def test_legs_come_from_the_labels_and_only_the_measurement_is_per_leg(two_legs):
    assert leg_of("Animal12_110415_00_32:LM") == "LM" and leg_of("model_00:RM (synthetic)") == "RM"
    with pytest.raises(ValueError, match="names no leg"):
        leg_of("Animal12_110415_00_32")
    legs, index = legs_of([two_legs["RM"], two_legs["LM"], two_legs["RM"]])
    assert legs == ("LM", "RM") and index.tolist() == [1, 0, 1]
    with pytest.raises(ValueError, match="only the measurement model"):
        JointSpec(shared={}, per_trial=LEVEL, per_leg={"springs.k_flexor_flexion": Bounded(0.0, 1.0)}).check()
    with pytest.raises(ValueError, match="priors on the per-leg values"):
        JointSpec(shared={}, per_trial=LEVEL, per_leg=MEASUREMENT, priors={GAIN: 0.1}).check()


def test_a_measurement_model_fit_removes_a_planted_offset_on_one_leg(fe_model, two_legs):
    """Levenberg–Marquardt on the two legs' drive levels and offsets: the left leg's offset comes
    out at the planted 10°, the right leg's at 0, and the loss falls far below the start's."""
    options = JointOptions(
        run=RunSettings(t_end_ms=5000.0, transient_ms=1500.0, rtol=1e-5, atol=1e-5),
        likelihood=LikelihoodSettings(n_boot=100), method="lm", n_starts=1, steps=6, screen_points=0,
    )  # fmt: skip
    spec = JointSpec(shared={}, per_trial=LEVEL, per_leg={OFFSET: MEASUREMENT[OFFSET]})
    subject = Subject(fe_model, commands(*FORWARD), DriveLine(FORWARD, angle_deg=0.0))
    result = joint_fit(subject, [two_legs["LM"], two_legs["RM"]], spec, options, levels0=[0.0, 0.0], progress=False)
    offsets = result.per_leg[OFFSET]
    assert set(offsets) == {"LM", "RM"}
    assert offsets["LM"] == pytest.approx(10.0, abs=0.5) and offsets["RM"] == pytest.approx(0.0, abs=0.5)
    rec = result.to_json()
    assert rec["per_leg"] == {OFFSET: offsets} and OFFSET in rec["provenance"]
    history = [row[0] for row in rec["loss_history"] if row[0] is not None]
    assert history[-1] < 0.1 * history[0], history


def test_a_synthetic_stand_in_keeps_the_leg_it_stands_in_for():
    """The fit job's synthetic reference labels each stand-in with its trial-leg's leg, so a
    per-leg measurement model fits one offset and gain per leg on synthetic data too (it was
    ``…_LM:model``: every stand-in on one leg, "model")."""
    from stickjax.app.fit_job import synthetic_reference
    from stickjax.io.job_files import load_fit_job

    job = load_fit_job(
        f"{ROOT}/configs/fit_fti.toml",
        [
            'data.fit=["Animal12_110415_00_32:RM", "Animal12_110415_00_32:LM"]',
            "data.evaluate=[]",
            "simulation.transient_ms=200.0",
            "synthetic.duration_ms=300.0",
        ],
    )
    model, _ = job.load_model()
    fitted, held, _ = synthetic_reference(job, model)
    assert [t.label for t in fitted] == [
        "synthetic_Animal12_110415_00_32:RM (synthetic)",
        "synthetic_Animal12_110415_00_32:LM (synthetic)",
    ]
    assert [leg_of(t.label) for t in fitted] == ["RM", "LM"] and held == []
