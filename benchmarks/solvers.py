"""Solver benchmark: 9 s simulated of the isolated FE system at matched accuracy.

For each solver and tolerance: compile time (first call minus a timed call), run time (median
of repeated calls, ``block_until_ready``), accepted/rejected steps, and the error against a
tight-tolerance Tsit5 reference (rtol = atol = 1e-10): the max |Δγ| over the run (deg) and the
relative error of the step period. Writes JSON with machine, versions and medians.

    python benchmarks/solvers.py --out benchmarks/results/solvers_cpu.json [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.analysis import observables as ob  # noqa: E402
from stickjax.app.records import git_state  # noqa: E402
from stickjax.solve.settings import SOLVERS  # noqa: E402

# read when a benchmark starts, not when it writes (the tree may change during a long run)
GIT_AT_START = git_state()

ROOT = Path(__file__).resolve().parents[1]
T_END_MS = 9000.0


def _version(package: str) -> str:
    try:
        return version(package)
    except PackageNotFoundError:  # e.g. run from a source tree without installation
        return "not installed"


def _stickjax() -> dict:
    """The stickjax that ran: its version, marked where it ran from a source tree (as on the
    device machine, which imports the sent tree through PYTHONPATH), and numba-cuda's."""
    from stickjax.app.records import versions

    out = {"stickjax": versions()["stickjax"]}
    try:
        out["numba-cuda"] = version("numba-cuda")
    except PackageNotFoundError:
        pass
    return out


def machine_info() -> dict:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "device_kind": jax.devices()[0].device_kind,
        "python": sys.version.split()[0],
        "versions": {**{p: _version(p) for p in ("jax", "jaxlib", "diffrax", "equinox", "numba")}, **_stickjax()},
    }


def compile_and_time(go, repeats: int):
    """``(result, timing)`` of ``go()``: the first call after clearing JAX's caches (compiles)
    and ``repeats`` timed calls; compile = first − median run."""
    jax.clear_caches()  # so the first call compiles even if an earlier run used the same structure
    t0 = time.perf_counter()
    result = go()
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        go()
        runs.append(time.perf_counter() - t0)
    run = statistics.median(runs)
    return result, {"compile_s": max(first - run, 0.0), "run_s_median": run, "run_s_all": runs}


def timed_run(model, cmd, solver, tol, repeats):
    def go():
        tr = sj.simulate(model, cmd, t1_ms=T_END_MS, solver=solver, rtol=tol, atol=tol, backend="diffrax")
        jax.block_until_ready(tr.ys)
        return tr

    return compile_and_time(go, repeats)


def write_json(path, record: dict, announce: bool = False) -> None:
    """Write a benchmark record (creating the folder) with the git commit the run started at
    (where the record does not name one already); ``announce`` prints where."""
    if "git_commit" not in record:
        record = {**record, **GIT_AT_START}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(record, indent=2) + "\n")
    if announce:
        print(f"wrote {path}")


def write(path, ref, ref_period, rows) -> None:
    out = {
        "benchmark": "fe_solvers_9s",
        "t_end_ms": T_END_MS,
        "machine": machine_info(),
        "reference": {"solver": "tsit5", "tol": 1e-10, "num_steps": int(ref.num_steps), "period_ms": ref_period},
        "rows": rows,
    }
    write_json(path, out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "benchmarks/results/solvers_cpu.json"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="fewer tolerances (smoke run)")
    args = parser.parse_args(argv)

    model, _ = sj.load_params(ROOT / "configs/params/fe.toml")
    cmd = sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1))
    ref = sj.simulate(model, cmd, t1_ms=T_END_MS, rtol=1e-10, atol=1e-10)
    t = np.asarray(ref.ts_ms)
    keep = t >= 2500.0
    ref_gamma = np.asarray(ref.fti_deg)
    ref_period = ob.step_period_ms(t[keep], ref_gamma[keep])

    # Implicit solvers take minutes per 9 s run on this CPU, so they get one tolerance and one
    # timed repeat; explicit ones get three tolerances and --repeats repeats.
    grid = {
        "tsit5": [1e-5, 1e-6, 1e-7],
        "dopri8": [1e-6, 1e-7],
        "kvaerno3": [1e-6],
        "kvaerno5": [1e-6],
    }
    implicit = {"kvaerno3", "kvaerno5"}
    if args.quick:
        grid = {k: v[:1] for k, v in grid.items()}
    rows = []
    for name, tols in grid.items():
        for tol in tols:
            solver = SOLVERS[name]()
            tr, timing = timed_run(model, cmd, solver, tol, 1 if name in implicit else args.repeats)
            gamma = np.asarray(tr.fti_deg)
            row = {
                "solver": name,
                "tol": tol,
                **timing,
                "num_steps": int(tr.num_steps),
                "num_rejected_steps": int(tr.num_rejected_steps),
                "ok": bool(tr.ok),
                "max_abs_gamma_error_deg": float(np.max(np.abs(gamma - ref_gamma))),
                "period_rel_error": abs(ob.step_period_ms(t[keep], gamma[keep]) / ref_period - 1.0),
            }
            rows.append(row)
            print(
                f"{name:9s} tol {tol:.0e}: compile {row['compile_s']:6.2f} s  run {row['run_s_median']:7.3f} s  "
                f"steps {row['num_steps']:7d}  max|Δγ| {row['max_abs_gamma_error_deg']:.2e}°  "
                f"period err {row['period_rel_error']:.1e}",
                flush=True,
            )
            write(args.out, ref, ref_period, rows)  # after every row, so partial results survive
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
