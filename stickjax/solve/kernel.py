"""One GPU kernel for a whole batch of runs: each lane integrates its own trajectory.

``vmap`` over :func:`stickjax.simulate` turns every adaptive step into dozens of small XLA
kernels and a loop condition checked on the host (``../shared/probes``: about 600 µs per step
at 10 000 lanes). This module writes the whole adaptive solve as one Pallas kernel, in the way
of DiffEqGPU.jl's ``EnsembleGPUKernel``: a program instance owns a block of lanes, and each
lane carries its own time, step size, step counts and result code through the kernel's own
loops. Nothing goes back to the host until every lane of the block has finished.

* **The method** is :mod:`stickjax.solve.lean`'s: diffrax's Tsit5 tableau and dense output,
  the PID (I) controller with diffrax's constants and the same tolerances, rejections, and
  the schedules' switch times honoured (the very ``Stepper``, in its lane layout).
* **The vector field** is the model's own equinox module, replayed one state element per lane
  vector by :func:`stickjax.solve.lanes.lane_field`.
* **Saving.** A loop over the saved times advances every lane of the block until it has
  passed the time (lanes that have wait, masked), then writes the dense output of the
  *observed* states only (for a sweep, γ and γ̇) as one row of lanes. The metrics are then
  reduced from those rows by the sweep's own code, so their definitions are the diffrax
  path's.
* **Off the GPU** the same kernel runs through Pallas's interpret mode (slow; for tests).

Results agree with diffrax's to the tolerance's own error (the step sequences differ in
rounding), as the lean loop's do.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from jaxtyping import Array

from stickjax.solve.lanes import lane_field
from stickjax.solve.lean import STEP_BUDGET, SUCCESS, LaneState, Stepper, StepState, any_lane, dense_state
from stickjax.solve.simulate import jump_times

#: Lanes per program instance on a GPU (one thread per lane: 32 × the warps).
DEFAULT_BLOCK = 32


@dataclasses.dataclass(frozen=True)
class KernelRun:
    """What fixes one compiled kernel: sizes, the saved times, the settings (all static)."""

    n_state: int
    n_params: int
    varying: tuple[int, ...]  # the parameters that differ between runs (the others are passed once)
    n_jumps: int
    observed: tuple[int, ...]  # flat state indices written at the saved times
    save_ts_ms: tuple[float, ...]
    t0_ms: float
    t1_ms: float
    dt0_ms: float
    rtol: float
    atol: float
    max_steps: int
    block: int
    num_warps: int
    interpret: bool


class LaneResult(eqx.Module):
    """A batch's observed states at the saved times, its final states and step counts.

    Attributes:
        observed: shape ``(n_observed, n_save, n)``; ``inf`` where a run never got there.
        final: flat final states, shape ``(n_state, n)``.
        num_steps, num_rejected_steps, result_code: per run, as diffrax reports them.
        finite: per run, whether every state (not only the observed ones) was finite at the
            step that reached each saved time: the kernel's counterpart of
            :attr:`stickjax.Trajectory.finite`, which checks every saved state.
    """

    observed: Array
    final: Array
    num_steps: Array
    num_rejected_steps: Array
    result_code: Array
    finite: Array


def _kernel_body(run: KernelRun, field: Callable) -> Callable:
    """The Pallas kernel of ``run`` for the lane field ``field(t, ys, ps) -> dys``."""
    S, P, J, B = run.n_state, run.n_params, run.n_jumps, run.block
    obs = run.observed
    n_save = len(run.save_ts_ms) + 1  # the saved times, then t1

    V = len(run.varying)
    uniform = tuple(i for i in range(P) if i not in set(run.varying))

    def kernel(*refs):
        refs = list(refs)
        ts_ref, y0_ref = refs.pop(0), refs.pop(0)
        pv_ref = refs.pop(0) if V else None
        pu_ref = refs.pop(0) if uniform else None
        j_refs = [refs.pop(0)] if J else []
        obs_refs, (yf_ref, n_ref, rej_ref, code_ref, fin_ref) = refs[: len(obs)], refs[len(obs) :]
        f64 = y0_ref.dtype

        def lanes(x):
            return jnp.full((B,), x, f64)

        def parameters() -> list:
            """Each run's own value where they differ (a lane vector), else one scalar."""
            ps: list = [None] * P
            for row, i in enumerate(run.varying):
                ps[i] = pv_ref[row]  # type: ignore[index]
            for row, i in enumerate(uniform):
                ps[i] = pu_ref[row]  # type: ignore[index]
            return ps

        def vector_field(t, y):
            return tuple(field(t, list(y), parameters()))

        jumps = tuple(j_ref[i] for j_ref in j_refs for i in range(J))
        stepper = Stepper(
            vector_field, lanes(run.t1_ms), jumps, lanes(run.rtol), lanes(run.atol),
            layout=LaneState, observe=lambda y: tuple(y[i] for i in obs),
        )  # fmt: skip
        y0 = tuple(y0_ref[i] for i in range(S))
        carry = stepper.start(lanes(run.t0_ms), y0, lanes(run.dt0_ms), jnp.zeros((B,), jnp.int32))

        def running(c: StepState, until) -> Array:
            return (c.t < until) & (c.code == SUCCESS) & (c.n < run.max_steps)

        def advance(c: StepState, until) -> StepState:
            def step(c):
                live = running(c, until)
                new = stepper(c)
                return jax.tree.map(lambda a, b: jnp.where(live, a, b), new, c)

            return jax.lax.while_loop(lambda c: any_lane(running(c, until)), step, c)

        def save(k, carried):
            c, finite = carried
            s = ts_ref[k]
            c = advance(c, s)
            reached = (c.t >= s) & (c.code == SUCCESS)
            for ref, y_s in zip(obs_refs, dense_state(c.dense, s)):
                ref[k] = jnp.where(reached, y_s, jnp.inf)
            for y_i in c.y:  # every state, as the vmap path checks every saved state
                finite = finite & jnp.isfinite(y_i)
            return c, finite

        # t1 is the last saved time (its row dropped outside): the steps are traced once, as in
        # the lean loop, not once for the saved times and again for the run's end
        c, finite = jax.lax.fori_loop(0, n_save, save, (carry, jnp.ones((B,), bool)))
        fin_ref[...] = finite.astype(jnp.int32)
        t, y, n, n_rej, code = c.t, c.y, c.n, c.n_rej, c.code
        for i in range(S):
            yf_ref[i] = y[i]
        n_ref[...] = n
        rej_ref[...] = n_rej
        code_ref[...] = jnp.where((code == SUCCESS) & (t < run.t1_ms), STEP_BUDGET, code)

    return kernel


def _call(run: KernelRun, field: Callable, y0: Array, params: Array, jumps: Array) -> LaneResult:
    from jax.experimental import pallas as pl

    n = y0.shape[1]
    B = run.block
    n_save = len(run.save_ts_ms) + 1  # the saved times, then t1
    lane_block = lambda rows: pl.BlockSpec((rows, B), lambda i: (0, i))  # noqa: E731
    in_specs = [pl.BlockSpec((n_save,), lambda i: (0,)), lane_block(run.n_state)]
    args = [jnp.asarray((*run.save_ts_ms, run.t1_ms), y0.dtype), y0]
    varying = np.asarray(run.varying, int)
    uniform = np.setdiff1d(np.arange(run.n_params), varying)
    if varying.size:
        in_specs.append(lane_block(varying.size))
        args.append(params[varying])
    if uniform.size:
        in_specs.append(pl.BlockSpec((uniform.size,), lambda i: (0,)))
        args.append(params[uniform, 0])
    if run.n_jumps:
        in_specs.append(lane_block(run.n_jumps))
        args.append(jumps)
    vec = pl.BlockSpec((B,), lambda i: (i,))
    out_specs = [lane_block(n_save)] * len(run.observed) + [lane_block(run.n_state), vec, vec, vec, vec]
    out_shape = [jax.ShapeDtypeStruct((n_save, n), y0.dtype)] * len(run.observed) + [
        jax.ShapeDtypeStruct((run.n_state, n), y0.dtype),
        *[jax.ShapeDtypeStruct((n,), jnp.int32)] * 4,
    ]
    extra: dict[str, Any] = {}
    if not run.interpret:
        from jax.experimental.pallas import triton as plgpu

        extra["compiler_params"] = plgpu.CompilerParams(num_warps=run.num_warps, num_stages=1)
    outs = pl.pallas_call(
        _kernel_body(run, field),
        grid=(n // B,),
        in_specs=in_specs,
        out_specs=out_specs,
        out_shape=out_shape,
        interpret=run.interpret,
        **extra,
    )(*args)
    k = len(run.observed)
    return LaneResult(
        observed=jnp.stack(outs[:k])[:, :-1],  # the row at t1 dropped
        final=outs[k],
        num_steps=outs[k + 1],
        num_rejected_steps=outs[k + 2],
        result_code=outs[k + 3],
        finite=outs[k + 4].astype(bool),
    )


def solve_lanes(
    model: Any,
    commands: Any,
    *,
    t1_ms: float,
    save_ts_ms: np.ndarray,
    observe: Callable[[Any], Any] = lambda y: y,
    t0_ms: float = 0.0,
    y0: Any = None,
    rtol: float = 1e-6,
    atol: float = 1e-6,
    dt0_ms: float = 0.01,
    max_steps: int = 500_000,
    block: int | None = None,
    num_warps: int | None = None,
    interpret: bool | None = None,
    varying: Any = None,
) -> tuple[Any, LaneResult]:
    """Integrate a batch of runs, one per lane, in one kernel.

    Args:
        model, commands: a system and its commands whose every array leaf has a leading batch
            axis of the same length ``n`` (``jax.vmap`` of a function that builds them).
        t1_ms, save_ts_ms, t0_ms, y0, rtol, atol, dt0_ms, max_steps: as
            :func:`stickjax.simulate` (``y0`` batched like the model; default its
            ``initial_state``); the PID controller is diffrax's default one.
        observe: picks the states written at the saved times from a state pytree (e.g.
            ``lambda y: (y.fe.gamma_rad, y.fe.omega_rad_s)``); every other state is kept only
            at the end.
        block: lanes per program instance (default :data:`DEFAULT_BLOCK`); ``n`` is padded to
            a multiple of it. ``num_warps``: GPU warps per instance (default ``block // 32``).
        interpret: run through Pallas's interpret mode (default: when not on a GPU).
        varying: flat indices of the parameters (of ``ravel_pytree`` of the array leaves of
            ``(model, commands)``) to pass per lane even where this batch's values agree, so
            that batches of one sweep share one compiled kernel. Parameters that differ are
            always passed per lane; the others once, as scalars.

    Returns:
        ``(observed, result)``: the observed pytree with leaves of shape ``(n, n_save)``, and
        the :class:`LaneResult`.
    """
    lanes_in = lane_inputs(model, commands, observe, t0_ms, t1_ms, y0)
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
        if interpret:
            warnings.warn(
                f"solve_lanes: no GPU ({jax.default_backend()} backend), so the kernel runs through Pallas's "
                "interpret mode, which is slow and meant for tests; on a CPU use the vmap backend "
                "(or pass interpret=True to silence this)",
                RuntimeWarning,
                stacklevel=2,
            )
    block = block or (8 if interpret else DEFAULT_BLOCK)
    n, field, observed, structure = lanes_in.n, lanes_in.field, lanes_in.observed, lanes_in.structure
    ys0, params, jumps = lanes_in.y0, lanes_in.params, lanes_in.jumps
    pad = (-n) % block
    widen = lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]).T if pad else a.T  # noqa: E731
    save_ts = np.asarray(save_ts_ms, float)
    host = np.asarray(params)
    differ = np.any(host != host[:1], axis=0)  # NaN differs from itself: a NaN column varies too
    if varying is not None:
        differ[np.asarray(list(varying), int)] = True
    varying = tuple(int(i) for i in np.nonzero(differ)[0])
    run = KernelRun(
        n_state=int(ys0.shape[1]), n_params=int(params.shape[1]), varying=varying, n_jumps=int(jumps.shape[1]),
        observed=observed, save_ts_ms=tuple(float(s) for s in save_ts), t0_ms=float(t0_ms), t1_ms=float(t1_ms),
        dt0_ms=float(dt0_ms), rtol=float(rtol), atol=float(atol), max_steps=int(max_steps),
        block=int(block), num_warps=int(num_warps or max(block // 32, 1)), interpret=bool(interpret),
    )  # fmt: skip
    result = _solve_compiled(run, field, widen(ys0), widen(params), widen(jumps), structure)
    result = jax.tree.map(lambda a: a[..., :n], result)
    return lanes_in.observed_tree(result.observed), result


@dataclasses.dataclass(frozen=True)
class LaneInputs:
    """A batch of runs flattened for a per-lane solver: ``field(t, y, p) -> dy`` over flat
    vectors, the batch's flat initial states ``y0`` ``(n, n_state)``, parameters ``params``
    ``(n, n_params)`` and switch times ``jumps`` ``(n, n_jumps)``, the flat indices of the
    ``observed`` states, and ``structure`` (:func:`_structure_key`)."""

    n: int
    field: Callable
    y0: Array
    params: Array
    jumps: Array
    observed: tuple[int, ...]
    picked: Any  # observe() of a state whose entries are their own flat indices
    structure: Any

    def observed_tree(self, rows: Array) -> Any:
        """The observed pytree, each leaf ``(n, *leaf shape, n_save)``, from ``rows``
        ``(n_observed, n_save, n)``."""
        leaves = jax.tree.leaves(self.picked)
        cuts = np.cumsum([0, *[int(np.size(leaf)) for leaf in leaves]])
        out = [
            jnp.moveaxis(rows[a:b], -1, 0).reshape((self.n, *np.shape(leaf), rows.shape[1]))
            for a, b, leaf in zip(cuts[:-1], cuts[1:], leaves)
        ]
        return jax.tree.unflatten(jax.tree.structure(self.picked), out)


def lane_inputs(model: Any, commands: Any, observe: Callable, t0_ms: float, t1_ms: float, y0: Any) -> LaneInputs:
    """:class:`LaneInputs` of a batched ``(model, commands)`` (every array leaf with a leading
    batch axis of one length; ``y0`` batched like the model, default its ``initial_state``)."""
    float_ = jnp.result_type(float)
    leaves = jax.tree.leaves(eqx.filter((model, commands), eqx.is_array))
    n = int(leaves[0].shape[0])
    if any(x.shape[:1] != (n,) for x in leaves):
        raise ValueError(
            "a per-lane solve (solve_lanes, solve_cuda) needs a leading batch axis of the same length on every array leaf"
        )
    if y0 is None:
        y0 = jax.vmap(lambda m: m.initial_state())(model)
    one = jax.tree.map(lambda x: x[0] if eqx.is_array(x) else x, (model, commands, y0))
    dyn, static = eqx.partition(one[:2], eqx.is_array)
    _, unravel_p = ravel_pytree(dyn)
    y_one, unravel_y = ravel_pytree(one[2])

    def field(t, y, p):
        m, c = eqx.combine(unravel_p(p), static)
        return ravel_pytree(m(t, unravel_y(y), c))[0]

    # the observed states' flat indices: observe a state whose every entry is its own index
    picked = observe(unravel_y(jnp.arange(y_one.size, dtype=float_)))
    observed = tuple(int(i) for leaf in jax.tree.leaves(picked) for i in np.ravel(np.asarray(leaf)))
    flat = lambda tree: jax.vmap(lambda x: ravel_pytree(x)[0])(tree)  # noqa: E731
    return LaneInputs(
        n=n,
        field=field,
        y0=flat(y0).astype(float_),
        params=flat(eqx.filter((model, commands), eqx.is_array)).astype(float_),
        jumps=jax.vmap(lambda c: jump_times(c, float(t0_ms), float(t1_ms)))(commands).astype(float_),
        observed=observed,
        picked=picked,
        structure=_structure_key(static, dyn, one[2]),
    )


#: Compiled kernels kept (least recently used dropped first): one per run settings and field
#: structure, so a sweep's chunks and repeated sweeps share one.
CACHE_SIZE = 16
_COMPILED: OrderedDict[Any, Callable] = OrderedDict()


def _structure_key(static: Any, dyn: Any, y: Any) -> Any:
    """What the lane field depends on besides its inputs: the systems' non-array parts, and the
    structure, shapes and dtypes of their array leaves and of the state ``y``. ``None`` when a
    non-array part is unhashable."""
    leaves = lambda tree: tuple((np.shape(x), jnp.result_type(x).name) for x in jax.tree.leaves(tree))  # noqa: E731
    key = (static, jax.tree.structure(dyn), leaves(dyn), jax.tree.structure(y), leaves(y))
    try:
        hash(key)
    except TypeError:
        return None
    return key


def _solve_compiled(
    run: KernelRun, field: Callable, y0: Array, params: Array, jumps: Array, structure: Any = None
) -> LaneResult:
    """The jitted kernel of ``run`` (one per run settings and field structure, the last
    :data:`CACHE_SIZE` kept). ``structure`` keys the field (:func:`_structure_key`); where it
    is ``None`` the field's jaxpr is traced to key it."""
    if structure is None:
        structure = jax.make_jaxpr(field)(0.0, y0[:, 0], params[:, 0]).jaxpr.pretty_print()
    key = (run, structure)
    fn = _COMPILED.get(key)
    if fn is None:
        lanes = lane_field(field, run.n_state, run.n_params, y0.dtype)
        fn = _COMPILED[key] = jax.jit(lambda y, p, j: _call(run, lanes, y, p, j))
        while len(_COMPILED) > CACHE_SIZE:
            _COMPILED.popitem(last=False)
    else:
        _COMPILED.move_to_end(key)
    return fn(y0, params, jumps)


__all__ = ["DEFAULT_BLOCK", "LaneInputs", "LaneResult", "lane_inputs", "solve_lanes"]
