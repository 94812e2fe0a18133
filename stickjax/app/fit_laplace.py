"""The Laplace step of a fit job: intervals, correlations and identifiability at the best start
(:func:`stickjax.fit.uncertainty.laplace`), with the pooled mechanics' values where the fit has
them (:mod:`stickjax.fit.pooling`)."""

from __future__ import annotations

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
    import jax.numpy as jnp

    from stickjax.fit.joint import joint_loss_function, joint_residual_function
    from stickjax.fit.uncertainty import forward_mode, laplace

    options = forward_mode(job.options)
    model, _ = job.load_model()
    start = job.subject(model)  # the priors are centred on the parameter file's values
    loss, _, _ = joint_loss_function(start, trial_data, job.spec, options)
    residuals = joint_residual_function(start, trial_data, job.spec, options)
    constraints = {**job.spec.shared, **job.spec.per_trial, **job.spec.per_leg, **pooling.constraints(job.spec.pooled)}
    free = {p: c.to_free(jnp.asarray(result.shared[p])) for p, c in job.spec.shared.items()}
    free |= {p: c.to_free(jnp.asarray(result.per_trial[p])) for p, c in job.spec.per_trial.items()}
    free |= {p: c.to_free(jnp.asarray(list(result.per_leg[p].values()))) for p, c in job.spec.per_leg.items()}
    free |= pooling.free_of_record(result.pooling)
    legs = {p: list(result.per_leg[p]) for p in job.spec.per_leg}  # a per-leg value's entries: its legs
    legs |= {pooling.eta_key(p): list(e) for p, e in result.pooling.get("eta", {}).items()}
    record = laplace(loss, residuals, free, constraints, result.trials, job.spec.priors, log=log, entries=legs)
    ok = [i for i in range(result.best_loss.size) if i not in result.failed]
    for p, v in result.shared_per_start.items():
        if p in record["values"] and ok:
            record["values"][p]["spread_across_starts"] = [float(np.min(v[ok])), float(np.max(v[ok]))]
    return record


__all__ = ["fit_uncertainty"]
