"""Sensitivity maps: how each gait metric moves with each parameter, by reverse mode.

For a scenario (model, commands, run settings) :func:`sensitivities` returns, for every metric
``m`` and every parameter value ``p`` of the parameter file, the **elasticity**

    e = ∂m / ∂ln|p| = p · ∂m/∂p    (units of the metric per e-fold of the parameter),

and the dimensionless ``∂ln m / ∂ln|p| = e / m``. All parameters come from one reverse pass per
metric (``jax.jacrev`` over the metric vector), not from finite differences.
:func:`central_difference_check` compares chosen entries with central differences in ln p.

The metrics are differentiable versions of the gait metrics, each named after what it is:

* ``period_ms``: the mean cycle between upward midpoint crossings of γ
  (:func:`~stickjax.analysis.observables.crossing_period_ms`; exact, differentiable through the
  interpolated crossing times);
* ``flexion_fraction_smooth``: the steady time share with γ̇ > 0, through ``σ(γ̇ / 5 °/s)``
  (:func:`~stickjax.analysis.observables.smooth_flexion_time_fraction`; the exact share is a
  step function of the parameters, whose gradient is zero almost everywhere);
* ``fti_min_deg``, ``fti_max_deg`` (γ), and for the leg ``thc_min_deg``, ``thc_max_deg`` (α),
  ``ctr_min_deg``, ``ctr_max_deg`` (β): exact extremes of the steady samples (the gradient of
  the extreme sample);
* leg with a freeze command: ``thc_stationary_deg`` (α0, the mean α over the last 500 ms, as in
  :func:`~stickjax.analysis.leg_measures.leg_metrics`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from stickjax.analysis.observables import crossing_period_ms, smooth_flexion_time_fraction
from stickjax.model.leg import Leg
from stickjax.solve.settings import RunSettings

FE_METRICS = ("period_ms", "flexion_fraction_smooth", "fti_min_deg", "fti_max_deg")
LEG_METRICS = (*FE_METRICS, "thc_min_deg", "thc_max_deg", "ctr_min_deg", "ctr_max_deg")
ALPHA0 = "thc_stationary_deg"


def metric_names(model: Any, freeze: bool = False) -> tuple[str, ...]:
    """The metrics of :func:`metrics` for this system (α0 only for a leg with a freeze)."""
    if isinstance(model, Leg):
        return (*LEG_METRICS, ALPHA0) if freeze else LEG_METRICS
    return FE_METRICS


def metrics(model: Any, commands: Any, run: RunSettings, freeze: bool = False) -> jax.Array:
    """The metric vector (order of :func:`metric_names`) of one run; NaN where the run fails."""
    from stickjax.solve.simulate import simulate

    traj = simulate(model, commands, **run.for_gradients().simulate_kwargs())
    ys, t = traj.ys, traj.ts_ms
    fe = ys.fe if isinstance(model, Leg) else ys
    gamma, omega = jnp.rad2deg(fe.gamma_rad), jnp.rad2deg(fe.omega_rad_s)
    keep = t >= run.transient_ms
    mask = keep.astype(gamma.dtype)

    def lo_hi(x):
        return jnp.min(jnp.where(keep, x, jnp.inf)), jnp.max(jnp.where(keep, x, -jnp.inf))

    out = [crossing_period_ms(t, gamma, mask), smooth_flexion_time_fraction(omega, mask), *lo_hi(gamma)]
    if isinstance(model, Leg):
        alpha, beta = model.alpha_deg(ys), model.beta_deg(ys)
        out += [*lo_hi(alpha), *lo_hi(beta)]
        if freeze:
            last = (t >= t[-1] - 500.0).astype(alpha.dtype)
            out.append(jnp.sum(alpha * last) / jnp.sum(last))
    return jnp.where(traj.ok, jnp.stack(out), jnp.nan)


def _with_values(model: Any, paths: Sequence[str], values: Sequence[jax.Array]) -> Any:
    from stickjax.fit.param_paths import locate

    return eqx.tree_at(lambda m: [locate(_Shim(m), p) for p in paths], model, list(values))


class _Shim:
    """A model seen as a fit subject's ``model`` attribute, for the dotted paths."""

    def __init__(self, model: Any):
        self.model = model
        self.commands = None
        self.drive = None


@dataclasses.dataclass
class Sensitivities:
    """The sensitivity map of one scenario.

    Attributes:
        metric_names: rows; ``parameters``: columns, one per parameter value
            (``path`` or ``path[i]`` for a vector).
        values: the parameter values (the file's units); ``metric_values`` at those values.
        gradient: ``∂m/∂p``, shape (metrics, parameters).
        elasticity: ``∂m/∂ln|p| = p ∂m/∂p``; ``relative``: ``∂ln m/∂ln|p|`` (NaN where m = 0).
    """

    metric_names: tuple[str, ...]
    parameters: list[str]
    values: np.ndarray
    metric_values: np.ndarray
    gradient: np.ndarray
    elasticity: np.ndarray
    relative: np.ndarray

    def to_json(self) -> dict[str, Any]:
        def clean(x):
            return [None if not np.isfinite(v) else float(v) for v in np.asarray(x, float)]

        return {
            "metrics": {m: float(v) if np.isfinite(v) else None for m, v in zip(self.metric_names, self.metric_values)},
            "parameters": {p: float(v) for p, v in zip(self.parameters, self.values)},
            "elasticity": {
                m: dict(zip(self.parameters, clean(row))) for m, row in zip(self.metric_names, self.elasticity)
            },
            "relative": {m: dict(zip(self.parameters, clean(row))) for m, row in zip(self.metric_names, self.relative)},
            "gradient": {m: dict(zip(self.parameters, clean(row))) for m, row in zip(self.metric_names, self.gradient)},
        }


def sensitivities(
    model: Any, commands: Any, run: RunSettings, paths: Sequence[str], *, freeze: bool = False
) -> Sensitivities:
    """Every metric's gradient with respect to every value of the parameters at ``paths``
    (dotted keys of the parameter file), by reverse mode: one VJP per metric."""
    from stickjax.fit.param_paths import locate

    base = [jnp.asarray(locate(_Shim(model), p), float) for p in paths]
    names = metric_names(model, freeze)

    @jax.jit
    def value_and_jacobian(vals):
        f = lambda v: metrics(_with_values(model, paths, v), commands, run, freeze)  # noqa: E731
        return f(vals), jax.jacrev(f)(vals)

    m, jac = value_and_jacobian(base)
    columns, values, grads = [], [], []
    for p, v, g in zip(paths, base, jac):
        v = np.asarray(v).reshape(-1)
        g = np.asarray(g).reshape(len(names), -1)
        scalar = np.ndim(base[len(values)]) == 0
        columns += [p] if scalar else [f"{p}[{i}]" for i in range(v.size)]
        values.append(v)
        grads.append(g)
    value = np.concatenate(values)
    gradient = np.concatenate(grads, axis=1)
    elasticity = gradient * value[None, :]
    mv = np.asarray(m, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        relative = np.where(mv[:, None] != 0, elasticity / mv[:, None], np.nan)
    return Sensitivities(names, columns, value, mv, gradient, elasticity, relative)


def central_difference_check(
    model: Any,
    commands: Any,
    run: RunSettings,
    result: Sensitivities,
    entries: Sequence[tuple[str, str]],
    *,
    step_ln: float = 1e-3,
    freeze: bool = False,
) -> list[dict[str, Any]]:
    """Central differences in ln p, ``(m(p·e^h) − m(p·e^−h)) / 2h``, for ``(metric, parameter)``
    entries of ``result``, beside the reverse-mode elasticity."""
    from stickjax.fit.param_paths import locate

    paths = sorted({c.split("[")[0] for _, c in entries})
    f = jax.jit(lambda vals: metrics(_with_values(model, paths, vals), commands, run, freeze))
    base = {p: np.asarray(locate(_Shim(model), p), float) for p in paths}
    rows = []

    def at(metric: str, path: str, idx: int | None, factor: float) -> float:
        vals = {p: v.copy() for p, v in base.items()}
        if idx is None:
            vals[path] = vals[path] * factor
        else:
            flat = vals[path].reshape(-1)
            flat[idx] *= factor
            vals[path] = flat.reshape(base[path].shape)
        out = f([jnp.asarray(vals[p]) for p in paths])
        return float(out[result.metric_names.index(metric)])

    for metric, column in entries:
        path = column.split("[")[0]
        idx = int(column.split("[")[1][:-1]) if "[" in column else None
        fd = (at(metric, path, idx, np.exp(step_ln)) - at(metric, path, idx, np.exp(-step_ln))) / (2 * step_ln)
        ad = float(result.elasticity[result.metric_names.index(metric), result.parameters.index(column)])
        rows.append(
            {
                "metric": metric,
                "parameter": column,
                "reverse_mode": ad,
                "central_difference": fd,
                "relative_error": abs(ad - fd) / max(abs(fd), 1e-12),
            }
        )
    return rows


def largest_entries(result: Sensitivities, n: int = 10) -> list[tuple[str, str]]:
    """The ``n`` (metric, parameter) entries of largest ``|∂ln m/∂ln p|``, at most two per
    parameter, spread over the metrics (for the central-difference check)."""
    order = []
    rel = np.nan_to_num(np.abs(result.relative), nan=0.0)
    for flat in np.argsort(-rel, axis=None):
        i, j = np.unravel_index(flat, rel.shape)
        order.append((result.metric_names[i], result.parameters[j]))
    picked: list[tuple[str, str]] = []
    per_metric: dict[str, int] = {}
    limit = max(1, -(-n // len(result.metric_names)))
    for m, p in order:
        if per_metric.get(m, 0) < limit and sum(q == p for _, q in picked) < 2:
            picked.append((m, p))
            per_metric[m] = per_metric.get(m, 0) + 1
        if len(picked) == n:
            break
    return picked


__all__ = [
    "FE_METRICS",
    "LEG_METRICS",
    "Sensitivities",
    "central_difference_check",
    "largest_entries",
    "metric_names",
    "metrics",
    "sensitivities",
]
