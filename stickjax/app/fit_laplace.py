"""The uncertainty steps of a fit job at the best start: the Laplace step's intervals,
correlations and identifiability (:func:`stickjax.fit.uncertainty.laplace`), with the pooled
mechanics' values where the fit has them (:mod:`stickjax.fit.pooling`), and the profile
likelihoods (:mod:`stickjax.fit.profile`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from stickjax.fit import pooling
from stickjax.fit.joint_result import JointResult
from stickjax.io.job_files import FitJob


def fit_uncertainty(
    job: FitJob, result: JointResult, trial_data, log: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """The Laplace record (:func:`stickjax.fit.uncertainty.laplace`) at the best start of a
    joint fit, with the spread across starts beside each value."""
    from stickjax.fit.joint import joint_loss_function, joint_residual_function
    from stickjax.fit.uncertainty import forward_mode, laplace

    options = forward_mode(job.options)
    model, _ = job.load_model()
    start = job.subject(model)  # the priors are centred on the parameter file's values
    loss, _, _ = joint_loss_function(start, trial_data, job.spec, options)
    residuals = joint_residual_function(start, trial_data, job.spec, options)
    constraints, free = _best_free(job, result)
    legs = {p: list(result.per_leg[p]) for p in job.spec.per_leg}  # a per-leg value's entries: its legs
    legs |= {pooling.eta_key(p): list(e) for p, e in result.pooling.get("eta", {}).items()}
    record = laplace(loss, residuals, free, constraints, result.trials, job.spec.priors, log=log, entries=legs)
    ok = [i for i in range(result.best_loss.size) if i not in result.failed]
    for p, v in result.shared_per_start.items():
        if p in record["values"] and ok:
            record["values"][p]["spread_across_starts"] = [float(np.min(v[ok])), float(np.max(v[ok]))]
    return record


def _best_free(job: FitJob, result: JointResult) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(constraints, free coordinates)`` of every trained value at the fit's best start."""
    import jax.numpy as jnp

    constraints = {**job.spec.shared, **job.spec.per_trial, **job.spec.per_leg, **pooling.constraints(job.spec.pooled)}
    free = {p: c.to_free(jnp.asarray(result.shared[p])) for p, c in job.spec.shared.items()}
    free |= {p: c.to_free(jnp.asarray(result.per_trial[p])) for p, c in job.spec.per_trial.items()}
    free |= {p: c.to_free(jnp.asarray(list(result.per_leg[p].values()))) for p, c in job.spec.per_leg.items()}
    free |= pooling.free_of_record(result.pooling)
    return constraints, free


def fit_profiles(
    job: FitJob,
    result: JointResult,
    trial_data,
    uncertainty: dict[str, Any] | None,
    log: Callable[[str], None] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """The profile likelihoods of ``job.options.profile`` at the fit's best start
    (:func:`stickjax.fit.profile.profile_value`), stepped by the Laplace standard errors of
    ``uncertainty`` where it has them; each value's 90 % profile interval is also written beside
    its Laplace one in ``uncertainty["values"]`` (``profile_interval_90``)."""
    import time

    from stickjax.fit.joint import joint_loss_function, least_squares_static
    from stickjax.fit.profile import THRESHOLD_90, profile_value

    # the profiles re-optimise by LM whatever the fit's method: numba for central differences on the CPU
    options = dataclasses.replace(job.options, method="lm").resolved()
    model, _ = job.load_model()
    _, args, _ = joint_loss_function(job.subject(model), trial_data, job.spec, options)
    static = least_squares_static(job.spec, options, trial_data)
    constraints, free = _best_free(job, result)
    laplace = (uncertainty or {}).get("values", {})
    t0 = time.perf_counter()
    values = {}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(options.profile) * len(options.profile_z), desc="profiles", unit="point")
    try:
        for p in options.profile:

            def done(row, p=p):
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(value=p.rsplit(".", 1)[-1], z=row["z"], rise=row["profile_rise"], refresh=False)

            values[p] = profile_value(
                p, free, float(result.best_loss[result.best_start]), constraints[p], args, static, options,
                step_free=laplace.get(p, {}).get("se_free"), log=None if bar is not None else log, on_point=done,
            )  # fmt: skip
            if p in laplace:
                laplace[p]["profile_interval_90"] = values[p]["interval_90"]
    finally:
        if bar is not None:
            bar.close()
    return {
        "threshold_rise_90": THRESHOLD_90,
        "z": list(options.profile_z),
        "steps": options.profile_steps,
        "backend": options.run.backend,
        "values": values,
        "wall_time_s": time.perf_counter() - t0,
    }


def uncertainty_steps(
    job: FitJob,
    result: JointResult,
    trial_data,
    provenance: dict[str, str],
    log: Callable[[str], None],
    progress: bool = False,
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """``(uncertainty, profile)`` of a fit job's record: the Laplace step where
    ``job.options.uncertainty`` asks for it, then the profiles of ``job.options.profile``. A
    failed Laplace step never loses the fit: its record names why (and the flat direction),
    and the profiles, stepped by a default step then, stand in. ``provenance`` gains each
    fitted value's intervals. ``progress``: a bar over the profile points (else a line each)."""
    uncertainty = None
    if job.options.uncertainty:
        log("stickjax: Laplace approximation at the optimum (Hessian and Gauss–Newton, forward mode)")
        try:
            uncertainty = fit_uncertainty(job, result, trial_data, log=log)
        except Exception as err:  # a flat direction, a non-finite Hessian, or a bug: the fit itself stands
            log(f"stickjax: no Laplace intervals: {err}; the fit's record is written without them")
            uncertainty = {
                "failed": str(err) if isinstance(err, RuntimeError) else f"{type(err).__name__}: {err}",
                "flat_direction": getattr(err, "direction", None),
                "flat_eigenvalue": getattr(err, "eigenvalue", None),
            }
        for p, u in uncertainty.get("values", {}).items():
            if p in provenance and not p.startswith("drive."):
                lo, hi = u["interval_90"]
                provenance[p] += f"; SE {u['se']:.4g}, 90 % interval {lo:.4g}–{hi:.4g} (Laplace)"
    profile = None
    if job.options.profile:
        log(f"stickjax: profile likelihoods of {', '.join(job.options.profile)} (each point re-optimised by LM)")
        profile = fit_profiles(job, result, trial_data, uncertainty, log=log, progress=progress)
        for p, v in profile["values"].items():
            lo, hi = (v["interval_90"][k] for k in ("lower", "upper"))
            if p in provenance and lo is not None and hi is not None:
                provenance[p] += f"; 90 % profile interval {lo:.4g}–{hi:.4g}"
    return uncertainty, profile


__all__ = ["fit_profiles", "fit_uncertainty", "uncertainty_steps"]
