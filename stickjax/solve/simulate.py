"""``simulate``: the single entry point to integrating a stickjax system with diffrax."""

from __future__ import annotations

from typing import Any, Literal

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.flatten_util import ravel_pytree
from jaxtyping import Array, ArrayLike

from stickjax.solve import cvode
from stickjax.solve.lean import lean_loop
from stickjax.solve.settings import (
    DEFAULT_ATOL,
    DEFAULT_MAX_STEPS,
    DEFAULT_RTOL,
    DEFAULT_SAVE_DT_MS,
    Backend,
    check_times,
    default_solver,
    default_stiff_solver,
    kvaerno5_newton,
    resolve_backend,
    save_times_ms,
)
from stickjax.solve.trajectory import Trajectory

# Defaults chosen by benchmarks/solvers.py (see benchmarks/README.md): explicit Tsit5 with a
# PID controller at rtol = atol = 1e-6 was the fastest at matched accuracy on the FE system.
# benchmarks/unrolled_tsit5.py: with its stages written out (UnrolledTsit5) it runs 1.8-2.1x
# faster on a GPU; on the CPU 1.3-1.9x faster but it compiles three times as long, so diffrax's own
# Tsit5 stays the CPU default (one-off runs and the test suite are compile-bound there).
DEFAULT_DT0_MS = 0.01


def default_flat_state() -> bool:
    """Whether the solver sees one flat state array (True on the CPU) or the named pytree (on
    GPUs): benchmarks/flat_state.py measured the flat array 1.16x faster on the CPU and 4.1x
    slower on an H100 at 10 000 lanes."""
    return jax.default_backend() == "cpu"


def _strong(tree: Any, dtype: Any) -> Any:
    """Cast floating array leaves to a strong ``dtype``: a weakly typed leaf (``jnp.asarray(2.0)``)
    would otherwise trigger a recompile when it replaces a strongly typed one."""
    return jax.tree.map(lambda x: x.astype(dtype) if eqx.is_inexact_array(x) else x, tree)


def jump_times(commands: Any, t0_ms: float, t1_ms: float) -> Array:
    """Sorted switch times of all command schedules, to announce to the controller.

    Concrete times are filtered to (t0, t1) and de-duplicated; switch times that are traced
    (``simulate`` called under ``jit``/``vmap`` with the schedule as an argument) are passed on
    sorted, since times outside the interval are never reached anyway.
    """
    if not hasattr(commands, "jump_times_ms"):
        return jnp.zeros(0)
    jumps = commands.jump_times_ms()
    if jumps.shape[0] == 0:
        return jnp.zeros(0)
    try:
        concrete = np.asarray(jumps)
    except jax.errors.TracerArrayConversionError:
        return jnp.sort(jumps)
    return jnp.asarray(np.unique(concrete[(concrete > t0_ms) & (concrete < t1_ms)]))


def _announce_jumps(controller: dfx.AbstractStepSizeController, jumps: Array) -> dfx.AbstractStepSizeController:
    """An adaptive controller told the schedules' switch times (``ClipStepSizeController``)."""
    if jumps.shape[0] and isinstance(controller, dfx.AbstractAdaptiveStepSizeController):
        return dfx.ClipStepSizeController(controller, jump_ts=jumps)
    return controller


_TRACES = [0]


def trace_count() -> int:
    """How many times the integration has been traced (compiled) in this process.

    Tests use it to check that new parameter values reuse the compiled solve.
    """
    return _TRACES[0]


@eqx.filter_jit
def _solve(
    model: Any,
    commands: Any,
    y0: Any,
    t0_ms: Array,
    t1_ms: Array,
    save_ts_ms: Array,
    dt0_ms: Array,
    solver: dfx.AbstractSolver,
    controller: dfx.AbstractStepSizeController,
    max_steps: int,
    progress_meter: dfx.AbstractProgressMeter,
    adjoint: dfx.AbstractAdjoint,
    flat: bool,
) -> dfx.Solution:
    _TRACES[0] += 1  # Python side effect: runs once per trace, never per call
    # flat: the solver sees the state as one flat array, so its stage sums, error norm and
    # saving act on one array instead of one per state leaf (dozens for the leg); on the CPU
    # this cut the compile time and the time per step, on a GPU under vmap it is slower
    # (benchmarks/flat_state.py). The model sees named states either way.
    field, start = model, y0
    if flat:
        start, unravel = ravel_pytree(y0)

        def field(t, y, args):
            return ravel_pytree(model(t, unravel(y), args))[0]

    sol = dfx.diffeqsolve(
        dfx.ODETerm(field),
        solver,
        t0=t0_ms,
        t1=t1_ms,
        dt0=dt0_ms,
        y0=start,
        args=commands,
        saveat=dfx.SaveAt(ts=save_ts_ms),
        stepsize_controller=controller,
        max_steps=max_steps,
        progress_meter=progress_meter,
        adjoint=adjoint,
        throw=False,
    )
    if flat:
        sol = eqx.tree_at(lambda s: s.ys, sol, jax.vmap(unravel)(sol.ys))
    return sol


class _Progress:
    """The tqdm bar of the lean run in progress (its loop reports the time every 2000 steps)."""

    bar: Any = None

    @staticmethod
    def update(t_ms: Any) -> None:
        if _Progress.bar is not None:
            _Progress.bar.n = round(float(t_ms), 1)
            _Progress.bar.refresh()


@eqx.filter_custom_vjp
def _lean_saved(diff: tuple[Any, Any, Any], rest: tuple) -> tuple[Array, Any]:
    """Flat saved states and step counts of the lean loop. Differentiable in ``diff`` =
    ``(model, commands, y0)`` by diffrax's reverse mode (see :mod:`stickjax.solve.lean`)."""
    model, commands, y0 = diff
    t0, t1, save_ts, jumps, dt0, rtol, atol, max_steps, progress = rest
    flat0, unravel = ravel_pytree(y0)

    def field(t, y):
        return ravel_pytree(model(t, unravel(y), commands))[0]

    return lean_loop(field, flat0, t0, t1, save_ts, jumps, dt0, rtol, atol, max_steps, progress)


@_lean_saved.def_fwd
def _lean_saved_fwd(perturbed, diff, rest):
    del perturbed
    return _lean_saved.fn(diff, rest), None


@_lean_saved.def_bwd
def _lean_saved_bwd(residuals, grad_obj, perturbed, diff, rest):
    del residuals, perturbed
    t0, t1, save_ts, jumps, dt0, rtol, atol, max_steps, _ = rest
    controller = _announce_jumps(dfx.PIDController(rtol=rtol, atol=atol), jumps)

    def flat_ys(d):
        model, commands, y0 = d
        sol = _solve(
            model, commands, y0, t0, t1, save_ts, dt0, dfx.Tsit5(), controller, max_steps,
            dfx.NoProgressMeter(), dfx.RecursiveCheckpointAdjoint(), True,
        )  # fmt: skip
        return jax.vmap(lambda y: ravel_pytree(y)[0])(sol.ys)

    _, vjp = eqx.filter_vjp(flat_ys, diff)
    cotangent = grad_obj[0]
    if cotangent is None:
        return jax.tree.map(lambda _: None, diff)
    return vjp(cotangent)[0]


@eqx.filter_jit
def _lean_solve(model, commands, y0, rest) -> tuple[Array, Any]:
    _TRACES[0] += 1
    saved, stats = _lean_saved((model, commands, y0), rest)
    _, unravel = ravel_pytree(y0)
    return jax.vmap(unravel)(saved), stats


def simulate(
    model: Any,
    commands: Any,
    *,
    t1_ms: float,
    t0_ms: float = 0.0,
    y0: Any = None,
    save_dt_ms: float = DEFAULT_SAVE_DT_MS,
    save_ts_ms: ArrayLike | None = None,
    solver: dfx.AbstractSolver | cvode.CvodeBDF | Literal["auto", "cvode_bdf"] | None = None,
    rtol: float = DEFAULT_RTOL,
    atol: float = DEFAULT_ATOL,
    stepsize_controller: dfx.AbstractStepSizeController | None = None,
    dt0_ms: float = DEFAULT_DT0_MS,
    max_steps: int = DEFAULT_MAX_STEPS,
    progress: bool = False,
    adjoint: dfx.AbstractAdjoint | None = None,
    flat_state: bool | None = None,
    backend: Backend = "auto",
) -> Trajectory:
    """Integrate ``model`` (a pure vector field ``(t, y, commands) -> dy``) from t0 to t1.

    Args:
        model: e.g. :class:`stickjax.FESystem`; its parameters are array leaves, so a new value
            reuses the compiled solve.
        commands: command schedules (e.g. :class:`stickjax.FECommands`); their switch times are
            announced to the step-size controller (``ClipStepSizeController(jump_ts=...)``).
        t1_ms: end time (ms).
        t0_ms: start time (ms).
        y0: initial state; defaults to ``model.initial_state()``.
        save_dt_ms: spacing of saved times (ms) when ``save_ts_ms`` is not given.
        save_ts_ms: explicit saved times (ms), non-decreasing, inside ``[t0_ms, t1_ms]``.
        solver: a diffrax solver object; default :func:`default_solver` (Tsitouras 5(4), by
            benchmark; its stages unrolled on GPUs). ``"auto"``: the default first and, where
            it gives up (its step budget, or a step size that collapsed), the same run again
            with CVODE's BDF (on the CPU with numba and scikit-sundae, backend auto or numba),
            else Kvaerno5, then its Newton stages, at the same tolerances and budget; the
            trajectory's ``solver`` names the last. It decides on the finished run: concrete
            values only (not under ``jit`` or ``vmap``).
            ``"cvode_bdf"``: SUNDIALS CVODE's BDF method on the numba field (backend ``"numba"``;
            :mod:`stickjax.solve.cvode`).
        rtol: relative tolerance of the default PID controller (ignored when
            ``stepsize_controller`` is given).
        atol: its absolute tolerance.
        stepsize_controller: any diffrax controller, e.g. ``ConstantStepSize()`` for fixed steps.
        dt0_ms: initial (or, with ``ConstantStepSize``, fixed) step (ms).
        max_steps: step budget; running out is reported in ``Trajectory.result``, not raised.
        progress: show a tqdm progress bar (works under ``jax.grad`` too).
        adjoint: diffrax adjoint; default ``RecursiveCheckpointAdjoint`` (see docs: avoid
            ``BacksolveAdjoint`` for this stiff spiking system).
        flat_state: hand the solver one flat state array (True) or the named state pytree
            (False); default :func:`default_flat_state` (flat on the CPU only, by benchmark).
            The results agree to rounding; only the speed differs.
        backend: ``"diffrax"`` (``diffrax.diffeqsolve``), ``"lean"`` (the same method in one
            bare loop, :mod:`stickjax.solve.lean`; reverse-mode gradients through it are
            diffrax's), ``"numba"`` (the lean loop compiled by numba over the field written out
            from the model's jaxpr, :mod:`stickjax.solve.numba_loop`: forward runs only, a host
            callback under ``jit``/``vmap``, about 3× the lean loop on the CPU) or ``"auto"``
            (:func:`resolve_backend`: on the CPU for the default solver and controller, numba
            for a concrete float64 run where numba is installed, else lean; diffrax otherwise;
            :func:`stickjax.solve.numba_loop.simulate_auto`). They agree to the tolerance's own
            error, not to rounding. Under ``vmap`` pass ``"diffrax"``: the lean loop was
            measured 4-7× slower there (``benchmarks/sweep_backend_cpu.py``).

    Returns:
        A :class:`Trajectory`; check ``trajectory.ok`` (solver success and finite states).

    Raises:
        ValueError: bad times, tolerances or step budget (before anything is traced).
    """
    if isinstance(solver, str) and solver == "cvode_bdf":
        solver = cvode.CvodeBDF()
    if isinstance(solver, str):
        if solver != "auto":
            raise TypeError(f"solver must be a diffrax solver object, 'auto' or 'cvode_bdf', got {solver!r}")
        return _simulate_auto(
            model, commands, t1_ms=t1_ms, t0_ms=t0_ms, y0=y0, save_dt_ms=save_dt_ms, save_ts_ms=save_ts_ms,
            rtol=rtol, atol=atol, stepsize_controller=stepsize_controller, dt0_ms=dt0_ms, max_steps=max_steps,
            progress=progress, adjoint=adjoint, flat_state=flat_state, backend=backend,
        )  # fmt: skip
    chosen = resolve_backend(backend, solver=solver, stepsize_controller=stepsize_controller, adjoint=adjoint)
    if solver is None:
        solver = default_solver()
    if not isinstance(solver, (dfx.AbstractSolver, cvode.CvodeBDF)):
        raise TypeError(f"solver must be a diffrax solver object such as diffrax.Tsit5(), got {solver!r}")
    if y0 is None:
        y0 = model.initial_state()
    if save_ts_ms is None:
        if not save_dt_ms > 0:
            raise ValueError(f"save_dt_ms must be > 0, got {save_dt_ms}")
        save_ts = save_times_ms(t0_ms, t1_ms, save_dt_ms)
    else:
        save_ts = np.asarray(save_ts_ms, dtype=float)
    check_times(float(t0_ms), float(t1_ms), save_ts)
    if max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps}")
    if stepsize_controller is None and not (rtol > 0 and atol > 0):
        raise ValueError(f"rtol and atol must be > 0, got rtol={rtol}, atol={atol}")
    float_ = jnp.result_type(float)
    jumps = jump_times(commands, float(t0_ms), float(t1_ms))
    if chosen == "numba" or (chosen == "lean" and backend == "auto"):
        from stickjax.solve import numba_loop  # auto: numba for a concrete forward run, where it can

        args = (model, commands, y0, t0_ms, t1_ms, save_ts, jumps, dt0_ms, rtol, atol, max_steps, float_)
        if chosen == "numba":  # CVODE's BDF runs on the numba field too
            return numba_loop.simulate_numba(*args, cvode.METHOD if isinstance(solver, cvode.CvodeBDF) else None)
        out = numba_loop.simulate_auto(*args, progress)
        if out is not None:
            return out
    assert isinstance(solver, dfx.AbstractSolver)  # cvode_bdf ran on numba (resolve_backend) above
    if chosen == "lean":
        return _simulate_lean(
            model, commands, y0, t0_ms, t1_ms, save_ts, jumps, dt0_ms, rtol, atol, max_steps, progress, float_
        )
    if stepsize_controller is None:
        stepsize_controller = dfx.PIDController(rtol=jnp.asarray(rtol), atol=jnp.asarray(atol))
    stepsize_controller = _announce_jumps(stepsize_controller, jumps)
    meter = dfx.TqdmProgressMeter(refresh_steps=2000) if progress else dfx.NoProgressMeter()
    if adjoint is None:
        adjoint = dfx.RecursiveCheckpointAdjoint()
    sol = _solve(
        _strong(model, float_),
        _strong(commands, float_),
        _strong(y0, float_),
        jnp.asarray(t0_ms, float_),
        jnp.asarray(t1_ms, float_),
        jnp.asarray(save_ts, float_),
        jnp.asarray(dt0_ms, float_),
        solver,
        stepsize_controller,
        int(max_steps),
        meter,
        adjoint,
        default_flat_state() if flat_state is None else bool(flat_state),
    )
    return Trajectory(
        ts_ms=sol.ts,
        ys=sol.ys,
        num_steps=sol.stats["num_steps"],
        num_rejected_steps=sol.stats["num_rejected_steps"],
        result_code=jnp.asarray(sol.result._value),
        solver=solver_name(solver),
        backend="diffrax",
    )


def _simulate_auto(model: Any, commands: Any, **kwargs: Any) -> Trajectory:
    """``simulate(solver="auto")``: the explicit default, then :func:`default_stiff_solver`'s."""
    first = simulate(model, commands, solver=None, **kwargs)
    if isinstance(first.result_code, jax.core.Tracer):
        raise ValueError(
            "simulate(solver='auto') decides on the finished run and needs concrete values: call it outside "
            "jit and vmap, or name a solver (sweeps fall back by themselves: SweepOptions.stiff_fallback)"
        )
    bdf = default_stiff_solver() == "cvode_bdf" and kwargs.get("backend") in ("auto", "numba")
    stiff = [(cvode.CvodeBDF(), "numba")] if bdf else [(dfx.Kvaerno5(), "diffrax"), (kvaerno5_newton(), "diffrax")]
    for solver, backend in stiff:  # Kvaerno5: chord stages, then Newton's (the costlier)
        if int(first.result_code) != dfx.RESULTS.successful._value:
            first = simulate(model, commands, solver=solver, **{**kwargs, "backend": backend})
    return first


def _simulate_lean(model, commands, y0, t0_ms, t1_ms, save_ts, jumps, dt0_ms, rtol, atol, max_steps, progress, float_):
    """:func:`simulate` through the lean loop (arguments already checked)."""
    as_float = lambda x: jnp.asarray(x, float_)  # noqa: E731
    rest = (
        as_float(t0_ms), as_float(t1_ms), as_float(save_ts), as_float(jumps), as_float(dt0_ms),
        as_float(rtol), as_float(atol), int(max_steps), _Progress.update if progress else None,
    )  # fmt: skip
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = _Progress.bar = tqdm(total=float(t1_ms), unit="ms", desc="simulate (lean)")
    try:
        ys, stats = _lean_solve(_strong(model, float_), _strong(commands, float_), _strong(y0, float_), rest)
        if bar is not None:
            jax.block_until_ready(ys)
            _Progress.update(t1_ms)
    finally:
        if bar is not None:
            bar.close()
            _Progress.bar = None
    return Trajectory(
        ts_ms=rest[2],
        ys=ys,
        num_steps=stats.num_steps,
        num_rejected_steps=stats.num_rejected_steps,
        result_code=stats.result_code,
        solver="tsit5",
        backend="lean",
    )


def solver_name(solver: dfx.AbstractSolver) -> str:
    """Lower-case class name of a diffrax solver, as in summaries (``kvaerno5_newton``: Newton stages)."""
    name = type(solver).__name__.lower()
    return name + "_newton" if isinstance(getattr(solver, "root_finder", None), optx.Newton) else name


__all__ = ["simulate", "default_solver", "default_flat_state", "resolve_backend", "solver_name", "jump_times"]
