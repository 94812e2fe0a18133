"""simulate(): no recompiles for new parameter values, vmap equals a loop, clear argument errors."""

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, commands

import stickjax as sj
from stickjax.solve.simulate import trace_count

T1 = 400.0  # short runs: these tests are about the machinery, not the gait


def test_new_parameter_values_do_not_recompile(fe_model):
    sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1)
    before = trace_count()
    changed = eqx.tree_at(
        lambda m: (m.cpg.g_leak_ns, m.springs.k_extensor_extension),
        fe_model,
        (fe_model.cpg.g_leak_ns * 1.1, jnp.asarray(2500.0)),
    )
    traj = sj.simulate(changed, commands(0.21, 0.11), t1_ms=T1)
    sj.simulate(fe_model, commands(0.19, 0.12), t1_ms=T1, rtol=1e-7, atol=1e-7)  # tolerances are arrays too
    assert trace_count() == before
    assert bool(traj.ok)


def test_vmap_over_parameters_equals_python_loop(fe_model):
    g5s = jnp.asarray([0.19, 0.2095, 0.23])

    def run(g5):
        return sj.simulate(
            fe_model,
            commands(g5, FORWARD[1]),
            t1_ms=T1,
            stepsize_controller=dfx.ConstantStepSize(),
            dt0_ms=0.025,
            max_steps=20_000,
        ).fti_deg

    batched = jax.jit(jax.vmap(run))(g5s)
    looped = np.stack([np.asarray(run(g)) for g in g5s])
    np.testing.assert_allclose(np.asarray(batched), looped, rtol=1e-10, atol=1e-10)
    assert np.ptp(looped[:, -1]) > 0  # the drives really differ in effect


def test_schedule_switch_times_are_announced_and_respected(fe_model):
    """A drive switched at 200 ms changes the run from then on, and not before."""
    switched = sj.FECommands(sj.Schedule([FORWARD[0], 0.0], [200.0]), sj.Schedule.constant(FORWARD[1]))
    a = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1)
    b = sj.simulate(fe_model, switched, t1_ms=T1)
    t = np.asarray(a.ts_ms)
    np.testing.assert_allclose(np.asarray(a.c5_v_mv)[t < 199], np.asarray(b.c5_v_mv)[t < 199], atol=1e-5)
    assert np.max(np.abs(np.asarray(a.c5_v_mv)[t > 250] - np.asarray(b.c5_v_mv)[t > 250])) > 1.0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"t1_ms": -5.0}, "t0_ms < t1_ms"),
        ({"t1_ms": 100.0, "save_dt_ms": 0.0}, "save_dt_ms must be > 0"),
        ({"t1_ms": 100.0, "rtol": -1.0}, "rtol and atol must be > 0"),
        ({"t1_ms": 100.0, "solver": "tsit5"}, "diffrax solver object"),
        ({"t1_ms": 100.0, "save_ts_ms": [0.0, 200.0]}, "must be non-decreasing and lie in"),
    ],
)
def test_bad_arguments_raise_before_tracing(fe_model, kwargs, message):
    with pytest.raises((ValueError, TypeError), match=message):
        sj.simulate(fe_model, commands(*FORWARD), **kwargs)


def test_running_out_of_steps_is_reported_not_raised(fe_model):
    traj = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, max_steps=10)
    assert not bool(traj.ok)


def test_schedule_validation():
    with pytest.raises(ValueError, match="one more value than switch times"):
        sj.Schedule([1.0, 2.0], [])
    with pytest.raises(ValueError, match="increase strictly"):
        sj.Schedule([1.0, 2.0, 3.0], [5.0, 5.0])
    s = sj.Schedule([1.0, 2.0, 3.0], [10.0, 20.0])
    assert [float(s(t)) for t in (0.0, 10.0, 15.0, 25.0)] == [1.0, 2.0, 2.0, 3.0]


@pytest.mark.parametrize("flat_state", [True, False])
def test_flat_state_solve_equals_a_solve_over_the_named_state(fe_model, flat_state):
    """With flat_state, simulate hands diffrax one flat array; the result, unravelled into the
    named state, is the solve diffrax makes over the state pytree itself (same fixed steps, so
    equal to round-off). Without it, simulate solves over the pytree: the same again."""
    cmd = commands(*FORWARD)
    save = jnp.arange(0.0, T1 + 0.5, 5.0)
    traj = sj.simulate(
        fe_model,
        cmd,
        t1_ms=T1,
        save_ts_ms=save,
        stepsize_controller=dfx.ConstantStepSize(),
        dt0_ms=0.025,
        flat_state=flat_state,
    )
    ref = dfx.diffeqsolve(
        dfx.ODETerm(fe_model),
        dfx.Tsit5(),
        0.0,
        T1,
        0.025,
        fe_model.initial_state(),
        args=cmd,
        saveat=dfx.SaveAt(ts=save),
        stepsize_controller=dfx.ConstantStepSize(),
        max_steps=100_000,
    )
    assert jax.tree.structure(traj.ys) == jax.tree.structure(ref.ys)  # named states come back
    for got, want in zip(jax.tree.leaves(traj.ys), jax.tree.leaves(ref.ys)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-9, atol=1e-9)
