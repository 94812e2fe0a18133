"""The per-lane kernel (:mod:`stickjax.solve.kernel`) on the CPU, through Pallas's interpret mode:
its replay of the model's vector field, and a short sweep against the ``vmap`` path."""

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, ROOT, commands
from jax.flatten_util import ravel_pytree

import stickjax as sj
from stickjax.fit.sweep import SweepOptions, resolve_sweep_backend, sweep
from stickjax.io.job_files import load_sweep_job
from stickjax.model.leg import LegCommands
from stickjax.solve.kernel import solve_lanes
from stickjax.solve.lanes import lane_field
from stickjax.solve.settings import RunSettings


def _flat_field(model, cmds):
    dyn, static = eqx.partition((model, cmds), eqx.is_array)
    p0, unravel_p = ravel_pytree(dyn)
    y0, unravel_y = ravel_pytree(model.initial_state())

    def field(t, y, p):
        m, c = eqx.combine(unravel_p(p), static)
        return ravel_pytree(m(t, unravel_y(y), c))[0]

    return field, y0, p0


@pytest.mark.parametrize("system", ["fe", "leg"])
def test_the_lane_replay_is_the_models_own_field(system, fe_model):
    """Lane by lane, the replayed jaxpr gives what ``vmap`` of the model gives, also where the
    lanes sit on different sides of a schedule's switch (a lane-dependent index)."""
    if system == "fe":
        model = fe_model
        cmds = sj.FECommands(sj.Schedule([0.2, 0.25], [100.0]), sj.Schedule.constant(0.1))
    else:
        model, _ = sj.load_params(Path(ROOT) / "configs/params/leg.toml", "leg")
        cmds = LegCommands.sideward(300.0, 600.0)
    field, y0, p0 = _flat_field(model, cmds)
    lanes = 6
    ys = y0[:, None] * (1 + 0.05 * jax.random.normal(jax.random.PRNGKey(0), (y0.size, lanes)))
    ps = p0[:, None] * (1 + 0.01 * jax.random.normal(jax.random.PRNGKey(1), (p0.size, lanes)))
    ts = jnp.linspace(0.0, 700.0, lanes)  # before, between and after the switches
    got = jnp.stack(lane_field(field, y0.size, p0.size)(ts, list(ys), list(ps)))
    want = jax.vmap(field, in_axes=(0, 1, 1), out_axes=1)(ts, ys, ps)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-12, atol=1e-14)


def test_a_field_the_replay_cannot_express_is_refused_by_name():
    def field(t, y, p):
        return jnp.sort(y) * p[0]

    with pytest.raises(NotImplementedError, match="'sort'"):
        lane_field(field, 3, 1)(jnp.zeros(2), [jnp.ones(2)] * 3, [jnp.ones(2)])


def test_kernel_sweep_equals_the_vmap_sweep(fe_model):
    """A short sweep with a failing sample: the same metrics to the tolerance's own error, the
    same step counts here, and the same failure flag. The vmap path runs the lean loop, the
    kernel's own stepper: under diffrax the NaN sample fails on the step budget, not on a
    collapsed step (a sweep's backend "auto" is diffrax since the stiff fallback)."""
    run = RunSettings(t_end_ms=1500.0, transient_ms=500.0, backend="lean")
    k_ff = float(fe_model.springs.k_flexor_flexion)
    samples = {
        "commands.g_app5_ns": np.asarray([0.19, 0.2, 0.21, 0.22, 0.23, 0.21]),
        "springs.k_flexor_flexion": np.asarray([0.8, 0.9, 1.0, 1.1, 1.2, np.nan]) * k_ff,
    }
    import stickjax.solve.kernel as kernel

    before = len(kernel._COMPILED)
    with pytest.warns(RuntimeWarning, match="interpret mode"):  # off the GPU the kernel says it is slow
        res = {
            b: sweep(fe_model, commands(*FORWARD), samples, options=SweepOptions(run=run, chunk_size=4, backend=b,
                     stiff_fallback=False, kernel_block=2), progress=False)
            for b in ("vmap", "kernel")
        }  # fmt: skip
    # two chunks of four, two lanes per program (the options' block; the module's default untouched):
    # one compiled kernel for both chunks, keyed by the field's structure, not by its values
    assert len(kernel._COMPILED) == min(before + 1, kernel.CACHE_SIZE) and kernel.DEFAULT_BLOCK == 32
    assert next(reversed(kernel._COMPILED))[0].block == 2
    a, k = res["vmap"].metrics, res["kernel"].metrics
    np.testing.assert_array_equal(a["ok"], [True] * 5 + [False])
    np.testing.assert_array_equal(k["ok"], a["ok"])
    np.testing.assert_array_equal(k["failure"], a["failure"])
    np.testing.assert_array_equal(k["oscillating"], a["oscillating"])
    ok = a["ok"]
    np.testing.assert_allclose(k["period_ms"][ok], a["period_ms"][ok], rtol=1e-6)
    np.testing.assert_allclose(k["fti_min_deg"][ok], a["fti_min_deg"][ok], atol=1e-5)
    np.testing.assert_allclose(k["fti_max_deg"][ok], a["fti_max_deg"][ok], atol=1e-5)
    np.testing.assert_allclose(k["flexion_time_fraction"][ok], a["flexion_time_fraction"][ok], atol=2e-3)
    assert np.all(np.abs(k["num_steps"][ok] - a["num_steps"][ok]) <= 0.01 * a["num_steps"][ok])


def test_solve_lanes_saves_the_observed_states_through_a_switch(fe_model):
    """Two lanes with a drive switch mid-run: the saved γ is diffrax's to the tolerance."""
    g5 = jnp.asarray([0.2, 0.22])

    def build(g):
        return fe_model, sj.FECommands(sj.Schedule([g, g + 0.01], [300.0]), sj.Schedule.constant(0.1))

    models, cmds = jax.vmap(build)(g5)
    ts = np.arange(0.0, 600.5, 1.0)
    # interpret mode asked for by name: off the GPU that is what runs, and it needs no warning here
    interpret = jax.default_backend() != "gpu"
    (gamma,), res = solve_lanes(
        models, cmds, t1_ms=600.0, save_ts_ms=ts, observe=lambda y: (y.gamma_rad,), interpret=interpret
    )
    assert gamma.shape == (2, ts.size) and res.final.shape == (19, 2)
    for i in range(2):
        tr = sj.simulate(*build(g5[i]), t1_ms=600.0, save_ts_ms=ts, backend="diffrax")
        np.testing.assert_allclose(np.asarray(gamma[i]), np.asarray(tr.ys.gamma_rad), atol=1e-7)
        assert abs(int(res.num_steps[i]) - int(tr.num_steps)) <= 0.01 * int(tr.num_steps)


def test_solve_lanes_needs_one_batch_axis(fe_model):
    models = jax.tree.map(lambda x: jnp.stack([x, x]) if eqx.is_array(x) else x, fe_model)
    cmds = jax.vmap(lambda g: commands(g, 0.1))(jnp.asarray([0.2, 0.21, 0.22]))
    with pytest.raises(ValueError, match="leading batch axis"):
        solve_lanes(models, cmds, t1_ms=10.0, save_ts_ms=np.asarray([0.0, 10.0]))


def test_the_sweep_backend_is_chosen_and_checked(monkeypatch):
    import importlib.util

    # auto on this CPU, float64, numba installed: the numba backend (4.7-5.9x vmap here); where runs
    # are pinned to diffrax, the solver is not Tsitouras 5(4), or several devices share the
    # sweep: vmap (the kernels are asked for by name until they pass their GPU checks)
    assert resolve_sweep_backend(SweepOptions(), 1) == "numba"
    assert resolve_sweep_backend(SweepOptions(run=RunSettings(solver="tsit5_unrolled")), 1) == "numba"
    assert resolve_sweep_backend(SweepOptions(run=RunSettings(backend="diffrax")), 1) == "vmap"
    assert resolve_sweep_backend(SweepOptions(run=RunSettings(solver="dopri8")), 1) == "vmap"
    assert resolve_sweep_backend(SweepOptions(), 4) == "vmap"
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "numba" else find_spec(name, *a))
    assert resolve_sweep_backend(SweepOptions(), 1) == "vmap"  # without numba
    monkeypatch.undo()
    assert resolve_sweep_backend(SweepOptions(backend="kernel"), 1) == "kernel"
    assert resolve_sweep_backend(SweepOptions(backend="vmap"), 1) == "vmap"
    with pytest.raises(ValueError, match="one device per process"):
        resolve_sweep_backend(SweepOptions(backend="kernel"), 2)
    with pytest.raises(ValueError, match="Tsitouras 5"):
        resolve_sweep_backend(SweepOptions(run=RunSettings(solver="dopri8"), backend="kernel"), 1)


def test_a_sweep_job_names_its_backend(tmp_path):
    cfg = Path(ROOT) / "configs" / "sweep_gapp.toml"
    assert load_sweep_job(cfg, ["sweep.backend=kernel"]).options.backend == "kernel"
    with pytest.raises(Exception, match="backend"):
        load_sweep_job(cfg, ["sweep.backend=opencl"])


def _lowered_for_cuda(models, cmds, monkeypatch) -> str:
    """The kernel of a 50 ms batch lowered for CUDA (Pallas → Triton IR), as module text; what
    fails when a primitive has no Triton lowering. Compiling it needs the GPU, not done here."""
    import dataclasses

    import stickjax.solve.kernel as kernel

    lowered = {}

    def lower_only(run, field, y0, params, jumps, structure=None):
        run = dataclasses.replace(run, interpret=False, block=32, num_warps=1)
        lanes = lane_field(field, run.n_state, run.n_params, y0.dtype)
        fn = jax.jit(lambda y, p, j: kernel._call(run, lanes, y, p, j))
        skip = [jax.export.DisabledSafetyCheck.custom_call("__gpu$xla.gpu.triton")]
        lowered["text"] = jax.export.export(fn, platforms=["cuda"], disabled_checks=skip)(
            y0, params, jumps
        ).mlir_module()
        raise _Lowered

    monkeypatch.setattr(kernel, "_solve_compiled", lower_only)
    with pytest.raises(_Lowered):
        solve_lanes(models, cmds, t1_ms=50.0, save_ts_ms=np.arange(0.0, 50.5, 1.0), interpret=False, block=32)
    return lowered["text"]


def test_the_kernel_lowers_to_triton_for_a_gpu(fe_model, monkeypatch):
    models, cmds = jax.vmap(lambda g: (fe_model, commands(g, 0.1)))(jnp.linspace(0.19, 0.23, 40))
    text = _lowered_for_cuda(models, cmds, monkeypatch)
    assert "xla.gpu.triton" in text and "num_warps = 1" in text


# The leg's Triton module, as the kernel was built before its rebuild: 2 271 044 bytes, with the
# vector field inlined about 15 times (six unrolled stages, the evaluations at the start and
# after a switch, every step traced twice); it did not compile on an H200 within 580 s.
LEG_MODULE_BEFORE_BYTES = 2_271_044


@pytest.fixture(scope="module")
def leg_module_bytes():
    leg, _ = sj.load_params(Path(ROOT) / "configs/params/leg.toml", "leg")
    models, cmds = jax.vmap(lambda g: (leg, LegCommands.forward()))(jnp.linspace(0.19, 0.23, 32))
    with pytest.MonkeyPatch.context() as mp:
        return len(_lowered_for_cuda(models, cmds, mp))


def test_the_leg_kernel_holds_one_copy_of_the_field(leg_module_bytes):
    """One field call per step (a stage loop) and the steps traced once: the leg's module is at
    most a quarter of the unrolled kernel's (480 540 bytes when this was written; 501 591 since every
    state is checked for finiteness at the saved times)."""
    assert leg_module_bytes <= LEG_MODULE_BEFORE_BYTES / 4, leg_module_bytes


@pytest.mark.xfail(
    strict=True,
    reason="issue 34's goal, 1/8 of the unrolled kernel's module (283 880 bytes): measured 501 591 "
    "(480 540 before every state was checked for finiteness at the saved times). With the field replaced by y·p the module is still 419 424 bytes: the stepper's own "
    "arithmetic, one operation per state element per lane vector (59 for the leg), is what is left",
)
def test_the_leg_kernel_module_is_an_eighth_of_the_unrolled_one(leg_module_bytes):
    assert leg_module_bytes <= LEG_MODULE_BEFORE_BYTES / 8, leg_module_bytes


class _Lowered(Exception):
    """Raised once the kernel's lowering is in hand (nothing is run)."""


def test_a_leg_sweep_reports_the_alpha_and_beta_ranges():
    """The leg's sweep adds the α and β ranges after the transient, those of a plain run."""
    leg, _ = sj.load_params(Path(ROOT) / "configs/params/leg.toml", "leg")
    run = RunSettings(t_end_ms=1200.0, transient_ms=400.0)
    m = sweep(leg, LegCommands.forward(), {"commands.g_app5_ns": np.asarray([0.21])},
              options=SweepOptions(run=run, backend="vmap"), progress=False).metrics  # fmt: skip
    cmd = eqx.tree_at(lambda c: c.g_app5_ns, LegCommands.forward(), sj.Schedule.constant(0.21))
    tr = sj.simulate(leg, cmd, **run.simulate_kwargs())
    keep = np.asarray(tr.ts_ms) >= 400.0
    alpha, beta = np.asarray(leg.alpha_deg(tr.ys))[keep], np.asarray(leg.beta_deg(tr.ys))[keep]
    np.testing.assert_allclose([m["thc_min_deg"][0], m["thc_max_deg"][0]], [alpha.min(), alpha.max()], atol=1e-9)
    np.testing.assert_allclose([m["ctr_min_deg"][0], m["ctr_max_deg"][0]], [beta.min(), beta.max()], atol=1e-9)
    assert alpha.max() - alpha.min() > 5.0  # the ThC joint swings


@pytest.mark.slow  # 54 s: the interpret-mode compile of the leg's kernel
def test_a_leg_sweep_by_the_kernel_equals_vmap():
    """The leg's kernel sweep: its γ, α and β ranges agree with ``vmap``'s."""
    leg, _ = sj.load_params(Path(ROOT) / "configs/params/leg.toml", "leg")
    run = RunSettings(t_end_ms=1200.0, transient_ms=400.0)
    samples = {"commands.g_app5_ns": np.asarray([0.2, 0.215])}
    res = {
        b: sweep(leg, LegCommands.forward(), samples, options=SweepOptions(run=run, chunk_size=8, backend=b,
                 stiff_fallback=False), progress=False).metrics
        for b in ("vmap", "kernel")
    }  # fmt: skip
    assert set(res["vmap"]) == set(res["kernel"]) >= {"thc_min_deg", "thc_max_deg", "ctr_min_deg", "ctr_max_deg"}
    for k in ("thc_min_deg", "thc_max_deg", "ctr_min_deg", "ctr_max_deg", "fti_min_deg", "fti_max_deg"):
        np.testing.assert_allclose(res["kernel"][k], res["vmap"][k], atol=1e-3)


def test_the_compiled_kernels_kept_are_bounded_least_recently_used_first(monkeypatch):
    """The cache of compiled kernels holds at most CACHE_SIZE, dropping the least recently used
    (the kernel itself replaced by a stand-in: this is the cache's own logic)."""
    import dataclasses

    import stickjax.solve.kernel as kernel

    monkeypatch.setattr(kernel, "_COMPILED", type(kernel._COMPILED)())
    monkeypatch.setattr(kernel, "CACHE_SIZE", 2)
    monkeypatch.setattr(kernel, "_call", lambda run, lanes, y, p, j: y * run.rtol)
    base = kernel.KernelRun(
        n_state=1, n_params=1, varying=(), n_jumps=0, observed=(0,), save_ts_ms=(1.0,), t0_ms=0.0, t1_ms=1.0,
        dt0_ms=0.01, rtol=1.0, atol=1e-6, max_steps=10, block=1, num_warps=1, interpret=True,
    )  # fmt: skip
    field = lambda t, y, p: y * p  # noqa: E731
    y, p, j = jnp.ones((1, 1)), jnp.ones((1, 1)), jnp.zeros((0, 1))
    runs = [dataclasses.replace(base, rtol=float(r)) for r in (1.0, 2.0, 3.0)]
    for run in runs[:2]:
        kernel._solve_compiled(run, field, y, p, j, "fe")
    kernel._solve_compiled(runs[0], field, y, p, j, "fe")  # used again: the second is now the oldest
    assert float(kernel._solve_compiled(runs[2], field, y, p, j, "fe")[0, 0]) == 3.0
    assert [k[0].rtol for k in kernel._COMPILED] == [1.0, 3.0]
    # a field whose non-array parts cannot be hashed is keyed by its traced program instead
    assert kernel._structure_key({"unhashable": [1]}, (), ()) is None
