"""The lean forward integrator (stickjax.solve.lean): diffrax's method in a bare loop.

It must agree with diffrax to the tolerance's own error, honour the schedules' switch times,
report failures as diffrax does, keep new parameter values from recompiling, and pass reverse-
mode gradients through to diffrax's.
"""

from pathlib import Path

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, commands

import stickjax as sj
from stickjax.fit.sweep import failure_code
from stickjax.solve.simulate import resolve_backend, trace_count

ROOT = Path(__file__).resolve().parents[1]
T1 = 400.0


class Ramp(eqx.Module):
    """dy/dt = u(t), u a switched schedule: the exact solution is piecewise linear."""

    rate: jax.Array

    def initial_state(self):
        return jnp.zeros(())

    def __call__(self, t, y, commands):
        return self.rate * commands.u(t)


class RampCommands(eqx.Module):
    u: sj.Schedule

    def jump_times_ms(self):
        return self.u.jump_times_ms()


def test_lean_agrees_with_diffrax_on_the_fe_system(fe_model):
    a = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, backend="diffrax")
    b = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, backend="lean")
    assert bool(a.ok) and bool(b.ok)
    np.testing.assert_array_equal(np.asarray(a.ts_ms), np.asarray(b.ts_ms))
    # the same method and controller: the same number of steps to within a few percent
    assert abs(int(b.num_steps) - int(a.num_steps)) <= 0.05 * int(a.num_steps)
    for x, y in [(a.fti_deg, b.fti_deg), (a.c5_v_mv, b.c5_v_mv), (a.flexor_activation, b.flexor_activation)]:
        scale = float(np.ptp(np.asarray(x)))
        assert float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) < 1e-3 * scale


def test_lean_agrees_with_diffrax_on_the_leg():
    leg_model, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    cmd = sj.LegCommands.forward()
    a = sj.simulate(leg_model, cmd, t1_ms=300.0, save_dt_ms=5.0, backend="diffrax")
    b = sj.simulate(leg_model, cmd, t1_ms=300.0, save_dt_ms=5.0, backend="lean")
    assert bool(b.ok)
    for x, y in zip(jax.tree.leaves(a.ys), jax.tree.leaves(b.ys)):
        x, y = np.asarray(x), np.asarray(y)
        assert float(np.max(np.abs(x - y))) <= 1e-3 * max(float(np.ptp(x)), 1e-3)


def test_switch_times_are_stepped_to_not_over():
    """With loose tolerances the controller would straddle the switch at 1.2345 ms; a step
    across it would smear the kink (an error of order h·Δu). Honoured, the piecewise-linear
    solution is exact to rounding."""
    model = Ramp(jnp.asarray(2.0))
    cmd = RampCommands(sj.Schedule([1.0, -3.0], [1.2345]))
    ts = np.linspace(0.0, 5.0, 41)
    traj = sj.simulate(model, cmd, t1_ms=5.0, save_ts_ms=ts, rtol=1e-3, atol=1e-3, dt0_ms=0.7, backend="lean")
    exact = np.where(ts < 1.2345, 2.0 * ts, 2.0 * 1.2345 - 6.0 * (ts - 1.2345))
    np.testing.assert_allclose(np.asarray(traj.ys), exact, atol=1e-9)


def test_the_step_budget_is_a_failed_run_not_an_exception(fe_model):
    traj = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, max_steps=50, backend="lean")
    assert int(traj.result_code) == dfx.RESULTS.max_steps_reached._value
    assert not bool(traj.ok)
    assert int(failure_code(traj.result_code, traj.finite)) == 1
    assert int(traj.num_steps) == 50


def test_a_non_finite_field_ends_the_run_as_a_failure():
    class Blowup(eqx.Module):
        def initial_state(self):
            return jnp.ones(())

        def __call__(self, t, y, commands):
            return jnp.where(t > 1.0, jnp.nan, y)

    traj = sj.simulate(Blowup(), None, t1_ms=3.0, backend="lean")
    assert not bool(traj.ok)
    assert int(failure_code(traj.result_code, traj.finite)) == 3
    assert int(traj.num_steps) < 10_000  # it stopped, rather than burn the budget


def test_new_parameter_values_do_not_recompile_the_lean_loop(fe_model):
    sj.simulate(fe_model, commands(*FORWARD), t1_ms=200.0, backend="lean")
    before = trace_count()
    changed = eqx.tree_at(lambda m: m.springs.k_extensor_extension, fe_model, jnp.asarray(2500.0))
    traj = sj.simulate(changed, commands(0.21, 0.11), t1_ms=200.0, rtol=1e-7, atol=1e-7, backend="lean")
    assert trace_count() == before
    assert bool(traj.ok)


def test_lean_under_vmap_equals_one_run_at_a_time(fe_model):
    g5s = jnp.asarray([0.19, 0.2095, 0.23])

    def run(g5):
        return sj.simulate(fe_model, commands(g5, FORWARD[1]), t1_ms=200.0, backend="lean").fti_deg

    batched = np.asarray(jax.jit(jax.vmap(run))(g5s))
    looped = np.stack([np.asarray(run(g)) for g in g5s])
    np.testing.assert_allclose(batched, looped, rtol=1e-9, atol=1e-9)


def test_reverse_mode_through_lean_is_diffraxs_gradient(fe_model):
    def loss(k, backend):
        m = eqx.tree_at(lambda m: m.springs.k_extensor_extension, fe_model, k)
        return jnp.mean(sj.simulate(m, commands(*FORWARD), t1_ms=150.0, backend=backend).fti_deg)

    k = jnp.asarray(float(fe_model.springs.k_extensor_extension))
    g_lean = jax.grad(loss)(k, "lean")
    g_diffrax = jax.grad(loss)(k, "diffrax")
    assert np.isfinite(float(g_lean)) and float(g_lean) != 0.0
    np.testing.assert_allclose(float(g_lean), float(g_diffrax), rtol=1e-12)


def test_backend_choice():
    cpu = jax.default_backend() == "cpu"
    assert resolve_backend("auto") == ("lean" if cpu else "diffrax")
    assert resolve_backend("auto", solver=dfx.Dopri5()) == "diffrax"
    assert resolve_backend("auto", adjoint=dfx.ForwardMode()) == "diffrax"
    assert resolve_backend("diffrax") == "diffrax"
    with pytest.raises(ValueError, match="Dopri5"):
        resolve_backend("lean", solver=dfx.Dopri5())
    with pytest.raises(ValueError, match="stepsize_controller"):
        resolve_backend("lean", stepsize_controller=dfx.ConstantStepSize())
    with pytest.raises(ValueError, match="backend must be one of"):
        resolve_backend("fast")
    run = sj.RunSettings()
    assert run.for_gradients().backend == "diffrax"
    assert sj.RunSettings(backend="lean").for_gradients().backend == "lean"


def test_job_files_choose_the_backend(tmp_path):
    from stickjax.io.schema import SimulationTable, SolverTable, run_settings

    assert run_settings(SimulationTable(), SolverTable(backend="diffrax")).backend == "diffrax"
    assert run_settings(SimulationTable(), SolverTable(backend="numba")).backend == "numba"
    with pytest.raises(ValueError):
        SolverTable(backend="cuda")


def test_the_numba_backend_without_numba_names_the_install_line(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "numba" else real(name, *a))
    with pytest.raises(ValueError, match=r"pip install 'stickjax\[cpu\]'"):
        resolve_backend("numba")
    assert resolve_backend("lean") == "lean"
