"""The leg's state as a pytree of named leaves vs one flat array inside the solver.

``stickjax.simulate`` hands diffrax one flat array (the model still sees its named states):
diffrax then does its stage sums, error norm and saving on one array instead of one per state
leaf. This benchmark measures both forms side by side on the same workload — N parameter sets
(g_app5 0.19–0.23 nS) of the calibrated full leg, Tsit5 at 1e-6, state saved every 10 ms,
one ``jit(vmap)`` — and writes the wall time, compile time and time per step of each.

Run: ``python benchmarks/flat_state.py --n 1 --t-ms 9000`` (CPU); on a GPU
``--n 10000 --t-ms 9000``.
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


def solve_fn(leg, t_end_ms: float, flat: bool, solver=None):
    from stickjax.leg import LegCommands
    from stickjax.schedules import Schedule

    save = jnp.arange(0.0, t_end_ms + 0.5, 10.0)
    y0 = leg.initial_state()
    flat0, unravel = ravel_pytree(y0)
    c = Schedule.constant

    def one(g):
        cmd = LegCommands(c(1.0), c(0.0), c(0.0), c(g), c(0.1))
        if flat:
            term, start = dfx.ODETerm(lambda t, y, a: ravel_pytree(leg(t, unravel(y), a))[0]), flat0
        else:
            term, start = dfx.ODETerm(leg), y0
        sol = dfx.diffeqsolve(
            term,
            dfx.Tsit5() if solver is None else solver,
            0.0,
            t_end_ms,
            0.01,
            start,
            args=cmd,
            saveat=dfx.SaveAt(ts=save),
            stepsize_controller=dfx.PIDController(rtol=1e-6, atol=1e-6),
            max_steps=2_000_000,
            throw=False,
        )
        ys = sol.ys if flat else jax.vmap(lambda y: ravel_pytree(y)[0])(sol.ys)
        return ys[-1], sol.stats["num_steps"]

    return jax.jit(jax.vmap(one))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="1", help="comma-separated batch sizes")
    ap.add_argument("--t-ms", type=float, default=9000.0)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--solver",
        choices=("tsit5", "unrolled"),
        default="tsit5",
        help="diffrax.Tsit5 or stickjax.integrators.UnrolledTsit5",
    )
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/flat_state_cpu.json"))
    args = ap.parse_args(argv)
    import stickjax as sj
    from stickjax.integrators import UnrolledTsit5

    solver = dfx.Tsit5() if args.solver == "tsit5" else UnrolledTsit5()
    leg, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    rows = []
    record = {
        "benchmark": "flat_state",
        "solver": type(solver).__name__,
        "t_end_ms": args.t_ms,
        "machine": machine_info(),
        "rows": rows,
    }
    for n in [int(x) for x in args.n.split(",")]:
        g5 = jnp.linspace(0.19, 0.23, n)
        finals = {}
        for flat in (False, True):
            f = solve_fn(leg, args.t_ms, flat, solver)
            t0 = time.perf_counter()
            jax.block_until_ready(f(g5))
            first = time.perf_counter() - t0
            runs = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                last, steps = jax.block_until_ready(f(g5))
                runs.append(time.perf_counter() - t0)
            wall = float(np.median(runs))
            finals[flat] = np.array(last, copy=True)  # a copy: a view may outlive its buffer
            row = {
                "state": "flat array" if flat else "pytree",
                "n": n,
                "wall_s": wall,
                "all_s": runs,
                "compile_s": first - wall,
                "max_steps": int(np.max(steps)),
                "us_per_step": 1e6 * wall / float(np.max(steps)),
                "simulated_s_per_wall_s": n * args.t_ms / 1000.0 / wall,
            }
            rows.append(row)
            print(row, flush=True)
        rows[-1]["max_abs_diff_final_state"] = float(np.max(np.abs(finals[True] - finals[False])))
        rows[-1]["speedup_vs_pytree"] = rows[-2]["wall_s"] / rows[-1]["wall_s"]
        write_json(args.out, record)  # after every batch size: a cut-off run keeps what it measured
    write_json(args.out, record, announce=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
