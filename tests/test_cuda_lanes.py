"""The cuda sweep backend (stickjax.solve.cuda_lanes): one numba CUDA kernel, one thread per run,
with the model's field generated from its jaxpr in the "math" dialect.

Off the GPU the kernel runs in numba's CUDA simulator, which must be switched on before numba's
CUDA target is first imported: those tests run in a fresh interpreter."""

import json
import math
import os
import subprocess
import sys
import textwrap

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from conftest import ROOT  # noqa: E402

from stickjax.solve.jaxpr_source import UnsupportedPrimitive, field_body  # noqa: E402

pytest.importorskip("numba")


def _run(dialect, f, y, p):
    """field_body's statements of ``f`` in ``dialect``, run as plain Python."""
    lines, _ = field_body(f, np.float64(0.0), y, [p], dialect=dialect)
    src = "def g(t, y, p, out):\n" + "\n".join(lines) + "\n"
    scope = {"np": np, "math": math}
    exec(src, scope)  # noqa: S102 - the generated code under test
    out = np.zeros(y.size)
    scope["g"](0.0, y, p, out)
    return out, src


def test_the_math_dialect_calls_no_numpy_and_keeps_xla_nan_semantics():
    def f(t, y, p):
        clipped = jnp.clip(y * p[0], -1.0, 1.0)
        return jnp.stack(
            [jnp.maximum(y[0], y[1]), jnp.minimum(y[1], y[2]), jnp.exp(-y[2]) + jnp.tanh(y[0]), clipped[1]]
            + [jnp.max(y), jnp.where(y[0] > 0, jnp.sqrt(jnp.abs(y[1])), jnp.sign(y[2]))]
        )

    for y in (np.array([0.5, -2.0, 3.0, 0.0, 0.0, 0.0]), np.array([np.nan, 1.0, -1.0, 0.0, 0.0, 0.0])):
        want = np.asarray(jax.jit(f)(0.0, jnp.asarray(y), jnp.asarray([0.7])))
        math_out, src = _run("math", f, y, np.array([0.7]))
        numpy_out, _ = _run("numpy", f, y, np.array([0.7]))
        assert "np." not in src
        # NaN exactly where XLA gives NaN; the elementary functions within an ulp of XLA's
        np.testing.assert_array_equal(np.isnan(math_out), np.isnan(want))
        np.testing.assert_allclose(math_out, want, rtol=1e-15, atol=0)
        np.testing.assert_allclose(numpy_out, math_out, rtol=1e-15, atol=0)


def test_the_math_dialect_refuses_what_the_math_module_lacks():
    with pytest.raises(UnsupportedPrimitive, match="cbrt"):
        field_body(lambda t, y, p: jnp.cbrt(y), np.float64(0.0), np.ones(2), [np.ones(1)], dialect="math")
    with pytest.raises(ValueError, match="dialect"):
        field_body(lambda t, y, p: y, np.float64(0.0), np.ones(2), [np.ones(1)], dialect="c")


_SIMULATED = textwrap.dedent(
    """
    import json, jax
    jax.config.update("jax_enable_x64", True)
    import equinox as eqx, jax.numpy as jnp, numpy as np
    import stickjax as sj
    from stickjax.model.fe import FECommands
    from stickjax.fit.sweep_samples import observed_states
    from stickjax.solve.cuda_lanes import solve_cuda
    from stickjax.solve.lean import STEP_BUDGET

    model, _ = sj.load_params("configs/params/fe.toml")
    g5 = np.array([0.19, 0.23])
    def commands(g):  # a switch of the drive at 101.3 ms: a step ends just before it
        return FECommands(sj.Schedule(jnp.stack([g, 0.2095]), jnp.asarray([101.3])), sj.Schedule.constant(0.1))
    models, cmds = eqx.filter_vmap(lambda g: (model, commands(g)))(jnp.asarray(g5))
    ts = np.arange(0.0, 130.5, 1.0)  # 130 ms: past the switch, short in numba's CUDA simulator
    out = {"cuda": [], "numba": [], "short": []}
    obs, res = solve_cuda(models, cmds, t1_ms=130.0, save_ts_ms=ts, observe=observed_states)
    out["cuda"] = [np.asarray(obs[0]).tolist(), np.asarray(res.num_steps).tolist(),
                   np.asarray(res.result_code).tolist(), np.asarray(res.finite).tolist()]
    for g in g5:
        tr = sj.simulate(model, commands(jnp.asarray(g)), t1_ms=130.0, save_dt_ms=1.0, backend="numba")
        out["numba"].append([np.asarray(tr.ys.gamma_rad).tolist(), int(tr.num_steps)])
    obs, res = solve_cuda(models, cmds, t1_ms=130.0, save_ts_ms=ts, observe=observed_states, max_steps=40)
    out["short"] = [np.isinf(np.asarray(obs[0])).sum(1).tolist(), np.asarray(res.result_code).tolist(), STEP_BUDGET]
    # one block of one thread: that thread runs both, one after the other (grid-stride)
    obs, res = solve_cuda(models, cmds, t1_ms=130.0, save_ts_ms=ts, observe=observed_states, threads=1, blocks=1)
    out["stride"] = [np.asarray(obs[0]).tolist(), np.asarray(res.num_steps).tolist()]
    obs, res = solve_cuda(models, cmds, t1_ms=130.0, save_ts_ms=ts, observe=observed_states, max_registers=64)
    out["capped"] = [np.asarray(obs[0]).tolist(), np.asarray(res.num_steps).tolist()]
    from stickjax.solve.cuda_lanes import _MODULES
    out["capped_sources"] = ["max_registers=64" in open(m.__file__).read() for m in _MODULES.values()]
    try:
        solve_cuda(models, cmds, t1_ms=130.0, save_ts_ms=ts, observe=observed_states, max_registers=8)
    except ValueError as err:
        out["registers_8"] = str(err)
    try:
        solve_cuda(models, cmds, t1_ms=130.0, save_ts_ms=ts, observe=observed_states, blocks=0)
    except ValueError as err:
        out["blocks_0"] = str(err)
    # the field split over 2 warps (cuda_warps), 3 runs in blocks of 2: the last block has a thread
    # past the batch; 8 ms with a switch at 6.3 ms (the simulator runs a barrier slowly)
    g3 = jnp.asarray([0.19, 0.23, 0.21])
    short = lambda g: FECommands(sj.Schedule(jnp.stack([g, 0.2095]), jnp.asarray([6.3])), sj.Schedule.constant(0.1))
    m3, c3 = eqx.filter_vmap(lambda g: (model, short(g)))(g3)
    ts3 = np.arange(0.0, 8.5, 1.0)
    for warps in (1, 2):
        obs, res = solve_cuda(m3, c3, t1_ms=8.0, save_ts_ms=ts3, observe=observed_states, threads=2, warps=warps)
        out[f"warps_{warps}"] = [[np.asarray(x).tolist() for x in obs], np.asarray(res.final).tolist(),
                                 np.asarray(res.num_steps).tolist(), np.asarray(res.num_rejected_steps).tolist(),
                                 np.asarray(res.result_code).tolist(), np.asarray(res.finite).tolist()]
    # the leg over 8 warps (its default), 3 ms (13 steps), one run a block
    from stickjax.fit.param_paths import Subject, set_values
    from stickjax.model.leg import LegCommands
    leg, _ = sj.load_params("configs/params/leg.toml", "leg")
    legs = eqx.filter_vmap(lambda v: set_values(Subject(leg, LegCommands.forward()), {"commands.g_app5_ns": v}))(
        jnp.asarray([0.19, 0.23]))
    lc = eqx.filter_vmap(lambda x: x.effective_commands())(legs)
    runs = [solve_cuda(legs.model, lc, t1_ms=3.0, save_ts_ms=np.arange(0.0, 3.5, 1.0), observe=observed_states,
                       threads=1, warps=w) for w in (1, 8)]
    out["leg_warps"] = [[np.asarray(r.num_steps).tolist(), np.asarray(r.result_code).tolist()] for _, r in runs]
    out["leg_warps_diff"] = max(float(np.max(np.abs(np.asarray(a, float) - np.asarray(b, float))))
                                for a, b in zip(jax.tree.leaves(runs[0]), jax.tree.leaves(runs[1])))
    print(json.dumps(out))
    """
)


@pytest.fixture(scope="module")
def simulated():
    env = {**os.environ, "NUMBA_ENABLE_CUDASIM": "1", "JAX_PLATFORMS": "cpu"}
    done = subprocess.run(
        [sys.executable, "-c", _SIMULATED], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_cuda_kernel_is_the_numba_loop_thread_for_thread(simulated):
    gammas, steps, codes, finite = simulated["cuda"]
    assert codes == [0, 0] and finite == [True, True]
    for lane, (gamma, n_steps) in enumerate(simulated["numba"]):
        assert steps[lane] == n_steps  # the same step sequence, across the switch time too
        np.testing.assert_array_equal(gammas[lane], gamma)


def test_fewer_threads_than_runs_run_them_one_after_another_with_the_same_results(simulated):
    gammas, steps, _, _ = simulated["cuda"]
    stride_gammas, stride_steps = simulated["stride"]
    assert stride_steps == steps
    np.testing.assert_array_equal(stride_gammas, gammas)  # a thread's arrays start afresh for each run
    assert "blocks must be at least 1" in simulated["blocks_0"]


def test_a_register_cap_is_a_kernel_of_its_own_with_the_same_results(simulated):
    gammas, steps, _, _ = simulated["cuda"]
    capped_gammas, capped_steps = simulated["capped"]
    assert capped_steps == steps
    np.testing.assert_array_equal(capped_gammas, gammas)
    assert sorted(simulated["capped_sources"]) == [False, True]  # the uncapped module and the capped one
    assert "max_registers must be within 16-255" in simulated["registers_8"]


def test_a_thread_out_of_steps_says_so_and_saves_inf_where_it_never_got(simulated):
    n_inf, codes, step_budget = simulated["short"]
    assert codes == [step_budget, step_budget]
    assert all(0 < k < 131 for k in n_inf)


def test_the_cuda_sweep_backend_is_refused_where_it_cannot_run():
    import stickjax as sj
    from stickjax.fit.sweep import SweepOptions, resolve_sweep_backend
    from stickjax.solve.settings import RunSettings

    run = RunSettings(t_end_ms=100.0, transient_ms=10.0)
    with pytest.raises(ValueError, match="one device"):
        resolve_sweep_backend(SweepOptions(run=run, backend="cuda"), 2)
    stiff = RunSettings(t_end_ms=100.0, transient_ms=10.0, solver="kvaerno5")
    with pytest.raises(ValueError, match="Tsitouras"):
        resolve_sweep_backend(SweepOptions(run=stiff, backend="cuda"), 1)
    from stickjax.solve.cuda_lanes import import_numba_cuda

    if not import_numba_cuda().is_available():  # this CPU: refused before any run, with what to use
        from stickjax.model.fe import FECommands

        model = sj.load_params(f"{ROOT}/configs/params/fe.toml")[0]
        commands = FECommands(sj.Schedule.constant(0.2), sj.Schedule.constant(0.1))
        with pytest.raises(ValueError, match="needs a CUDA GPU"):
            sj.sweep(model, commands, {"commands.g_app5_ns": [0.2]}, options=SweepOptions(run=run, backend="cuda"))


def test_a_block_the_card_cannot_hold_is_refused_with_what_to_use():
    """The driver's bare launch error (as the H200 gave it for 64 runs × 8 warps of the leg) is
    a ValueError naming the block's threads; any other launch error passes through as it was."""
    from stickjax.solve.cuda_lanes import launch

    class Kernel:
        def __init__(self, message):
            self.message, self.launched = message, []

        def __getitem__(self, config):
            def run(*args):
                self.launched.append((config, args))
                if self.message:
                    raise RuntimeError(self.message)

            return run

    ok = Kernel(None)
    launch(ok, 3, (32, 8), (1.0, 2))
    assert ok.launched == [((3, (32, 8)), (1.0, 2))]
    with pytest.raises(ValueError, match="block of 512 threads.*threads=32") as err:
        launch(Kernel("CUDA_ERROR_LAUNCH_OUT_OF_RESOURCES: too many resources"), 1, (64, 8), ())
    assert "OUT_OF_RESOURCES" in str(err.value.__cause__)
    with pytest.raises(RuntimeError, match="ILLEGAL_ADDRESS"):
        launch(Kernel("CUDA_ERROR_ILLEGAL_ADDRESS"), 1, 32, ())


def _field_lines(system):
    """The generated field of the calibrated FE system or leg in the kernel's dialect, as
    stickjax.solve.cuda_warps reads it, and its lane inputs."""
    import equinox as eqx

    import stickjax as sj
    from stickjax.model.fe import FECommands
    from stickjax.model.leg import LegCommands
    from stickjax.solve.kernel import lane_inputs

    if system == "leg":
        model, cmds = sj.load_params(f"{ROOT}/configs/params/leg.toml", "leg")[0], LegCommands.forward()
    else:
        model = sj.load_params(f"{ROOT}/configs/params/fe.toml")[0]
        cmds = FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1))
    models, batched = eqx.filter_vmap(lambda _: (model, cmds))(jnp.arange(2.0))
    lanes = lane_inputs(models, batched, lambda y: y, 0.0, 100.0, None)
    n_state, n_params = int(lanes.y0.shape[1]), int(lanes.params.shape[1])
    lines, _ = field_body(
        lanes.field, np.float64(0.0), np.zeros(n_state), [np.zeros(n_params)], out_item="OUT{}", dialect="math"
    )
    return lines, lanes


@pytest.mark.parametrize("system, warps, most, overlap", [("leg", 8, 0.15, 1.10), ("fe", 4, 0.28, 1.06)])
def test_the_field_splits_over_warps_with_little_overlap(system, warps, most, overlap):
    """The backward slices of the field's outputs hardly overlap (docs/solvers.md, "The field
    split over warps"): every state owned by one warp, every warp owning one at least, each
    warp's statements closed (every name defined before it is read), and the costliest warp a
    small share of the whole field."""
    import re

    from stickjax.solve import cuda_warps

    lines, lanes = _field_lines(system)
    split = cuda_warps.split_field(lines, warps)
    n_state = int(lanes.y0.shape[1])
    assert sorted(i for o in split.owned for i in o) == list(range(n_state)) and all(split.owned)
    for o, branch in zip(split.owned, split.branches):
        seen = set()
        for line in branch:
            lhs, rhs = line.split(" = ", 1)
            assert set(re.findall(r"\bv\d+\b", rhs)) <= seen, line
            seen.add(lhs)
        assert [line.split(" = ")[0] for line in branch[-len(o) :]] == [f"ks[row, {q}]" for q in range(len(o))]
    assert max(split.costs) <= most * split.total_cost and sum(split.costs) <= overlap * split.total_cost
    one = cuda_warps.split_field(lines, 1)
    assert one.owned == [list(range(n_state))] and one.costs[0] <= one.total_cost  # statements no output reads: dropped
    with pytest.raises(ValueError, match="warps must be within"):
        cuda_warps.kernel_source(lanes, n_state + 1, 32)
    with pytest.raises(ValueError, match="at most 1024 threads"):
        cuda_warps.kernel_source(lanes, 2, 513)
    assert cuda_warps.default_warps(n_state) == (8 if system == "leg" else 4)


def test_the_field_split_over_warps_steps_as_one_thread_a_run(simulated):
    """cuda_warps in numba's simulator: the same steps, rejections, codes and finiteness as one
    thread a run, and the saved and final states within rounding (the error norm is summed in
    another order); the thread past the batch writes nothing."""
    one, two = simulated["warps_1"], simulated["warps_2"]
    assert two[2:] == one[2:] and all(two[5]) and two[4] == [0, 0, 0]
    for a, b in zip(one[0], two[0]):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(two[1]), np.asarray(one[1]), rtol=1e-9, atol=1e-12)
    # the leg over 8 warps: the same steps and, where every step is decided alike, the same
    # states bit for bit (they do not depend on the norm's summation order, only the decisions do)
    (steps_1, codes_1), (steps_8, codes_8) = simulated["leg_warps"]
    assert steps_8 == steps_1 and codes_8 == codes_1 == [0, 0] and min(steps_1) > 10
    assert simulated["leg_warps_diff"] == 0.0
