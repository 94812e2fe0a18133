"""The statements of a Tsit5 step that the CUDA kernels' templates share
(:mod:`stickjax.solve.cuda_lanes`, :mod:`stickjax.solve.cuda_warps`): the step size from the
error norm and a step's bookkeeping, written once and pasted into each kernel at its indentation."""

from __future__ import annotations

import textwrap
from typing import Any

import numpy as np

from stickjax.solve import lean

#: a step's end: the next switch time after ``t`` (``jumps``, per lane), the step clipped to it and
#: to ``t1``, and ``dt``
STEP_START = """jump = math.inf
for j in range(jumps.shape[0]):
    x = jumps[j, lane]
    if x > t and x < jump:
        jump = x
t_try = t + h if t + h < t1 else t1
at_jump = t_try >= jump and jump < t1
t_end = nextafter(jump, -math.inf) if at_jump else t_try
dt = t_end - t"""
#: the step size from the error norm (diffrax's PID controller as an I controller), and a step's
#: bookkeeping after it: :func:`stickjax.solve.numba_loop.tsit5_loop`'s statements, shared by the
#: CUDA kernels' templates (:mod:`stickjax.solve.cuda_lanes`, :mod:`stickjax.solve.cuda_warps`)
STEP_SIZE = """norm = math.sqrt(total / S)
if not math.isfinite(norm):
    norm = math.inf
keep = norm < 1.0
raw = math.inf if norm == 0.0 else SAFETY * norm ** (-1.0 / ORDER)
lo = 1.0 if keep else FACTOR_MIN
hi = FACTOR_MAX if keep else SAFETY
factor = raw if raw > lo else lo
h_next = dt * (factor if factor < hi else hi)"""
STEP_COUNT = """elif t + h_next <= t:
    code = STEP_UNDERFLOW
stale = keep and at_jump
h = h_next
n_steps += 1
n_rej += 0 if keep else 1"""

#: the dense output at a saved time: the interpolation's fraction of the step, then one state's
#: value there (``{state}``: the name of its index in the kernel's stage vectors)
DENSE_THETA = """theta = 1.0 if dt <= 0 else (save_ts[i_save] - t) / dt
theta = 0.0 if theta < 0.0 else (1.0 if theta > 1.0 else theta)"""
DENSE_SUM = """acc = 0.0
for j in range(7):
    b = DENSE[j, 4]
    for r in range(3, -1, -1):
        b = b * theta + DENSE[j, r]
    acc += b * ks[j, {state}]"""


def _floats(values: Any) -> str:
    return f"np.array({np.asarray(values, np.float64).tolist()!r})"


def method_constants(max_registers: int | None = None) -> str:
    """The kernel module's lines from the tableau (:func:`stickjax.solve.lean.tsit5_arrays`) to
    ``JIT_OPTIONS`` (``max_registers``: numba's register cap, none in the simulator)."""
    tab = lean.tsit5_arrays()
    safety, factor_min, factor_max, order = (float(x) for x in tab["control"])
    options = "" if max_registers is None else f"max_registers={int(max_registers)}"
    return f"""A = {_floats(tab["a"])}
C = {_floats(tab["c"])}
B_ERROR = {_floats(tab["b_error"])}
DENSE = {_floats(tab["dense"])}
SAFETY, FACTOR_MIN, FACTOR_MAX, ORDER = {safety!r}, {factor_min!r}, {factor_max!r}, {order!r}
if config.ENABLE_CUDASIM:
    nextafter = math.nextafter
else:
    from numba.cuda import libdevice

    nextafter = libdevice.nextafter
JIT_OPTIONS = {{}} if config.ENABLE_CUDASIM else dict({options})  # the simulator takes none
"""


def step_fragments(indent: int, theta_indent: int, sum_indent: int, state: str) -> dict[str, str]:
    """A kernel template's ``{step_start}``, ``{step_size}`` and ``{step_count}``
    (:data:`STEP_START`, :data:`STEP_SIZE`, :data:`STEP_COUNT`, indented by ``indent`` spaces), ``{dense_theta}`` (:data:`DENSE_THETA`,
    by ``theta_indent``) and ``{dense_sum}`` (:data:`DENSE_SUM` for the state index ``state``, by
    ``sum_indent``)."""
    pad = lambda text, n: textwrap.indent(text, " " * n)  # noqa: E731
    return {
        "step_start": pad(STEP_START, indent),
        "step_size": pad(STEP_SIZE, indent),
        "step_count": pad(STEP_COUNT, indent),
        "dense_theta": pad(DENSE_THETA, theta_indent),
        "dense_sum": pad(DENSE_SUM.format(state=state), sum_indent),
    }


__all__ = ["DENSE_SUM", "DENSE_THETA", "STEP_COUNT", "STEP_SIZE", "STEP_START", "method_constants", "step_fragments"]
