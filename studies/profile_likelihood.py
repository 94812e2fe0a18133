"""Laplace intervals against profile likelihoods, for a few key parameters of the default fit.

For each parameter P named by ``--params`` the loss of ``configs/fit_fti.toml`` (the joint NLL
plus priors, on the recorded flat trial-legs) is profiled: P is held at ``x̂ · exp(z · SE)``
(in its free coordinate, SE the Laplace standard error of ``studies/results/fit_fti/fit.json``)
for each ``z`` of ``--z``, and every other trained value is re-optimised by L-BFGS
(``optax.lbfgs``, ``--iterations``). The recorded fit stopped at its step budget, so the
optimum is first refined by L-BFGS over every trained value (``--refine-iterations``), and the
profiles are taken around the refined point (the record's SE kept as the unit of z). The Laplace approximation predicts the rise of the
loss above the optimum as ``z²/2``; the profile's 90 % interval is where the rise stays below
``χ²₁(0.90)/2 = 1.353``, reached by the Laplace interval's ends at ``z = ±1.645``.

Writes ``studies/results/profile_likelihood.json`` and ``.png``. On the CPU each profile point
takes a few minutes (``--workers`` processes, one per parameter). Needs the recorded data.

    python studies/profile_likelihood.py
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "configs" / "fit_fti.toml"
RECORD = ROOT / "studies" / "results" / "fit_fti" / "fit.json"
OUT = ROOT / "studies" / "results" / "profile_likelihood.json"
CHI2_1_90 = 2.705543454095404  # χ²₁ quantile at 0.90
DEFAULT_PARAMS = ("springs.k_extensor_extension", "joint.viscosity_b_v_g_per_s")
DEFAULT_Z = (-1.645, -0.8, 0.8, 1.645)


def _problem():
    """``(value_and_grad, value, free_hat, constraints, record)`` of the default fit's loss."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from stickjax.app.fit_job import data_available, likelihood_data, load_trial_legs
    from stickjax.fit.joint import LEVEL, joint_loss_function
    from stickjax.io.job_files import load_fit_job

    job = load_fit_job(CFG)
    if not data_available(job.data_root):
        raise SystemExit("profile_likelihood: the recorded data are needed (set STICKJAX_DATA)")
    record = json.loads(RECORD.read_text())
    model, _ = job.load_model()
    data = likelihood_data(load_trial_legs(job.fit, job.data_root), job.options)
    loss, _, _ = joint_loss_function(job.subject(model), data, job.spec, job.options)
    free_hat = {p: c.to_free(jnp.asarray(record["shared"][p])) for p, c in job.spec.shared.items()}
    free_hat[LEVEL] = job.spec.per_trial[LEVEL].to_free(jnp.asarray(record["per_trial"][LEVEL]))
    value = jax.jit(lambda free: loss(free)[0])
    return value, free_hat, {**job.spec.shared, **job.spec.per_trial}, record


def _lbfgs(value, x0: dict, iterations: int) -> tuple[dict, float, list[float]]:
    """``iterations`` of ``optax.lbfgs`` (zoom line search) on ``value`` from ``x0``; the best
    point seen, its value and the value history."""
    import jax
    import optax

    opt = optax.lbfgs()
    value_and_grad = jax.jit(jax.value_and_grad(value))
    x, state = x0, opt.init(x0)
    best_x, best, history = x0, float(value(x0)), []
    history.append(best)
    for _ in range(iterations):
        v, g = value_and_grad(x)
        if not np.isfinite(float(v)):
            break
        if float(v) < best:
            best_x, best = x, float(v)
        updates, state = opt.update(g, state, x, value=v, grad=g, value_fn=value)
        x = optax.apply_updates(x, updates)
        history.append(float(v))
    v = float(value(x))
    if np.isfinite(v) and v < best:
        best_x, best = x, v
    history.append(v)
    return best_x, best, history


def refine(iterations: int) -> dict:
    """The recorded optimum re-optimised over every trained value (the fit stopped at its step
    budget); the profiles start from here."""
    value, free_hat, _, record = _problem()
    t0 = time.perf_counter()
    x, best, history = _lbfgs(value, free_hat, iterations)
    return {
        "recorded_loss": float(value(free_hat)),
        "refined_loss": best,
        "history": history,
        "free": {k: np.asarray(v).tolist() for k, v in x.items()},
        "wall_time_s": time.perf_counter() - t0,
    }


def profile(param: str, zs: list[float], iterations: int, start: dict) -> dict:
    """The profile of one parameter around ``start`` (free coordinates): per z, the loss rise
    with the others re-optimised and with the others held."""
    import jax.numpy as jnp

    value, _, constraints, record = _problem()
    x0 = {k: jnp.asarray(v) for k, v in start["free"].items()}
    l_min = start["refined_loss"]
    se_free = record["uncertainty"]["values"][param]["se_free"]
    others0 = {k: v for k, v in x0.items() if k != param}
    rows = []
    for z in zs:
        t0 = time.perf_counter()
        fixed = x0[param] + z * se_free
        fn = lambda o, fixed=fixed: value({**o, param: fixed})  # noqa: E731
        _, best, history = _lbfgs(fn, others0, iterations)
        rows.append(
            {
                "z": z,
                "value": float(constraints[param].from_free(fixed)),
                "laplace_rise": 0.5 * z * z,
                "profile_rise": best - l_min,
                "conditional_rise": history[0] - l_min,
                "history": history,
                "wall_time_s": time.perf_counter() - t0,
            }
        )
        print(f"{param} z={z:+.3f}: profile rise {best - l_min:.3f} (Laplace {0.5 * z * z:.3f}, "
              f"others held {history[0] - l_min:.3f})", flush=True)  # fmt: skip
    return {"param": param, "optimum_free": start["free"][param], "se_free": se_free,
            "coordinate": record["uncertainty"]["values"][param]["coordinate"], "points": rows}  # fmt: skip


def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    profiles = result["profiles"]
    fig, axes = plt.subplots(1, len(profiles), figsize=(4.2 * len(profiles), 3.6), constrained_layout=True)
    for ax, prof in zip(np.atleast_1d(axes), profiles):
        pts = sorted(prof["points"], key=lambda r: r["z"])
        z = np.array([0.0] + [r["z"] for r in pts])
        order = np.argsort(z)
        rise = np.array([0.0] + [r["profile_rise"] for r in pts])[order]
        cond = np.array([0.0] + [r["conditional_rise"] for r in pts])[order]
        zz = np.linspace(z.min(), z.max(), 100)
        ax.plot(zz, 0.5 * zz**2, "k--", lw=1, label="Laplace z²/2")
        ax.plot(z[order], rise, "o-", label="profile (others re-optimised)")
        ax.plot(z[order], cond, "s:", color="0.5", label="others held at the optimum")
        ax.axhline(CHI2_1_90 / 2, color="tab:red", lw=0.8)
        ax.set_xlabel(f"z = Δ({prof['coordinate']}) / SE")
        ax.set_ylabel("loss rise above the optimum")
        ax.set_title(prof["param"], fontsize=9)
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--params", nargs="+", default=list(DEFAULT_PARAMS))
    ap.add_argument("--z", nargs="+", type=float, default=list(DEFAULT_Z))
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--refine-iterations", type=int, default=15)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    t0 = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(max_workers=1) as pool:
        start = pool.submit(refine, args.refine_iterations).result()
    print(f"refined optimum: loss {start['recorded_loss']:.3f} -> {start['refined_loss']:.3f}", flush=True)
    n = len(args.params)
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers) as pool:
        profiles = list(pool.map(profile, args.params, [args.z] * n, [args.iterations] * n, [start] * n))
    result = {
        "study": "profile_likelihood",
        "config": str(CFG.relative_to(ROOT)),
        "record": str(RECORD.relative_to(ROOT)),
        "threshold_rise_90": CHI2_1_90 / 2,
        "optimizer": f"optax.lbfgs: {args.refine_iterations} iterations to refine, {args.iterations} per profile point",
        "refine": start,
        "profiles": profiles,
        "wall_time_s": time.perf_counter() - t0,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(out)
    figure(result, out.with_suffix(".png"))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
