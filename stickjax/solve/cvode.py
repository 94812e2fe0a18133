"""One run through SUNDIALS CVODE's BDF method (scikit-sundae), on the model's field compiled by numba.

``simulate(..., backend="numba", solver="cvode_bdf")`` runs here, and a sweep's stiff fallback
uses it with ``stiff_solver = "cvode_bdf"``. The seed paper integrated with CVODE; its BDF
method (variable order 1–5, Newton iterations on a dense difference-quotient Jacobian) is the
stiff method of choice for the fast-spiking, steep-gated corners of the parameter space, where
diffrax's Kvaerno5 runs under ``vmap`` in lockstep with the slowest sample of its batch.

* **The field** is the one :mod:`stickjax.solve.numba_loop` generates from the model's jaxpr,
  compiled once per model structure; CVODE calls it, through a Python callback, for every
  right-hand side.
* **Switch times** (a schedule's steps) end a segment: CVODE stops at the switch time
  (``tstop``) and starts afresh there, so no step straddles a discontinuity.
* **Saved times** are read from CVODE's own interpolant of the step that passes them.
* **The step budget** ``max_steps`` counts CVODE's internal steps over the whole run (CVODE's
  own ``max_num_steps`` counts them per output interval), so ``num_steps`` means what it
  means for the explicit loop. Rejected steps are not counted apart (CVODE does not report
  them through scikit-sundae): ``num_rejected`` is 0.
* **Result codes:** the explicit loop's ``SUCCESS`` and ``STEP_BUDGET``; any CVODE failure
  (error-test or convergence failures, a step below its minimum) is ``STEP_UNDERFLOW``.

Forward runs only, on the host. CVODE holds the interpreter while it runs (scikit-sundae does
not release it, and the right-hand side is a Python callback), so a batch under ``vmap`` runs
on a pool of processes, one per CPU core (:func:`run_in_pool`), each loading the compiled field
from numba's cache; a single run stays in this process. SUNDIALS's messages are kept off the
screen: standard output goes to a buffer meanwhile, and SUNDIALS's log lines, which the C library
writes to the process's standard output, are dropped (everything else written there is passed on).
scikit-sundae is an optional dependency (``pip install 'stickjax[cpu]'``).
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import functools
import io
import os
import re
import sys
import tempfile
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np

from stickjax.solve.lean import STEP_BUDGET, STEP_UNDERFLOW, SUCCESS
from stickjax.solve.numba_loop import Method, field_for, write_module

#: CVODE's Newton iterations per step and convergence failures per step (its defaults: 3 and 10)
NONLINEAR_ITERATIONS, CONVERGENCE_FAILURES = 10, 100
#: CVODE gives up on a step (its error test fails repeatedly, or Newton does not converge) and the
#: run starts afresh from the last accepted step, at order 1 with CVODE's own first step; as long
#: as each fresh start takes a step, without limit (the step budget bounds them); after this many
#: fresh starts in a row that take none, the run fails
MAX_RESTARTS = 10

#: the method's name in :data:`stickjax.solve.settings.SolverName` and in records
NAME = "cvode_bdf"


@dataclasses.dataclass(frozen=True)
class CvodeBDF:
    """The solver ``"cvode_bdf"`` as an object (``RunSettings(solver="cvode_bdf").make_solver()``),
    for :func:`stickjax.simulate`'s ``solver`` argument: CVODE's BDF method on the numba field.
    It holds no settings: the tolerances and step budget are ``simulate``'s."""


#: scikit-sundae prints SUNDIALS's error messages (a step it gives up on, before a restart) with
#: ``print``: runs hold this lock while they send standard output to a buffer
_QUIET = threading.Lock()
#: SUNDIALS's own log lines, which the C library writes to the process's standard output (CVODE's
#: warnings, "Internal t = ... and h = ... are such that t + h = t", seen by the dozen in a sweep's
#: stiff pass; Python's ``redirect_stdout`` does not reach them): kept off the screen while a run
#: holds :data:`_QUIET`
SUNDIALS_LOG_LINE = re.compile(rb"^\[(WARNING|ERROR)\]\[rank \d+\]")


@contextlib.contextmanager
def sundials_log_off_screen():
    """Standard output and standard error at the file-descriptor level (where C writes) go to
    temporary files meanwhile; afterwards every line of them that is not one of SUNDIALS's log
    lines (:data:`SUNDIALS_LOG_LINE`) is written back where it was going, so nothing else is lost."""
    with contextlib.ExitStack() as stack:
        for fd, stream in ((1, sys.stdout), (2, sys.stderr)):
            stack.enter_context(_filtered(fd, stream))
        yield


@contextlib.contextmanager
def _filtered(fd: int, stream: Any):
    try:
        stream.flush()
        saved = os.dup(fd)
    except (AttributeError, OSError, ValueError):  # no such descriptor to take
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), fd)
        try:
            yield
        finally:
            with contextlib.suppress(AttributeError, OSError, ValueError):
                stream.flush()
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            kept = [line for line in tmp.read().splitlines(keepends=True) if not SUNDIALS_LOG_LINE.match(line)]
            if kept:
                os.write(fd, b"".join(kept))


def import_cvode():
    """scikit-sundae's ``CVODE`` class, or an ImportError that names the install line."""
    try:
        from sksundae.cvode import CVODE
    except ImportError as e:  # pragma: no cover - the dev extra has it
        raise ImportError(
            "solver 'cvode_bdf' needs scikit-sundae: pip install 'stickjax[cpu]' (or scikit-sundae)"
        ) from e
    return CVODE


def cvode_solve(
    field, p: np.ndarray, y0: np.ndarray, t0_ms: float, t1_ms: float, save_ts_ms: np.ndarray,
    jumps_ms: np.ndarray, dt0_ms: float, rtol: float, atol: float, max_steps: int,
) -> tuple[np.ndarray, int, int, int]:  # fmt: skip
    """``(saved states (n_save, n), steps taken, 0, result code)`` of one run of ``field(t, y,
    p, out)`` (a numba function) from ``y0`` at ``t0_ms`` to ``t1_ms``; the arguments mean what
    they mean for :func:`stickjax.solve.numba_loop.numba_solve`. ``dt0_ms`` is CVODE's first
    step."""
    with _QUIET, contextlib.redirect_stdout(io.StringIO()), sundials_log_off_screen():
        return _solve(field, p, y0, t0_ms, t1_ms, save_ts_ms, jumps_ms, dt0_ms, rtol, atol, max_steps)


def _solve(field, p, y0, t0_ms, t1_ms, save_ts_ms, jumps_ms, dt0_ms, rtol, atol, max_steps):
    CVODE = import_cvode()
    n, n_save = y0.shape[0], save_ts_ms.shape[0]
    saved = np.full((n_save, n), np.inf)
    y = np.array(y0, np.float64)
    i_save = 0
    while i_save < n_save and save_ts_ms[i_save] <= t0_ms:  # saved times at the start: y0 itself
        saved[i_save] = y
        i_save += 1

    def rhs(t: float, y_: np.ndarray, yp: np.ndarray) -> None:
        field(t, y_, p, yp)

    inner = np.unique(np.asarray(jumps_ms, np.float64).reshape(-1))
    ends = [*inner[(inner > t0_ms) & (inner < t1_ms)], t1_ms]
    t, n_steps, code, restarts = float(t0_ms), 0, SUCCESS, 0
    for end in ends:
        first = min(dt0_ms, end - t)
        while t < end and code == SUCCESS:
            solver = CVODE(
                rhs, method="BDF", rtol=rtol, atol=atol, first_step=first, max_num_steps=2**31 - 1,
                max_nonlin_iters=NONLINEAR_ITERATIONS, max_conv_fails=CONVERGENCE_FAILURES,
            )  # fmt: skip
            solver.init_step(t, y)
            failed, accepted = False, 0
            while t < end:
                if n_steps >= max_steps:
                    code = STEP_BUDGET
                    break
                r = solver.step(end, method="onestep", tstop=end)
                n_steps += 1
                if not r.success:
                    failed = True
                    break
                t_new = float(r.t)
                while i_save < n_save and save_ts_ms[i_save] <= t_new:  # CVODE's interpolant of this step
                    ts = float(save_ts_ms[i_save])
                    saved[i_save] = r.y if ts == t_new else solver.step(ts, method="normal", tstop=end).y
                    i_save += 1
                t, y = t_new, np.array(r.y, np.float64)
                accepted += 1
            if failed:  # a fresh start from the last accepted step: order 1, CVODE's own first step
                restarts = 0 if accepted else restarts + 1
                first = 0.0
                if restarts > MAX_RESTARTS:
                    code = STEP_UNDERFLOW
        if code != SUCCESS:
            break
    return saved, n_steps, 0, code


def _cvode_args(structure: Any, leaves: list[Any], *args: Any) -> tuple[Any, tuple]:
    """The generated module of ``structure`` and :func:`cvode_solve`'s arguments after the field:
    the parameter vector, then ``(y0, t0_ms, t1_ms, save_ts_ms, jumps_ms, dt0_ms, rtol, atol,
    max_steps)`` as flat float64 arrays and Python numbers."""
    y0, t0_ms, t1_ms, save_ts_ms, jumps_ms, dt0_ms, rtol, atol, max_steps = args
    module, layout = field_for(structure)
    as_array = lambda x: np.asarray(x, np.float64)  # noqa: E731
    return module, (
        layout.pack(leaves), as_array(y0), float(t0_ms), float(t1_ms), as_array(save_ts_ms),
        as_array(jumps_ms).reshape(-1), float(dt0_ms), float(rtol), float(atol), int(max_steps),
    )  # fmt: skip


def cvode_run(structure: Any, leaves: list[Any], *args: Any) -> tuple[np.ndarray, int, int, int]:
    """:func:`stickjax.solve.numba_loop.numba_solve`'s run (the same arguments) through CVODE's
    BDF method on the same generated field, in this process."""
    module, rest = _cvode_args(structure, leaves, *args)
    return cvode_solve(module.field, *rest)


def cvode_pooled(structure: Any, leaves: list[Any], *args: Any) -> tuple[np.ndarray, int, int, int]:
    """:func:`cvode_run` on the pool of worker processes (:func:`run_in_pool`)."""
    module, rest = _cvode_args(structure, leaves, *args)
    return run_in_pool(module.__file__, *rest)


def prepare_field(structure: Any) -> None:
    """Generate a structure's field and compile it, into numba's cache, for the argument types
    CVODE calls it with (its state read-only), so that the worker processes load it from there."""
    module, layout = field_for(structure)
    _, _, y, leaves = structure.args()
    y = np.zeros(np.shape(y))
    y.flags.writeable = False
    with np.errstate(all="ignore"):
        module.field(0.0, y, layout.pack(leaves), np.zeros(y.shape))


_POOL: list[ProcessPoolExecutor] = []  # the pool of worker processes, made on first use


def pool_size() -> int:
    """Worker processes of the pool: ``STICKJAX_CVODE_PROCESSES``, else one per CPU core."""
    return max(1, int(os.environ.get("STICKJAX_CVODE_PROCESSES", "0")) or os.cpu_count() or 1)


def _pool() -> ProcessPoolExecutor:
    if not _POOL:
        import multiprocessing

        # spawned, not forked: a fork of a process that runs JAX's and XLA's threads is unsafe
        _POOL.append(ProcessPoolExecutor(pool_size(), mp_context=multiprocessing.get_context("spawn")))
        atexit.register(_POOL[0].shutdown, cancel_futures=True)
    return _POOL[0]


_SUBMIT = threading.Lock()


@contextlib.contextmanager
def _main_hidden():
    """``__main__`` without its file and spec while workers are spawned: a spawned worker would
    otherwise run the user's script again (as ``__mp_main__``), and a research script without an
    ``if __name__ == "__main__"`` guard would start its sweep anew in every worker. The workers
    need nothing of it: they run :func:`_in_worker`, a function of this module."""
    import sys

    main = sys.modules.get("__main__")
    saved = {k: getattr(main, k) for k in ("__file__", "__spec__") if main is not None and hasattr(main, k)}
    try:
        for k in saved:
            setattr(main, k, None)
        yield
    finally:
        for k, v in saved.items():
            setattr(main, k, v)


@functools.lru_cache(maxsize=16)
def _field_of(module_file: str) -> Any:
    """A generated field module's ``field``, imported in a worker (compiled code from numba's cache)."""
    path = Path(module_file).resolve()
    return write_module(path.read_text(), path.name.rsplit("_", 1)[0]).field


def _in_worker(module_file: str, *args: Any) -> tuple[np.ndarray, int, int, int]:
    return cvode_solve(_field_of(module_file), *args)


def run_in_pool(module_file: str, *args: Any) -> tuple[np.ndarray, int, int, int]:
    """:func:`cvode_solve` of the field in ``module_file`` (a module written by
    :func:`stickjax.solve.numba_loop.write_module`) on the pool of worker processes; blocks
    until it is done, so that threads of this process can each wait on one run."""
    with _SUBMIT, _main_hidden():  # a submit may spawn a worker
        future = _pool().submit(_in_worker, module_file, *args)
    try:
        return future.result()
    except BrokenProcessPool:  # a worker died (killed, out of memory): this run here, a new pool next
        import warnings

        with _SUBMIT:
            if _POOL and getattr(_POOL[0], "_broken", False):
                _POOL.clear()
        warnings.warn("a CVODE worker process died; the run is repeated in this process", RuntimeWarning, stacklevel=2)
        return _in_worker(module_file, *args)


#: CVODE's BDF as a method of :func:`stickjax.solve.numba_loop.simulate_numba`: one run here,
#: a batch's runs on the pool of worker processes, the field compiled for CVODE's argument types
#: before a batch
METHOD = Method(NAME, cvode_run, cvode_pooled, prepare_field)

__all__ = [
    "METHOD",
    "NAME", "SUNDIALS_LOG_LINE", "CvodeBDF", "cvode_pooled", "cvode_run", "cvode_solve", "import_cvode", "pool_size",
    "prepare_field", "sundials_log_off_screen",
    "run_in_pool",
]  # fmt: skip
