"""The numba backend (stickjax.solve.numba_loop): the lean loop compiled outside XLA, over a vector
field written out from the model's own jaxpr (stickjax.solve.jaxpr_source).

It must compute what the model computes (the generated field equals the jax field), agree
with the lean loop to the tolerance's own error, keep new parameter values from generating or
compiling anything again, report the step budget as the other backends do, and refuse to run
where it cannot (under a trace, or with a method it does not have)."""

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, commands

import stickjax as sj

pytest.importorskip("numba", reason="the numba backend needs numba (the dev extra installs it)")

from stickjax.solve import numba_loop  # noqa: E402
from stickjax.solve.jaxpr_source import UnsupportedPrimitive, field_source  # noqa: E402

T1 = 400.0


@pytest.fixture(autouse=True, scope="module")
def _own_cache(tmp_path_factory):
    """Generated modules in this run's own folder, so a stale cache cannot make a test pass."""
    old = numba_loop.CACHE_DIR
    numba_loop.CACHE_DIR = tmp_path_factory.mktemp("numba")
    yield
    numba_loop.CACHE_DIR = old


def _run_source(source, *args):
    """The generated field compiled by numba (as the backend compiles it), run once."""
    out = np.empty(args[1].shape)
    numba_loop._compiled_module(source).field(*args, out)
    return out


def test_the_generated_field_is_the_models_field(fe_model):
    """The FE system's field written out and compiled by numba equals jax's at a state off the
    trajectory (every primitive of the model's jaxpr exercised at once)."""
    from jax.flatten_util import ravel_pytree

    cmd = commands(*FORWARD)
    y0 = fe_model.initial_state()
    flat0, unravel = ravel_pytree(y0)
    dynamic, static = eqx.partition((fe_model, cmd), eqx.is_array)
    leaves, treedef = jax.tree.flatten(dynamic)

    def field(t, y, *xs):
        m, c = eqx.combine(jax.tree.unflatten(treedef, xs), static)
        return ravel_pytree(m(t, unravel(y), c))[0]

    rng = np.random.default_rng(0)
    y = np.asarray(flat0) * (1 + 0.1 * rng.standard_normal(flat0.shape)) + 0.01 * rng.standard_normal(flat0.shape)
    source, layout = field_source(field, np.float64(0.0), np.asarray(flat0), [np.asarray(x) for x in leaves])
    for t in (3.0, 250.0):
        got = _run_source(source, t, y, layout.pack(leaves))
        want = np.asarray(field(t, jnp.asarray(y), *leaves))
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_max_and_min_propagate_nan_and_division_by_zero_is_infinite():
    """XLA's semantics where a smooth, NaN-safe field relies on them."""

    def f(t, y, a):
        return jnp.stack(
            [jnp.maximum(y[0], a), jnp.minimum(y[1], a), y[1] / (y[1] - y[1]), jnp.where(y[0] > t, 1.0, 2.0)]
        )

    y = np.asarray([np.nan, 1.0, 0.0, 0.0])
    source, layout = field_source(f, np.float64(0.0), y, [np.float64(0.5)])
    got = _run_source(source, 0.0, y, layout.pack([0.5]))
    assert np.isnan(got[0]) and got[1] == 0.5 and np.isinf(got[2]) and got[3] == 2.0


def test_an_unknown_primitive_is_named():
    with pytest.raises(UnsupportedPrimitive, match="cumsum"):
        field_source(lambda t, y: jnp.cumsum(y), np.float64(0.0), np.zeros(3), [])


def test_numba_agrees_with_lean_and_new_values_compile_nothing(fe_model):
    """The same method and controller: step counts within 1 %, states within the tolerance's
    error. A second parameter value is a new vector for the same machine code."""
    a = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, backend="lean")
    b = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, backend="numba")
    assert bool(a.ok) and bool(b.ok)
    np.testing.assert_array_equal(np.asarray(a.ts_ms), np.asarray(b.ts_ms))
    assert abs(int(b.num_steps) - int(a.num_steps)) <= 0.01 * int(a.num_steps)
    for x, y in [(a.fti_deg, b.fti_deg), (a.c5_v_mv, b.c5_v_mv), (a.flexor_activation, b.flexor_activation)]:
        assert float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) < 1e-3 * float(np.ptp(np.asarray(x)))
    generated = numba_loop.field_for.cache_info().misses
    stiffer = eqx.tree_at(
        lambda m: m.springs.k_extensor_extension, fe_model, 1.5 * fe_model.springs.k_extensor_extension
    )
    c = sj.simulate(stiffer, commands(*FORWARD), t1_ms=T1, backend="numba")
    d = sj.simulate(stiffer, commands(*FORWARD), t1_ms=T1, backend="lean")
    assert numba_loop.field_for.cache_info().misses == generated
    assert float(np.max(np.abs(np.asarray(c.fti_deg) - np.asarray(b.fti_deg)))) > 0.1  # the new value was used
    assert float(np.max(np.abs(np.asarray(c.fti_deg) - np.asarray(d.fti_deg)))) < 1e-3 * float(
        np.ptp(np.asarray(d.fti_deg))
    )


def test_the_step_budget_and_bad_requests_are_reported(fe_model):
    short = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, backend="numba", max_steps=50)
    lean = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, backend="lean", max_steps=50)
    assert int(short.result_code) == int(lean.result_code) == int(dfx.RESULTS.max_steps_reached._value)
    assert not bool(short.ok) and np.isinf(np.asarray(short.fti_deg)[-1])
    with pytest.raises(ValueError, match="Tsitouras"):
        sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, backend="numba", solver=dfx.Kvaerno5())


def test_a_numba_sweep_gives_the_vmap_sweeps_metrics_and_marks_the_budget(fe_model):
    """The same samples through ``SweepOptions(backend="numba")`` and ``"vmap"``: the same
    oscillating flags and failures, periods and γ ranges to the tolerance's error; a step budget
    too small for one stiff sample (6 500 steps where it needs more; the others take about
    5 550) fails it in both."""
    from stickjax.fit import sweep as S

    samples = {  # the last one stiff (test_sweep.py's diverging sample): about 25 % more steps
        "commands.g_app5_ns": [0.15, 0.21, 0.27, 0.19],
        "springs.k_extensor_extension": [2700.0, 2700.0, 2700.0, 2700.0 * 3e3],
        "springs.k_flexor_flexion": [197.47, 197.47, 197.47, 197.47 * 3e3],
    }
    run = sj.RunSettings(t_end_ms=2500.0, transient_ms=1000.0, max_steps=6_500, rtol=1e-5, atol=1e-5)
    got = {}
    for backend in ("vmap", "numba", "auto"):
        opts = S.SweepOptions(run=run, chunk_size=4, backend=backend, stiff_fallback=False)
        got[backend] = S.sweep(fe_model, commands(*FORWARD), samples, options=opts, progress=False)
    a, b = got["vmap"].metrics, got["numba"].metrics
    assert got["numba"].backend == "numba" and got["auto"].backend == "numba"  # auto: numba on this CPU
    for k in ("period_ms", "failure", "num_steps"):
        np.testing.assert_array_equal(got["auto"].metrics[k], b[k])
    np.testing.assert_array_equal(a["oscillating"], b["oscillating"])
    np.testing.assert_array_equal(a["failure"], b["failure"])
    assert a["oscillating"].any() and (a["failure"] != 0).any()  # both cases are exercised
    np.testing.assert_allclose(b["period_ms"], a["period_ms"], rtol=1e-3, equal_nan=True)
    np.testing.assert_allclose(b["fti_min_deg"], a["fti_min_deg"], atol=0.05, equal_nan=True)
    np.testing.assert_allclose(b["fti_max_deg"], a["fti_max_deg"], atol=0.05, equal_nan=True)


def test_under_jit_and_vmap_it_runs_on_the_host_and_has_no_derivative(fe_model):
    """A ``pure_callback``: the same numbers as the eager run, a batch (nested ``vmap`` too) is
    each element's run, and ``jax.grad`` is refused rather than silently wrong."""
    cmd = commands(*FORWARD)

    def gamma(k):
        m = eqx.tree_at(lambda m: m.springs.k_extensor_extension, fe_model, k)
        return sj.simulate(m, cmd, t1_ms=200.0, backend="numba").fti_deg

    ks = jnp.asarray([2700.0, 3300.0])
    eager = np.stack([np.asarray(gamma(k)) for k in ks])
    np.testing.assert_array_equal(np.asarray(jax.jit(gamma)(ks[1])), eager[1])
    np.testing.assert_array_equal(np.asarray(jax.vmap(gamma)(ks)), eager)
    nested = jax.vmap(jax.vmap(gamma))(jnp.stack([ks, ks]))
    np.testing.assert_array_equal(np.asarray(nested[1]), eager)
    with pytest.raises(ValueError, match="JVP"):
        jax.grad(lambda k: jnp.sum(gamma(k)))(ks[0])


def test_a_gradient_fit_on_the_numba_backend_is_refused_before_any_run(fe_model):
    from stickjax.fit.drive import DriveLine
    from stickjax.fit.joint import JointOptions, JointSpec, joint_fit
    from stickjax.fit.param_paths import Subject

    subject = Subject(fe_model, commands(*FORWARD), DriveLine(FORWARD, angle_deg=0.0))
    options = JointOptions(method="adam", run=sj.RunSettings(backend="numba"))
    with pytest.raises(ValueError, match="no derivatives"):
        joint_fit(subject, [], JointSpec(shared={}), options)


def test_logical_and_integer_operations_are_xlas():
    """``and``/``or``/``not``/``xor`` are logical on booleans and bitwise on integers, as in XLA."""

    def g(t, y):
        a, i = y > 0.5, y.astype(jnp.int32)
        return jnp.stack(
            [
                jnp.where(a[0] & ~a[1], 1.0, 0.0),
                jnp.where(a[0] | a[1], 1.0, 0.0),
                (i[2] & 6).astype(float),
                (~i[3]).astype(float),
                (i[2] ^ i[3]).astype(float),
            ]
        )

    y = np.asarray([1.0, 0.0, 7.0, 5.0, 0.0])
    source, layout = field_source(g, np.float64(0.0), y, [])
    got = _run_source(source, 0.0, y, layout.pack([]))
    np.testing.assert_array_equal(got, np.asarray(g(0.0, jnp.asarray(y))))
    np.testing.assert_array_equal(got, [1.0, 1.0, 6.0, -6.0, 2.0])


def test_a_switching_drive_runs_on_numba_as_on_lean(fe_model):
    """A schedule with switch times (the leg's stance/swing switch, a drive step) is written out
    too: before, its ``searchsorted`` lowered to a ``scan`` that the numba backend refused."""
    step = sj.FECommands(sj.Schedule([0.2095, 0.23], [150.0]), sj.Schedule.constant(0.1))
    a = sj.simulate(fe_model, step, t1_ms=T1, backend="lean")
    b = sj.simulate(fe_model, step, t1_ms=T1, backend="numba")
    assert bool(a.ok) and bool(b.ok)
    assert abs(int(b.num_steps) - int(a.num_steps)) <= 0.01 * int(a.num_steps)
    assert float(np.max(np.abs(np.asarray(a.fti_deg) - np.asarray(b.fti_deg)))) < 1e-3 * float(np.ptp(a.fti_deg))
    constant = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, backend="numba")
    assert float(np.max(np.abs(np.asarray(constant.fti_deg) - np.asarray(b.fti_deg)))) > 0.1  # the step was used


def test_auto_runs_a_concrete_run_on_numba_and_a_traced_one_on_lean(fe_model, monkeypatch):
    """``backend="auto"`` takes the fastest path that computes the same method: the numba loop
    for a concrete forward run, the lean loop where anything is traced (a derivative here)."""
    calls = []
    real = numba_loop.simulate_numba
    monkeypatch.setattr(numba_loop, "simulate_numba", lambda *args: calls.append(1) or real(*args))
    a = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1)
    b = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, backend="numba")
    assert calls == [1, 1]
    np.testing.assert_array_equal(np.asarray(a.fti_deg), np.asarray(b.fti_deg))
    short_with_bar = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, progress=True)  # too short for a bar
    assert calls == [1, 1, 1] and short_with_bar.backend == "numba"
    monkeypatch.setattr(numba_loop, "QUIET_SPAN_MS", 100.0)  # a "long" run with a bar: the lean loop shows it
    with_progress = sj.simulate(fe_model, commands(*FORWARD), t1_ms=T1, progress=True)
    assert calls == [1, 1, 1] and bool(with_progress.ok)
    # the trajectory says which integrator ran it, and so does a simulate job's summary
    diffrax_run = sj.simulate(fe_model, commands(*FORWARD), t1_ms=50.0, backend="diffrax")
    assert (a.backend, b.backend, with_progress.backend, diffrax_run.backend) == ("numba", "numba", "lean", "diffrax")

    def last_angle(g5):
        return sj.simulate(fe_model, commands(g5, FORWARD[1]), t1_ms=50.0).fti_deg[-1]

    slope = jax.grad(last_angle)(jnp.asarray(FORWARD[0]))
    assert np.isfinite(float(slope)) and calls == [1, 1, 1]
