"""A vmapped sweep on the CPU through the lean loop and through diffrax, side by side in one run.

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
    a = ap.parse_args()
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
        for backend in ("lean", "diffrax"):
            run = sj.RunSettings(t_end_ms=t_end, transient_ms=t_end / 3, max_steps=budget, backend=backend)
            options = S.SweepOptions(run=run, chunk_size=n, stiff_fallback=False)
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
    ratio = {
        s: next(r["warm_s"] for r in rows if r["system"] == s and r["backend"] == "lean")
        / next(r["warm_s"] for r in rows if r["system"] == s and r["backend"] == "diffrax")
        for s in systems
    }
    write_json(a.out, {"benchmark": "sweep_backend_cpu", "machine": machine_info(), "rows": rows,
                       "lean_over_diffrax_warm": ratio}, announce=True)  # fmt: skip
    print(ratio)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
