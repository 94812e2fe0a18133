"""``diffrax.Tsit5`` (stages in a loop) against ``stickjax.integrators.UnrolledTsit5`` (stages
written out), side by side on the same workload.

Workload: N parameter sets (g_app5 0.19–0.23 nS) of the calibrated full leg through
``stickjax.simulate`` (flat state, rtol = atol = 1e-6, state saved every 10 ms), one
``jit(vmap)``, compiled ahead of time (so the compile time is measured without a warm-up run),
then ``--repeats`` timed runs. Records wall time, compile time, steps, time per step and the
largest difference of the final states between the two solvers.

Run: ``python benchmarks/unrolled_tsit5.py`` (CPU, N = 1 and 16, part of ``make bench``); on a
GPU ``--n 1,10000``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax as dfx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.flatten_util import ravel_pytree  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from solvers import machine_info, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def batch_fn(leg, solver, t_end_ms: float):
    import stickjax as sj
    from stickjax.leg import LegCommands

    save = np.arange(0.0, t_end_ms + 0.5, 10.0)
    c = sj.Schedule.constant

    def one(g):
        cmd = LegCommands(c(1.0), c(0.0), c(0.0), c(g), c(0.1))
        tr = sj.simulate(leg, cmd, t1_ms=t_end_ms, save_ts_ms=save, solver=solver)
        final = jax.tree_util.tree_map(lambda x: x[-1], tr.ys)
        return ravel_pytree(final)[0], tr.num_steps, tr.ok

    return jax.jit(jax.vmap(one))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="1,16", help="comma-separated batch sizes")
    ap.add_argument("--t-ms", type=float, default=9000.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/unrolled_tsit5_cpu.json"))
    args = ap.parse_args(argv)
    import stickjax as sj
    from stickjax.integrators import UnrolledTsit5

    leg, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    rows = []
    record = {"benchmark": "unrolled_tsit5", "t_end_ms": args.t_ms, "machine": machine_info(), "rows": rows}
    for n in [int(x) for x in args.n.split(",") if x]:
        g5 = jnp.linspace(0.19, 0.23, n)
        finals = []
        for name, solver in (("diffrax Tsit5", dfx.Tsit5()), ("UnrolledTsit5", UnrolledTsit5())):
            t0 = time.perf_counter()
            f = batch_fn(leg, solver, args.t_ms).lower(g5).compile()
            compile_s = time.perf_counter() - t0
            runs = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                final, steps, ok = jax.block_until_ready(f(g5))
                runs.append(time.perf_counter() - t0)
            wall = float(np.median(runs))
            finals.append(np.array(final, copy=True))  # a copy: a view may outlive its buffer
            row = {
                "solver": name,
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
        rows[-1]["speedup_vs_diffrax_tsit5"] = rows[-2]["wall_s"] / rows[-1]["wall_s"]
        write_json(args.out, record)  # after every batch size: a cut-off run keeps what it measured
    write_json(args.out, record, announce=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
