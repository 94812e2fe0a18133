"""Laplace intervals against profile likelihoods, for the published values and τ_h,max of the
default fit.

For each parameter P named by ``--params`` the loss of ``configs/fit_fti.toml`` (the joint NLL
plus priors, on the recorded flat trial-legs) is profiled: P is held at ``x̂ · exp(z · SE)``
(in its free coordinate, SE the Laplace standard error of ``studies/results/fit_fti/fit.json``)
for each ``z`` of ``--z``, and every other trained value is re-optimised by the job's own
Levenberg–Marquardt (``stickjax.fit.least_squares``, its tolerances, Jacobian and step budget
``--steps``) from the optimum, so each point says whether it converged. The optimum itself is
first re-optimised the same way over every trained value (``--refine-steps``), and the profiles
are taken around that point. The Laplace approximation predicts the rise of the loss above the
optimum as ``z²/2``; the profile's 90 % interval is where the rise stays below
``χ²₁(0.90)/2 = 1.353``, read here by linear interpolation between the profile points (an end
that the sampled z do not reach is reported as beyond the last one).

Writes ``studies/results/profile_likelihood.json`` and ``.png`` (with the git commit). The runs
go through the numba backend by default (``--backend``; the least squares' central differences
take forward runs only). Needs the recorded data.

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

from stickjax.fit.profile import CHI2_1_90

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "configs" / "fit_fti.toml"
RECORD = ROOT / "studies" / "results" / "fit_fti" / "fit.json"
OUT = ROOT / "studies" / "results" / "profile_likelihood.json"
#: the five published values the FE fit trains, and the CPG's slow time constant (issue 32, item 6)
DEFAULT_PARAMS = (
    "springs.k_extensor_extension", "springs.k_flexor_extension", "springs.k_extensor_flexion",
    "springs.k_flexor_flexion", "joint.viscosity_b_v_g_per_s", "cpg.tau_h_max_ms",
)  # fmt: skip
DEFAULT_Z = (-1.645, -0.8, 0.8, 1.645)


def _problem(backend: str):
    """``(value, free_hat, constraints, record, args, static, options)`` of the default fit's
    loss: ``value(free)`` its loss, ``args`` and ``static`` its residuals' (LM's) inputs."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from stickjax.app.fit_job import data_available, likelihood_data, load_trial_legs
    from stickjax.fit.joint import LEVEL, joint_loss_function, least_squares_static
    from stickjax.io.job_files import load_fit_job

    job = load_fit_job(CFG, [f'solver.backend="{backend}"'])
    if not data_available(job.data_root):
        raise SystemExit("profile_likelihood: the recorded data are needed (set STICKJAX_DATA)")
    record = json.loads(RECORD.read_text())
    model, _ = job.load_model()
    data = likelihood_data(load_trial_legs(job.fit, job.data_root), job.options)
    loss, args, _ = joint_loss_function(job.subject(model), data, job.spec, job.options)
    free_hat = {p: c.to_free(jnp.asarray(record["shared"][p])) for p, c in job.spec.shared.items()}
    free_hat[LEVEL] = job.spec.per_trial[LEVEL].to_free(jnp.asarray(record["per_trial"][LEVEL]))
    value = jax.jit(lambda free: loss(free)[0])
    static = least_squares_static(job.spec, job.options, data)
    return value, free_hat, {**job.spec.shared, **job.spec.per_trial}, record, args, static, job.options


def _lm(residuals, x0: dict, args, static, options, steps: int) -> dict:
    """The job's Levenberg–Marquardt from ``x0`` (one start): its end point, loss, exit flag,
    steps and the gradient norm there."""
    import jax.numpy as jnp

    from stickjax.fit.least_squares import least_squares

    d = least_squares(
        residuals, {k: jnp.asarray(v)[None] for k, v in x0.items()}, args, static, max_steps=steps,
        rtol=options.lm_rtol, atol=options.lm_atol, jacobian=options.lm_jacobian, fd_step=options.lm_fd_step,
        progress=False,
    )  # fmt: skip
    return {
        "free": {k: np.asarray(v)[0] for k, v in d.state["best_free"].items()},
        "loss": float(np.asarray(d.state["best_loss"])[0]),
        "exit_flag": d.state["exit_flags"][0],
        "steps": int(d.state["steps_per_start"][0]),
        "grad_norm_free": float(d.state["grad_norm_free"][0]),
    }


def refine(steps: int, backend: str) -> dict:
    """The recorded optimum re-optimised over every trained value; the profiles start here."""
    from stickjax.fit.joint import joint_start_residuals

    value, free_hat, _, _, args, static, options = _problem(backend)
    t0 = time.perf_counter()
    end = _lm(joint_start_residuals, free_hat, args, static, options, steps)
    return {
        "recorded_loss": float(value(free_hat)),
        "refined_loss": end["loss"],
        "exit_flag": end["exit_flag"],
        "steps": end["steps"],
        "grad_norm_free": end["grad_norm_free"],
        "free": {k: np.asarray(v).tolist() for k, v in end["free"].items()},
        "wall_time_s": time.perf_counter() - t0,
    }


def profile(param: str, zs: list[float], steps: int, start: dict, backend: str) -> dict:
    """The profile of one parameter around ``start`` (free coordinates): per z, the loss rise
    with the others re-optimised (and whether they converged) and with the others held."""
    import jax.numpy as jnp

    from stickjax.fit.joint import joint_start_residuals
    from stickjax.fit.profile import interval_90, pinned_residuals

    value, _, constraints, record, args, static, options = _problem(backend)
    x0 = {k: jnp.asarray(v) for k, v in start["free"].items()}
    l_min = start["refined_loss"]
    se_free = record["uncertainty"]["values"][param]["se_free"]
    others0 = {k: v for k, v in x0.items() if k != param}
    rows = []
    for z in zs:
        t0 = time.perf_counter()
        fixed = x0[param] + z * se_free
        held = float(value({**others0, param: fixed}))
        end = _lm(pinned_residuals, others0, (args, fixed), (static, param, joint_start_residuals), options, steps)
        rows.append({
            "z": z, "value": float(constraints[param].from_free(fixed)), "laplace_rise": 0.5 * z * z,
            "profile_rise": end["loss"] - l_min, "conditional_rise": held - l_min, "exit_flag": end["exit_flag"],
            "steps": end["steps"], "grad_norm_free": end["grad_norm_free"], "wall_time_s": time.perf_counter() - t0,
        })  # fmt: skip
        print(f"{param} z={z:+.3f}: profile rise {end['loss'] - l_min:.3f} ({end['exit_flag']}, {end['steps']} steps; "
              f"Laplace {0.5 * z * z:.3f}, others held {held - l_min:.3f})", flush=True)  # fmt: skip
    optimum = float(constraints[param].from_free(x0[param]))
    laplace = record["uncertainty"]["values"][param]
    return {"param": param, "optimum": optimum, "optimum_free": start["free"][param], "se_free": se_free,
            "coordinate": laplace["coordinate"], "laplace_interval_90": laplace["interval_90"],
            "profile_interval_90": interval_90(optimum, rows), "points": rows}  # fmt: skip


def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    profiles = result["profiles"]
    cols = min(3, len(profiles))
    rows_ = -(-len(profiles) // cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(4.2 * cols, 3.4 * rows_), constrained_layout=True, squeeze=False)
    for ax in axes.ravel()[len(profiles) :]:
        ax.set_visible(False)
    for ax, prof in zip(axes.ravel(), profiles):
        pts = sorted(prof["points"], key=lambda r: r["z"])
        z = np.array([0.0] + [r["z"] for r in pts])
        order = np.argsort(z)
        rise = np.array([0.0] + [r["profile_rise"] for r in pts])[order]
        cond = np.array([0.0] + [r["conditional_rise"] for r in pts])[order]
        zz = np.linspace(z.min(), z.max(), 100)
        ax.plot(zz, 0.5 * zz**2, "k--", lw=1, label="Laplace z²/2")
        ax.plot(z[order], rise, "o-", label="profile (others re-optimised)")
        stopped = [r for r in pts if r.get("exit_flag", "converged") != "converged"]
        if stopped:
            ax.plot([r["z"] for r in stopped], [r["profile_rise"] for r in stopped], "rx", ms=9,
                    label="not converged (step budget)")  # fmt: skip
        ax.plot(z[order], cond, "s:", color="0.5", label="others held at the optimum")
        ax.axhline(CHI2_1_90 / 2, color="tab:red", lw=0.8)
        ax.set_xlabel(f"z = Δ({prof['coordinate']}) / SE")
        ax.set_ylabel("loss rise above the optimum")
        ax.set_title(prof["param"], fontsize=9)
    axes.ravel()[0].legend(fontsize=7)
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--params", nargs="+", default=list(DEFAULT_PARAMS))
    ap.add_argument("--z", nargs="+", type=float, default=list(DEFAULT_Z))
    ap.add_argument("--steps", type=int, default=40, help="each profile point's LM step budget")
    ap.add_argument("--refine-steps", type=int, default=40, help="the refined optimum's LM step budget")
    ap.add_argument("--backend", default="numba", help="the runs' backend (solver.backend of the job)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    from stickjax.app.records import git_state, versions, write_json

    commit = git_state(ROOT)  # the code that runs
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    t0 = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(max_workers=1) as pool:
        start = pool.submit(refine, args.refine_steps, args.backend).result()
    print(f"refined optimum: loss {start['recorded_loss']:.3f} -> {start['refined_loss']:.3f} "
          f"({start['exit_flag']}, {start['steps']} steps)", flush=True)  # fmt: skip
    n = len(args.params)
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers) as pool:
        profiles = list(pool.map(profile, args.params, [args.z] * n, [args.steps] * n, [start] * n, [args.backend] * n))
    result = {
        "study": "profile_likelihood",
        "config": str(CFG.relative_to(ROOT)),
        "record": str(RECORD.relative_to(ROOT)),
        "threshold_rise_90": CHI2_1_90 / 2,
        "optimizer": f"the job's Levenberg-Marquardt: {args.refine_steps} steps to refine, {args.steps} per profile "
        f"point; backend {args.backend}",
        "refine": start,
        "profiles": profiles,
        "wall_time_s": time.perf_counter() - t0,
        "versions": versions(),
        **commit,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, result)
    figure(result, out.with_suffix(".png"))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
