"""Ensembles of the full leg: N parameter sets × 9 s simulated, stickjax ``vmap`` (CPU or GPU)
against CVODE (numba right-hand side) in a process pool over all cores (issue 6, item 3).

Each sample changes the FE drive g_app5 (0.19–0.23 nS) of the calibrated leg; the output per
sample is the state saved every 10 ms (so memory stays bounded at large N). stickjax runs the
samples in chunks of ``--chunk`` under one ``jit(vmap)``; CVODE runs one solve per sample,
``--cvode-n`` samples spread over ``os.cpu_count()`` worker processes (its throughput is
constant in N, so a few dozen samples measure it; it runs first). Compile time is measured by
ahead-of-time compilation, so no warm-up run is spent.

Run: ``python benchmarks/ensemble.py --n 1,8,32 --out benchmarks/results/ensemble_cpu.json``;
on a GPU host: ``--n 10000,32768 --chunk 32768 --cvode-n 64`` (the CVODE pool then uses the host's cores).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from multiprocessing import get_context
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from solvers import machine_info, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
T_END_MS = 9000.0
SAVE_DT_MS = 10.0


def _cvode_one(args):
    g5, tol = args
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from jax.flatten_util import ravel_pytree
    from reference_rhs import pack, rhs
    from sksundae.cvode import CVODE

    import stickjax as sj

    leg, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    p = pack(leg)
    y0 = np.asarray(ravel_pytree(leg.initial_state())[0])
    cmd = np.asarray([1.0, 0.0, 0.0, g5, 0.1])

    def f(t, y, yp):
        rhs(t, y, p, cmd, yp)

    t0 = time.perf_counter()
    r = CVODE(f, method="Adams", rtol=tol, atol=tol, max_num_steps=10**7).solve(
        np.arange(0.0, T_END_MS + 0.5, SAVE_DT_MS), y0
    )
    return bool(r.success), time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--n", default="1,8,32")
    ap.add_argument("--chunk", type=int, default=4096)
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument("--cvode-n", type=int, default=8)
    ap.add_argument("--cvode-tol", type=float, default=1e-7, help="CVODE Adams tolerance of matched accuracy")
    ap.add_argument("--skip-cvode", action="store_true")
    ap.add_argument(
        "--solver",
        choices=("default", "tsit5", "unrolled"),
        default="default",
        help="stickjax's default solver, diffrax.Tsit5, or stickjax.solve.integrators.UnrolledTsit5",
    )
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/ensemble_cpu.json"))
    args = ap.parse_args(argv)
    import diffrax as dfx

    import stickjax as sj
    from stickjax.model.leg import LegCommands
    from stickjax.solve.integrators import UnrolledTsit5
    from stickjax.solve.simulate import default_solver

    solver = {"default": default_solver(), "tsit5": dfx.Tsit5(), "unrolled": UnrolledTsit5()}[args.solver]
    leg, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    save_ts = np.arange(0.0, T_END_MS + 0.5, SAVE_DT_MS)

    @jax.jit
    def batch(g5):
        def one(g):
            c = sj.Schedule.constant
            cmd = LegCommands(c(1.0), c(0.0), c(0.0), c(g), c(0.1))
            tr = sj.simulate(
                leg,
                cmd,
                t1_ms=T_END_MS,
                save_ts_ms=save_ts,
                rtol=args.tol,
                atol=args.tol,
                solver=solver,
                backend="diffrax",
            )
            return tr.ys.fe.gamma_rad, tr.ok, tr.num_steps

        return jax.vmap(one)(g5)

    rows = []
    out = {
        "benchmark": "leg_ensemble_9s",
        "tol": args.tol,
        "solver": type(solver).__name__,
        "machine": machine_info(),
        "rows": rows,
    }
    if not args.skip_cvode:
        workers = os.cpu_count() or 1
        # The workers need JAX only to build the initial state: keep them off the GPU (spawned
        # children read JAX_PLATFORMS at import).
        jax.devices()  # this process's backend is fixed before the variable changes
        os.environ["JAX_PLATFORMS"] = "cpu"
        with get_context("spawn").Pool(workers) as pool:
            pool.map(_cvode_one, [(0.21, args.cvode_tol)] * workers)  # warm-up: imports, numba cache
            g5 = np.linspace(0.19, 0.23, args.cvode_n)
            t0 = time.perf_counter()
            res = pool.map(_cvode_one, [(float(g), args.cvode_tol) for g in g5])
            wall = time.perf_counter() - t0
        row = {
            "tool": f"CVODE Adams (numba RHS), process pool of {workers}",
            "n": args.cvode_n,
            "tol": args.cvode_tol,
            "wall_s": wall,
            "sims_per_s": args.cvode_n / wall,
            "simulated_s_per_wall_s": args.cvode_n * T_END_MS / 1000.0 / wall,
            "n_ok": int(sum(ok for ok, _ in res)),
            "median_solve_s": float(np.median([s for _, s in res])),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
        write_json(args.out, out)
    for n in [int(x) for x in args.n.split(",") if x]:
        g5 = np.linspace(0.19, 0.23, n)
        chunk = min(args.chunk, n)
        pad = (-n) % chunk
        g5p = np.concatenate([g5, np.full(pad, g5[-1])])
        t0 = time.perf_counter()
        compiled = batch.lower(jnp.asarray(g5p[:chunk])).compile()  # compile only, no warm-up run
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        ok, steps = [], []
        for i in range(0, g5p.size, chunk):
            _, o, s = jax.block_until_ready(compiled(jnp.asarray(g5p[i : i + chunk])))
            ok.append(np.asarray(o))
            steps.append(np.asarray(s))
        wall = time.perf_counter() - t0
        ok = np.concatenate(ok)[:n]
        row = {
            "tool": f"stickjax vmap ({type(solver).__name__})",
            "n": n,
            "chunk": chunk,
            "wall_s": wall,
            "compile_s": compile_s,
            "sims_per_s": n / wall,
            "simulated_s_per_wall_s": n * T_END_MS / 1000.0 / wall,
            "n_ok": int(ok.sum()),
            "median_steps": float(np.median(np.concatenate(steps)[:n])),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
        write_json(args.out, out)  # after every row: a cut-off run keeps what it measured
    write_json(args.out, out, announce=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
