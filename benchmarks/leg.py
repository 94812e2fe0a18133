"""Full-leg benchmark: 9 s simulated of the three-joint leg (the paper's workload; its C/CVODE
program took 15 s), forward stepping, calibrated parameters (configs/params/leg.toml).

Per solver: compile time (first call − timed call), run time (median of repeated calls),
steps, and the error against a Tsit5 reference at rtol = atol = 1e-10 (max |Δα|, |Δβ|, |Δγ|
over the run, deg). Writes JSON with machine, versions and medians.

    python benchmarks/leg.py --out benchmarks/results/leg_cpu.json [--skip-implicit]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from solvers import compile_and_time, machine_info, write_json  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.model.leg import LegCommands  # noqa: E402
from stickjax.solve.settings import SOLVERS

T_END_MS = 9000.0


def angles(model, tr) -> np.ndarray:
    return np.stack(
        [
            np.asarray(model.alpha_deg(tr.ys)),
            np.asarray(model.beta_deg(tr.ys)),
            np.rad2deg(np.asarray(tr.ys.fe.gamma_rad)),
        ]
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "benchmarks/results/leg_cpu.json"))
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-implicit", action="store_true")
    args = p.parse_args(argv)
    model, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    cmd = LegCommands.forward()
    ref = sj.simulate(model, cmd, t1_ms=T_END_MS, rtol=1e-10, atol=1e-10)
    ref_angles = angles(model, ref)
    grid = [("tsit5", 1e-5), ("tsit5", 1e-6), ("dopri8", 1e-6), ("dopri5", 1e-6)]
    if not args.skip_implicit:
        grid.append(("kvaerno3", 1e-6))
    rows = []
    record = {
        "benchmark": "leg_9s",
        "t_end_ms": T_END_MS,
        "machine": machine_info(),
        "rows": rows,
        "reference": {"solver": "tsit5", "tol": 1e-10, "num_steps": int(ref.num_steps)},
        "params": "configs/params/leg.toml (calibrated, studies/calibrate_leg.py)",
    }
    for name, tol in grid:
        solver = SOLVERS[name]()
        repeats = 1 if name.startswith("kvaerno") else args.repeats

        def go(solver=solver, tol=tol):
            tr = sj.simulate(model, cmd, t1_ms=T_END_MS, solver=solver, rtol=tol, atol=tol, backend="diffrax")
            jax.block_until_ready(tr.ys)
            return tr

        tr, timing = compile_and_time(go, repeats)
        run = timing["run_s_median"]
        err = np.max(np.abs(angles(model, tr) - ref_angles), axis=1)
        row = {
            "solver": name,
            "tol": tol,
            **timing,
            "num_steps": int(tr.num_steps),
            "ok": bool(tr.ok),
            "max_abs_error_deg": {"alpha": float(err[0]), "beta": float(err[1]), "gamma": float(err[2])},
        }
        rows.append(row)
        print(
            f"{name:9s} {tol:.0e}: compile {row['compile_s']:5.2f} s run {run:6.3f} s steps {row['num_steps']:7d} "
            f"max err α/β/γ {err[0]:.1e}/{err[1]:.1e}/{err[2]:.1e}°",
            flush=True,
        )
        write_json(args.out, record)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
