"""The CUDA kernel with the field split over warps: each warp of a block computes one part of the
vector field, and of the step, for the same runs.

One thread per run (:mod:`stickjax.solve.cuda_lanes`) is bound by the latency of one thread's
step: a run of the leg is one long chain of dependent float64 operations, and at 255 registers a
thread a multiprocessor holds only 8 warps to hide it (``docs/solvers.md``). The field's outputs,
though, hardly share their work: the statements each output needs (its backward slice in the
generated code) overlap by about 10 % when the leg's 59 outputs are split into 8 balanced groups.

So here a block is ``runs`` threads wide (``threadIdx.x``: the run) and ``warps`` deep
(``threadIdx.y``: the part). Warp ``w`` owns a group of states, :func:`partition`'s: it computes
the field statements its states need and no others, holds its states, their stage vectors and
its share of the error norm, and writes its observed states at the saved times. The stage input
of every state is exchanged through shared memory (two buffers, one barrier a stage); the error
norm is summed from the warps' partial sums, so every warp takes the same decision for its run.
Each warp runs one branch of the generated ``if w == ...`` chain, so no warp diverges.

The method, the controller and the results are those of :mod:`stickjax.solve.cuda_lanes`. The
error norm is summed in another order, so a step size may differ in its last bits, and the states
with it (FE, 130 ms: 1e-10 in numba's simulator); where none does, the runs agree bit for bit (the
leg, 3 ms; ``tests/test_cuda_lanes.py``). Runs of one
block step in lock-step through the barriers; a finished run idles until its block's last one
ends, as lanes of one warp do in the one-thread kernel.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any

import numpy as np

from stickjax.solve.cuda_step import method_constants, step_fragments
from stickjax.solve.jaxpr_source import field_body
from stickjax.solve.kernel import LaneInputs
from stickjax.solve.lean import STEP_BUDGET, STEP_UNDERFLOW, SUCCESS

_NAME = re.compile(r"\bv\d+\b")
#: weights of a generated statement in :func:`partition`: an elementary function costs more
_HEAVY = re.compile(r"math\.(exp|log|log1p|expm1|tanh|sinh|cosh|sqrt|pow|sin|cos|tan|asin|acos|atan|atan2)\b")


def _statements(lines: list[str]) -> tuple[list[tuple[str, str]], dict[int, str]]:
    """``field_body``'s lines as (name, expression) in order, and each output's expression."""
    defs, outs = [], {}
    for line in lines:
        lhs, rhs = line.strip().split(" = ", 1)
        if lhs.startswith("OUT"):
            outs[int(lhs[3:])] = rhs
        else:
            defs.append((lhs, rhs))
    return defs, outs


def _slices(defs: list[tuple[str, str]], outs: dict[int, str]) -> dict[int, set[str]]:
    """The names each output needs, directly or through other names (its backward slice)."""
    needs: dict[str, set[str]] = {}
    for name, rhs in defs:  # in order: a name's own needs are complete when it is defined
        own = set()
        for dep in _NAME.findall(rhs):
            own |= needs[dep] | {dep}
        needs[name] = own
    slices = {}
    for i, rhs in outs.items():
        s: set[str] = set()
        for dep in _NAME.findall(rhs):
            s |= needs[dep] | {dep}
        slices[i] = s
    return slices


def _costs(defs: list[tuple[str, str]]) -> dict[str, int]:
    """Each statement's cost: 1, and 10 more per elementary function it calls."""
    return {name: 1 + 10 * len(_HEAVY.findall(rhs)) for name, rhs in defs}


def partition(defs: list[tuple[str, str]], outs: dict[int, str], warps: int) -> list[list[int]]:
    """The states each warp owns: greedily, the costliest output's slice first, each output to the
    warp whose statements grow least in cost (:func:`_costs`). Deterministic; every warp owns at
    least one state."""
    cost = _costs(defs)
    slices = _slices(defs, outs)
    weight = lambda names: sum(cost[n] for n in names)  # noqa: E731
    order = sorted(outs, key=lambda i: (-weight(slices[i]), i))
    groups: list[set[str]] = [set() for _ in range(warps)]
    owned: list[list[int]] = [[] for _ in range(warps)]
    for i in order:
        empty = [g for g in range(warps) if not owned[g]]
        candidates = empty if len(empty) >= len(order) - sum(map(len, owned)) else range(warps)
        g = min(candidates, key=lambda g: (weight(groups[g] | slices[i]), g))
        groups[g] |= slices[i]
        owned[g].append(i)
    return [sorted(o) for o in owned]


def _branch(
    defs: list[tuple[str, str]], outs: dict[int, str], slices: dict[int, set[str]], owned: list[int]
) -> list[str]:
    """The statements of one warp: the names its states need, in the generated order, then its
    states' derivatives into its stage vectors."""
    need = set().union(*(slices[i] for i in owned))
    lines = [f"{name} = {rhs}" for name, rhs in defs if name in need]
    return lines + [f"ks[row, {q}] = {outs[i]}" for q, i in enumerate(owned)]


@dataclasses.dataclass(frozen=True)
class FieldSplit:
    """A generated field split over warps (:func:`split_field`).

    Attributes:
        owned: the states (the field's outputs) of each warp, in order.
        branches: each warp's statements, ``name = expression``, then ``ks[row, q] = ...`` for
            its ``q``-th state.
        costs: each warp's statements' cost (1 a statement, 10 more per elementary function).
        total_cost: the cost of the whole field, every statement once.
    """

    owned: list[list[int]]
    branches: list[list[str]]
    costs: list[int]
    total_cost: int


def split_field(lines: list[str], warps: int) -> FieldSplit:
    """Split :func:`stickjax.solve.jaxpr_source.field_body`'s ``lines`` (written with
    ``out_item="OUT{}"``) over ``warps`` warps (:func:`partition`)."""
    defs, outs = _statements(lines)
    owned = partition(defs, outs, warps)
    cost, slices = _costs(defs), _slices(defs, outs)
    costs = [sum(cost[n] for n in set().union(*(slices[i] for i in o))) for o in owned]
    return FieldSplit(owned, [_branch(defs, outs, slices, o) for o in owned], costs, sum(cost.values()))


_KERNEL = """
def tsit5_lanes(y0s, params, jumps, save_ts, t0, t1, dt0, rtol, atol, max_steps,
                saved, final, steps_out, rej_out, code_out, finite_out):
    tx = cuda.threadIdx.x  # the run within the block
    w = cuda.threadIdx.y  # the warp: its part of the field and the states it owns
    yi_sh = cuda.shared.array((2, S, RUNS), float64)  # the stage input of every state, two buffers
    part_sh = cuda.shared.array((3, G, RUNS), float64)  # the warps' error sums (two scales) and NaN flags
    fin_sh = cuda.shared.array((G, RUNS), int32)
    y = cuda.local.array(K, float64)  # the owned states
    y1 = cuda.local.array(K, float64)  # their stage input; after the last stage, the new state
    ks = cuda.local.array((7, K), float64)
    n_own = N_OWN[w]
    n_total = y0s.shape[1]
    for base in range(cuda.blockIdx.x * RUNS, n_total, cuda.gridDim.x * RUNS):  # the same for the whole block
        lane = base + tx
        live = lane < n_total
        col = lane if live else base  # a thread past the batch reads a run's inputs, writes nothing
        finite = True
        for q in range(n_own):
            y[q] = y0s[OWN[w, q], col]
            finite = finite and math.isfinite(y[q])
        n_save = save_ts.shape[0]
        t = t0
        h = dt0
        dt = 0.0
        t_end = t0
        jump = math.inf
        at_jump = False
        n_steps = 0
        n_rej = 0
        code = SUCCESS
        stale = True
        i_save = 0
        while i_save < n_save and save_ts[i_save] <= t:  # saved times at the start: y0 itself
            if live:
                for o in range(N_OBS):
                    if OBS_W[o] == w:
                        saved[o, i_save, lane] = y[OBS_Q[o]]
            i_save += 1
        running = live and t < t1 and n_steps < max_steps
        while cuda.syncthreads_or(1 if running else 0):
            if running:
{step_start}
            for s in range(-1, 6):  # stage -1: a fresh first stage, where a run needs one
                buf = (s + 1) % 2
                go = running and (s >= 0 or stale)
                t_s = t
                if go:
                    if s >= 0:
                        t_s = t + C[s] * dt
                    for q in range(n_own):
                        acc = 0.0
                        for j in range(s + 1):
                            acc += A[s, j] * ks[j, q]
                        v = y[q] + dt * acc
                        y1[q] = v
                        yi_sh[buf, OWN[w, q], tx] = v
                cuda.syncthreads()
                if go:
                    row = s + 1
{branches}
            if running:  # this warp's share of the error norm, with either scale
                nan = 0.0
                sum_new = 0.0
                sum_old = 0.0
                for q in range(n_own):
                    if math.isnan(y1[q]):
                        nan = 1.0
                    err = 0.0
                    for j in range(7):
                        err += B_ERROR[j] * ks[j, q]
                    err = dt * err
                    size = abs(y[q]) if abs(y[q]) > abs(y1[q]) else abs(y1[q])
                    ratio = err / (atol + rtol * size)
                    sum_new += ratio * ratio
                    ratio = err / (atol + rtol * abs(y[q]))
                    sum_old += ratio * ratio
                part_sh[0, w, tx] = sum_new
                part_sh[1, w, tx] = sum_old
                part_sh[2, w, tx] = nan
            cuda.syncthreads()
            if running:
                y1_nan = False
                for g in range(G):
                    y1_nan = y1_nan or part_sh[2, g, tx] > 0.0
                total = 0.0
                for g in range(G):
                    total += part_sh[1 if y1_nan else 0, g, tx]
{step_size}
                if keep:
                    t_new = nextafter(jump, math.inf) if at_jump else t_end
                    if i_save < n_save and save_ts[i_save] <= t_new:
                        for q in range(n_own):
                            finite = finite and math.isfinite(y1[q])
                    while i_save < n_save and save_ts[i_save] <= t_new:
{dense_theta}
                        for o in range(N_OBS):
                            if OBS_W[o] == w:
                                q = OBS_Q[o]
{dense_sum}
                                saved[o, i_save, lane] = y[q] + dt * acc
                        i_save += 1
                    t = t_new
                    for q in range(n_own):
                        y[q] = y1[q]
                        ks[0, q] = ks[6, q]
{step_count}
                running = t < t1 and code == SUCCESS and n_steps < max_steps
        fin_sh[w, tx] = 1 if finite else 0
        cuda.syncthreads()
        if live:
            if code == SUCCESS and t < t1:
                code = STEP_BUDGET
            while i_save < n_save:  # never got there
                for o in range(N_OBS):
                    if OBS_W[o] == w:
                        saved[o, i_save, lane] = math.inf
                i_save += 1
            for q in range(n_own):
                final[OWN[w, q], lane] = y[q]
            if w == 0:
                all_finite = 1
                for g in range(G):
                    all_finite = all_finite if fin_sh[g, tx] == 1 else 0
                steps_out[lane] = n_steps
                rej_out[lane] = n_rej
                code_out[lane] = code
                finite_out[lane] = all_finite
        cuda.syncthreads()  # fin_sh is written again by the next runs of the block


tsit5_lanes = cuda.jit(cache=True, **JIT_OPTIONS)(tsit5_lanes)
"""


def default_warps(n_state: int) -> int:
    """The warps a field of ``n_state`` states is split over by default (``SweepOptions(
    cuda_warps=None)``): 8 for 40 states or more, 4 below. Measured on one H200
    (``benchmarks/results/kernel_gpu_h200_cuda_warps*.json``, kernel time, runs of 9 s): the
    leg's 59 states, 10 000 runs, 42.5 s in one thread a run, 32.1 / 32.8 / **24.5** s over
    2 / 4 / 8 warps; the FE system's 19, 100 000 runs, 17.1 s, then 17.7 / **14.2** / 25.0 s."""
    return 8 if n_state >= 40 else 4


def _ints(values: Any) -> str:
    return f"np.array({np.asarray(values, np.int64).tolist()!r}, np.int64)"


def kernel_source(lanes: LaneInputs, warps: int, runs: int, max_registers: int | None = None) -> str:
    """The Python source of the kernel module of ``lanes``' field split over ``warps`` warps, for
    blocks of ``runs`` runs (threads per block: ``runs × warps``)."""
    n_state, n_params = int(lanes.y0.shape[1]), int(lanes.params.shape[1])
    if not 1 <= warps <= n_state:
        raise ValueError(f"warps must be within 1-{n_state} (one state a warp at least), got {warps}")
    if runs < 1 or runs * warps > 1024:
        raise ValueError(f"a block holds at most 1024 threads: runs × warps = {runs} × {warps}")
    lines, _ = field_body(
        lanes.field, np.float64(0.0), np.zeros(n_state), [np.zeros(n_params)],
        t_name="t_s", y_item="yi_sh[buf, {}, tx]", p_item="params[{}, col]", out_item="OUT{}", dialect="math",
    )  # fmt: skip
    split = split_field(lines, warps)
    owned = split.owned
    k = max(len(o) for o in owned)
    own = np.full((warps, k), 0, np.int64)
    for g, o in enumerate(owned):
        own[g, : len(o)] = o
    where = {i: (g, q) for g, o in enumerate(owned) for q, i in enumerate(o)}
    obs_w = [where[m][0] for m in lanes.observed]
    obs_q = [where[m][1] for m in lanes.observed]
    pad = " " * 20
    branches = []
    for g, branch in enumerate(split.branches):
        branches.append(f"{pad}{'if' if g == 0 else 'elif'} w == {g}:")
        branches += [f"{pad}    {line}" for line in branch]
    header = f"""import math

import numpy as np
from numba import config, cuda, float64, int32

SUCCESS, STEP_BUDGET, STEP_UNDERFLOW = {SUCCESS}, {STEP_BUDGET}, {STEP_UNDERFLOW}
S = {n_state}
G = {warps}
RUNS = {runs}
K = {k}
OWN = {_ints(own)}
N_OWN = {_ints([len(o) for o in owned])}
N_OBS = {len(lanes.observed)}
OBS_W = {_ints(obs_w)}
OBS_Q = {_ints(obs_q)}
"""
    return (
        header
        + method_constants(max_registers)
        + _KERNEL.format(branches="\n".join(branches), **step_fragments(16, 24, 32, "q"))
    )


__all__ = ["FieldSplit", "default_warps", "kernel_source", "partition", "split_field"]
