"""fit(): constraints, paths, masking of failed starts, checkpoint/resume, and that it fits."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, commands
from hypothesis import given, settings
from hypothesis import strategies as st

import stickjax as sj
from stickjax.analysis import evaluation
from stickjax.analysis import steps as steps_mod
from stickjax.fit import constraints as constraints
from stickjax.fit import fit as F
from stickjax.fit import losses
from stickjax.fit import param_paths as paths
from stickjax.io import recordings as d

# Short runs keep the suite fast: 1.5 s transient, 2 s window (about 4 cycles).
FAST = dict(run=sj.RunSettings(t_end_ms=3500.0, transient_ms=1500.0, rtol=1e-5, atol=1e-5))


@settings(max_examples=50, deadline=None)
@given(st.floats(1e-3, 1e4))
def test_positive_round_trip(x):
    c = constraints.Positive()
    assert float(c.from_free(c.to_free(jnp.asarray(x)))) == pytest.approx(x, rel=1e-12)


@settings(max_examples=50, deadline=None)
@given(st.floats(0.01, 0.99), st.floats(-5, 5), st.floats(0.1, 10))
def test_bounded_round_trip(u, lo, width):
    c = constraints.Bounded(lo, lo + width)
    x = lo + u * width
    assert float(c.from_free(c.to_free(jnp.asarray(x)))) == pytest.approx(x, rel=1e-9, abs=1e-9)
    assert lo < float(c.from_free(jnp.asarray(50.0))) <= lo + width  # never leaves the interval


def test_constraint_checks():
    with pytest.raises(ValueError, match="must be > 0"):
        constraints.Positive().check("x", np.asarray(-1.0))
    with pytest.raises(ValueError, match="must lie in"):
        constraints.Bounded(0.0, 1.0).check("x", np.asarray(1.5))
    with pytest.raises(ValueError, match="lower < upper"):
        constraints.Bounded(1.0, 1.0)


def test_paths(fe_model):
    s = paths.Subject(fe_model, commands(*FORWARD))
    v = paths.get_values(s, ["springs.k_flexor_flexion", "commands.g_app5_ns", "cpg.g_leak_ns"])
    assert float(v["springs.k_flexor_flexion"]) == pytest.approx(197.47)
    assert v["commands.g_app5_ns"].tolist() == [FORWARD[0]]
    s2 = paths.set_values(s, {"commands.g_app5_ns": 0.3, "cpg.g_leak_ns": [1.0, 2.0]})
    assert float(s2.commands.g_app5_ns(0.0)) == 0.3
    assert s2.model.cpg.g_leak_ns.tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match="unknown parameter path 'springs.nope'"):
        paths.get_values(s, ["springs.nope"])
    switching = paths.Subject(fe_model, sj.FECommands(sj.Schedule([0.1, 0.2], [100.0]), sj.Schedule.constant(0.1)))
    with pytest.raises(ValueError, match="only constant commands"):
        paths.get_values(switching, ["commands.g_app5_ns"])


def model_target(model, values=None, noise_deg=0.0, t_end_ms=6000.0):
    """GaitTargets of a model run (the forward drives, optionally changed values)."""
    s = paths.Subject(model, commands(*FORWARD))
    if values:
        s = paths.set_values(s, values)
    tr = sj.simulate(s.model, s.commands, t1_ms=t_end_ms)
    t = np.asarray(tr.ts_ms)
    k = t >= 1500.0
    trial = d.synthetic_trial(t[k], np.asarray(tr.fti_deg)[k], noise_deg=noise_deg)
    return F.targets_from_trial(trial), trial


def test_smooth_losses_match_exact_counterparts(fe_model):
    """Each smooth term against its exact definition on a model run."""
    target, trial = model_target(fe_model)
    tr = sj.simulate(fe_model, commands(*FORWARD), t1_ms=6000.0)
    m = losses.fit_gait_metrics(tr, 1500.0, 1.0)
    t, g, exact = evaluation.simulate_gait(fe_model, commands(*FORWARD), transient_ms=1500.0, t_end_ms=6000.0)
    assert float(m.period_ms) == pytest.approx(exact.period_ms, rel=0.01)
    assert float(m.flexing_fraction) == pytest.approx(exact.flexing_fraction, abs=0.01)
    assert float(m.fti_min_deg) == pytest.approx(exact.fti_min_deg, abs=0.5)
    assert float(m.fti_max_deg) == pytest.approx(exact.fti_max_deg, abs=0.5)
    # Waveform: the model's own folded cycle matches the recorded-style (segmented, phase-
    # averaged, rise-aligned) cycle of the same run.
    cycle = losses.model_cycle_deg(tr, 1500.0, m.period_ms, 50, 6)
    assert float(losses.waveform_error(cycle, target.cycle_deg)) < 0.5  # deg²
    # Re-phasing is independent of where the cycle started.
    _, raw, _ = steps_mod.phase_average(trial.t_ms, trial.gamma_deg, steps_mod.trial_steps(trial))
    np.testing.assert_allclose(losses.rise_aligned_cycle(np.roll(raw, 7)), losses.rise_aligned_cycle(raw), atol=1e-9)
    np.testing.assert_allclose(losses.rise_aligned_cycle(raw), target.cycle_deg)


def test_failed_start_is_masked_and_reported(fe_model):
    """A start that exhausts the step budget is masked; the others carry on."""
    target, _ = model_target(fe_model, {"commands.g_app5_ns": 0.22})
    # The normal start needs about 7.8k solver steps, the stiff one about 9.8k (measured).
    opts = F.FitOptions(
        steps=3,
        n_starts=2,
        patience=50,
        run=sj.RunSettings(t_end_ms=3500.0, transient_ms=1500.0, rtol=1e-5, atol=1e-5, max_steps=8_800),
    )
    stiff = {"springs.k_extensor_extension": 2700.0 * 3e3, "springs.k_flexor_flexion": 197.47 * 3e3}
    res = F.fit(fe_model, commands(*FORWARD), target, options=opts, starts=[{}, stiff], progress=False)
    assert list(res.failed) == [1] and "max_steps" in res.failed[1]
    assert res.best_start == 0
    assert all(row[1] is None for row in res.loss_history)
    assert all(row[0] is not None for row in res.loss_history)
    assert res.loss_history[-1][0] < res.loss_history[0][0]
    # The failed start keeps its start values, and its spread is excluded.
    np.testing.assert_allclose(res.values["springs.k_flexor_flexion"][1], 197.47 * 3e3)
    assert res.spread()["springs.k_flexor_flexion"]["rel_std"] == pytest.approx(0.0)


def test_checkpoint_resume_equals_uninterrupted(fe_model, tmp_path):
    target, _ = model_target(fe_model, {"commands.g_app5_ns": 0.22})
    trained = ["commands.g_app5_ns", "joint.viscosity_b_v_g_per_s"]
    kw = dict(trained=trained, progress=False)
    full = F.fit(fe_model, commands(*FORWARD), target, options=F.FitOptions(steps=3, n_starts=2, **FAST), **kw)
    ck = tmp_path / "ck.npz"
    F.fit(
        fe_model,
        commands(*FORWARD),
        target,
        options=F.FitOptions(steps=1, n_starts=2, checkpoint_every=1, **FAST),
        checkpoint=ck,
        **kw,
    )
    # Same fit, longer budget: the fingerprint ignores nothing but must accept only this fit.
    with pytest.raises(ValueError, match="different fit"):
        F.fit(
            fe_model,
            commands(*FORWARD),
            target,
            options=F.FitOptions(steps=3, n_starts=3, **FAST),
            checkpoint=ck,
            resume=True,
            **kw,
        )
    resumed = F.fit(
        fe_model,
        commands(*FORWARD),
        target,
        options=F.FitOptions(steps=3, n_starts=2, checkpoint_every=1, **FAST),
        checkpoint=ck,
        resume=True,
        **kw,
    )
    assert resumed.steps_run == 3 and len(resumed.loss_history) == 3
    for p in trained:
        np.testing.assert_allclose(resumed.values[p], full.values[p], rtol=1e-10)
    np.testing.assert_allclose(resumed.best_loss, full.best_loss, rtol=1e-10)


def test_fit_input_errors(fe_model):
    target, _ = model_target(fe_model)
    cmd = commands(*FORWARD)
    with pytest.raises(ValueError, match="unknown parameter path"):
        F.fit(fe_model, cmd, target, trained=["springs.bogus"], progress=False)
    with pytest.raises(ValueError, match="must lie in"):
        F.fit(fe_model, cmd, target, trained={"commands.g_app5_ns": constraints.Bounded(0.3, 0.5)}, progress=False)
    with pytest.raises(ValueError, match="untrained"):
        F.fit(fe_model, cmd, target, trained=["commands.g_app5_ns"], starts=[{"cpg.g_leak_ns": 1.0}], progress=False)
    with pytest.raises(ValueError, match="cannot hold a target period"):
        F.fit(
            fe_model,
            cmd,
            target,
            options=F.FitOptions(run=sj.RunSettings(t_end_ms=2000.0, transient_ms=1500.0)),
            progress=False,
        )
    with pytest.raises(ValueError, match="steps"):
        F.FitOptions(steps=0)


def test_a_non_finite_step_backtracks_with_half_the_step():
    """A step into the region where the loss is NaN goes back to the best iterate and retries
    with half the step; without retries the start is masked at once."""
    from stickjax.fit.descent import descend

    def loss_fn(free, args, static):
        x = free["x"][0]
        return (x - 2.0) ** 2 + jnp.log(1.5 - x), None  # NaN for x > 1.5, minimum at its edge

    x0 = {"x": jnp.asarray([[1.0]])}
    run = descend(loss_fn, x0, None, steps=12, learning_rate=0.8)
    assert not run.failed and int(run.state["backtracks"][0]) >= 1
    assert float(run.state["step_scale"][0]) < 1.0
    assert 1.0 < float(run.state["best_free"]["x"][0, 0]) < 1.5
    assert np.isfinite(float(run.state["best_loss"][0]))
    strict = descend(loss_fn, x0, None, steps=12, learning_rate=0.8, max_backtracks=0)
    assert list(strict.failed) == [0] and "step 2" in strict.failed[0]
    assert float(strict.state["best_free"]["x"][0, 0]) == 1.0
