"""The smooth gait-phase losses (T10b, :mod:`stickjax.fit.gait_phase_loss`): they match their
exact counterparts on leg runs, move with the events they measure, carry gradients, and enter
the leg's joint likelihood; bad combinations are refused."""

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import ROOT

import stickjax as sj
from stickjax.analysis.observables import crossing_period_ms
from stickjax.analysis.steps import gait_phases, segment_steps
from stickjax.fit.gait_phase_loss import phase_terms, recorded_phase_data, smooth_gait_phases, stance_margin_deg
from stickjax.fit.heldout import model_stance
from stickjax.fit.joint import JointOptions, JointSpec, joint_loss_function
from stickjax.fit.likelihood import LikelihoodSettings, trial_likelihood_data
from stickjax.fit.param_paths import Subject
from stickjax.io.errors import ConfigError, DataError
from stickjax.io.job_files import load_fit_job
from stickjax.io.recordings import synthetic_trial
from stickjax.model.leg import LegCommands
from stickjax.solve.settings import RunSettings

TRANSIENT_MS = 2000.0


@pytest.fixture(scope="module")
def leg_run():
    leg, _ = sj.load_params(Path(ROOT) / "configs/params/leg.toml", "leg")
    cmd = eqx.tree_at(lambda c: c.g_app5_ns, LegCommands.forward(), sj.Schedule.constant(0.2195))
    traj = sj.simulate(leg, cmd, t1_ms=8000.0)
    return leg, cmd, traj


def _smooth(leg, traj, gamma=None):
    g = traj.fti_deg if gamma is None else gamma
    mask = (traj.ts_ms >= TRANSIENT_MS).astype(float)
    period = crossing_period_ms(traj.ts_ms, g, mask)
    return smooth_gait_phases(traj.ts_ms, g, stance_margin_deg(leg, traj), mask, period)


def _exact(leg, traj):
    t = np.asarray(traj.ts_ms)
    keep = t >= TRANSIENT_MS
    steps = segment_steps(t[keep], np.asarray(traj.fti_deg)[keep], model_stance(leg, traj.ys)[keep])
    return gait_phases(steps), steps


def _own_trial(leg, traj, stance=True):
    """The run after the transient as a recorded trial-leg, with the leg's stance flags (or none)."""
    t = np.asarray(traj.ts_ms)
    keep = t >= TRANSIENT_MS
    flags = model_stance(leg, traj.ys)[keep] if stance else None
    return synthetic_trial(t[keep], np.asarray(traj.fti_deg)[keep], name="leg", stance=flags, seed=1)


def _circ(a, b):
    d = abs(a - b) % 1.0
    return min(d, 1.0 - d)


def test_the_smooth_gait_phases_match_the_exact_ones_on_a_leg_run(leg_run):
    leg, _, traj = leg_run
    exact, _ = _exact(leg, traj)
    smooth = _smooth(leg, traj).phases()
    assert exact["n_steps_with_touchdown"] >= 8
    assert _circ(float(smooth.flexion_onset_phase), exact["flexion_onset_phase"]) < 0.005
    assert _circ(float(smooth.extension_onset_phase), exact["extension_onset_phase"]) < 0.005
    assert float(smooth.duty_factor) == pytest.approx(exact["duty_factor"], abs=0.005)


def test_a_later_flexion_moves_the_phase_by_the_delay_over_the_period_and_has_a_gradient(leg_run):
    """γ delayed by ``s`` ms against the stance: the onset phases after touchdown grow by
    ``s / P``; the gradient of the (differentiable) extension phase says the same."""
    leg, _, traj = leg_run
    ts, g = traj.ts_ms, traj.fti_deg
    period = float(crossing_period_ms(ts, g, (ts >= TRANSIENT_MS).astype(float)))

    def phase(shift_ms):
        delayed = jnp.interp(ts - shift_ms, ts, g)
        return _smooth(leg, traj, delayed).phases().extension_onset_phase

    base, later = float(phase(0.0)), float(phase(20.0))
    assert later - base == pytest.approx(20.0 / period, rel=0.01)
    # between samples (the interpolated delay's derivative is one-sided on them)
    grad = float(jax.grad(phase)(5.5))
    assert np.isfinite(grad) and grad == pytest.approx(1.0 / period, rel=0.05)


def test_the_duty_factor_gradient_follows_the_stance_threshold(leg_run):
    """A higher β threshold keeps the leg down longer: the smooth duty factor grows, and its
    derivative in the threshold is finite and positive."""
    leg, _, traj = leg_run
    ts = traj.ts_ms
    mask = (ts >= TRANSIENT_MS).astype(float)
    period = crossing_period_ms(ts, traj.fti_deg, mask)
    margin = stance_margin_deg(leg, traj)

    def duty(shift_deg):
        return smooth_gait_phases(ts, traj.fti_deg, margin + shift_deg, mask, period).duty_factor

    d = float(jax.grad(duty)(0.0))
    assert np.isfinite(d) and d > 0
    assert float(duty(2.0)) > float(duty(0.0))


def test_recorded_gait_phases_have_bootstrap_scales_and_need_stance_flags(leg_run):
    leg, _, traj = leg_run
    exact, steps = _exact(leg, traj)
    target, scale = recorded_phase_data("run", steps, n_boot=200, seed=0)
    assert float(target.flexion_onset_phase) == pytest.approx(exact["flexion_onset_phase"], abs=1e-12)
    assert float(target.duty_factor) == pytest.approx(exact["duty_factor"], abs=1e-12)
    assert all(float(v) > 0 for v in scale.as_dict().values())
    t = np.asarray(traj.ts_ms)
    keep = t >= TRANSIENT_MS
    no_flags = segment_steps(t[keep], np.asarray(traj.fti_deg)[keep])
    with pytest.raises(DataError, match="gait file"):
        recorded_phase_data("run", no_flags, n_boot=50, seed=0)


def test_the_gait_phase_terms_are_small_for_the_run_that_made_the_data_and_grow_when_shifted(leg_run):
    leg, _, traj = leg_run
    trial = _own_trial(leg, traj)
    data = trial_likelihood_data(trial, LikelihoodSettings(gait_phase=True, n_boot=200))
    assert data.phases is not None and "duty_factor_scale" in data.scales()
    own = phase_terms(_smooth(leg, traj), *data.phases)
    delayed = jnp.interp(traj.ts_ms - 60.0, traj.ts_ms, traj.fti_deg)
    shifted = phase_terms(_smooth(leg, traj, delayed), *data.phases)
    assert float(shifted["onset_phase"]) > 10 * float(own["onset_phase"]) + 1.0
    with pytest.raises(DataError, match="touchdown"):
        trial_likelihood_data(_own_trial(leg, traj, stance=False), LikelihoodSettings(gait_phase=True))


def test_the_joint_loss_of_the_leg_has_gait_phase_terms_and_refuses_the_fe_system(leg_run):
    leg, cmd, traj = leg_run
    trial = _own_trial(leg, traj)
    settings = LikelihoodSettings(gait_phase=True, n_boot=100)
    options = JointOptions(run=RunSettings(t_end_ms=5000.0, transient_ms=TRANSIENT_MS), likelihood=settings)
    data = [trial_likelihood_data(trial, settings)]
    subject = Subject(leg, cmd)
    spec = JointSpec(shared={"fe.joint.viscosity_b_v_g_per_s": sj.Positive()}, per_trial={})
    loss, args, _ = joint_loss_function(subject, data, spec, options)
    free = {"fe.joint.viscosity_b_v_g_per_s": jnp.log(leg.fe.joint.viscosity_b_v_g_per_s)}
    total, aux = jax.jit(loss)(free)
    assert {"onset_phase", "duty_factor"} <= set(aux["terms"]) and np.isfinite(float(total))
    fe, _ = sj.load_params(Path(ROOT) / "configs/params/fe.toml", "fe")
    fe_spec = JointSpec(shared={"joint.viscosity_b_v_g_per_s": sj.Positive()}, per_trial={})
    with pytest.raises(ValueError, match="system = 'leg'"):
        joint_loss_function(
            Subject(fe, sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1))), data, fe_spec, options
        )


def test_gait_phase_terms_for_the_fe_system_are_refused_in_the_job_file(tmp_path):
    fti = Path(ROOT) / "configs" / "fit_fti.toml"
    text = fti.read_text().replace("[likelihood]", "[likelihood]\ngait_phase = true", 1)
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text.replace('params = "params/', f'params = "{ROOT}/configs/params/', 1))
    with pytest.raises(ConfigError, match="gait_phase needs system = 'leg'"):
        load_fit_job(cfg)
