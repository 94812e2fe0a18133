"""Gradient fitting against the tool a user would pick instead: CMA-ES (nevergrad).

Both minimise **the same joint loss** — the one ``stickjax fit configs/fit_fti.toml`` minimises:
the summed negative log-likelihood over the four flat trial-legs plus the priors — from the
same start (the job's start values, drive levels from the period search), for the same wall-time
budget, one after the other in one run on this machine:

* **least squares** (arm ``lm``): the job's Levenberg–Marquardt with the job's ``lm_jacobian``
  (central differences in the shipped config), one start, no screen;
* **stickjax gradients** (arm ``adam``): the job's own descent (Adam, the job's starts, learning
  rate and decay);
* **CMA-ES** (``nevergrad.optimizers.ParametrizedCMA``), in the same free coordinates, step size
  0.1 (the job's start spread), each generation's population evaluated as **one** ``vmap``-ed,
  jit-compiled batch of stickjax forward runs.

Compilation counts in both arms' wall time. Recorded: the best loss so far against wall time,
each arm's final best, the time CMA-ES took to reach its final best and the time the gradient
fit took to reach that same loss, and their ratio (the issue's goal: at least 5×). Writes
``benchmarks/results/cmaes_vs_gradient.json`` and ``.png``. Needs nevergrad
(``pip install nevergrad``) and the recorded data (``$STICKJAX_DATA``), or ``--synthetic``.
Run: ``make bench-cmaes`` (2 × the budget, default 2 × 240 s).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.flatten_util import ravel_pytree  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fit_sweep  # noqa: E402

from stickjax.app.fit_job import data_available, load_trial_legs, synthetic_reference  # noqa: E402
from stickjax.app.records import git_state  # noqa: E402
from stickjax.fit.descent import descend  # noqa: E402
from stickjax.fit.joint import LEVEL, joint_loss_function, joint_start_loss, joint_starts, levels_for_periods  # noqa: E402
from stickjax.fit.likelihood import trial_likelihood_data  # noqa: E402
from stickjax.io.job_files import load_fit_job  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def setup(synthetic: bool, sets: list[str] | None = None):
    job = load_fit_job(ROOT / "configs" / "fit_fti.toml", sets or [])
    model, _ = job.load_model()
    if data_available(job.data_root) and not synthetic:
        trials, source = load_trial_legs(job.fit, job.data_root), "recorded"
    else:
        trials, _, _ = synthetic_reference(job, model)
        source = "synthetic"
    data = [trial_likelihood_data(t, job.options.likelihood) for t in trials]
    subject = job.subject(model)
    _, args, static = joint_loss_function(subject, data, job.spec, job.options)
    levels, _ = levels_for_periods(
        subject, job.spec.per_trial[LEVEL], [float(d.targets.period_ms) for d in data], job.options
    )
    return job, subject, data, args, static, np.asarray(levels), source


def gradient_arm(job, subject, args, static, levels, budget_s: float, learning_rate: float | None = None):
    t0 = time.perf_counter()
    free0 = joint_starts(subject, job.spec, job.options, levels)
    curve = []
    best = [np.inf]

    def on_step(step, loss, aux, good):
        finite = np.asarray(loss)[np.asarray(good)]
        if finite.size:
            best[0] = min(best[0], float(np.min(finite)))
        curve.append((time.perf_counter() - t0, best[0]))

    o = job.options
    lr = learning_rate or o.learning_rate
    d = descend(
        joint_start_loss,
        free0,
        args,
        static,
        steps=100_000,
        learning_rate=lr,
        lr_decay=o.lr_decay,
        patience=o.patience,
        min_delta=o.min_delta,
        on_step=on_step,
        max_wall_s=budget_s,
    )
    return {
        "curve": curve,
        "steps": int(d.state["step"]),
        "n_starts": o.n_starts,
        "learning_rate": lr,
        "stopped": d.stopped,
    }


def lm_arm(job, subject, data, args, levels, max_steps: int):
    """The least-squares fitter (``[fit] method = "lm"``) from the same start as the other arms
    (the job's start, levels from the period search; one start, no screen), its best loss so far
    against wall time (compilation included) from its per-step times."""
    from stickjax.fit.joint import joint_start_residuals, least_squares_static
    from stickjax.fit.least_squares import least_squares

    t0 = time.perf_counter()
    one = dataclasses.replace(job.options, n_starts=1)
    free0 = joint_starts(subject, job.spec, one, levels)
    o = job.options
    static = least_squares_static(job.spec, o, data)  # the job's Jacobian
    d = least_squares(
        joint_start_residuals, free0, args, static, max_steps=max_steps, rtol=o.lm_rtol, atol=o.lm_atol,
        jacobian=o.lm_jacobian, fd_step=o.lm_fd_step,
    )  # fmt: skip
    curve, best = [], np.inf
    for row, t in zip(d.history, d.state["step_wall_s"]):
        if row[0] is not None:
            best = min(best, row[0])
        curve.append((t, best))
    return {
        "curve": curve,
        "steps": d.state["steps_per_start"][0],
        "exit_flag": d.state["exit_flags"][0],
        "jacobian": o.lm_jacobian,
        "fd_step": o.lm_fd_step if o.lm_jacobian == "central" else None,
        "grad_norm_free": d.state["grad_norm_free"][0],
        "wall_s": time.perf_counter() - t0,
    }


def cmaes_arm(job, subject, args, static, levels, budget_s: float, popsize: int, seed: int):
    import nevergrad as ng

    t0 = time.perf_counter()
    one = dataclasses.replace(job.options, n_starts=1)
    z0 = {p: v[0] for p, v in joint_starts(subject, job.spec, one, levels).items()}
    flat0, unravel = ravel_pytree(z0)
    batch = jax.jit(jax.vmap(lambda v: joint_start_loss(unravel(v), args, static)[0]))
    param = ng.p.Array(init=np.asarray(flat0)).set_mutation(sigma=job.options.start_spread)
    param.random_state.seed(seed)
    opt = ng.optimizers.ParametrizedCMA(popsize=popsize)(parametrization=param, budget=10**9)
    curve, best, generations, failed = [], np.inf, 0, 0
    while time.perf_counter() - t0 < budget_s:
        cands = [opt.ask() for _ in range(popsize)]
        values = np.asarray(batch(jnp.asarray(np.stack([c.value for c in cands]))))
        for c, v in zip(cands, values):
            if not np.isfinite(v):
                failed += 1
            opt.tell(c, float(v) if np.isfinite(v) else 1e12)
        finite = values[np.isfinite(values)]
        if finite.size:
            best = min(best, float(finite.min()))
        generations += 1
        curve.append((time.perf_counter() - t0, best))
    return {"curve": curve, "generations": generations, "popsize": popsize, "failed_evaluations": failed}


def time_to_reach(curve, level: float) -> float | None:
    for t, b in curve:
        if b <= level:
            return t
    return None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--budget-s", type=float, default=240.0, help="wall time of each arm (s)")
    parser.add_argument("--popsize", type=int, default=8, help="CMA-ES population (one vmapped batch)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--synthetic", action="store_true", help="use the job's synthetic reference")
    parser.add_argument("--learning-rate", type=float, default=None, help="override the job's Adam learning rate")
    parser.add_argument("--gradient-only", action="store_true", help="run only the gradient arm (print its curve)")
    parser.add_argument("--arms", default="lm,adam,cmaes", help="which arms to run, of lm, adam and cmaes")
    parser.add_argument("--lm-steps", type=int, default=40, help="the least-squares arm's step budget")
    parser.add_argument(
        "--set", dest="sets", action="append", default=[],
        help="a job override for both arms, as in `stickjax fit --set` (say 'solver.backend=\"numba\"')",
    )  # fmt: skip
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "cmaes_vs_gradient.json"))
    a = parser.parse_args(argv)
    try:
        import nevergrad  # noqa: F401
    except ImportError:
        print("cmaes_vs_gradient: needs nevergrad (pip install nevergrad)", file=sys.stderr)
        return 2
    commit = git_state(ROOT)  # the code that runs, read before the arms (they take minutes)
    arms = set(a.arms.split(","))
    job, subject, data, args, static, levels, source = setup(a.synthetic, a.sets)
    lm = None
    if "lm" in arms and not a.gradient_only:
        lm = lm_arm(job, subject, data, args, levels, a.lm_steps)
        print("lm:", lm["steps"], "steps,", lm["exit_flag"], ", best", lm["curve"][-1][1], flush=True)
    grad = {"curve": [], "steps": 0, "skipped": True}
    if "adam" in arms or a.gradient_only:
        grad = gradient_arm(job, subject, args, static, levels, a.budget_s, a.learning_rate)
        print("gradient:", grad["steps"], "steps, best", grad["curve"][-1][1], flush=True)
    if a.gradient_only:
        print(json.dumps(grad["curve"]))
        return 0
    cma = cmaes_arm(job, subject, args, static, levels, a.budget_s, a.popsize, a.seed)
    print("cma-es:", cma["generations"], "generations, best", cma["curve"][-1][1], flush=True)
    cma_final = cma["curve"][-1][1]
    cma_reached = time_to_reach(cma["curve"], cma_final)
    grad_reached = time_to_reach(grad["curve"], cma_final)
    lm_reached = None if lm is None else time_to_reach(lm["curve"], cma_final)
    record = {
        "benchmark": "benchmarks/cmaes_vs_gradient.py",
        "date": datetime.date.today().isoformat(),
        "machine": fit_sweep.machine_info(),
        "nevergrad": nevergrad.__version__,
        "loss": "joint NLL + priors of configs/fit_fti.toml",
        "job_overrides": a.sets,
        "solver_backend": job.options.run.backend,
        "data": source,
        "trials": [d.label for d in data],
        "n_free": int(
            ravel_pytree(
                {
                    p: v[0]
                    for p, v in joint_starts(
                        subject, job.spec, dataclasses.replace(job.options, n_starts=1), levels
                    ).items()
                }
            )[0].size
        ),
        "budget_s_each": a.budget_s,
        "lm": lm,
        "gradient": grad,
        "cmaes": cma,
        "final_best": {
            "lm": None if lm is None else lm["curve"][-1][1],
            "gradient": grad["curve"][-1][1] if grad["curve"] else None,
            "cmaes": cma_final,
        },
        "cmaes_time_to_its_final_s": cma_reached,
        "gradient_time_to_cmaes_final_s": grad_reached,
        "adam_speedup_to_cmaes_final": None
        if grad_reached is None or cma_reached is None
        else cma_reached / grad_reached,
        "lm_time_to_cmaes_final_s": lm_reached,
        # the job's fitter (lm) against CMA-ES: the goal is at least 5x
        "speedup_to_cmaes_final": None if lm_reached is None or cma_reached is None else cma_reached / lm_reached,
        "goal_5x_met": lm_reached is not None and cma_reached is not None and cma_reached / lm_reached >= 5.0,
        **commit,
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4), constrained_layout=True)
    for name, arm, color in (
        ("stickjax least squares (LM, 1 start)", lm, "tab:green"),
        ("stickjax gradients (Adam)", None if grad.get("skipped") else grad, "tab:red"),
        (f"CMA-ES (nevergrad, pop {a.popsize})", cma, "tab:blue"),
    ):
        if arm is None:
            continue
        t, b = np.asarray(arm["curve"]).T
        ax.plot(t, b, color=color, label=name)
    ax.axhline(cma_final, color="tab:blue", ls=":", lw=1)
    ax.set_yscale("log")
    ax.set_xlabel("wall time (s), compilation included")
    ax.set_ylabel("best joint loss so far")
    ax.set_title(f"same joint loss, {record['n_free']} free values, {source} data", fontsize=9)
    ax.legend(fontsize=8)
    fig.savefig(out.with_suffix(".png"), dpi=110)
    print(
        json.dumps(
            {
                k: record[k]
                for k in (
                    "final_best",
                    "cmaes_time_to_its_final_s",
                    "gradient_time_to_cmaes_final_s",
                    "lm_time_to_cmaes_final_s",
                    "speedup_to_cmaes_final",
                )
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
