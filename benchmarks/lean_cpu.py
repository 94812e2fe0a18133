"""The lean forward integrator against diffrax and CVODE, side by side in one run, on this CPU.

Workload: 9 s of the calibrated full leg (``configs/params/leg.toml``, forward stepping, saved
every 1 ms, float64) and 9 s of the FE system. Rows:

* ``simulate(backend="diffrax")`` (Tsit5, PID, rtol = atol = 1e-6);
* ``simulate(backend="lean")`` (the same method and controller, :mod:`stickjax.solve.lean`);
* ``simulate(backend="numba")`` (the lean loop compiled by numba over the field written out
  from the model's jaxpr, :mod:`stickjax.solve.numba_loop`); its compile is the first call's
  extra time in a process whose numba cache was emptied first;
* CVODE (scikit-sundae, BDF and Adams at 1e-6) on the numba reference right-hand side of
  ``reference_rhs.py`` (leg only);
* the gradient of a γ loss through diffrax (reverse mode), the number to beat for the fit.

Time = median of ``--repeats`` solves after compilation; compile = the first call's extra
time. Error = max |Δα|, |Δβ|, |Δγ| (deg) against a Dopri8 run at 1e-11.

Run: ``python benchmarks/lean_cpu.py --out benchmarks/results/lean_cpu.json``.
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
from cvode_compare import angles_from_flat, flat_states, reference_angles  # noqa: E402
from reference_rhs import pack, rhs  # noqa: E402
from solvers import _version, machine_info, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
T_END_MS = 9000.0
TOL = 1e-6
GOAL_S = 0.3  # issue 34: 9 s of the leg in at most 0.3 s on this CPU
GOAL_RATIO_ADAMS = 7.0  # and at least 7x faster than CVODE Adams in the same run


def timed(fn, repeats: int) -> tuple[float, float, object]:
    """(median run time, first-call time, last result) of ``fn``, results made ready."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    return float(np.median(runs)), first, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/lean_cpu.json"))
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    import equinox as eqx
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    import stickjax as sj
    from stickjax.model.leg import LegCommands
    from stickjax.solve.settings import SOLVERS

    leg, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    fe, _ = sj.load_params(ROOT / "configs/params/fe.toml", "fe")
    leg_cmd = LegCommands.forward()
    fe_cmd = sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1000))
    ts = np.arange(0.0, T_END_MS + 0.5, 1.0)

    ref_angles, _ = reference_angles(leg, leg_cmd)
    rows: list[dict] = []

    def record(system, tool, run_s, compile_s, err, extra):
        row = {"system": system, "tool": tool, "tol": TOL, "run_s": run_s, "compile_s": compile_s}
        row |= {"max_err_deg": err} | extra
        rows.append(row)
        print(f"{system:4s} {tool:22s} {run_s:7.3f} s (compile {compile_s:5.1f} s)  err {err}  {extra}", flush=True)

    import shutil

    from stickjax.solve import numba_loop

    shutil.rmtree(numba_loop.CACHE_DIR, ignore_errors=True)  # the numba row's compile from scratch
    for backend in ("diffrax", "lean", "numba"):
        run_s, first, tr = timed(
            lambda b=backend: sj.simulate(leg, leg_cmd, t1_ms=T_END_MS, rtol=TOL, atol=TOL, backend=b), args.repeats
        )
        err = float(np.max(np.abs(angles_from_flat(leg, flat_states(tr)) - ref_angles)))
        steps = {"steps": int(tr.num_steps), "rejected": int(tr.num_rejected_steps)}
        record("leg", f"stickjax {backend}", run_s, first - run_s, err, steps)
    fe_ref = sj.simulate(fe, fe_cmd, t1_ms=T_END_MS, solver=SOLVERS["dopri8"](), rtol=1e-11, atol=1e-11)
    for backend in ("diffrax", "lean", "numba"):
        run_s, first, tr = timed(
            lambda b=backend: sj.simulate(fe, fe_cmd, t1_ms=T_END_MS, rtol=TOL, atol=TOL, backend=b), args.repeats
        )
        err = float(np.max(np.abs(np.asarray(tr.fti_deg) - np.asarray(fe_ref.fti_deg))))
        record("fe", f"stickjax {backend}", run_s, first - run_s, err, {"steps": int(tr.num_steps)})

    # the gradient the fit takes (diffrax reverse mode), for the ratio to the forward run
    def loss(k):
        m = eqx.tree_at(lambda m: m.springs.k_extensor_extension, fe, k)
        tr = sj.simulate(m, fe_cmd, t1_ms=T_END_MS, rtol=TOL, atol=TOL, backend="diffrax")
        return jnp.mean(jnp.square(tr.fti_deg))

    grad = eqx.filter_jit(jax.grad(loss))
    k0 = jnp.asarray(float(fe.springs.k_extensor_extension))
    run_s, first, _ = timed(lambda: grad(k0), args.repeats)
    record("fe", "stickjax diffrax grad", run_s, first - run_s, float("nan"), {})

    # CVODE on the numba reference right-hand side
    from sksundae.cvode import CVODE

    p = pack(leg)
    cmd = np.asarray([1.0, 0.0, 0.0, 0.2095, 0.1000])
    y0 = np.asarray(ravel_pytree(leg.initial_state())[0])

    def f(t, y, yp):
        rhs(t, y, p, cmd, yp)

    f(0.0, y0, np.empty_like(y0))  # compile numba
    for method in ("BDF", "Adams"):
        runs, r = [], None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            r = CVODE(f, method=method, rtol=TOL, atol=TOL, max_num_steps=10**7).solve(ts, y0)
            runs.append(time.perf_counter() - t0)
        assert r is not None
        err = float(np.max(np.abs(angles_from_flat(leg, np.asarray(r.y)) - ref_angles)))
        record("leg", f"cvode {method}", float(np.median(runs)), 0.0, err, {"success": bool(r.success)})

    by = {(r["system"], r["tool"]): r["run_s"] for r in rows}
    summary = {
        "leg_lean_s": by[("leg", "stickjax lean")],
        "leg_diffrax_s": by[("leg", "stickjax diffrax")],
        "leg_speedup_lean_vs_diffrax": by[("leg", "stickjax diffrax")] / by[("leg", "stickjax lean")],
        "fe_speedup_lean_vs_diffrax": by[("fe", "stickjax diffrax")] / by[("fe", "stickjax lean")],
        "leg_lean_vs_cvode_bdf": by[("leg", "cvode BDF")] / by[("leg", "stickjax lean")],
        "leg_numba_s": by[("leg", "stickjax numba")],
        "leg_speedup_numba_vs_lean": by[("leg", "stickjax lean")] / by[("leg", "stickjax numba")],
        "fe_speedup_numba_vs_lean": by[("fe", "stickjax lean")] / by[("fe", "stickjax numba")],
        "leg_numba_vs_cvode_adams": by[("leg", "cvode Adams")] / by[("leg", "stickjax numba")],
        "leg_numba_vs_cvode_bdf": by[("leg", "cvode BDF")] / by[("leg", "stickjax numba")],
        "fe_grad_over_lean_forward": by[("fe", "stickjax diffrax grad")] / by[("fe", "stickjax lean")],
        "fe_grad_over_diffrax_forward": by[("fe", "stickjax diffrax grad")] / by[("fe", "stickjax diffrax")],
        "goal_s": GOAL_S,
        "goal_met": by[("leg", "stickjax lean")] <= GOAL_S,
        "goal_met_numba": by[("leg", "stickjax numba")] <= GOAL_S,
        "goal_ratio_vs_cvode_adams": GOAL_RATIO_ADAMS,
        "goal_ratio_met_numba": by[("leg", "cvode Adams")] / by[("leg", "stickjax numba")] >= GOAL_RATIO_ADAMS,
    }
    out = {
        "benchmark": "lean_cpu_9s",
        "t_end_ms": T_END_MS,
        "tol": TOL,
        "reference": {"method": "dopri8", "tol": 1e-11},
        "machine": machine_info(),
        "versions_reference": {k: _version(k) for k in ("scikit-sundae", "numba")},
        "summary": summary,
        "rows": rows,
    }
    write_json(args.out, out, announce=True)
    print(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
