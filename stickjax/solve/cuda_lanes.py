"""A batch of runs as one CUDA kernel compiled by numba: one GPU thread integrates one run
(``warps=1``), or each run's field is split over several warps (:mod:`stickjax.solve.cuda_warps`).

``SweepOptions(backend="cuda")`` runs here. The Pallas kernel (:mod:`stickjax.solve.kernel`)
lowers through Triton, whose back end spends minutes on the leg's straight-line code and then
runs no faster than ``vmap`` (``benchmarks/results/kernel_gpu_h200.json``); the Triton path of
Pallas is also deprecated. This module takes the CPU numba backend's route instead: the
model's own vector field is written out from its jaxpr (:func:`stickjax.solve.jaxpr_source.
field_body`, the ``"math"`` dialect) and pasted, once, into the stage loop of a Tsit5 kernel,
which numba's CUDA target compiles (NVVM, then the driver's PTX JIT).

* **The method** is :func:`stickjax.solve.numba_loop.tsit5_loop`'s, statement for statement:
  diffrax's Tsit5 tableau, dense output and PID (I) controller constants
  (:func:`stickjax.solve.lean.tsit5_arrays`), the clipping at switch times and the result
  codes. Each thread has its own time, step size and save cursor, so no thread waits for
  another at a saved time.
* **One field copy:** the stage index is a loop variable, and a stale first stage (at the start,
  and after a switch time) is stage -1 of the same loop.
* **Memory:** a thread's state, its stage input and its seven stages live in thread-local
  arrays; parameters are read from a ``(n_params, n)`` array (neighbouring threads read
  neighbouring words); only the observed states are written at the saved times.
* **Results** are a :class:`stickjax.solve.kernel.LaneResult`, as the Pallas kernel's, so a
  sweep reduces its metrics with the same code.

The generated module is written under ``STICKJAX_NUMBA_CACHE`` (one file per field and
observed set, named by the hash of its source) and compiled with ``cache=True``. Off the GPU
the same kernel runs in numba's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``, slow; for tests).
numba's CUDA target is an optional dependency (``pip install 'stickjax[cuda]'``, numba-cuda).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from stickjax.solve import cuda_warps
from stickjax.solve.cuda_step import method_constants, step_fragments
from stickjax.solve.jaxpr_source import field_body
from stickjax.solve.kernel import LaneInputs, LaneResult, lane_inputs
from stickjax.solve.lean import STEP_BUDGET, STEP_UNDERFLOW, SUCCESS
from stickjax.solve.numba_loop import write_module

#: threads per CUDA block (a warp: a run of the leg uses many registers, and small blocks
#: spread a batch of 10 000 over all the streaming multiprocessors)
DEFAULT_THREADS = 32

_KERNEL = """
def tsit5_lanes(y0s, params, jumps, save_ts, t0, t1, dt0, rtol, atol, max_steps,
                saved, final, steps_out, rej_out, code_out, finite_out):
    y = cuda.local.array(S, float64)
    y_i = cuda.local.array(S, float64)
    ks = cuda.local.array((7, S), float64)  # ks[0]: the field at (t, y), reused as the next step's first stage
    for lane in range(cuda.grid(1), y0s.shape[1], cuda.gridsize(1)):  # runs grid-stride: a thread may run several
        finite = True
        for m in range(S):
            y[m] = y0s[m, lane]
            finite = finite and math.isfinite(y[m])
        n_save = save_ts.shape[0]
        t = t0
        h = dt0
        n_steps = 0
        n_rej = 0
        code = SUCCESS
        stale = True
        i_save = 0
        while i_save < n_save and save_ts[i_save] <= t:  # saved times at the start: y0 itself
            for o in range(N_OBS):
                saved[o, i_save, lane] = y[OBS[o]]
            i_save += 1
        while t < t1 and code == SUCCESS and n_steps < max_steps:
{step_start}
            for s in range(-1 if stale else 0, 6):  # stage -1: a fresh first stage
                if s < 0:
                    t_s = t
                    for m in range(S):
                        y_i[m] = y[m]
                else:
                    t_s = t + C[s] * dt
                    for m in range(S):
                        acc = 0.0
                        for j in range(s + 1):
                            acc += A[s, j] * ks[j, m]
                        y_i[m] = y[m] + dt * acc
                row = s + 1
{field}
            # y_i is now y1 (the last stage's input); the error estimate and its norm
            y1_nan = False
            for m in range(S):
                if math.isnan(y_i[m]):
                    y1_nan = True
            total = 0.0
            for m in range(S):
                err = 0.0
                for j in range(7):
                    err += B_ERROR[j] * ks[j, m]
                err = dt * err
                scale_y = y[m] if y1_nan else y_i[m]
                size = abs(y[m]) if abs(y[m]) > abs(scale_y) else abs(scale_y)
                ratio = err / (atol + rtol * size)
                total += ratio * ratio
{step_size}
            if keep:
                t_new = nextafter(jump, math.inf) if at_jump else t_end
                if i_save < n_save and save_ts[i_save] <= t_new:
                    for m in range(S):
                        finite = finite and math.isfinite(y_i[m])
                while i_save < n_save and save_ts[i_save] <= t_new:
{dense_theta}
                    for o in range(N_OBS):
                        m = OBS[o]
{dense_sum}
                        saved[o, i_save, lane] = y[m] + dt * acc
                    i_save += 1
                t = t_new
                for m in range(S):
                    y[m] = y_i[m]
                    ks[0, m] = ks[6, m]
{step_count}
        if code == SUCCESS and t < t1:
            code = STEP_BUDGET
        while i_save < n_save:  # never got there
            for o in range(N_OBS):
                saved[o, i_save, lane] = math.inf
            i_save += 1
        for m in range(S):
            final[m, lane] = y[m]
        steps_out[lane] = n_steps
        rej_out[lane] = n_rej
        code_out[lane] = code
        finite_out[lane] = 1 if finite else 0


tsit5_lanes = cuda.jit(cache=True, **JIT_OPTIONS)(tsit5_lanes)
"""


def import_numba_cuda() -> Any:
    """``numba.cuda``. numba-cuda 0.30 registers an overload of ``np.row_stack``, which numpy 2.5
    removed; where it is missing, it is given numpy's own ``vstack`` (its documented equal)
    before numba-cuda loads its array registry."""
    if not hasattr(np, "row_stack"):
        np.row_stack = np.vstack  # type: ignore[attr-defined]  # noqa: NPY201
    try:
        from numba import cuda
    except ImportError as err:
        raise ImportError("the cuda backend needs numba's CUDA target: pip install 'stickjax[cuda]'") from err
    return cuda


def kernel_source(lanes: LaneInputs, max_registers: int | None = None) -> str:
    """The Python source of the CUDA kernel module of ``lanes``' field and observed states;
    ``max_registers`` caps the registers a thread may use (numba's ``cuda.jit`` option: fewer
    registers let more warps share a multiprocessor, at the price of spills to local memory)."""
    n_state, n_params = int(lanes.y0.shape[1]), int(lanes.params.shape[1])
    lines, _ = field_body(
        lanes.field, np.float64(0.0), np.zeros(n_state), [np.zeros(n_params)],
        t_name="t_s", y_item="y_i[{}]", p_item="params[{}, lane]", out_item="ks[row, {}]", dialect="math",
    )  # fmt: skip
    header = f"""import math

import numpy as np
from numba import config, cuda, float64

SUCCESS, STEP_BUDGET, STEP_UNDERFLOW = {SUCCESS}, {STEP_BUDGET}, {STEP_UNDERFLOW}
S = {n_state}
N_OBS = {len(lanes.observed)}
OBS = np.array({list(lanes.observed)!r}, np.int64)
"""
    body = "\n".join(" " * 12 + line for line in lines)  # inside the stage loop
    return header + method_constants(max_registers) + _KERNEL.format(field=body, **step_fragments(12, 20, 24, "m"))


#: generated kernel modules by field structure and observed states, the last 16 kept
_MODULES: OrderedDict[Any, Any] = OrderedDict()


def _module(lanes: LaneInputs, max_registers: int | None = None, warps: int = 1, runs: int = DEFAULT_THREADS) -> Any:
    """The kernel module of ``lanes`` (generated on its structure's first call; a structure
    with unhashable static parts is generated again each time); ``warps`` above 1: the field
    split over that many warps (:mod:`stickjax.solve.cuda_warps`), for blocks of ``runs`` runs."""
    key = (
        None
        if lanes.structure is None
        else (lanes.structure, lanes.observed, max_registers, warps, runs if warps > 1 else 0)
    )
    module = _MODULES.get(key) if key is not None else None
    if module is None:
        if warps > 1:
            source = cuda_warps.kernel_source(lanes, warps, runs, max_registers)
        else:
            source = kernel_source(lanes, max_registers)
        module = write_module(source, "stickjax_cuda_lanes")
        if key is not None:
            _MODULES[key] = module
            while len(_MODULES) > 16:
                _MODULES.popitem(last=False)
    return module


def _device_array(cuda: Any, x: Any) -> Any:
    """``x`` on the GPU for numba: a JAX GPU array without a copy (through the CUDA array
    interface), anything else copied."""
    if hasattr(x, "__cuda_array_interface__"):
        return cuda.as_cuda_array(x)
    return cuda.to_device(np.ascontiguousarray(np.asarray(x)))


def kernel_resources() -> list[dict[str, int]]:
    """Registers and local memory per thread of every CUDA kernel compiled in this process."""
    return [
        {"registers": int(kernel.regs_per_thread), "local_bytes": int(kernel.local_mem_per_thread)}
        for module in _MODULES.values()
        for kernel in module.tsit5_lanes.overloads.values()
    ]


def launch(kernel, grid: int, shape, args) -> None:
    """``kernel[grid, shape](*args)``; a block the card cannot hold (too many threads for the
    kernel's registers: ``threads × warps`` threads at up to 255 registers each) is a
    :class:`ValueError` that says so, not the driver's bare launch error."""
    try:
        kernel[grid, shape](*args)
    except Exception as err:
        if "OUT_OF_RESOURCES" not in str(err):
            raise
        threads = int(np.prod(shape))
        raise ValueError(
            f"the card cannot hold a block of {threads} threads of this kernel (block shape {shape}: its registers "
            "a thread times the threads exceed a multiprocessor's register file); use fewer threads a block, "
            "e.g. threads=32 with the field split over warps"
        ) from err


def solve_cuda(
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
    threads: int | None = None,
    blocks: int | None = None,
    max_registers: int | None = None,
    warps: int | None = 1,
    timings: dict[str, float] | None = None,
) -> tuple[Any, LaneResult]:
    """Integrate a batch of runs, one per GPU thread, in one numba CUDA kernel.

    Arguments and result as :func:`stickjax.solve.kernel.solve_lanes` (``model`` and
    ``commands`` batched on every array leaf). ``threads``: threads per block (default
    :data:`DEFAULT_THREADS`). ``blocks``: how many blocks to launch (default: enough for one
    thread per run); fewer run the batch grid-stride, each thread one run after another, so
    that fewer runs share a multiprocessor's L1 cache at once. ``max_registers``: a cap on the
    registers of a thread (:func:`kernel_source`; default: the compiler's choice, 255 for the
    leg), compiled as a kernel of its own. ``warps``: above 1, the field and the step split over
    that many warps, each computing its part for the same ``threads`` runs
    (:mod:`stickjax.solve.cuda_warps`; a block is then ``threads × warps`` threads, and
    ``threads`` should be a multiple of 32: with 16 a hardware warp holds two parts of the field
    and runs both, 3.6× slower on the leg on an H200); ``None``:
    :func:`stickjax.solve.cuda_warps.default_warps` of the field's size. ``timings``, where
    given, receives ``"prepare_s"`` (flattening and, on the first call of a field, generating
    and compiling it) and ``"kernel_s"``.

    Raises:
        ImportError: numba's CUDA target is not installed.
    """
    cuda = import_numba_cuda()
    t_start = time.perf_counter()
    lanes = lane_inputs(model, commands, observe, t0_ms, t1_ms, y0)
    if max_registers is not None and not 16 <= max_registers <= 255:
        raise ValueError(f"max_registers must be within 16-255, got {max_registers}")
    warps = cuda_warps.default_warps(int(lanes.y0.shape[1])) if warps is None else int(warps)
    if warps < 1:
        raise ValueError(f"warps must be at least 1, got {warps}")
    per_block = int(threads or DEFAULT_THREADS)
    module = _module(lanes, max_registers, warps, per_block)
    n, n_state = lanes.n, int(lanes.y0.shape[1])
    save_ts = np.asarray(save_ts_ms, np.float64)
    # a JAX GPU buffer is handed to numba without a copy; float32 models and the simulator copy
    on_gpu = jax.default_backend() == "gpu" and jnp.result_type(float) == jnp.float64
    jumps = lanes.jumps.T if lanes.jumps.shape[1] else np.full((1, n), np.inf)
    host = [lanes.y0.T, lanes.params.T, jumps, save_ts]
    shapes = [((len(lanes.observed), save_ts.size, n), np.float64), ((n_state, n), np.float64)]
    shapes += [((n,), np.int32)] * 4
    if on_gpu:
        inputs = [jax.block_until_ready(jnp.asarray(a, jnp.float64)) for a in host]
        outputs = [jax.block_until_ready(jnp.zeros(shape, dtype)) for shape, dtype in shapes]
    else:
        inputs = [np.asarray(a, np.float64) for a in host]
        outputs = [np.zeros(shape, dtype) for shape, dtype in shapes]
    d_in = [_device_array(cuda, a) for a in inputs]
    d_out = [_device_array(cuda, a) for a in outputs]
    t_kernel = time.perf_counter()
    needed = (n + per_block - 1) // per_block
    if blocks is not None and blocks < 1:
        raise ValueError(f"blocks must be at least 1, got {blocks}")
    shape = per_block if warps == 1 else (per_block, warps)
    grid = needed if blocks is None else min(int(blocks), needed)
    args = (*d_in, float(t0_ms), float(t1_ms), float(dt0_ms), float(rtol), float(atol), int(max_steps), *d_out)
    launch(module.tsit5_lanes, grid, shape, args)
    cuda.synchronize()
    t_end = time.perf_counter()
    if not on_gpu:  # numba wrote its own copies
        outputs = [jnp.asarray(d.copy_to_host()) for d in d_out]
    if timings is not None:
        timings.update(prepare_s=t_kernel - t_start, kernel_s=t_end - t_kernel)
    observed, final, n_steps, n_rej, code, finite = outputs
    result = LaneResult(
        observed=observed, final=final, num_steps=n_steps, num_rejected_steps=n_rej, result_code=code,
        finite=finite.astype(bool),
    )  # fmt: skip
    return lanes.observed_tree(observed), result


__all__ = ["DEFAULT_THREADS", "import_numba_cuda", "kernel_resources", "kernel_source", "launch", "solve_cuda"]
