"""The gradient-free fit method (``[fit] method = "cmaes"``, stickjax.fit.cmaes): exit flags,
the record, and a joint fit through it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, commands, model_trial

pytest.importorskip("nevergrad", reason="fit method 'cmaes' needs nevergrad (pip install -e '.[bench]')")

from stickjax.fit.cmaes import CMAES_FLAGS, cmaes  # noqa: E402
from stickjax.fit.constraints import Bounded, Positive  # noqa: E402
from stickjax.fit.drive import DriveLine  # noqa: E402
from stickjax.fit.joint import JointOptions, JointSpec, joint_fit  # noqa: E402
from stickjax.fit.likelihood import LikelihoodSettings, trial_likelihood_data  # noqa: E402
from stickjax.fit.param_paths import Subject  # noqa: E402
from stickjax.solve.settings import RunSettings  # noqa: E402

X = jnp.linspace(0.0, 1.0, 25)
DATA = 2.0 * jnp.exp(-3.0 * X)


def _decay_loss(free, args, static):
    """½ Σ r² of a two-parameter exponential against data made at a = 2, b = 3."""
    del static
    r = free["a"] * jnp.exp(-free["b"] * X) - args
    return 0.5 * jnp.sum(jnp.square(r)), None


def test_cmaes_finds_the_minimum_and_flags_each_start():
    """From (1, 1) CMA-ES gets to the data's (2, 3); with few generations it ends on its
    budget; a start whose every candidate is NaN is 'non-finite' and does not stop the others."""
    free0 = {"a": jnp.asarray([1.0, 1.0, jnp.nan]), "b": jnp.asarray([1.0, 1.0, 1.0])}
    start_loss = float(_decay_loss({"a": 1.0, "b": 1.0}, DATA, None)[0])
    d = cmaes(_decay_loss, free0, DATA, generations=300, sigma=0.5, popsize=8, patience=20, min_delta=1e-9, seed=3)
    flags = d.state["exit_flags"]
    assert set(flags) <= set(CMAES_FLAGS) and flags[2] == "non-finite" and 2 in d.failed
    assert flags[0] == "stalled" and d.state["steps_per_start"][0] < 300
    np.testing.assert_allclose(np.asarray(d.state["best_free"]["a"])[0], 2.0, rtol=1e-3)
    np.testing.assert_allclose(np.asarray(d.state["best_free"]["b"])[0], 3.0, rtol=1e-3)
    assert float(d.state["best_loss"][0]) < 1e-8 * start_loss  # it moved: the start's loss is 0.6
    assert d.state["grad_norm_free"][0] < 1e-3 and d.state["evaluations"] > 100
    # the history is each start's best so far: it never rises
    first = [row[0] for row in d.history]
    assert all(b <= a for a, b in zip(first, first[1:]))
    short = cmaes(_decay_loss, free0, DATA, generations=3, sigma=0.5, popsize=8, seed=3)
    assert short.state["exit_flags"][:2] == ["step budget", "step budget"] and short.state["steps_per_start"][:2] == [
        3,
        3,
    ]


def test_a_joint_fit_by_cmaes_records_its_starts(fe_model):
    """``method = "cmaes"`` from two starts: its record sits under ``cmaes`` in the result, with
    the least squares' fields (flags, gradient norms, best_found_by); no start ends above the
    loss it started from."""
    trial = model_trial(fe_model, commands(*FORWARD), 6000.0)
    options = JointOptions(
        run=RunSettings(t_end_ms=3500.0, transient_ms=1500.0, rtol=1e-5, atol=1e-5),
        likelihood=LikelihoodSettings(n_boot=100), method="cmaes", n_starts=2, steps=3, screen_points=0,
        cmaes_popsize=4,
    )  # fmt: skip
    spec = JointSpec(shared={"springs.k_flexor_flexion": Positive()}, per_trial={"drive.level_ns": Bounded(-0.1, 0.1)})
    subject = Subject(fe_model, commands(*FORWARD), DriveLine(FORWARD, angle_deg=0.0))
    data = [trial_likelihood_data(trial, options.likelihood)]
    # no screen, and the made trial's own level: the screen and the level search have their own tests
    result = joint_fit(subject, data, spec, options, levels0=[0.0], progress=False)
    rec = result.to_json()
    assert rec["method"] == "cmaes" and rec["least_squares"] is None
    starts = rec["cmaes"]
    assert len(starts["exit_flags"]) == 2 and set(starts["exit_flags"]) <= set(CMAES_FLAGS)
    assert starts["steps_per_start"] == [3, 3] and starts["evaluations"] == 2 * (1 + 3 * 4)  # each start, then 3 × 4
    assert starts["screen"]["points"] == 0 and all(np.isfinite(starts["grad_norm_free"]))
    # the start is a candidate too: each start's best so far never rises, and it ends at or below
    # the loss of its start
    from stickjax.fit.joint import joint_loss_function

    loss, _, _ = joint_loss_function(subject, data, spec, options)
    start = {"springs.k_flexor_flexion": jnp.log(fe_model.springs.k_flexor_flexion), "drive.level_ns": jnp.zeros(1)}
    assert min(starts["final_loss"]) <= float(jax.jit(loss)(start)[0]) * (1 + 1e-3)
    for i in range(2):
        curve = [row[i] for row in rec["loss_history"]]
        assert all(b <= a for a, b in zip(curve, curve[1:])), curve
    with pytest.raises(ValueError, match="start_spread"):
        joint_fit(subject, [], spec, JointOptions(method="cmaes", start_spread=0.0))
