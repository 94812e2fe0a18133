"""CMA-ES from screened starts: the gradient-free method of a joint fit (``[fit] method = "cmaes"``).

The covariance-matrix adaptation evolution strategy of nevergrad
(:class:`nevergrad.optimizers.ParametrizedCMA`) runs from each start in the free (log or
logit) coordinates of the fit, with the step size ``sigma`` and ``popsize`` candidates per
generation; each generation's candidates are one batched forward evaluation of the loss
(:func:`stickjax.fit.least_squares.screen_starts`'s compiled batch), so no gradient is taken.
It needs nevergrad (``pip install -e '.[bench]'``).

Each start ends with an exit flag: ``stalled`` (its best loss fell by less than ``min_delta``,
relative, over the last ``patience`` generations: CMA-ES has no first-order optimality test, so
this is not the least squares' ``converged``), ``step budget`` (``generations`` generations
without that) or ``non-finite`` (no candidate ever had a finite loss). Beside them the record
has the gradient norm in free coordinates at each start's best point (one reverse-mode
evaluation per start at the end), so that the end points can be compared with the other
methods'. A non-finite candidate is told to CMA-ES as a large loss, so the search moves away
from it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from stickjax.fit.descent import Descent
from stickjax.fit.least_squares import batched_loss

#: The exit flags of a CMA-ES start.
CMAES_FLAGS = ("stalled", "step budget", "non-finite")
#: What a non-finite candidate is told to be worth.
_PENALTY = 1e12


def _import_nevergrad():
    try:
        import nevergrad as ng
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "fit method 'cmaes' needs nevergrad: pip install -e '.[bench]' (or choose method = 'lm')"
        ) from err
    return ng


def cmaes(
    loss_fn: Callable[..., Any],
    free0: dict[str, jax.Array],
    args: Any,
    static: Any = None,
    *,
    generations: int,
    sigma: float,
    popsize: int | None = None,
    patience: int = 10,
    min_delta: float = 1e-3,
    seed: int = 0,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
    grad_static: Any = None,
) -> Descent:
    """CMA-ES from every start of ``free0`` (each leaf has a leading start axis), one after
    the other.

    Args:
        loss_fn: ``(free, args, static) -> (loss, aux)`` for one point, a module-level function.
        grad_static: ``static`` for the gradient norm at the end (default ``static``): the
            search's runs may be forward-only (the numba backend), the gradient's may not.
        generations: each start's budget of generations.
        sigma: CMA-ES's initial step size in the free coordinates.
        popsize: candidates per generation (``None``: nevergrad's default, 4 + ⌊3 ln d⌋).
        patience: generations of the ``stalled`` test (module docstring).
        min_delta: its relative fall of the best loss.
        seed: the random state of the first start (start ``i`` uses ``seed + i``).
        progress: a tqdm bar over the generations of all starts.
        log: a line per start at the end.

    Returns a :class:`~stickjax.fit.descent.Descent` shaped like the least squares' one:
    ``state`` has ``best_free``, ``best_loss``, ``failed``, ``converged`` (all ``False``: see
    the flags), ``step``, ``backtracks``, ``exit_flags``, ``steps_per_start`` (generations),
    ``grad_norm_free``, ``step_wall_s`` and ``evaluations``; ``history`` holds, per generation,
    every start's best loss so far.
    """
    ng = _import_nevergrad()
    n = int(jax.tree.leaves(free0)[0].shape[0])
    one = jax.tree.map(lambda x: x[0], free0)
    flat, unravel = ravel_pytree(one)
    size = int(popsize) if popsize is not None else 4 + int(3 * np.log(flat.size))  # CMA-ES's default
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n * generations, desc="fit (CMA-ES)", unit="generation")
    best_flat, best_loss, flags, used, curves, evaluations = [], [], [], [], [], 0
    step_wall: list[float] = []

    def losses(xs: np.ndarray) -> np.ndarray:
        return np.asarray(batched_loss(loss_fn, jax.vmap(unravel)(jnp.asarray(xs)), args, static), float)

    try:
        for i in range(n):
            start = np.asarray(ravel_pytree(jax.tree.map(lambda x, i=i: x[i], free0))[0])
            curve: list[float] = []
            best, best_x, flag = np.inf, start, "non-finite"
            if np.all(np.isfinite(start)):  # else nothing to search from
                param = ng.p.Array(init=start).set_mutation(sigma=float(sigma))
                param.random_state.seed(seed + i)
                opt = ng.optimizers.ParametrizedCMA(popsize=size)(parametrization=param, budget=None)
                # the start itself is a candidate too: CMA-ES samples around it, never at it (in a
                # batch of the generations' size, so that one compiled batch serves both)
                first = losses(np.repeat(start[None], size, axis=0))[0]
                evaluations += 1
                best = float(first) if np.isfinite(first) else np.inf
                flag = "step budget"
                for _ in range(generations):
                    cands = [opt.ask() for _k in range(size)]
                    xs = np.stack([c.value for c in cands])
                    values = losses(xs)
                    evaluations += size
                    for c, v in zip(cands, values):
                        opt.tell(c, float(v) if np.isfinite(v) else _PENALTY)
                    k = int(np.argmin(np.where(np.isfinite(values), values, np.inf)))
                    if values[k] < best:
                        best, best_x = float(values[k]), xs[k]
                    curve.append(best)
                    if i == 0:
                        step_wall.append(time.perf_counter() - t0)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(start=i, best=f"{best:.4g}")
                    before = curve[-1 - patience] if len(curve) > patience else np.inf
                    if np.isfinite(before) and before - best <= min_delta * abs(before):
                        flag = "stalled"
                        break
                if not np.isfinite(best):
                    flag = "non-finite"
            best_flat.append(best_x)
            best_loss.append(best)
            flags.append(flag)
            used.append(len(curve))
            curves.append(curve or [np.inf])
            if bar is not None:
                bar.update(generations - len(curve))
    finally:
        if bar is not None:
            bar.close()
    value = jax.vmap(unravel)(jnp.asarray(np.stack(best_flat)))
    at = static if grad_static is None else grad_static  # the gradient's runs must be differentiable
    grad = jax.jit(jax.vmap(jax.grad(lambda f: loss_fn(f, args, at)[0])))(value)
    gnorm = np.sqrt(sum(np.sum(np.asarray(g, float).reshape(n, -1) ** 2, axis=1) for g in jax.tree.leaves(grad)))
    longest = max(max(used), 1)
    history = [
        [float(c[min(k, len(c) - 1)]) if np.isfinite(c[min(k, len(c) - 1)]) else None for c in curves]
        for k in range(longest)
    ]
    finite = np.isfinite(np.asarray(best_loss))
    if log:
        for i, (f, v, k) in enumerate(zip(flags, best_loss, used)):
            log(f"start {i}: {f} after {k} generations, loss {v:.6g}")
    state = {
        "best_free": value,
        "best_loss": jnp.asarray(best_loss),
        "failed": jnp.asarray(~finite),
        "converged": jnp.zeros((n,), bool),
        "step": jnp.asarray(longest),
        "backtracks": jnp.zeros((n,), jnp.int32),
        "exit_flags": flags,
        "steps_per_start": used,
        "grad_norm_free": [float(g) for g in gnorm],
        "step_wall_s": [*step_wall, time.perf_counter() - t0],
        "evaluations": evaluations,
    }
    failed = {i: "no candidate had a finite loss" for i, f in enumerate(flags) if f == "non-finite"}
    stalled = sum(f == "stalled" for f in flags)
    return Descent(state, history, failed, f"{stalled} of {n} starts stalled")


__all__ = ["CMAES_FLAGS", "cmaes"]
