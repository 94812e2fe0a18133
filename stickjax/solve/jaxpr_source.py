"""Python source for numba, generated from the jaxpr of a vector field: one model, no copy.

:func:`field_source` traces ``field(t_ms, y, *leaves)`` to a jaxpr and writes it out as one
straight-line Python function over scalars, ``f(t, y, p, out)``: ``y`` the flat state, ``p``
every other input flattened into one float64 vector (:class:`FieldLayout` says where each one
lies), ``out`` the derivative, written in place. numba compiles that function to machine code
(:mod:`stickjax.solve.numba_loop`); nothing in it is written by hand, so the model stays the
single definition in ``stickjax.model``.

Every array of the jaxpr is held as a numpy array of *scalar expressions* of its shape: the
leg's arrays are of at most a few dozen elements, so slicing, reshaping, stacking and reversing
only re-arrange names at generation time, and each elementwise operation becomes one line per
element. A primitive this module does not know raises :class:`UnsupportedPrimitive`, naming
it; the caller then runs the jax path instead.

Floating-point semantics follow XLA's where the field relies on them: ``max``/``min`` propagate
NaN (``np.maximum``), division by zero gives ``inf`` (numba's ``error_model="numpy"``), and the
elementary functions are numpy's.

Two dialects: ``"numpy"`` (numba on the CPU) and ``"math"`` (numba's CUDA target,
:mod:`stickjax.solve.cuda_lanes`), which calls only the ``math`` module and writes ``max``/``min``
as NaN-propagating conditional expressions, so that the field can be pasted into a kernel body
with no device-function call.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np

from stickjax.solve.lanes import REDUCERS, reduction_identity

_UNARY = {
    "neg": "(-{0})",
    "exp": "np.exp({0})",
    "exp2": "np.exp2({0})",
    "log": "np.log({0})",
    "log1p": "np.log1p({0})",
    "expm1": "np.expm1({0})",
    "sqrt": "np.sqrt({0})",
    "rsqrt": "(1.0 / np.sqrt({0}))",
    "cbrt": "np.cbrt({0})",
    "tanh": "np.tanh({0})",
    "sinh": "np.sinh({0})",
    "cosh": "np.cosh({0})",
    "sin": "np.sin({0})",
    "cos": "np.cos({0})",
    "tan": "np.tan({0})",
    "asin": "np.arcsin({0})",
    "acos": "np.arccos({0})",
    "atan": "np.arctan({0})",
    "abs": "np.abs({0})",
    "sign": "np.sign({0})",
    "floor": "np.floor({0})",
    "ceil": "np.ceil({0})",
    "round": "np.round({0})",
    "logistic": "(1.0 / (1.0 + np.exp(-{0})))",
    "square": "({0} * {0})",
    "is_finite": "np.isfinite({0})",
    "copy": "{0}",
    "copy_p": "{0}",
    "real": "{0}",
    "erf": "math.erf({0})",
}
_BINARY = {
    "add": "({0} + {1})",
    "sub": "({0} - {1})",
    "mul": "({0} * {1})",
    "div": "({0} / {1})",
    "rem": "np.fmod({0}, {1})",
    "pow": "({0} ** {1})",
    "max": "np.maximum({0}, {1})",
    "min": "np.minimum({0}, {1})",
    "atan2": "np.arctan2({0}, {1})",
    "nextafter": "np.nextafter({0}, {1})",
    "eq": "({0} == {1})",
    "ne": "({0} != {1})",
    "lt": "({0} < {1})",
    "le": "({0} <= {1})",
    "gt": "({0} > {1})",
    "ge": "({0} >= {1})",
    "and": "({0} & {1})",  # bitwise on integers, as in XLA; logical on booleans
    "or": "({0} | {1})",
    "xor": "({0} ^ {1})",
}
#: the ``"math"`` dialect's templates where they differ from numpy's (the rest of numpy's
#: elementary functions have no counterpart there and raise UnsupportedPrimitive)
_MATH = {
    "exp": "math.exp({0})",
    "log": "math.log({0})",
    "log1p": "math.log1p({0})",
    "expm1": "math.expm1({0})",
    "sqrt": "math.sqrt({0})",
    "rsqrt": "(1.0 / math.sqrt({0}))",
    "tanh": "math.tanh({0})",
    "sinh": "math.sinh({0})",
    "cosh": "math.cosh({0})",
    "sin": "math.sin({0})",
    "cos": "math.cos({0})",
    "tan": "math.tan({0})",
    "asin": "math.asin({0})",
    "acos": "math.acos({0})",
    "atan": "math.atan({0})",
    "abs": "abs({0})",
    "sign": "(1.0 if {0} > 0 else (-1.0 if {0} < 0 else {0}))",
    "logistic": "(1.0 / (1.0 + math.exp(-{0})))",
    "is_finite": "math.isfinite({0})",
    "rem": "math.fmod({0}, {1})",
    "max": "({0} if ({0} != {0} or {0} > {1}) else {1})",  # NaN in either gives NaN, as in XLA
    "min": "({0} if ({0} != {0} or {0} < {1}) else {1})",
    "atan2": "math.atan2({0}, {1})",
}
_DIALECTS = ("numpy", "math")
_INLINE = ("pjit", "jit", "closed_call", "core_call", "custom_jvp_call", "custom_vjp_call", "remat", "checkpoint")


class UnsupportedPrimitive(NotImplementedError):
    """The field's jaxpr holds a primitive that :func:`field_source` cannot write out."""


@dataclasses.dataclass(frozen=True)
class FieldLayout:
    """Where each input of the field lies in the parameter vector ``p``: ``(offset, shape,
    dtype)`` per input after ``(t, y)``, in the order of ``jax.tree.leaves``."""

    slots: tuple[tuple[int, tuple[int, ...], str], ...]
    n_params: int

    def pack(self, leaves: Sequence[Any]) -> np.ndarray:
        """The float64 parameter vector of ``leaves`` (the inputs after ``(t, y)``)."""
        p = np.empty(self.n_params)
        for (offset, shape, _), leaf in zip(self.slots, leaves, strict=True):
            p[offset : offset + int(np.prod(shape, dtype=int))] = np.asarray(leaf, np.float64).ravel()
        return p


class _Writer:
    """The lines of the generated function, and fresh scalar names for them."""

    def __init__(self, dialect: str = "numpy") -> None:
        self.dialect = dialect
        self.lines: list[str] = []
        self._names = itertools.count()
        self._bound: dict[str, str] = {}

    def bind(self, expr: str) -> str:
        """A name for ``expr``; an expression already bound keeps its name (the jaxpr repeats
        some, and numba does not merge calls such as ``np.exp`` by itself)."""
        if expr in self._bound:
            return self._bound[expr]
        name = self._bound[expr] = f"v{next(self._names)}"
        self.lines.append(f"    {name} = {expr}")
        return name

    def template(self, primitive: str, numpy_template: str) -> str:
        """The template of ``primitive`` in this writer's dialect."""
        if self.dialect == "numpy":
            return numpy_template
        if primitive in _MATH:
            return _MATH[primitive]
        if "np." in numpy_template:
            raise UnsupportedPrimitive(f"{primitive!r} has no template in the {self.dialect!r} dialect")
        return numpy_template

    def literal(self, value: Any) -> str:
        text = _literal(value)
        return text if self.dialect == "numpy" else text.replace("np.", "math.")

    def cast(self, expr: str, dtype: np.dtype, source_float: bool = False) -> str:
        text = _cast(expr, dtype, source_float)
        return text if self.dialect == "numpy" else text.replace("np.int64(", "int(").replace("np.float64(", "float(")


def _literal(value: Any) -> str:
    value = np.asarray(value).item()
    if isinstance(value, bool):
        return repr(value)
    if isinstance(value, float) and not np.isfinite(value):
        return "np.nan" if np.isnan(value) else ("np.inf" if value > 0 else "(-np.inf)")
    return repr(value)


def _constant(w: _Writer, value: Any) -> np.ndarray:
    arr = np.asarray(value)
    out = np.empty(arr.shape, object)
    for idx in np.ndindex(arr.shape):
        out[idx] = w.literal(arr[idx])
    return out


def _cast(expr: str, dtype: np.dtype, source_float: bool = False) -> str:
    if np.issubdtype(dtype, np.floating) and source_float:
        return expr
    if dtype == np.bool_:
        return f"({expr} != 0)"
    if np.issubdtype(dtype, np.integer):
        return f"np.int64({expr})"
    return f"np.float64({expr})"


def _elementwise(w: _Writer, template: str, args: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    args = [np.broadcast_to(a, shape) for a in args]
    out = np.empty(shape, object)
    for idx in np.ndindex(shape):
        out[idx] = w.bind(template.format(*(a[idx] for a in args)))
    return out


def _broadcast_in_dim(x: np.ndarray, shape: Sequence[int], dims: Sequence[int]) -> np.ndarray:
    expanded = [1] * len(shape)
    for operand_axis, out_axis in enumerate(dims):
        expanded[out_axis] = x.shape[operand_axis]
    return np.broadcast_to(x.reshape(expanded), tuple(shape))


def _reduce(w: _Writer, x: np.ndarray, axes: Sequence[int], template: str, identity: str) -> np.ndarray:
    moved = np.moveaxis(x, list(axes), list(range(len(axes))))
    flat = moved.reshape((-1, *moved.shape[len(axes) :]))
    out = np.empty(flat.shape[1:], object)
    for idx in np.ndindex(out.shape):
        if flat.shape[0] == 0:  # over nothing (a schedule without switch times): the identity
            out[idx] = identity
            continue
        acc = flat[(0, *idx)]
        for k in range(1, flat.shape[0]):
            acc = w.bind(template.format(acc, flat[(k, *idx)]))
        out[idx] = acc
    return out


def _dynamic_slice(w: _Writer, x: np.ndarray, starts: list[np.ndarray], sizes: Sequence[int]) -> np.ndarray:
    # XLA clamps each start into [0, dim - size]; a start known at generation time slices
    # directly, one known only at run time picks among the admissible windows
    clamped = []
    for axis, (start, size) in enumerate(zip(starts, sizes)):
        top = x.shape[axis] - size
        expr = str(start.item())
        clamped.append(0 if top == 0 else w.bind(f"min(max({w.cast(expr, np.dtype(np.int64))}, 0), {top})"))
    out = np.empty(tuple(sizes), object)
    for idx in np.ndindex(out.shape):
        choices = [()]
        for axis, c in enumerate(clamped):
            options = [0] if isinstance(c, int) else range(x.shape[axis] - sizes[axis] + 1)
            choices = [ch + (o,) for ch in choices for o in options]
        expr = None
        for ch in reversed(choices):
            value = x[tuple(o + i for o, i in zip(ch, idx))]
            conds = [f"{c} == {o}" for c, o in zip(clamped, ch) if not isinstance(c, int)]
            expr = value if expr is None or not conds else f"({value} if {' and '.join(conds)} else {expr})"
        out[idx] = w.bind(expr)
    return out


def _eqn(w: _Writer, eqn: Any, args: list[np.ndarray]) -> list[np.ndarray]:
    name, params = eqn.primitive.name, eqn.params
    out_aval = eqn.outvars[0].aval
    shape, dtype = tuple(out_aval.shape), np.dtype(out_aval.dtype)
    if name in _UNARY:
        return [_elementwise(w, w.template(name, _UNARY[name]), args, shape)]
    if name == "not":
        return [_elementwise(w, "(not {0})" if dtype == np.bool_ else "(~{0})", args, shape)]
    if name in _BINARY:
        return [_elementwise(w, w.template(name, _BINARY[name]), args, shape)]
    if name == "integer_pow":
        y = int(params["y"])
        body = "*".join(["{0}"] * abs(y)) if 0 < abs(y) <= 4 else f"{{0}} ** {abs(y)}"
        template = "1.0" if y == 0 else (f"({body})" if y > 0 else f"(1.0 / ({body}))")
        return [_elementwise(w, template, args, shape)]
    if name == "convert_element_type":
        source = np.dtype(eqn.invars[0].aval.dtype)
        if source == dtype or (np.issubdtype(source, np.floating) and np.issubdtype(dtype, np.floating)):
            return [args[0]]  # float to float: the generated code computes in float64 throughout
        return [_elementwise(w, w.cast("{0}", dtype), args, shape)]
    if name == "select_n":
        pred, *cases = args
        if len(cases) == 2:
            template = "({2} if {0} else {1})"
        else:
            template = f"{{{len(cases)}}}"
            for k in range(len(cases) - 2, -1, -1):
                template = f"({{{k + 1}}} if {{0}} == {k} else {template})"
        return [_elementwise(w, template, [pred, *cases], shape)]
    if name == "clamp":
        lo, x, hi = args
        above = _elementwise(w, w.template("max", _BINARY["max"]), [x, lo], shape)
        return [_elementwise(w, w.template("min", _BINARY["min"]), [above, hi], shape)]
    if name == "slice":
        strides = params["strides"] or (1,) * len(shape)
        index = tuple(slice(s, e, k) for s, e, k in zip(params["start_indices"], params["limit_indices"], strides))
        return [args[0][index]]
    if name == "squeeze":
        return [np.squeeze(args[0], axis=tuple(params["dimensions"]))]
    if name in ("reshape", "expand_dims"):
        return [args[0].reshape(shape)]
    if name == "broadcast_in_dim":
        return [_broadcast_in_dim(args[0], params["shape"], params["broadcast_dimensions"])]
    if name == "rev":
        return [np.flip(args[0], axis=tuple(params["dimensions"]))]
    if name == "transpose":
        return [np.transpose(args[0], params["permutation"])]
    if name == "concatenate":
        return [np.concatenate(args, axis=params["dimension"])]
    if name == "stack":
        return [np.stack(args, axis=params["axis"])]
    if name == "split":
        cuts = np.cumsum(params["sizes"])[:-1]
        return list(np.split(args[0], cuts, axis=params["axis"]))
    if name == "iota":
        return [_constant(w, jax.lax.broadcasted_iota(dtype, shape, params["dimension"]))]
    if name == "dynamic_slice":
        return [_dynamic_slice(w, args[0], args[1:], params["slice_sizes"])]
    if name in ("reduce_sum", "reduce_max", "reduce_min"):
        template = "({0} + {1})" if name == "reduce_sum" else w.template(name[7:], _BINARY[name[7:]])
        return [_reduce(w, args[0], params["axes"], template, w.literal(reduction_identity(REDUCERS[name], dtype)))]
    if name in _INLINE:
        inner = params.get("jaxpr") or params.get("call_jaxpr") or params.get("fun_jaxpr")
        return _body(w, inner, args)
    raise UnsupportedPrimitive(f"the vector field's jaxpr holds {name!r}, which the numba backend cannot write out")


def _body(w: _Writer, closed: Any, args: list[np.ndarray]) -> list[np.ndarray]:
    jaxpr = closed.jaxpr if hasattr(closed, "jaxpr") and hasattr(closed, "consts") else closed
    consts = closed.consts if hasattr(closed, "consts") else []
    env: dict[Any, np.ndarray] = {}
    for var, value in zip(jaxpr.constvars, consts):
        env[var] = _constant(w, value)
    for var, value in zip(jaxpr.invars, args, strict=True):
        env[var] = value

    def read(atom: Any) -> np.ndarray:
        return _constant(w, atom.val) if isinstance(atom, jax.extend.core.Literal) else env[atom]

    for eqn in jaxpr.eqns:
        outs = _eqn(w, eqn, [read(a) for a in eqn.invars])
        for var, value in zip(eqn.outvars, outs, strict=True):
            env[var] = value
    return [read(v) for v in jaxpr.outvars]


def field_body(
    field: Callable[..., Any],
    t: Any,
    y: Any,
    leaves: Sequence[Any],
    *,
    t_name: str = "t",
    y_item: str = "y[{}]",
    p_item: str = "p[{}]",
    out_item: str = "out[{}]",
    dialect: str = "numpy",
) -> tuple[list[str], FieldLayout]:
    """The statements (indented by 4 spaces) that compute ``field(t, y, *leaves)`` and write
    element ``i`` of the derivative to ``out_item.format(i)``, reading the time from ``t_name``,
    state element ``i`` from ``y_item.format(i)`` and parameter ``k`` from ``p_item.format(k)``.

    ``y`` is the flat state and the field must return a flat vector of its size; ``leaves``
    fix the inputs' shapes and dtypes (their values are read from the parameter vector at run
    time, so new values need no new code). ``dialect``: ``"numpy"`` or ``"math"`` (module
    docstring)."""
    if dialect not in _DIALECTS:
        raise ValueError(f"unknown dialect {dialect!r}; expected one of {_DIALECTS}")
    closed = jax.make_jaxpr(field)(t, y, *leaves)
    slots, offset = [], 0
    for leaf in leaves:
        arr = np.asarray(leaf)
        slots.append((offset, tuple(arr.shape), str(arr.dtype)))
        offset += int(arr.size)
    layout = FieldLayout(tuple(slots), offset)
    w = _Writer(dialect)
    inputs = [np.asarray(t_name, object).reshape(()), np.asarray([y_item.format(i) for i in range(np.size(y))], object)]
    for start, shape, dtype in slots:
        size = int(np.prod(shape, dtype=int))
        exprs = [w.cast(p_item.format(start + i), np.dtype(dtype), source_float=True) for i in range(size)]
        inputs.append(np.asarray(exprs, object).reshape(shape))
    (out,) = _body(w, closed, inputs)
    lines = w.lines + [f"    {out_item.format(i)} = {expr}" for i, expr in enumerate(np.asarray(out).ravel())]
    return lines, layout


def field_source(
    field: Callable[..., Any], t: Any, y: Any, leaves: Sequence[Any], name: str = "field"
) -> tuple[str, FieldLayout]:
    """The Python source of ``def name(t, y, p, out)`` computing ``field(t, y, *leaves)``
    (:func:`field_body`'s statements, numpy dialect)."""
    lines, layout = field_body(field, t, y, leaves)
    return "\n".join([f"def {name}(t, y, p, out):", *lines]) + "\n", layout


__all__ = ["FieldLayout", "UnsupportedPrimitive", "field_body", "field_source"]
