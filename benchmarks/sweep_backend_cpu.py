"""A sweep on the CPU through the lean loop and diffrax under vmap, and through the numba
backend (``SweepOptions(backend="numba")``: the samples one after the other, on a thread per
core), side by side in one run.

Workload: random FE parameter sets (``stickjax.fit.random_params``, seed 0, interior sets 200..)
of 3 s, and leg sets of 2 s, one chunk each, the stiff fallback off; time = the second of two
calls (the first compiles). Writes JSON with the machine, the versions and the git commit.

    python benchmarks/sweep_backend_cpu.py --out benchmarks/results/sweep_backend_cpu.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from solvers import machine_info, write_json  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.fit import sweep as S  # noqa: E402
from stickjax.fit.random_params import random_samples  # noqa: E402
from stickjax.model.leg import LegCommands  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--fe-n", type=int, default=32)
    ap.add_argument("--leg-n", type=int, default=16)
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/sweep_backend_cpu.json"))
    ap.add_argument("--backends", default="lean,diffrax,numba", help="comma-separated rows to run")
    a = ap.parse_args()
    # row name: (the run's backend, the sweep's backend)
    paths = {"lean": ("lean", "vmap"), "diffrax": ("diffrax", "vmap"), "numba": ("auto", "numba")}
    chosen = a.backends.split(",")
    c = sj.Schedule.constant
    fe, _ = sj.load_params(ROOT / "configs/params/fe.toml")
    leg, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    systems = {
        "fe": (fe, sj.FECommands(c(0.2095), c(0.1)), a.fe_n, 3000.0, 50_000),
        "leg": (leg, LegCommands(c(0.3), c(0.0), c(0.0), c(0.2095), c(0.1)), a.leg_n, 2000.0, 40_000),
    }
    rows = []
    for name, (model, commands, n, t_end, budget) in systems.items():
        samples, _ = random_samples(model, 1000, seed=0, corner_fraction=0.1)
        sub = {k: v[200 : 200 + n] for k, v in samples.items()}
        for backend in chosen:
            run_backend, sweep_backend = paths[backend]
            run = sj.RunSettings(t_end_ms=t_end, transient_ms=t_end / 3, max_steps=budget, backend=run_backend)
            options = S.SweepOptions(run=run, chunk_size=n, stiff_fallback=False, backend=sweep_backend)
            walls = []
            for _ in range(2):
                t0 = time.perf_counter()
                r = S.sweep(model, commands, sub, options=options, progress=False)
                walls.append(time.perf_counter() - t0)
            row = {
                "system": name, "backend": backend, "n": n, "t_end_ms": t_end, "first_s": walls[0], "warm_s": walls[1],
                "n_failed": r.n_failed, "median_steps": float(np.median(r.metrics["num_steps"])),
            }  # fmt: skip
            rows.append(row)
            print(row, flush=True)
    warm = {(r["system"], r["backend"]): r["warm_s"] for r in rows}
    ratios = {
        f"{b}_over_diffrax_warm": {s: warm[(s, b)] / warm[(s, "diffrax")] for s in systems}
        for b in chosen
        if b != "diffrax" and "diffrax" in chosen
    }
    write_json(a.out, {"benchmark": "sweep_backend_cpu", "machine": machine_info(), "rows": rows, **ratios},
               announce=True)  # fmt: skip
    print(ratios)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
