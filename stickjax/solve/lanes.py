"""The model's own vector field, evaluated one state element per lane vector.

A GPU kernel that integrates one trajectory per lane (:mod:`stickjax.solve.kernel`) sees the
state of a block of trajectories as one vector per state element: ``y[i]`` has shape
``(lanes,)``. The model's equinox modules are written for one trajectory, with arrays of cells
(``cpg_v_mv`` of shape ``(2,)``, slices, reversals, stacks). :func:`lane_field` traces the
model's vector field once, to a jaxpr, and replays that jaxpr element by element: every array
of the jaxpr becomes a NumPy object array of lane vectors, the structural operations
(slices, reversals, concatenation, broadcasting, reductions, the schedules' searches) become
bookkeeping on those object arrays, and every arithmetic operation is bound on lane vectors.
So the kernel's field *is* the model's field, not a second hand-written copy, and a new
model term needs no kernel change.

What cannot be replayed this way raises :class:`NotImplementedError` naming the primitive: a
``while`` loop whose trip count depends on the state, a ``gather`` or ``sort``. Integer
indices that differ between lanes (a schedule's switch index) become chains of ``select``
over the few possible values.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jex

# Arithmetic applied element by element. Total-order comparisons (``lt_to`` & co., which
# searchsorted uses) are bound as the plain ones: they differ only in how NaN and -0.0 order.
_ELEMENTWISE = frozenset(
    """abs acos acosh add and asin asinh atan atan2 atanh cbrt ceil clamp convert_element_type copy
    cos cosh div eq erf erfc erf_inv exp exp2 expm1 floor ge gt integer_pow is_finite le log log1p
    logistic lt max min mul ne neg nextafter not or pow reduce_precision rem round rsqrt select_n
    sign sin sinh sqrt square sub tan tanh xor stop_gradient""".split()
)
_TOTAL_ORDER = {"lt_to": lax.lt_p, "le_to": lax.le_p, "eq_to": lax.eq_p}
#: the reductions the replay knows, by primitive name
REDUCERS = {"reduce_sum": lax.add, "reduce_max": lax.max, "reduce_min": lax.min, "reduce_prod": lax.mul,
             "reduce_and": lax.bitwise_and, "reduce_or": lax.bitwise_or}  # fmt: skip


def _objects(shape: Sequence[int], values: Sequence[Any]) -> np.ndarray:
    out = np.empty(len(values), dtype=object)
    for i, v in enumerate(values):  # one by one: NumPy would try to convert lane vectors
        out[i] = v
    return out.reshape(tuple(shape))


def _constant(value: Any) -> np.ndarray:
    """A concrete array as an object array of 0-d NumPy values (uniform over the lanes)."""
    a = np.asarray(value)
    return _objects(a.shape, [a.dtype.type(x) for x in a.reshape(-1)])


def reduction_identity(op: Callable, dtype: Any) -> np.ndarray:
    """What the reduction by ``op`` (of :data:`REDUCERS`) gives over no elements, in ``dtype``."""
    dtype = np.dtype(dtype)
    if op in (lax.add, lax.bitwise_or):
        return np.zeros((), dtype)
    if op is lax.mul:
        return np.ones((), dtype)
    if op is lax.bitwise_and:
        return np.asarray(True if dtype == np.bool_ else -1, dtype)
    low = op is lax.max
    if np.issubdtype(dtype, np.floating):
        return np.asarray(-np.inf if low else np.inf, dtype)
    info = np.iinfo(dtype)
    return np.asarray(info.min if low else info.max, dtype)


class _Replay:
    """Evaluates a jaxpr on object arrays whose elements are lane vectors of shape
    ``(lanes,)`` or 0-d values that are the same in every lane."""

    def __init__(self, lanes: int):
        self.lanes = lanes

    # -- elements --------------------------------------------------------------------------
    def _lane(self, x: Any, dtype: Any) -> Any:
        x = jnp.asarray(x, dtype)
        return x if x.ndim else jnp.broadcast_to(x, (self.lanes,))

    def _bind(self, prim: Any, operands: Sequence[Any], params: dict, out_dtypes: Sequence[Any]) -> list:
        """``prim`` on one element per operand: lane vectors where any operand is one."""
        if any(jnp.ndim(x) for x in operands):
            operands = [self._lane(x, jnp.result_type(x)) for x in operands]
        out = prim.bind(*operands, **params)
        return list(out) if prim.multiple_results else [out]

    def _concrete_int(self, x: Any) -> int | None:
        try:
            return None if jnp.ndim(x) else int(np.asarray(x))
        except (jax.errors.ConcretizationTypeError, jax.errors.TracerIntegerConversionError, TypeError):
            return None

    def _choose(self, index: Any, options: Sequence[Any], dtype: Any) -> Any:
        """``options[index]`` where ``index`` may differ between lanes (clamped into range)."""
        k = self._concrete_int(index)
        if k is not None:
            return options[int(np.clip(k, 0, len(options) - 1))]
        index = self._lane(index, jnp.result_type(index))
        out = self._lane(options[-1], dtype)
        for j in range(len(options) - 2, -1, -1):
            out = jnp.where(index <= j, self._lane(options[j], dtype), out)
        return out

    # -- jaxprs ----------------------------------------------------------------------------
    def run(self, jaxpr: Any, consts: Sequence[Any], args: Sequence[np.ndarray]) -> list[np.ndarray]:
        env: dict[Any, np.ndarray] = {}

        def read(v):
            if isinstance(v, jex.Literal):
                return _constant(v.val)
            return env[v]

        for v, c in zip(jaxpr.constvars, consts):
            env[v] = c if isinstance(c, np.ndarray) and c.dtype == object else _constant(c)
        for v, a in zip(jaxpr.invars, args):
            env[v] = a
        for eqn in jaxpr.eqns:
            ins = [read(v) for v in eqn.invars]
            outs = self._eqn(eqn, ins)
            for v, o in zip(eqn.outvars, outs):
                env[v] = o
        return [read(v) for v in jaxpr.outvars]

    def _closed(self, closed: Any, args: Sequence[np.ndarray]) -> list[np.ndarray]:
        return self.run(closed.jaxpr, [_constant(c) for c in closed.consts], args)

    def _eqn(self, eqn: Any, ins: list[np.ndarray]) -> list[np.ndarray]:
        name, p = eqn.primitive.name, eqn.params
        out_avals = [v.aval for v in eqn.outvars]
        if name in _ELEMENTWISE or name in _TOTAL_ORDER:
            prim = _TOTAL_ORDER.get(name, eqn.primitive)
            shape = out_avals[0].shape
            full = [np.broadcast_to(x, shape) for x in ins]
            flat = [self._bind(prim, [x.reshape(-1)[i] for x in full], p, [a.dtype for a in out_avals])
                    for i in range(int(np.prod(shape, dtype=int)))]  # fmt: skip
            return [_objects(shape, [f[j] for f in flat]) for j in range(len(out_avals))]
        rule = getattr(self, f"_{name}", None)
        if rule is None:
            raise NotImplementedError(
                f"the lane replay of the vector field has no rule for the primitive '{name}'; "
                "use the diffrax path (backend='vmap') for this model"
            )
        out = rule(ins, p, out_avals)
        return out if isinstance(out, list) else [out]

    # -- structure -------------------------------------------------------------------------
    def _broadcast_in_dim(self, ins, p, avals):
        x = ins[0]
        shape = [1] * len(p["shape"])
        for i, d in enumerate(p["broadcast_dimensions"]):
            shape[d] = x.shape[i]
        return np.broadcast_to(x.reshape(shape), p["shape"]).copy()

    def _reshape(self, ins, p, avals):
        return ins[0].reshape(avals[0].shape)

    def _squeeze(self, ins, p, avals):
        return ins[0].reshape(avals[0].shape)

    def _slice(self, ins, p, avals):
        strides = p["strides"] or (1,) * len(p["start_indices"])
        return ins[0][tuple(slice(a, b, s) for a, b, s in zip(p["start_indices"], p["limit_indices"], strides))]

    def _rev(self, ins, p, avals):
        return np.flip(ins[0], axis=tuple(p["dimensions"]))

    def _concatenate(self, ins, p, avals):
        return np.concatenate(ins, axis=p["dimension"])

    def _split(self, ins, p, avals):
        cuts = np.cumsum(p["sizes"])[:-1]
        return list(np.split(ins[0], cuts, axis=p["axis"]))

    def _unstack(self, ins, p, avals):
        return [np.take(ins[0], i, axis=p["axis"]) for i in range(ins[0].shape[p["axis"]])]

    def _stack(self, ins, p, avals):
        return np.stack(ins, axis=p["axis"])

    def _transpose(self, ins, p, avals):
        return np.transpose(ins[0], p["permutation"])

    def _iota(self, ins, p, avals):
        a = avals[0]
        values = lax.broadcasted_iota(a.dtype, a.shape, p["dimension"])
        return _constant(np.asarray(values))

    def _dynamic_slice(self, ins, p, avals):
        x = ins[0]
        starts = [s.reshape(-1)[0] for s in ins[1 : 1 + x.ndim]]
        sizes, dtype = p["slice_sizes"], avals[0].dtype
        out = np.empty(tuple(sizes), dtype=object)
        for pos in np.ndindex(*sizes):
            out[pos] = self._pick(x, starts, sizes, pos, 0, [], dtype)
        return out

    def _pick(self, x, starts, sizes, pos, axis, fixed, dtype):
        """The element at ``pos`` of a dynamic slice, over every admissible start of the axes
        from ``axis`` on (jax clamps a start into range)."""
        if axis == x.ndim:
            return x[tuple(fixed)]
        options = [
            self._pick(x, starts, sizes, pos, axis + 1, fixed + [k + pos[axis]], dtype)
            for k in range(x.shape[axis] - sizes[axis] + 1)
        ]
        return self._choose(starts[axis], options, dtype)

    def _reduce(self, ins, p, avals, op):
        x, axes = ins[0], tuple(p["axes"])
        keep = [d for d in range(x.ndim) if d not in axes]
        moved = np.transpose(x, keep + list(axes)).reshape([x.shape[d] for d in keep] + [-1])
        out = np.empty(moved.shape[:-1], dtype=object)
        for pos in np.ndindex(*out.shape):
            items = list(moved[pos])
            if not items:  # over nothing (a schedule without switch times): the identity
                out[pos] = jnp.asarray(reduction_identity(op, avals[0].dtype))
                continue
            out[pos] = functools.reduce(lambda a, b: self._bind_fn(op, a, b), items)
        return out

    def _bind_fn(self, fn: Callable, a: Any, b: Any) -> Any:
        if jnp.ndim(a) or jnp.ndim(b):
            a, b = self._lane(a, jnp.result_type(a)), self._lane(b, jnp.result_type(b))
        return fn(a, b)

    def _cond(self, ins, p, avals):
        index, operands = ins[0].reshape(-1)[0], ins[1:]
        branches = p["branches"]
        k = self._concrete_int(index)
        if k is not None:
            return self._closed(branches[int(np.clip(k, 0, len(branches) - 1))], operands)
        results = [self._closed(b, operands) for b in branches]
        out = []
        for j, a in enumerate(avals):
            flat = [self._choose(index, [r[j].reshape(-1)[i] for r in results], a.dtype) for i in range(r_size(a))]
            out.append(_objects(a.shape, flat))
        return out

    def _scan(self, ins, p, avals):
        n_c, n_carry = p["num_consts"], p["num_carry"]
        consts, carry, xs = ins[:n_c], ins[n_c : n_c + n_carry], ins[n_c + n_carry :]
        ys = []
        steps = range(p["length"] - 1, -1, -1) if p["reverse"] else range(p["length"])
        for i in steps:
            out = self._closed(p["jaxpr"], [*consts, *carry, *[x[i] for x in xs]])
            carry, y = out[:n_carry], out[n_carry:]
            ys.append(y)
        if p["reverse"]:
            ys = ys[::-1]
        stacked = [np.stack([y[j] for y in ys]) if ys else np.empty(a.shape, object)
                   for j, a in enumerate(avals[n_carry:])]  # fmt: skip
        return [*carry, *stacked]

    def _jit(self, ins, p, avals):
        return self._closed(p["jaxpr"], ins)

    _pjit = _jit

    def _closed_call(self, ins, p, avals):
        return self._closed(p["call_jaxpr"], ins)

    def _custom_jvp_call(self, ins, p, avals):
        return self._closed(p["call_jaxpr"], ins)

    def _custom_vjp_call(self, ins, p, avals):
        return self._closed(p["call_jaxpr"], ins)

    def _remat(self, ins, p, avals):
        return self.run(p["jaxpr"], [], ins)

    _checkpoint = _remat


def r_size(aval: Any) -> int:
    return int(np.prod(aval.shape, dtype=int))


for _name, _op in REDUCERS.items():
    setattr(_Replay, f"_{_name}", lambda self, ins, p, avals, _op=_op: self._reduce(ins, p, avals, _op))


def lane_field(
    field: Callable[[Any, Any, Any], Any], n_state: int, n_params: int, dtype: Any = jnp.float64
) -> Callable[[Any, Sequence[Any], Sequence[Any]], list]:
    """``field(t, y, p) -> dy`` over flat ``(n_state,)`` and ``(n_params,)`` arrays, as a
    function of lane vectors: ``(t (lanes,), [y_i (lanes,)], [p_j (lanes,)]) -> [dy_i]``.

    The jaxpr is traced once, here; the returned function replays it on whatever lane
    vectors it is given (inside a Pallas kernel, or on plain arrays in a test).
    """
    closed = jax.make_jaxpr(field)(jnp.zeros((), dtype), jnp.zeros(n_state, dtype), jnp.zeros(n_params, dtype))

    def on_lanes(t: Any, ys: Sequence[Any], ps: Sequence[Any]) -> list:
        lanes = int(np.shape(t)[0])
        replay = _Replay(lanes)
        args = [_objects((), [t]), _objects((n_state,), list(ys)), _objects((n_params,), list(ps))]
        (dy,) = replay._closed(closed, args)
        return [replay._lane(x, dtype) for x in dy.reshape(-1)]

    return on_lanes


__all__ = ["REDUCERS", "lane_field", "reduction_identity"]
