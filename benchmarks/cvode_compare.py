"""Work–precision of stickjax against SUNDIALS CVODE (scikit-sundae) and SciPy ``solve_ivp`` on
the paper's workload: 9 s of the full leg (calibrated, ``configs/params/leg.toml``), forward
stepping, saved every 1 ms, float64, on this CPU.

CVODE and SciPy integrate the numba reference right-hand side of ``reference_rhs.py`` (checked
against stickjax's vector field to 1e-10 by ``tests/test_reference_rhs.py``); stickjax
integrates its own JAX vector field. Error = max over the run of |Δα|, |Δβ|, |Δγ| (deg) against
a reference run (Dopri8 at rtol = atol = 1e-11). Time = wall time of one solve after
compilation (stickjax: median of ``--repeats``; numba is compiled before timing).

Run: ``python benchmarks/cvode_compare.py --out benchmarks/results/cvode_cpu.json`` (part of
``make bench``; a few minutes). Writes the JSON and ``cvode_work_precision.png``.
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
from reference_rhs import pack, rhs  # noqa: E402
from solvers import _version, machine_info, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
T_END_MS = 9000.0
PAPER_S = 15.0  # the paper's C/CVODE program for this workload


def flat_states(traj) -> np.ndarray:
    """A trajectory's states as one flat array per saved time, ``[time, 59]``."""
    from jax.flatten_util import ravel_pytree

    return np.asarray(jax.vmap(lambda y: ravel_pytree(y)[0])(traj.ys))


def reference_angles(leg, commands) -> tuple[np.ndarray, int]:
    """α, β, γ (deg) of the reference run (Dopri8 at rtol = atol = 1e-11), and its steps."""
    import stickjax as sj
    from stickjax.solve.settings import SOLVERS

    ref = sj.simulate(leg, commands, t1_ms=T_END_MS, solver=SOLVERS["dopri8"](), rtol=1e-11, atol=1e-11)
    return angles_from_flat(leg, flat_states(ref)), int(ref.num_steps)


def angles_from_flat(leg, y: np.ndarray) -> np.ndarray:
    """[3, time] α, β, γ (deg) from flat states ``y[time, 59]``."""
    c = leg.coupling
    alpha = float(c.alpha_gain) * np.rad2deg(y[:, 17]) + float(c.alpha_offset_deg)
    beta = float(c.beta_gain) * np.rad2deg(y[:, 19 + 17]) + float(c.beta_offset_deg)
    return np.stack([alpha, beta, np.rad2deg(y[:, 38 + 17])])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/cvode_cpu.json"))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    from jax.flatten_util import ravel_pytree
    from scipy.integrate import solve_ivp
    from sksundae.cvode import CVODE

    import stickjax as sj
    from stickjax.model.leg import LegCommands
    from stickjax.solve.settings import SOLVERS

    leg, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    commands = LegCommands.forward()
    cmd = np.asarray([1.0, 0.0, 0.0, 0.2095, 0.1000])
    p = pack(leg)
    y0 = np.asarray(ravel_pytree(leg.initial_state())[0])
    ts = np.arange(0.0, T_END_MS + 0.5, 1.0)

    ref_angles, ref_steps = reference_angles(leg, commands)
    rows = []

    def record(tool, method, tol, seconds, y, extra):
        err = np.max(np.abs(angles_from_flat(leg, y) - ref_angles), axis=1)
        row = {"tool": tool, "method": method, "tol": tol, "run_s": seconds, "max_err_deg": err.tolist(), **extra}
        row["max_err_deg_all"] = float(err.max())
        rows.append(row)
        print(f"{tool:9s} {method:7s} {tol:7.0e}: {seconds:7.3f} s  err {err.max():.2e}°  {extra}", flush=True)

    # stickjax
    for name, tol in [
        ("tsit5", 1e-4),
        ("tsit5", 1e-5),
        ("tsit5", 1e-6),
        ("tsit5", 1e-7),
        ("tsit5", 1e-8),
        ("dopri5", 1e-6),
        ("tsit5_unrolled", 1e-6),
        ("tsit5_unrolled", 1e-7),
        ("tsit5_unrolled", 1e-8),
        ("dopri8", 1e-6),
        ("dopri8", 1e-8),
    ]:
        solver = SOLVERS[name]()

        def go(solver=solver, tol=tol):
            tr = sj.simulate(leg, commands, t1_ms=T_END_MS, solver=solver, rtol=tol, atol=tol, backend="diffrax")
            jax.block_until_ready(tr.ys)
            return tr

        tr = go()  # compile
        runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            tr = go()
            runs.append(time.perf_counter() - t0)
        record("stickjax", name, tol, float(np.median(runs)), flat_states(tr), {"steps": int(tr.num_steps)})

    # CVODE (scikit-sundae) on the numba right-hand side
    def f(t, y, yp):
        rhs(t, y, p, cmd, yp)

    f(0.0, y0, np.empty_like(y0))  # compile numba
    for method, tols in [("BDF", [1e-4, 1e-5, 1e-6, 1e-7, 1e-8]), ("Adams", [1e-5, 1e-6, 1e-7, 1e-8])]:
        for tol in tols:
            solver = CVODE(f, method=method, rtol=tol, atol=tol, max_num_steps=10**7)
            t0 = time.perf_counter()
            r = solver.solve(ts, y0)
            seconds = time.perf_counter() - t0
            if not r.success:
                print(f"CVODE {method} {tol}: failed: {r.message}")
                continue
            record("cvode", method, tol, seconds, np.asarray(r.y), {})

    # SciPy solve_ivp
    def g(t, y):
        d = np.empty(59)
        rhs(t, y, p, cmd, d)
        return d

    for method, tols in [("LSODA", [1e-5, 1e-6, 1e-7]), ("BDF", [1e-5, 1e-6]), ("Radau", [1e-5, 1e-6])]:
        for tol in tols:
            t0 = time.perf_counter()
            r = solve_ivp(g, (0.0, T_END_MS), y0, method=method, rtol=tol, atol=tol, t_eval=ts)
            seconds = time.perf_counter() - t0
            if not r.success:
                print(f"solve_ivp {method} {tol}: failed: {r.message}")
                continue
            record("solve_ivp", method, tol, seconds, r.y.T, {"nfev": int(r.nfev)})

    out = {
        "benchmark": "leg_9s_work_precision",
        "t_end_ms": T_END_MS,
        "params": "configs/params/leg.toml",
        "reference": {"tool": "stickjax", "method": "dopri8", "tol": 1e-11, "steps": ref_steps},
        "paper_s": PAPER_S,
        "machine": machine_info(),
        "versions_reference": {k: _version(k) for k in ("scikit-sundae", "scipy", "numba")},
        "rows": rows,
    }
    write_json(args.out, out)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5), constrained_layout=True)
    for (tool, method), marker in zip(sorted({(r["tool"], r["method"]) for r in rows}), "osD^v<>ph*"):
        sel = [r for r in rows if r["tool"] == tool and r["method"] == method]
        ax.loglog(
            [r["run_s"] for r in sel], [r["max_err_deg_all"] for r in sel], marker=marker, label=f"{tool} {method}"
        )
    ax.axvline(PAPER_S, color="0.5", ls="--", lw=1)
    ax.text(PAPER_S, ax.get_ylim()[1], " paper (C/CVODE)", va="top", fontsize=8, color="0.4")
    ax.set_xlabel("wall time for 9 s of the leg (s, this CPU, after compilation)")
    ax.set_ylabel("max error of α, β, γ (deg)")
    ax.legend(fontsize=8)
    ax.set_title("Work–precision, full leg, 9 s simulated")
    fig.savefig(Path(args.out).with_name("cvode_work_precision.png"), dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
