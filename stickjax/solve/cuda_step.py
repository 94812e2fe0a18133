"""The statements of a Tsit5 step that the CUDA kernels' templates share
(:mod:`stickjax.solve.cuda_lanes`, :mod:`stickjax.solve.cuda_warps`): the step size from the
error norm and a step's bookkeeping, written once and pasted into each kernel at its indentation."""

from __future__ import annotations

import textwrap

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


def step_fragments(indent: int) -> dict[str, str]:
    """:data:`STEP_SIZE` and :data:`STEP_COUNT` indented by ``indent`` spaces, as a kernel
    template's ``{step_size}`` and ``{step_count}``."""
    return {k: textwrap.indent(v, " " * indent) for k, v in (("step_size", STEP_SIZE), ("step_count", STEP_COUNT))}


__all__ = ["STEP_COUNT", "STEP_SIZE", "step_fragments"]
