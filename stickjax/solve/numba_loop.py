"""The lean loop compiled by numba: 9 s of the leg on one CPU core without XLA's loop overhead.

``simulate(..., backend="numba")`` runs here. The vector field is the model's own, written out
from its jaxpr by :mod:`stickjax.solve.jaxpr_source` and compiled by numba once per model
*structure* (the parameter values travel in a vector, so new values never recompile). The
step is :class:`stickjax.solve.lean.Stepper`'s, statement for statement: diffrax's Tsit5
tableau and dense interpolant (read from diffrax, as ``lean`` reads them), its PID (I)
controller with the same safety factor and bounds, the same clipping at switch times (a step
ends at ``nextafter(jump, -inf)``, the next starts at ``nextafter(jump, +inf)`` with a fresh
field evaluation), and the same result codes. The two agree to the tolerance's own error, not
bit for bit (``tests/test_numba_backend.py``).

Forward runs only: on concrete values it runs at once, and under ``jit``/``vmap`` as a
``jax.pure_callback`` on the host (a batch on one thread per core), which has no derivative:
``jax.grad`` and forward-mode Jacobians take the jax backends. numba is an optional dependency
(``pip install 'stickjax[cpu]'``); it is imported on first use.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import inspect
import os
import sys
import tempfile
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from stickjax.solve import lean
from stickjax.solve.jaxpr_source import FieldLayout, UnsupportedPrimitive, field_source
from stickjax.solve.lean import STEP_BUDGET, STEP_UNDERFLOW, SUCCESS

#: the generated fields' modules, one file per model structure (numba caches its machine code
#: beside them, so a new process does not compile the same field again)
CACHE_DIR = Path(os.environ.get("STICKJAX_NUMBA_CACHE", os.path.join(tempfile.gettempdir(), "stickjax-numba")))


def field(t: float, y: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Stands for the generated field in :func:`tsit5_loop`'s source (never called)."""
    raise NotImplementedError("tsit5_loop runs inside a generated module, beside its field")


def tsit5_loop(y0, p, t0, t1, save_ts, jumps, dt0, rtol, atol, max_steps, a, c, b_error, dense, control):
    """:class:`stickjax.solve.lean.Stepper` and :func:`stickjax.solve.lean.lean_loop`, statement
    for statement, over flat float64 arrays; the saved times a kept step passes are filled from
    its dense output as it ends (as the lean loop reads its last step's), so no step is copied."""
    safety, factor_min, factor_max, order = control[0], control[1], control[2], control[3]
    n, n_save = y0.shape[0], save_ts.shape[0]
    saved = np.full((n_save, n), np.inf)
    ks = np.zeros((7, n))  # ks[0]: the field at (t, y), reused as the next step's first stage
    y = y0.copy()
    y_i = np.empty(n)
    t, h = t0, dt0
    n_steps, n_rej, code = 0, 0, SUCCESS
    stale = True
    i_save = 0
    while i_save < n_save and save_ts[i_save] <= t:  # saved times at the start: y0 itself
        for m in range(n):
            saved[i_save, m] = y0[m]
        i_save += 1
    while t < t1 and code == SUCCESS and n_steps < max_steps:
        jump = np.inf
        for j in range(jumps.shape[0]):
            if jumps[j] > t and jumps[j] < jump:
                jump = jumps[j]
        t_try = min(t + h, t1)
        at_jump = t_try >= jump and jump < t1
        t_end = np.nextafter(jump, -np.inf) if at_jump else t_try
        dt = t_end - t
        if stale:
            field(t, y, p, ks[0])
        for i in range(6):
            for m in range(n):
                acc = 0.0
                for j in range(i + 1):
                    acc += a[i, j] * ks[j, m]
                y_i[m] = y[m] + dt * acc
            field(t + c[i] * dt, y_i, p, ks[i + 1])
        # y_i is now y1 (the last stage's input); the error estimate and its norm
        y1_nan = False
        for m in range(n):
            if np.isnan(y_i[m]):
                y1_nan = True
        total = 0.0
        for m in range(n):
            err = 0.0
            for j in range(7):
                err += b_error[j] * ks[j, m]
            err = dt * err
            scale_y = y[m] if y1_nan else y_i[m]
            ratio = err / (atol + rtol * max(abs(y[m]), abs(scale_y)))
            total += ratio * ratio
        norm = np.sqrt(total / n)
        if not np.isfinite(norm):
            norm = np.inf
        keep = norm < 1.0
        raw = np.inf if norm == 0.0 else safety * norm ** (-1.0 / order)
        lo = 1.0 if keep else factor_min
        hi = factor_max if keep else safety
        h_next = dt * min(max(raw, lo), hi)
        if keep:
            t_new = np.nextafter(jump, np.inf) if at_jump else t_end
            while i_save < n_save and save_ts[i_save] <= t_new:
                theta = 1.0 if dt <= 0 else min(max((save_ts[i_save] - t) / dt, 0.0), 1.0)
                for m in range(n):
                    acc = 0.0
                    for j in range(7):
                        b = dense[j, 4]
                        for q in range(3, -1, -1):
                            b = b * theta + dense[j, q]
                        acc += b * ks[j, m]
                    saved[i_save, m] = y[m] + dt * acc
                i_save += 1
            t = t_new
            for m in range(n):  # element loops: a slice assignment costs numba seconds to compile
                y[m] = y_i[m]
                ks[0, m] = ks[6, m]
        elif t + h_next <= t:
            code = STEP_UNDERFLOW
        stale = keep and at_jump
        h = h_next
        n_steps += 1
        n_rej += 0 if keep else 1
    if code == SUCCESS and t < t1:
        code = STEP_BUDGET
    return saved, n_steps, n_rej, code


_HEADER = f"""import math

import numba
import numpy as np

SUCCESS, STEP_BUDGET, STEP_UNDERFLOW = {SUCCESS}, {STEP_BUDGET}, {STEP_UNDERFLOW}
_jit = numba.njit(cache=True, error_model="numpy", fastmath=False, nogil=True)


"""
_FOOTER = """

field = _jit(field)
tsit5_loop = _jit(tsit5_loop)
"""


def write_module(source: str, prefix: str) -> Any:
    """The module of generated ``source``, imported from a file under :data:`CACHE_DIR` named by
    its source's hash: numba's on-disk cache (``cache=True``) keeps its machine code beside it
    across processes, which it does only for functions of a module with a file."""
    digest = hashlib.sha256(source.encode()).hexdigest()[:16]
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    path = CACHE_DIR / f"{prefix}_{digest}.py"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(source)
        tmp.replace(path)  # atomic: a concurrent process sees the whole file or none
    spec = importlib.util.spec_from_file_location(f"{prefix}_{digest}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@functools.lru_cache(maxsize=16)
def _compiled_module(source: str) -> Any:
    """The module of a generated field and of :func:`tsit5_loop` beside it. The loop is written
    into the module (not passed the field) because numba caches a function only with the
    globals of its own module."""
    return write_module(_HEADER + source + "\n\n" + inspect.getsource(tsit5_loop) + _FOOTER, "stickjax_numba_field")


@functools.lru_cache(maxsize=16)
def field_for(structure: Any) -> tuple[Any, FieldLayout]:
    """The generated module (its ``field`` and ``tsit5_loop``) and the parameter layout of a
    structure: generated, written and compiled on the first call, cached after."""
    make_field, t, y, leaves = structure.args()
    source, layout = field_source(make_field, t, y, leaves)
    return _compiled_module(source), layout


class FieldStructure:
    """What the generated code depends on: the pytree structure, shapes and dtypes of the
    field's inputs (and the static parts of the model), never their values. Hashable, so
    that one structure is generated and compiled once per process."""

    def __init__(self, make_field: Callable[..., Any], y0: np.ndarray, leaves: list[Any], key: Any) -> None:
        self._make_field, self._y0, self._leaves, self.key = make_field, y0, leaves, key

    def args(self) -> tuple[Callable[..., Any], Any, np.ndarray, list[Any]]:
        return self._make_field, np.float64(0.0), self._y0, self._leaves

    def __hash__(self) -> int:
        return hash(self.key)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FieldStructure) and self.key == other.key


def numba_solve(
    structure: FieldStructure,
    leaves: list[Any],
    y0: np.ndarray,
    t0_ms: float,
    t1_ms: float,
    save_ts_ms: np.ndarray,
    jumps_ms: np.ndarray,
    dt0_ms: float,
    rtol: float,
    atol: float,
    max_steps: int,
) -> tuple[np.ndarray, int, int, int]:
    """``(saved states (n_save, n), steps tried, steps rejected, result code)`` of one run."""
    module, layout = field_for(structure)
    tab = lean.tsit5_arrays()
    return module.tsit5_loop(
        np.asarray(y0, np.float64), layout.pack(leaves), float(t0_ms), float(t1_ms),
        np.asarray(save_ts_ms, np.float64), np.asarray(jumps_ms, np.float64).reshape(-1), float(dt0_ms),
        float(rtol), float(atol), int(max_steps), tab["a"], tab["c"], tab["b_error"], tab["dense"], tab["control"],
    )  # fmt: skip


class Method(NamedTuple):
    """How :func:`simulate_numba` runs the generated field: ``run(structure, leaves, y0, t0_ms,
    t1_ms, save_ts_ms, jumps_ms, dt0_ms, rtol, atol, max_steps)`` for one run, ``run_each`` (the
    same arguments) for each element of a batch where it differs, and ``warm_up(structure)``
    before a batch (default: a run of its first element)."""

    name: str
    run: Callable[..., tuple]
    run_each: Callable[..., tuple] | None = None
    warm_up: Callable[[Any], None] | None = None


#: the numba loop's own method (Tsitouras 5(4), :func:`tsit5_loop`)
TSIT5 = Method("tsit5", numba_solve)


def _batched_host(
    run_one: Callable[..., tuple], base_ndims: list[int], each: Callable[..., tuple] | None = None,
    warm_up: Callable[[], None] | None = None,
) -> Callable[..., tuple]:  # fmt: skip
    """A host function over arguments that ``vmap`` may have batched (``pure_callback``'s
    ``vmap_method="expand_dims"``: every argument then carries the same number of leading batch
    axes, of size 1 where it is not batched): :func:`run_one` (``each``, where given) for every
    batch element, on a thread per CPU core, the results stacked. Before the threads start,
    ``warm_up`` (default: a run of the first element) generates and compiles the field once."""

    def host(*args: np.ndarray) -> tuple:
        extra = [a.ndim - nd for a, nd in zip(args, base_ndims)]
        n_batch = extra[0]
        if n_batch == 0:
            return run_one(*args)
        batch = np.broadcast_shapes(*[a.shape[:n_batch] for a in args])
        index = list(np.ndindex(batch))

        def one(idx: tuple) -> tuple:
            pick = tuple(tuple(i if d > 1 else 0 for i, d in zip(idx, a.shape[:n_batch])) for a in args)
            return (each or run_one)(*[a[p] for a, p in zip(args, pick)])

        if warm_up is None:
            run_one(*[a[(0,) * n_batch] for a in args])  # generate and compile once, before the threads
        else:
            warm_up()
        with ThreadPoolExecutor(max_workers=max(1, min(len(index), os.cpu_count() or 1))) as pool:
            outs = list(pool.map(one, index))
        return tuple(np.stack([o[k] for o in outs]).reshape(*batch, *outs[0][k].shape) for k in range(len(outs[0])))

    return host


def simulate_numba(
    model, commands, y0, t0_ms, t1_ms, save_ts, jumps, dt0_ms, rtol, atol, max_steps, float_, method=None
):
    """:func:`stickjax.simulate` through the numba loop (arguments already checked); with
    another ``method`` (a :class:`Method`; default :data:`TSIT5`), through it on the same field
    (CVODE's BDF: :data:`stickjax.solve.cvode.METHOD`).

    On concrete values it runs at once. Under ``jit`` or ``vmap`` it runs as a
    ``jax.pure_callback`` on the host (a batch on a thread per core): a forward value without
    a derivative, so ``jax.grad`` through it is refused by JAX, while secant Jacobians
    (``lm_jacobian = "central"``) and screens work."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    from stickjax.solve.trajectory import Trajectory

    dynamic, static = eqx.partition((model, commands), eqx.is_array)
    leaves, treedef = jax.tree.flatten(dynamic)
    flat0, unravel = ravel_pytree(y0)
    jumps = jnp.asarray(jumps).reshape(-1) if isinstance(jumps, jax.core.Tracer) else np.asarray(jumps).reshape(-1)
    traced = any(isinstance(x, jax.core.Tracer) for x in [*leaves, flat0, jumps])
    shapes = [np.zeros(x.shape, x.dtype) for x in leaves]  # what the generated code depends on

    def make_field(t, y, *xs):
        m, c = eqx.combine(jax.tree.unflatten(treedef, xs), static)
        return ravel_pytree(m(t, unravel(y), c))[0]

    try:
        key: Any = (treedef, jax.tree.structure(y0), flat0.shape, static, tuple((x.shape, x.dtype.str) for x in shapes))
        hash(key)
    except TypeError:  # a static part that cannot be hashed: generated again for each call
        key = object()
    structure = FieldStructure(make_field, np.zeros(flat0.shape), shapes, key)

    method = method or TSIT5

    def run(solve_one, jumps_h, y0_h, *leaves_h):
        saved, n_steps, n_rej, code = solve_one(
            structure, list(leaves_h), np.asarray(y0_h, np.float64), t0_ms, t1_ms, save_ts, jumps_h, dt0_ms,
            rtol, atol, max_steps,
        )  # fmt: skip
        ints = jax.dtypes.canonicalize_dtype(np.int64)
        return saved.astype(float_), np.asarray(n_steps, ints), np.asarray(n_rej, ints), np.asarray(code, ints)

    run_one = functools.partial(run, method.run)
    each = functools.partial(run, method.run_each) if method.run_each else None
    warm_up = functools.partial(method.warm_up, structure) if method.warm_up else None

    args = [jumps, flat0, *leaves]
    if traced:
        ints = jax.dtypes.canonicalize_dtype(np.int64)
        shape = (
            jax.ShapeDtypeStruct((len(save_ts), flat0.shape[0]), float_),
            *(jax.ShapeDtypeStruct((), ints) for _ in range(3)),
        )
        host = _batched_host(run_one, [np.ndim(x) for x in args], each, warm_up)
        saved, n_steps, n_rej, code = jax.pure_callback(host, shape, *args, vmap_method="expand_dims")
    else:
        saved, n_steps, n_rej, code = run_one(*[np.asarray(x) for x in args])
    return Trajectory(
        ts_ms=jnp.asarray(save_ts, float_),
        ys=jax.vmap(unravel)(jnp.asarray(saved, float_)),
        num_steps=jnp.asarray(n_steps),
        num_rejected_steps=jnp.asarray(n_rej),
        result_code=jnp.asarray(code),
        solver=method.name,
        backend="numba",
    )


#: the longest run (simulated ms) that ``backend="auto"`` gives the numba loop when a progress
#: bar is asked for (numba's loop shows none): about 2 s of the leg on one core
QUIET_SPAN_MS = 60_000.0


def simulate_auto(
    model, commands, y0, t0_ms, t1_ms, save_ts, jumps, dt0_ms, rtol, atol, max_steps, float_, progress=False
):
    """``backend="auto"``'s numba run, or ``None`` where the lean loop is to run instead: numba
    is not installed, the run is not in float64, anything is traced (under ``jit``, ``vmap`` or
    a derivative the lean loop is the differentiable, traceable one), a progress bar is asked
    for on a run longer than :data:`QUIET_SPAN_MS`, or the field holds a primitive that cannot
    be written out."""
    import jax

    if float_ != np.float64 or importlib.util.find_spec("numba") is None:
        return None
    if progress and float(t1_ms) - float(t0_ms) > QUIET_SPAN_MS:
        return None
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((model, commands, y0, jumps))):
        return None
    try:
        return simulate_numba(model, commands, y0, t0_ms, t1_ms, save_ts, jumps, dt0_ms, rtol, atol, max_steps, float_)
    except UnsupportedPrimitive:
        return None


__all__ = [
    "CACHE_DIR",
    "TSIT5",
    "FieldStructure",
    "Method",
    "field_for",
    "numba_solve",
    "simulate_auto",
    "simulate_numba",
    "write_module",
]
