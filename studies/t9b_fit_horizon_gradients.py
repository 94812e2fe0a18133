"""T9b: reverse-mode gradients of the fit loss on the fit job's own adaptive horizon against
central finite differences, with the finite differences' noise floor measured.

The loss is the one ``stickjax fit configs/fit_fti.toml`` minimises: the joint negative
log-likelihood over its four trial-legs plus the priors
(:func:`stickjax.fit.joint.joint_loss_function`: 6.5 s simulated, 2 s transient, Tsit5 at
rtol = atol = 1e-6), against the job's synthetic reference (``[synthetic]``, so the study runs
without the recorded data), at the job's start values and the synthetic drive levels, in the
free coordinates the fit trains.

For each trained parameter it reports the reverse-mode derivative and central differences at
several steps ``h``, both at the job's tolerance and at rtol = atol = 1e-10. The noise floor of
the differences at a tolerance is their spread over ``h`` (max − min over the steps, relative
to the derivative): a discrepancy below it cannot be resolved. Writes
``studies/results/t9b_fit_horizon_gradients.json``. Run: ``make t9b`` (about 3 minutes on 2 CPU cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from jax.flatten_util import ravel_pytree  # noqa: E402

from stickjax.app.fit_job import synthetic_reference  # noqa: E402
from stickjax.app.records import git_state, versions, write_json  # noqa: E402
from stickjax.fit.joint import joint_loss_function, joint_starts  # noqa: E402
from stickjax.fit.likelihood import trial_likelihood_data  # noqa: E402
from stickjax.io.job_files import load_fit_job  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STEPS = {"job": (1e-2, 3e-3, 1e-3, 3e-4), "tight": (1e-4, 3e-5, 1e-5, 3e-6)}


def fit_loss(tol: float | None = None):
    """``(loss(flat free) -> float, grad(flat) -> array, flat start, names)`` of the fit job,
    at its own tolerance or at ``tol``."""
    job = load_fit_job(ROOT / "configs" / "fit_fti.toml")
    model, _ = job.load_model()
    trials, _, truth = synthetic_reference(job, model)
    options = job.options
    if tol is not None:
        run = dataclasses.replace(options.run, rtol=tol, atol=tol, max_steps=2_000_000)
        options = dataclasses.replace(options, run=run)
    data = [trial_likelihood_data(t, options.likelihood) for t in trials]
    subject = job.subject(model)
    loss, _, _ = joint_loss_function(subject, data, job.spec, options)
    one = dataclasses.replace(options, n_starts=1)
    z0 = {p: v[0] for p, v in joint_starts(subject, job.spec, one, np.asarray(truth["levels_ns"])).items()}
    flat0, unravel = ravel_pytree(z0)
    value = jax.jit(lambda v: loss(unravel(v))[0])
    grad = jax.jit(jax.grad(lambda v: loss(unravel(v))[0]))
    names = [p if np.size(z0[p]) == 1 else f"{p}[{i}]" for p in z0 for i in range(np.size(z0[p]))]
    return value, grad, flat0, names


def central_differences(value, flat0, k: int, steps) -> dict[float, float]:
    out = {}
    for h in steps:
        e = np.zeros(flat0.size)
        e[k] = h
        out[h] = (float(value(flat0 + e)) - float(value(flat0 - e))) / (2 * h)
    return out


def compare(ad: float, fd: dict[float, float]) -> dict[str, float]:
    values = np.asarray(list(fd.values()))
    scale = max(abs(ad), 1e-12)
    return {
        "best_rel_error": float(np.min(np.abs(values - ad)) / scale),
        "smallest_h_rel_error": float(abs(values[-1] - ad) / scale),
        "noise_floor_rel": float(np.ptp(values) / scale),
    }


def run(params: list[str] | None = None) -> dict:
    rows: dict[str, dict] = {}
    for setting, tol in (("job", None), ("tight", 1e-10)):
        t0 = time.perf_counter()
        value, grad, flat0, names = fit_loss(tol)
        g = np.asarray(grad(flat0))
        for k, name in enumerate(names):
            if params and not any(p in name for p in params):
                continue
            fd = central_differences(value, flat0, k, STEPS[setting])
            rows.setdefault(name, {})[setting] = {
                "reverse_mode": float(g[k]),
                "central_differences": {str(h): v for h, v in fd.items()},
                **compare(float(g[k]), fd),
            }
            print(setting, name, rows[name][setting], flush=True)
        print(f"{setting}: {time.perf_counter() - t0:.0f} s", flush=True)
    for row in rows.values():
        job, tight = row["job"], row["tight"]
        # reverse mode at the job's tolerance against the converged derivative
        row["job_reverse_mode_vs_tight"] = abs(job["reverse_mode"] - tight["reverse_mode"]) / abs(tight["reverse_mode"])
        row["met_at_job_tolerance"] = job["best_rel_error"] <= max(1e-4, job["noise_floor_rel"])
        row["resolved_at_job_tolerance"] = job["noise_floor_rel"] <= 1e-3
    return {"study": "studies/t9b_fit_horizon_gradients.py", "config": "configs/fit_fti.toml", "parameters": rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--params", nargs="*", default=None, help="only parameters whose path contains one of these")
    parser.add_argument("--out", default=str(ROOT / "studies" / "results" / "t9b_fit_horizon_gradients.json"))
    args = parser.parse_args(argv)
    commit = git_state(ROOT)  # the code that runs, taken before the run
    record = {**run(args.params), "versions": versions(), **commit}
    write_json(Path(args.out), record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
