"""Shared by ``flat_state.py`` and ``unrolled_tsit5.py``: two ways of solving the same leg
workload, timed side by side in one process.

Workload: N parameter sets (g_app5 0.19–0.23 nS) of the calibrated full leg through
``stickjax.solve.simulate`` (rtol = atol = 1e-6, state saved every 10 ms), one ``jit(vmap)``,
compiled ahead of time (the compile time is measured without a warm-up run), then
``--repeats`` timed runs. Each row records wall time, compile time, steps and time per step;
the second row of each N also the largest difference of the final states and the speed-up.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from solvers import machine_info, write_json

ROOT = Path(__file__).resolve().parents[1]


def leg_batch_fn(leg, t_end_ms: float, solver, flat_state: bool | None):
    """``jit(vmap)`` over g_app5 of one leg run: (final state as one array, steps, ok)."""
    import stickjax as sj
    from stickjax.model.leg import LegCommands

    save = np.arange(0.0, t_end_ms + 0.5, 10.0)
    c = sj.Schedule.constant

    def one(g):
        cmd = LegCommands(c(1.0), c(0.0), c(0.0), c(g), c(0.1))
        tr = sj.simulate(
            leg, cmd, t1_ms=t_end_ms, save_ts_ms=save, solver=solver, flat_state=flat_state, backend="diffrax"
        )
        final = jax.tree_util.tree_map(lambda x: x[-1], tr.ys)
        return ravel_pytree(final)[0], tr.num_steps, tr.ok

    return jax.jit(jax.vmap(one))


def parser(doc: str, default_n: str, default_out: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--n", default=default_n, help="comma-separated batch sizes")
    ap.add_argument("--t-ms", type=float, default=9000.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / default_out))
    return ap


def run(args, benchmark: str, label_key: str, variants, speedup_key: str, extra: dict | None = None) -> int:
    """Time ``variants`` — ``[(label, solver, flat_state), (label, solver, flat_state)]`` — at
    every ``args.n``; the second is compared with the first. Writes JSON after every N."""
    import stickjax as sj

    leg, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    rows = []
    record = {"benchmark": benchmark, **(extra or {}), "t_end_ms": args.t_ms, "machine": machine_info(), "rows": rows}
    for n in [int(x) for x in args.n.split(",") if x]:
        g5 = jnp.linspace(0.19, 0.23, n)
        finals = []
        for label, solver, flat_state in variants:
            t0 = time.perf_counter()
            f = leg_batch_fn(leg, args.t_ms, solver, flat_state).lower(g5).compile()
            compile_s = time.perf_counter() - t0
            runs = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                final, steps, ok = jax.block_until_ready(f(g5))
                runs.append(time.perf_counter() - t0)
            wall = float(np.median(runs))
            finals.append(np.array(final, copy=True))  # a copy: a view may outlive its buffer
            row = {
                label_key: label,
                "n": n,
                "wall_s": wall,
                "all_s": runs,
                "compile_s": compile_s,
                "max_steps": int(np.max(steps)),
                "n_ok": int(np.sum(ok)),
                "us_per_step": 1e6 * wall / float(np.max(steps)),
                "simulated_s_per_wall_s": n * args.t_ms / 1000.0 / wall,
            }
            rows.append(row)
            print(row, flush=True)
        rows[-1]["max_abs_diff_final_state"] = float(np.max(np.abs(finals[1] - finals[0])))
        rows[-1][speedup_key] = rows[-2]["wall_s"] / rows[-1]["wall_s"]
        write_json(args.out, record)  # after every batch size: a cut-off run keeps what it measured
    write_json(args.out, record, announce=True)
    return 0
