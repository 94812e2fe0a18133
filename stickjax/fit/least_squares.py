"""Trust-region least squares on the weighted residuals, from many screened starts.

A fit whose loss is ``½ Σ r²`` of weighted residuals ``r`` (the Gaussian NLL of
:mod:`stickjax.fit.likelihood` plus the priors) is solved best as a least-squares problem, as
Data2Dynamics and pyPESTO do for ODE models: Levenberg–Marquardt steps from the Jacobian of
``r``. This module runs optimistix's :class:`~optimistix.LevenbergMarquardt` from a batch of
starts at once (:func:`least_squares`), after a screen (:func:`screen_starts`) that picks the
best starts of a Latin-hypercube design by their loss (forward runs only).

Each start ends with an exit flag (:data:`EXIT_FLAGS`): ``converged`` (optimistix's Cauchy
criterion: both the step in the free coordinates and the change of the residuals fell below
``atol + rtol·|·|`` in the max norm), ``step budget`` (``max_steps`` steps without that), or
``non-finite`` (the residuals or the linear solve were not finite). A start that fails does not
stop the others (``throw=False``).

The Jacobian is exact (``jacobian="forward"``: forward mode through the solve,
``diffrax.ForwardMode``) or a secant (``jacobian="central"``: central differences at
``± fd_step`` in each free coordinate, ``2n`` forward runs batched). A spiking model's loss
steps where a spike count changes (``docs/fitting.md``): an exact Jacobian sees only the smooth
piece it stands on, a secant over a step wider than the steps' spacing the trend across them.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from stickjax.fit.descent import Descent

#: The exit flags of a least-squares start, by optimistix result.
EXIT_FLAGS = ("converged", "step budget", "non-finite")
#: How the residuals' Jacobian is formed (module docstring).
JACOBIANS = ("forward", "central")


def exit_flag(result_index: int) -> str:
    """The exit flag of an optimistix result index (0 = success, 1 = the step budget)."""
    if result_index == 0:
        return "converged"
    if result_index in (1, 7):  # max_steps_reached (iterative) or nonlinear_max_steps_reached
        return "step budget"
    return "non-finite"


@dataclasses.dataclass(frozen=True)
class _Problem:
    """What fixes the compiled solve besides shapes."""

    residual_fn: Callable[..., Any]
    static: Any
    rtol: float
    atol: float
    max_steps: int
    jacobian: str = "forward"
    fd_step: float = 0.0


#: Where the progress of the solve in flight goes (a module-level hook, so that the compiled
#: solve does not depend on the listener and a second fit of the same shapes reuses it).
_LISTENERS: list[Callable[[Any, Any, Any], None]] = []


def _report(index, step, loss) -> None:
    if _LISTENERS:
        _LISTENERS[-1](index, step, loss)


def _materialised(problem: _Problem) -> Callable[[Any, Any], jax.Array]:
    """The residuals with a custom JVP that materialises the Jacobian: by ``jax.jacfwd``, or by
    central differences (``problem.jacobian``).

    optimistix linearises the residuals and transposes the linear map for the normal equations
    and the gradient; a diffrax solve differentiated in forward mode has a JVP but no transpose
    (its while loop has a dynamic trip count). Here the JVP is ``J @ t`` with ``J`` computed from
    the primal alone, so the linear part is a matrix product, which transposes."""

    @jax.custom_jvp
    def residuals(y, a):
        return problem.residual_fn(y, a, problem.static)

    @residuals.defjvp
    def _jvp(primals, tangents):
        (y, a), (ty, _) = primals, tangents  # the data are not differentiated
        flat, unravel = ravel_pytree(y)

        def at(v):
            return problem.residual_fn(unravel(v), a, problem.static)

        def both(v):  # the residuals and, as aux, their value: one solve
            return (r := at(v)), r

        if problem.jacobian == "central":
            r = at(flat)
            jac = central_jacobian(at, flat, problem.fd_step)
        else:
            jac, r = jax.jacfwd(both, has_aux=True)(flat)
        return r, jac @ ravel_pytree(ty)[0]  # custom_jvp hands zero tangents in as arrays

    return residuals


def central_jacobian(fn: Callable[[jax.Array], jax.Array], x: jax.Array, step: float) -> jax.Array:
    """``(fn(x + h eⱼ) − fn(x − h eⱼ)) / 2h`` for every coordinate ``j`` of the flat ``x``, shape
    ``(len(fn(x)), len(x))``: the ``2n`` evaluations run as one batch."""
    n = x.shape[0]
    shift = step * jnp.eye(n, dtype=x.dtype)
    rs = jax.vmap(fn)(jnp.concatenate([x[None] + shift, x[None] - shift]))
    return ((rs[:n] - rs[n:]) / (2.0 * step)).T


def _solve_all(free0: dict[str, jax.Array], args: Any, problem: _Problem):
    import optimistix as optx

    def one(y0, index):
        def verbose(**kw):
            jax.debug.callback(_report, index, kw["num_steps"][1], kw["loss_last_accepted_step"][1])

        solver = optx.LevenbergMarquardt(rtol=problem.rtol, atol=problem.atol, verbose=verbose)
        sol = optx.least_squares(
            _materialised(problem),
            solver,
            y0,
            args,
            options={"jac": "fwd"},
            max_steps=problem.max_steps,
            throw=False,
        )
        r = sol.state.f_info.residual
        loss = 0.5 * jnp.sum(jnp.square(r))
        grad = sol.state.f_info.compute_grad()
        gnorm = jnp.sqrt(sum(jnp.sum(jnp.square(g)) for g in jax.tree.leaves(grad)))
        return sol.value, loss, sol.result._value, sol.stats["num_steps"], gnorm  # noqa: SLF001

    n = jax.tree.leaves(free0)[0].shape[0]
    return jax.vmap(one)(free0, jnp.arange(n))


_solve_all_jit = eqx.filter_jit(_solve_all)


def least_squares(
    residual_fn: Callable[..., Any],
    free0: dict[str, jax.Array],
    args: Any,
    static: Any = None,
    *,
    max_steps: int,
    rtol: float = 1e-6,
    atol: float = 1e-6,
    jacobian: str = "forward",
    fd_step: float = 1e-2,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> Descent:
    """Levenberg–Marquardt from every start of ``free0`` (each leaf has a leading start axis).

    Args:
        residual_fn: ``(free, args, static) -> r`` for one start, a module-level function;
            ``½ Σ r²`` is the loss.
        max_steps: the step budget of each start (a rejected trust-region step counts).
        rtol: the Cauchy termination's relative tolerance (module docstring).
        atol: its absolute tolerance.
        jacobian: ``"forward"`` (exact: ``residual_fn``'s solves must run in forward mode,
            ``RunSettings.adjoint = diffrax.ForwardMode()``) or ``"central"`` (forward runs).
        fd_step: the central differences' step ``±`` in free coordinates.
        progress: a tqdm bar over the steps of the slowest start.
        log: a line per start at the end.

    Returns a :class:`~stickjax.fit.descent.Descent` like Adam's: ``state`` has ``best_free``,
    ``best_loss``, ``failed``, ``converged``, ``step`` and ``backtracks`` (zeros), and also
    ``exit_flags``, ``steps_per_start``, ``grad_norm_free`` (the 2-norm of the loss's gradient
    in free coordinates at each start's end, from the Jacobian in use: with ``"central"``
    it is the secant's) and ``step_wall_s`` (seconds from the call to each
    history row, compilation included); ``history`` holds, per step, every start's loss at
    its last accepted point (None where not finite), and last the loss where each start ended.
    """
    n = int(jax.tree.leaves(free0)[0].shape[0])
    history: list[list[float | None]] = []
    step_wall: list[float] = []  # seconds from the call to each step's report (compilation in the first)
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=max_steps, desc="fit (LM)", unit="step")

    def report(index, step, loss):
        # step k reports the loss of the last accepted point before it; step 0's is a placeholder
        i, k = int(index), int(step) - 1
        if k < 0:
            return
        while len(history) <= k:
            history.append([None] * n)
            step_wall.append(time.perf_counter() - t0)
        history[k][i] = float(loss) if np.isfinite(loss) else None
        if bar is not None:  # its best: every start's lowest so far (a row fills one start at a time)
            bar.update(max(0, k + 1 - bar.n))
            seen = [v for row in history for v in row if v is not None]
            if seen:
                bar.set_postfix(best=f"{min(seen):.4g}", refresh=False)

    if jacobian not in JACOBIANS or (jacobian == "central" and not fd_step > 0):
        raise ValueError(f"jacobian must be one of {JACOBIANS} (central: fd_step > 0), got {jacobian!r}, {fd_step}")
    step = float(fd_step) if jacobian == "central" else 0.0
    problem = _Problem(residual_fn, static, float(rtol), float(atol), int(max_steps), jacobian, step)
    _LISTENERS.append(report)
    try:
        value, loss, result, steps, gnorm = _solve_all_jit(free0, args, problem)
        jax.block_until_ready(loss)
    finally:
        _LISTENERS.remove(report)
        if bar is not None:
            bar.close()
    flags = [exit_flag(int(r)) for r in np.asarray(result)]
    # A start that never had finite residuals keeps optimistix's placeholder (zeros): its loss
    # is not finite, whatever that placeholder says.
    values_ok = np.all(
        [np.all(np.isfinite(np.asarray(v)).reshape(n, -1), axis=1) for v in jax.tree.leaves(value)], axis=0
    )
    finite = np.isfinite(np.asarray(loss, float)) & values_ok & np.asarray([f != "non-finite" for f in flags])
    loss_np = np.where(finite, np.asarray(loss, float), np.nan)
    history.append([float(v) if ok else None for v, ok in zip(loss_np, finite)])  # where each start ended
    flags = [f if ok else "non-finite" for f, ok in zip(flags, finite)]
    failed = {i: "non-finite residuals or linear solve" for i, f in enumerate(flags) if f == "non-finite"}
    if log:
        for i, (f, v, k) in enumerate(zip(flags, loss_np, np.asarray(steps))):
            log(f"start {i}: {f} after {int(k)} steps, loss {v:.6g}")
    state = {
        "best_free": value,
        "best_loss": jnp.asarray(np.where(finite, loss_np, np.inf)),
        "failed": jnp.asarray(~finite),
        "converged": jnp.asarray([f == "converged" for f in flags]),
        "step": jnp.asarray(int(np.max(np.asarray(steps)))),
        "backtracks": jnp.zeros((n,), jnp.int32),
        "exit_flags": flags,
        "steps_per_start": np.asarray(steps).tolist(),
        "grad_norm_free": [float(g) for g in np.asarray(gnorm)],
        "step_wall_s": [*step_wall, time.perf_counter() - t0],  # one per history row
    }
    converged = sum(f == "converged" for f in flags)
    stopped = "every start converged" if converged == n else f"{converged} of {n} starts converged"
    return Descent(state, history, failed, stopped)


# --------------------------------------------------------------------------------------------
# The screen.


def latin_hypercube_box(lower: np.ndarray, upper: np.ndarray, n: int, seed: int) -> np.ndarray:
    """``n`` points of a Latin hypercube (``scipy.stats.qmc``, seeded) in the box, ``(n, d)``."""
    from scipy.stats import qmc

    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    # seed= (the legacy stream) is kept: rng= draws another design and would change every screen
    unit = qmc.LatinHypercube(d=lower.size, seed=seed).random(n)  # pyright: ignore[reportCallIssue]
    return qmc.scale(unit, lower, upper)


@eqx.filter_jit  # module level: one compile per loss, shapes and static, across calls
def batched_loss(loss_fn: Callable[..., Any], free: Mapping[str, jax.Array], args: Any, static: Any) -> jax.Array:
    """The loss at a batch of points (each leaf of ``free`` has a leading point axis), forward
    runs only: the screen's and CMA-ES's evaluation."""
    return jax.vmap(lambda f: loss_fn(f, args, static)[0])(free)


def screen_starts(
    loss_fn: Callable[..., Any],
    candidates: Mapping[str, np.ndarray],
    args: Any,
    static: Any,
    keep: int,
    chunk: int = 32,
    progress: bool = False,
) -> tuple[dict[str, jax.Array], np.ndarray, np.ndarray]:
    """The ``keep`` candidates of lowest loss (forward runs only, ``chunk`` at a time under
    ``vmap``): ``(starts, their indices among the candidates, every candidate's loss)``. A
    candidate whose loss is not finite ranks last."""
    n = int(next(iter(candidates.values())).shape[0])
    chunk = max(1, min(chunk, n))  # a screen smaller than a chunk is not padded up to one
    losses = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc="screen", unit="start")
    for a in range(0, n, chunk):
        part = {p: jnp.asarray(v[a : a + chunk]) for p, v in candidates.items()}
        size = int(next(iter(part.values())).shape[0])
        if size < chunk:  # the same shapes for every chunk: one compile
            part = {p: jnp.concatenate([v, jnp.repeat(v[-1:], chunk - size, axis=0)]) for p, v in part.items()}
        losses.append(np.asarray(batched_loss(loss_fn, part, args, static))[:size])
        if bar is not None:
            bar.update(size)
    if bar is not None:
        bar.close()
    loss = np.concatenate(losses)
    ranked = np.argsort(np.where(np.isfinite(loss), loss, np.inf), kind="stable")[:keep]
    return {p: jnp.asarray(np.asarray(v)[ranked]) for p, v in candidates.items()}, ranked, loss


def screen_candidates(
    first: Mapping[str, Any],
    constraints: Mapping[str, Any],
    priors: Mapping[str, float],
    centres: Mapping[str, Any],
    points: int,
    factor: float,
    seed: int,
) -> dict[str, np.ndarray]:
    """Candidate starts in free coordinates: ``first`` (one start, leading axis of 1), then
    ``points`` Latin-hypercube points in a box per value: the prior's 95 % box (ln x₀ ± 1.96 σ,
    ``centres`` = ln x₀) where there is a prior, the bounds (1 % inside) of a bounded value,
    and x₀/``factor`` … x₀·``factor`` for a positive value without a prior."""
    from stickjax.fit.constraints import Bounded

    lows, highs, slots = [], [], []
    for p, c in constraints.items():
        z0 = np.asarray(first[p])[0]
        for k in np.ndindex(z0.shape):
            if isinstance(c, Bounded):
                lo, hi = c.lower + 0.01 * (c.upper - c.lower), c.upper - 0.01 * (c.upper - c.lower)
                a, b = float(c.to_free(lo)), float(c.to_free(hi))
            elif p in priors:
                centre = np.asarray(centres[p], float)
                centre = float(centre if centre.ndim == 0 else centre[k])
                a, b = centre - 1.96 * priors[p], centre + 1.96 * priors[p]
            else:
                a, b = float(z0[k]) - np.log(factor), float(z0[k]) + np.log(factor)
            lows.append(a)
            highs.append(b)
            slots.append((p, k))
    design = latin_hypercube_box(np.asarray(lows), np.asarray(highs), points, seed)
    out = {p: np.repeat(np.asarray(first[p], float), points + 1, axis=0) for p in constraints}
    for j, (p, k) in enumerate(slots):
        out[p][(slice(1, None), *k)] = design[:, j]
    return out


def solver_record(
    descent: Descent, screen: Mapping[str, Any], points: int, tolerances: Mapping[str, Any], method: str = "lm"
) -> dict[str, Any]:
    """The starts' record of a fit by ``method`` ("lm" or "cmaes"; fit.json): exit flags, steps,
    gradient norms and final losses per start, ``starts_converged_fraction``, ``best_found_by``
    and the screen."""
    st = descent.state
    flags = st["exit_flags"]
    final = np.asarray(st["best_loss"], float)
    screened = np.asarray(screen["losses"], float)
    picked = np.asarray(screen["picked"], int)
    finite = screened[np.isfinite(screened)]
    return {
        "method": method,
        "exit_flags": flags,
        "steps_per_start": st["steps_per_start"],
        "grad_norm_free": st["grad_norm_free"],
        "step_wall_s": st["step_wall_s"],
        "final_loss": [float(v) if np.isfinite(v) else None for v in final],
        "starts_converged_fraction": sum(f == "converged" for f in flags) / len(flags),
        "best_found_by": best_found_by(final),
        "best_found_within": 0.1,
        "tolerances": dict(tolerances),
        "screen": {
            "points": points,
            "kept": len(flags),
            "picked": picked.tolist(),
            "picked_losses": [float(screened[i]) for i in picked] if screened.size else [],
            "finite_fraction": float(finite.size / screened.size) if screened.size else None,
            "median_loss": float(np.median(finite)) if finite.size else None,
        },
    }


def best_found_by(losses: np.ndarray, within: float = 0.1) -> int:
    """How many starts end within ``within`` (absolute, in loss units) of the best loss."""
    v = np.asarray(losses, float)
    v = v[np.isfinite(v)]
    return int(np.sum(v <= v.min() + within)) if v.size else 0


__all__ = [
    "EXIT_FLAGS",
    "JACOBIANS",
    "batched_loss",
    "central_jacobian",
    "best_found_by",
    "exit_flag",
    "latin_hypercube_box",
    "least_squares",
    "screen_candidates",
    "screen_starts",
    "solver_record",
]
