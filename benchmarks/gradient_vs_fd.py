"""Cost of one gradient of a fit loss w.r.t. five FE parameters: stickjax reverse mode against
central finite differences with CVODE (scikit-sundae, BDF and Adams) on the numba reference
right-hand side, at matched accuracy (issue 6, item 4).

Loss: mean squared difference (deg²) between the FTi angle γ(t) and a reference trajectory
(the same model with all five parameters 2 % higher) over 2–5 s, sampled every 1 ms; isolated
FE system (``configs/params/fe.toml``), forward drives. Parameters: k_E (extension set),
k_F (flexion set), b_v, g_app5, g_app6. Accuracy of a gradient = max relative error of its
components against a reference gradient (stickjax reverse mode at rtol = atol = 1e-11).
Finite differences: central, relative step ``h`` (both 1e-3 and 1e-4 are tried), 10 solves.

Run: ``python benchmarks/gradient_vs_fd.py --out benchmarks/results/gradient_fd_cpu.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference_rhs import FE_OFFSETS, pack_system, rhs_fe  # noqa: E402
from solvers import _version, machine_info, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
T_END_MS, T_FROM_MS = 5000.0, 2000.0
NAMES = [
    "springs.k_extensor_extension",
    "springs.k_flexor_flexion",
    "joint.viscosity_b_v_g_per_s",
    "commands.g_app5_ns",
    "commands.g_app6_ns",
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/gradient_fd_cpu.json"))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    from jax.flatten_util import ravel_pytree
    from sksundae.cvode import CVODE

    import stickjax as sj
    from stickjax.fit import param_paths as paths

    model, _ = sj.load_params(ROOT / "configs/params/fe.toml")
    cmd = sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1000))
    subject = paths.Subject(model, cmd)
    base = {k: float(np.ravel(v)[0]) for k, v in paths.get_values(subject, NAMES).items()}
    theta0 = np.asarray([base[k] for k in NAMES])
    ts = np.arange(0.0, T_END_MS + 0.5, 1.0)
    keep = ts >= T_FROM_MS

    def gamma_jax(theta, tol):
        s = paths.set_values(subject, dict(zip(NAMES, theta)))
        tr = sj.simulate(s.model, s.commands, t1_ms=T_END_MS, rtol=tol, atol=tol, backend="diffrax")
        return tr.fti_deg

    target = np.asarray(gamma_jax(jnp.asarray(theta0 * 1.02), 1e-11))[keep]

    def loss_jax(theta, tol):
        return jnp.mean((gamma_jax(theta, tol)[keep] - target) ** 2)

    rows = []
    ref = None
    for tol in (1e-11, 1e-8, 1e-7, 1e-6):
        g = jax.jit(jax.grad(lambda th, tol=tol: loss_jax(th, tol)))
        th = jnp.asarray(theta0)
        jax.block_until_ready(g(th))  # compile
        runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            grad = np.asarray(jax.block_until_ready(g(th)))
            runs.append(time.perf_counter() - t0)
        if ref is None:
            ref = grad
        err = float(np.max(np.abs(grad - ref) / np.abs(ref)))
        f = jax.jit(lambda th, tol=tol: loss_jax(th, tol))
        jax.block_until_ready(f(th))
        t0 = time.perf_counter()
        jax.block_until_ready(f(th))
        fwd = time.perf_counter() - t0
        rows.append(
            {
                "tool": "stickjax reverse mode",
                "method": "tsit5",
                "tol": tol,
                "gradient_s": float(np.median(runs)),
                "forward_s": fwd,
                "max_rel_error": err,
                "gradient": grad.tolist(),
            }
        )
        print(rows[-1]["tool"], tol, rows[-1]["gradient_s"], err, flush=True)

    # CVODE central differences
    p0 = pack_system(model)
    y0 = np.asarray(ravel_pytree(model.initial_state())[0])

    def loss_cvode(theta, method, tol):
        p = p0.copy()
        for k in FE_OFFSETS:
            p[FE_OFFSETS[k]] = theta[NAMES.index(k)]
        g5, g6 = theta[3], theta[4]

        def f(t, y, yp):
            rhs_fe(t, y, p, g5, g6, yp)

        r = CVODE(f, method=method, rtol=tol, atol=tol, max_num_steps=10**7).solve(ts, y0)
        if not r.success:
            raise RuntimeError(r.message)
        gamma = np.rad2deg(np.asarray(r.y)[:, 17])
        return float(np.mean((gamma[keep] - target) ** 2))

    loss_cvode(theta0, "BDF", 1e-6)  # compile numba
    for method in ("BDF", "Adams"):
        for tol in (1e-6, 1e-8, 1e-10):
            for h in (1e-3, 1e-4):
                t0 = time.perf_counter()
                grad = np.empty(5)
                for i in range(5):
                    step = h * abs(theta0[i])
                    up, down = theta0.copy(), theta0.copy()
                    up[i] += step
                    down[i] -= step
                    grad[i] = (loss_cvode(up, method, tol) - loss_cvode(down, method, tol)) / (2 * step)
                seconds = time.perf_counter() - t0
                err = float(np.max(np.abs(grad - ref) / np.abs(ref)))
                rows.append(
                    {
                        "tool": "CVODE central differences",
                        "method": method,
                        "tol": tol,
                        "h_rel": h,
                        "gradient_s": seconds,
                        "max_rel_error": err,
                        "gradient": grad.tolist(),
                    }
                )
                print(rows[-1]["tool"], method, tol, h, seconds, err, flush=True)

    out = {
        "benchmark": "gradient_vs_finite_differences",
        "system": "isolated FE system, configs/params/fe.toml",
        "loss": "mean (gamma - gamma_ref)^2 over 2-5 s, gamma_ref at parameters x 1.02",
        "parameters": NAMES,
        "reference": "stickjax reverse mode, tsit5, rtol = atol = 1e-11",
        "machine": machine_info(),
        "versions_reference": {k: _version(k) for k in ("scikit-sundae", "numba")},
        "rows": rows,
    }
    write_json(args.out, out, announce=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
