"""The lean forward integrator: diffrax's Tsitouras 5(4) in one bare ``lax.while_loop``.

``diffrax.diffeqsolve`` carries machinery that a forward run of this model does not use: the
checkpointed while loop of its reverse-mode adjoint, event handling, a general saving
subsystem, progress hooks and a controller written for every solver family. On the CPU most of
a run's time went there, not to the vector field (``../shared/probes``: 2.35 s in diffrax
against 0.58 s for a bare loop, 9 s of the leg). This module is that bare loop, made a
drop-in for :func:`stickjax.simulate`:

* **the same method**: diffrax's own Tsit5 tableau, error estimate, first-same-as-last reuse
  and 5th-order dense interpolant (``diffrax.Tsit5.tableau`` and ``interpolation_cls``, not a
  second copy);
* **the same controller** as ``diffrax.PIDController(rtol, atol)`` with its defaults (an
  I-controller): RMS norm of ``error / (atol + rtol·max(|y0|, |y1|))``, a step kept when the
  norm is below 1, factor ``0.9·norm^(-1/5)`` clipped to [1, 10] after a kept step and to
  [0.2, 0.9] after a rejected one;
* **the schedules' switch times honoured** as ``diffrax.ClipStepSizeController(jump_ts=…)``
  does: a step ends just before a switch, the next starts just after it, and the vector field
  is evaluated afresh there (no first-same-as-last across a switch);
* **the saved grid** filled by the dense interpolant as the steps pass it.

It is forward only in its own right: :func:`lean_solve` is a ``custom_vjp`` whose backward
pass runs diffrax's reverse mode (:func:`stickjax.solve.simulate._solve` with recursive
checkpointing), so ``jax.grad`` through a lean run works and returns diffrax's gradient; the
extra cost is one lean forward run. Forward-mode differentiation (``jax.jvp``,
``diffrax.ForwardMode``) goes through diffrax. The fits therefore ask for diffrax directly
(:meth:`stickjax.solve.settings.RunSettings.for_gradients`).

Results agree with diffrax's to the tolerance's own error, not to rounding: the step sequences
are the same in law but not bit for bit (``tests/test_lean.py``; ``benchmarks/lean_cpu.py``
measures the speed).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

_TABLEAU = dfx.Tsit5.tableau
_C = tuple(float(c) for c in _TABLEAU.c)  # stages 2..7
_A = tuple(tuple(float(a) for a in row) for row in _TABLEAU.a_lower)
_B_ERROR = tuple(float(b) for b in _TABLEAU.b_error)
# the same tableau as tables for the stage loop: row i + 1 holds stage i's coefficients on
# k_1..k_7 (zero where a stage does not use k_j), row 0 the re-evaluation of k_1 (stage −1)
_A_ROWS = np.array([[0.0] * 7] + [list(row) + [0.0] * (7 - len(row)) for row in _A])
_C_ROWS = np.array([0.0, *_C])
# diffrax's own numbers: the error order its controller uses for Tsit5 (min(5, 4) + 1) and the
# PIDController's default safety factor and step-factor bounds (an I-controller by default)
_ERROR_ORDER = float(dfx.Tsit5().error_order(dfx.ODETerm(lambda t, y, args: y)))
_PID = dfx.PIDController(rtol=1.0, atol=1.0)
_SAFETY, _FACTOR_MIN, _FACTOR_MAX = float(_PID.safety), float(_PID.factormin), float(_PID.factormax)
_INTERPOLATION = dfx.Tsit5.interpolation_cls

#: Result codes, diffrax's (``Trajectory.result_code``).
SUCCESS = int(dfx.RESULTS.successful._value)
STEP_BUDGET = int(dfx.RESULTS.max_steps_reached._value)
STEP_UNDERFLOW = int(dfx.RESULTS.dt_min_reached._value)


def _combine(y: Any, h: Array, coeffs: tuple[float, ...], ks: list[Any]) -> Any:
    """``y + h · Σ_j coeffs[j] · k_j`` leaf by leaf (zero coefficients skipped)."""
    terms = [(c, k) for c, k in zip(coeffs, ks) if c != 0.0]
    if not terms:
        return y

    def leaf(y_leaf, *k_leaves):
        total = terms[0][0] * k_leaves[0]
        for (c, _), k in zip(terms[1:], k_leaves[1:]):
            total = total + c * k
        return y_leaf + h * total

    return jax.tree.map(leaf, y, *[k for _, k in terms])


@functools.cache
def _interpolant_polynomials() -> np.ndarray:
    """The coefficients ``C[j, m]`` of diffrax's Tsit5 dense output, ``b_j(θ) = Σ_m C[j, m] θ^m``.

    Read from ``diffrax.Tsit5.interpolation_cls`` itself (no second copy of its numbers): its
    weights are polynomials of degree 4 in ``θ = (t - t0)/h``, so five evaluations on one-hot
    stage vectors determine them. Evaluated by Horner's rule below, they work on any shape of
    ``θ``: one run's scalar or a kernel's lane vector.
    """
    thetas = np.linspace(0.0, 1.0, 5)
    zeros = tuple(np.zeros(()) for _ in range(7))
    values = np.empty((5, 7))
    # computed on first use, not at import (an import must not start JAX's backend: a
    # jax.distributed process initialises after importing stickjax), and eagerly even when
    # first asked for inside a trace
    with jax.ensure_compile_time_eval():
        for i, theta in enumerate(thetas):
            interp = _INTERPOLATION(t0=0.0, t1=1.0, y0=zeros, y1=zeros, k=tuple(np.eye(7)))
            values[i] = np.asarray(interp.evaluate(theta), float)
    return np.linalg.solve(np.vander(thetas, 5, increasing=True), values).T


def tsit5_arrays() -> dict[str, np.ndarray]:
    """The loop's numbers as float64 arrays, for a loop compiled outside XLA
    (:mod:`stickjax.solve.numba_loop`): ``a`` (row i: stage i + 2's coefficients on k_1..k_7),
    ``c`` (its times), ``b_error``, ``dense`` (``C[j, m]`` of :func:`_interpolant_polynomials`)
    and ``control`` (safety factor, factor bounds, error order)."""
    return {
        "a": np.asarray(_A_ROWS[1:], np.float64),
        "c": np.asarray(_C_ROWS[1:], np.float64),
        "b_error": np.asarray(_B_ERROR, np.float64),
        "dense": np.asarray(_interpolant_polynomials(), np.float64),
        "control": np.asarray([_SAFETY, _FACTOR_MIN, _FACTOR_MAX, _ERROR_ORDER]),
    }


def _dense_weights(theta: Array) -> tuple[Array, ...]:
    """The seven weights ``b_j(θ)`` of the Tsit5 dense output (the state at ``t0 + θh`` is
    ``y0 + h Σ_j b_j k_j``), formed leaf-wise like the stages: a small ``dot`` per saved time
    was measured to cost more than a whole step on the CPU."""
    out = []
    for row in _interpolant_polynomials():
        b = float(row[-1]) * theta
        for c in row[-2:0:-1]:
            b = (b + float(c)) * theta
        out.append(b + float(row[0]))
    return tuple(out)


def _next_jump(t: Array, jumps: tuple[Array, ...]) -> Array:
    """The first switch time after ``t`` (inf when none)."""
    nxt = jnp.full_like(t, jnp.inf)
    for jump in jumps:
        nxt = jnp.minimum(nxt, jnp.where(jump > t, jump, jnp.inf))
    return nxt


class FlatState:
    """State layout of one run: one flat array (the CPU loop); reductions over all of it."""

    any = staticmethod(jnp.any)
    mean = staticmethod(jnp.mean)


class LaneState:
    """State layout of a block of runs: a tuple of lane vectors, one per state element (the GPU
    kernel, :mod:`stickjax.solve.kernel`); reductions over the elements, lane by lane."""

    @staticmethod
    def any(tree: Any) -> Array:
        return functools.reduce(jnp.logical_or, jax.tree.leaves(tree))

    @staticmethod
    def mean(tree: Any) -> Array:
        leaves = jax.tree.leaves(tree)
        return functools.reduce(jnp.add, leaves) / len(leaves)


def any_lane(mask: Array) -> Array:
    """Whether ``mask`` holds anywhere (a scalar or a lane vector), as a max of integers, which
    every backend reduces (a boolean ``or`` reduction is not one Triton lowers)."""
    return jnp.max(mask.astype(jnp.int32)) > 0


def _where(keep: Array, a: Any, b: Any) -> Any:
    return jax.tree.map(lambda x, y: jnp.where(keep, x, y), a, b)


class LeanStats(eqx.Module):
    """Step counts of a lean run, as diffrax reports them."""

    num_steps: Array  # accepted + rejected
    num_rejected_steps: Array
    result_code: Array


class StepState(NamedTuple):
    """What the step loop carries from one step to the next (a pytree).

    ``f0`` is the field at ``(t, y)``, reused as the next step's first stage (first same as
    last); where ``stale`` holds (at the start, and after a switch time) it is evaluated afresh
    by the next step. ``dense`` is the last step's ``(t, dt, y, k_1..k_7)`` of the observed part.
    """

    t: Array
    y: Any
    f0: Any
    h: Array
    n: Array  # steps tried (accepted + rejected)
    n_rej: Array
    code: Array
    dense: tuple
    stale: Array


class Stepper(eqx.Module):
    """One adaptive Tsit5 step with diffrax's PID (I) controller and switch-time clipping.

    ``layout`` says how the state is held (:class:`FlatState` or :class:`LaneState`);
    ``observe`` picks the part of the state the dense output keeps (all of it by default).

    The stages are a loop around **one** call of the field: the compiled program holds one copy
    of the vector field, where an unrolled step holds six plus the evaluations at the start
    and after a switch (compile time grows with that copy count, faster than linearly on the
    GPU). Stage ``i``'s coefficients are picked by a chain of selects on ``i``, and its field is
    written into its slot by a select, so the loop body holds only scalar constants and
    elementwise operations: what Pallas's Triton lowering accepts, and no indexed update on the
    CPU. A stale first stage is one more turn of the same loop (stage −1, at ``(t, y)``).
    """

    field: Callable[[Array, Any], Any]
    t1_ms: Array
    jumps_ms: tuple[Array, ...]
    rtol: Array
    atol: Array
    layout: type = eqx.field(static=True, default=FlatState)
    observe: Callable[[Any], Any] = eqx.field(static=True, default=lambda y: y)

    def start(self, t0: Array, y0: Any, dt0: Array, n0: Array) -> StepState:
        """The carry before the first step (``n0``: a zero step count of the lanes' shape)."""
        zeros = jax.tree.map(jnp.zeros_like, y0)
        obs = self.observe(y0)
        dense = (t0, jnp.zeros_like(t0), obs, tuple(jax.tree.map(jnp.zeros_like, obs) for _ in range(7)))
        return StepState(t0, y0, zeros, dt0, n0, n0, n0 + SUCCESS, dense, jnp.ones_like(n0, bool))

    def _stages(self, t: Array, y: Any, f0: Any, dt: Array, stale: Array) -> tuple[list[Any], Any]:
        def pick(i: Array, values: np.ndarray) -> Array:
            out = jnp.asarray(values[-1], dt.dtype)
            for k in range(len(values) - 2, -1, -1):
                out = jnp.where(i == k, jnp.asarray(values[k], dt.dtype), out)
            return out

        def stage(i, carry):
            ks, _ = carry
            a = [pick(i + 1, _A_ROWS[:, j]) for j in range(7)]  # row 0: stage −1, all zero
            y_i = jax.tree.map(
                lambda y_l, *k_l: y_l + dt * functools.reduce(jnp.add, [a_j * k_j for a_j, k_j in zip(a, k_l)]), y, *ks
            )
            k_new = self.field(t + pick(i + 1, _C_ROWS) * dt, y_i)
            slot = [(i + 1 == j) & (stale if j == 0 else True) for j in range(7)]
            return tuple(_where(w, k_new, k_j) for w, k_j in zip(slot, ks)), y_i

        zeros = jax.tree.map(jnp.zeros_like, f0)
        first = jnp.where(any_lane(stale), jnp.int32(-1), jnp.int32(0))
        ks, y1 = jax.lax.fori_loop(first, 6, stage, ((f0,) + (zeros,) * 6, y))
        return list(ks), y1

    def __call__(self, c: StepState) -> StepState:
        t, y, h = c.t, c.y, c.h
        jump = _next_jump(t, self.jumps_ms)
        t_try = jnp.minimum(t + h, self.t1_ms)
        at_jump = (t_try >= jump) & (jump < self.t1_ms)
        t_end = jnp.where(at_jump, jnp.nextafter(jump, -jnp.inf), t_try)
        dt = t_end - t
        ks, y1 = self._stages(t, y, c.f0, dt, c.stale)
        # Tsit5: the last stage is taken at (t_end, y1), its field the next f0
        err = _combine(jax.tree.map(jnp.zeros_like, y), dt, _B_ERROR, ks)
        y1_scale = _where(self.layout.any(jax.tree.map(jnp.isnan, y1)), y, y1)
        ratio = jax.tree.map(
            lambda e, a, b: (e / (self.atol + self.rtol * jnp.maximum(jnp.abs(a), jnp.abs(b)))) ** 2, err, y, y1_scale
        )
        norm = jnp.sqrt(self.layout.mean(ratio))
        norm = jnp.where(jnp.isfinite(norm), norm, jnp.inf)
        keep = norm < 1.0
        raw = jnp.where(norm == 0.0, jnp.inf, _SAFETY * norm ** (-1.0 / _ERROR_ORDER))
        factor = jnp.clip(raw, jnp.where(keep, 1.0, _FACTOR_MIN), jnp.where(keep, _FACTOR_MAX, _SAFETY))
        h_next = dt * factor
        t_new = jnp.where(keep, jnp.where(at_jump, jnp.nextafter(jump, jnp.inf), t_end), t)
        # across a switch the field changes: the next step evaluates it afresh (stage −1)
        stale = (keep & at_jump) if self.jumps_ms else jnp.zeros_like(c.stale)
        # the dense output of this step, (t, dt, y, k_1..k_7) of the observed part: the saving
        # reads it only after the step that passed a saved time, which was kept (see lean_loop)
        dense = (t, dt, self.observe(y), tuple(self.observe(k) for k in ks))
        code = jnp.where(~keep & (t + h_next <= t), STEP_UNDERFLOW, c.code)
        return StepState(
            t_new,
            _where(keep, y1, y),
            _where(keep, ks[-1], ks[0]),
            h_next,
            c.n + 1,
            c.n_rej + (~keep),
            code,
            dense,
            stale,
        )


def dense_state(dense: tuple, s: Array) -> Any:
    """The dense output of a step ``(t_a, dt_a, y_a, ks)`` at time ``s`` (clipped into it)."""
    t_a, dt_a, y_a, ks = dense
    theta = jnp.clip(jnp.where(dt_a > 0, (s - t_a) / jnp.where(dt_a > 0, dt_a, 1.0), 1.0), 0.0, 1.0)
    b = _dense_weights(theta)
    return jax.tree.map(
        lambda y, *k: y + dt_a * functools.reduce(jnp.add, [b_j * k_j for b_j, k_j in zip(b, k)]), y_a, *ks
    )


def lean_loop(
    field: Callable[[Array, Array], Array],
    y0: Array,
    t0_ms: Array,
    t1_ms: Array,
    save_ts_ms: Array,
    jumps_ms: Array,
    dt0_ms: Array,
    rtol: Array,
    atol: Array,
    max_steps: int,
    progress: Callable[[Array], None] | None = None,
) -> tuple[Array, LeanStats]:
    """Integrate the flat system ``dy/dt = field(t, y)`` from ``t0_ms`` to ``t1_ms``.

    Returns the states at ``save_ts_ms`` (shape ``(n_save, n)``; ``inf`` where a failed run
    never reached them, as diffrax fills them) and the step counts. A run stops early with
    :data:`STEP_BUDGET` after ``max_steps`` steps (accepted and rejected) and with
    :data:`STEP_UNDERFLOW` when the step shrinks below the spacing of floating-point times
    (a non-finite vector field makes every step fail).

    The loop is a ``scan`` over the saved times, each advancing the steps (a ``while_loop``)
    until they pass its time and then reading the last step's dense output: the saved states
    leave through the scan's own output, so the loop carries no saved-state buffer (updating
    one inside the loop was measured to copy it whole on the CPU, at every save).
    """
    stepper = Stepper(field, t1_ms, tuple(jumps_ms[i] for i in range(jumps_ms.shape[0])), rtol, atol)
    carry = stepper.start(t0_ms, y0, dt0_ms, jnp.zeros((), jnp.int32))

    def running(c: StepState, until: Array) -> Array:
        return (c.t < until) & (c.code == SUCCESS) & (c.n < max_steps)

    def step(c: StepState) -> StepState:
        c = stepper(c)
        if progress is not None:
            jax.lax.cond(c.n % 2000 == 0, lambda: jax.debug.callback(progress, c.t), lambda: None)
        return c

    def save(c: StepState, s: Array) -> tuple[StepState, Array]:
        c = jax.lax.while_loop(lambda c: running(c, s), step, c)
        y_s = dense_state(c.dense, s)
        reached = (c.t >= s) & (c.code == SUCCESS)
        return c, jnp.where(reached, y_s, jnp.inf)

    # t1 is scanned as a last saved time (its state dropped): one traced loop, not two
    carry, saved = jax.lax.scan(save, carry, jnp.concatenate([save_ts_ms, t1_ms[None]]))
    saved = saved[:-1]
    code = jnp.where((carry.code == SUCCESS) & (carry.t < t1_ms), STEP_BUDGET, carry.code)
    return saved, LeanStats(num_steps=carry.n, num_rejected_steps=carry.n_rej, result_code=code)


__all__ = [
    "FlatState",
    "LaneState",
    "LeanStats",
    "dense_state",
    "lean_loop",
    "SUCCESS",
    "STEP_BUDGET",
    "STEP_UNDERFLOW",
    "Stepper",
    "StepState",
    "tsit5_arrays",
]
