"""Tsitouras 5(4) with its stages written out: the same method as ``diffrax.Tsit5``, fewer loops.

``diffrax.Tsit5`` evaluates its seven stages inside a ``while_loop`` (which keeps compile time
short and suits reverse-mode memory). Inside the solver's own step loop this means a loop per
step: on a GPU every iteration of it is a separate round of kernel launches and a device-to-host
read of the loop predicate, and on a CPU a few microseconds of loop bookkeeping. For the 59-state
leg, whose vector field is cheap, that overhead is a large share of a step.

:class:`UnrolledTsit5` computes the stages as straight-line code in one step, with the tableau,
the error estimate, the first-same-as-last reuse, the dense-output format and therefore the
interpolation of ``diffrax.Tsit5`` (it subclasses it and overrides only ``step``). Its results
equal ``diffrax.Tsit5``'s up to floating-point summation order
(``tests/test_integrators.py``); ``benchmarks/unrolled_tsit5.py`` measures the difference in
speed.
"""

from __future__ import annotations

import diffrax as dfx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import jax.tree_util as jtu


class UnrolledTsit5(dfx.Tsit5):
    """``diffrax.Tsit5`` with the stage loop unrolled (same tableau, error estimate, FSAL and
    5th-order interpolation). Accepts ODE terms whose state is any pytree of arrays."""

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tableau = self.tableau
        assert solver_state is not None  # (first step?, f at t0) from init or the previous step
        first_step, f_first = solver_state
        control = terms.contr(t0, t1)
        dt = t1 - t0

        def combine(y, coeffs, ks):
            # y + Σ_j coeffs[j] · k_j, leaf by leaf
            def leaf(y_leaf, *k_leaves):
                total = y_leaf
                for c, k in zip(coeffs, k_leaves):
                    if c != 0.0:
                        total = total + jnp.asarray(c, dtype=k.dtype) * k
                return total

            return jtu.tree_map(leaf, y, *ks)

        # First stage: the vector field at (t0, y0) from the previous step (FSAL), re-evaluated
        # on the first step and after a jump (for every lane of a vmap at once, as diffrax does).
        recompute = eqxi.unvmap_any(jnp.logical_or(first_step, made_jump))
        f0 = jax.lax.cond(recompute, lambda: terms.vf(t0, y0, args), lambda: f_first)
        ks = [terms.prod(f0, control)]
        for c_i, a_i in zip(tableau.c, tableau.a_lower):
            y_i = combine(y0, a_i, ks)
            f_i = terms.vf(t0 + c_i * dt, y_i, args)
            ks.append(terms.prod(f_i, control))
        # Tsit5 is "solution same as last": the last stage is taken at (t1, y1), so its input is
        # the new state and its vector field is the next step's first stage (FSAL).
        y1, f1 = y_i, f_i
        y_error = combine(jtu.tree_map(jnp.zeros_like, y0), tableau.b_error, ks)
        k_stacked = jtu.tree_map(lambda *k: jnp.stack(k), *ks)
        dense_info = dict(y0=y0, y1=y1, k=k_stacked)
        return y1, y_error, dense_info, (jnp.asarray(False), f1), dfx.RESULTS.successful


__all__ = ["UnrolledTsit5"]
