"""Per-leg mechanics with partial pooling (issue 33, variant c).

The two middle legs of one animal need not have the same springs and viscosity. With
``JointSpec(pooled=paths)`` each leg's value of a pooled (shared) path is the shared value times
a leg's own factor::

    x_leg = x_shared · exp(σ · η_leg,p),    η_leg,p ~ N(0, 1),    σ ~ half-normal(pooling_sd)

in the non-centred form of a hierarchical model: the deviations ``δ = σ η`` are drawn from one
population distribution N(0, σ²) (one σ for every pooled path: with two legs a path alone says
little about its spread), and the fit trains ``η`` and ``σ`` rather than ``δ``. The priors are
part of the loss as residuals, ``η`` and ``σ / pooling_sd``: ``½ Σ η² + ½ (σ/pooling_sd)²``.
With two legs the fit is a MAP estimate, not a posterior; at a fixed δ the two priors together
cost ``|δ| / pooling_sd``, a shrinkage of each leg towards the shared value.

* The shared value keeps its own log-normal prior (around the published value, where it has one).
* A held-out trial-leg takes its leg's values from the fit, that is from the other trials of the
  same leg; a held-out leg that no fitted trial-leg comes from is refused by the fit job.
* The records (``fit.json``) give, under ``pooling``: ``sd`` (the prior's scale), ``sigma``,
  and per pooled path each leg's value and its ``eta``.

Free-coordinate keys: :data:`SIGMA` (``log σ``) and :func:`eta_key` of each pooled path (one
``η`` per leg, unconstrained).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np

from stickjax.fit.constraints import Positive, Unbounded

#: the free key of the pooling scale σ (trained as log σ)
SIGMA = "pooling.sigma"
#: the prior's scale of σ when a job names none (a factor of about e^0.25 ≈ 1.28 between legs)
DEFAULT_SD = 0.25


def eta_key(path: str) -> str:
    """The free key of the legs' standardised deviations of pooled ``path``
    (``springs.k_extensor_extension`` → ``pooling.eta_springs_k_extensor_extension``: no
    brackets, which name a value's entries in the Laplace record)."""
    return "pooling.eta_" + path.replace(".", "_")


def check_pooled(pooled: Sequence[str], sd: float, shared: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` for a pooled path that is not shared, or a scale that is not > 0."""
    stray = sorted(set(pooled) - set(shared))
    if stray:
        raise ValueError(f"pooled paths {', '.join(stray)} must be shared trained values (fit.shared)")
    drive = sorted(p for p in pooled if p.startswith("drive."))
    if drive:
        raise ValueError(f"{', '.join(drive)}: the drive line is per trial-leg already; pool mechanics only")
    if len(set(pooled)) != len(pooled):
        raise ValueError("a pooled path is named twice")
    if pooled and not sd > 0:
        raise ValueError(f"pooling_sd must be > 0, got {sd}")


def constraints(pooled: Sequence[str]) -> dict[str, Any]:
    """The free values' constraints: σ positive, each path's η unbounded."""
    return {SIGMA: Positive(), **{eta_key(p): Unbounded() for p in pooled}} if pooled else {}


def starts(pooled: Sequence[str], sd: float, n_legs: int) -> dict[str, np.ndarray]:
    """Free start values: no leg apart from the shared value (η = 0) and σ at its prior's
    scale (σ = 0 would leave η without a gradient)."""
    if not pooled:
        return {}
    return {SIGMA: np.asarray(np.log(sd)), **{eta_key(p): np.zeros(n_legs) for p in pooled}}


def screen_priors(pooled: Sequence[str]) -> tuple[dict[str, float], dict[str, Any]]:
    """The screen's box of each η (its prior's 95 % box, ±1.96): widths and centres in free
    coordinates, for :func:`stickjax.fit.least_squares.screen_candidates`."""
    return {eta_key(p): 1.0 for p in pooled}, {eta_key(p): 0.0 for p in pooled}


def per_trial_values(
    free: Mapping[str, Any], pooled: Sequence[str], shared: Mapping[str, Any], leg_index: Any
) -> dict[str, Any]:
    """Each trial-leg's value of every pooled path (leading axis: trial-legs)."""
    if not pooled:
        return {}
    sigma = jnp.exp(free[SIGMA])
    return {p: jnp.asarray(shared[p]) * jnp.exp(sigma * free[eta_key(p)][leg_index]) for p in pooled}


def prior_residuals(free: Mapping[str, Any], pooled: Sequence[str], sd: float) -> list[Any]:
    """The priors as residuals (``½ Σ r²`` is their negative log density): every η, and σ/sd."""
    if not pooled:
        return []
    return [*(jnp.reshape(free[eta_key(p)], -1) for p in pooled), jnp.reshape(jnp.exp(free[SIGMA]) / sd, -1)]


def record(free: Mapping[str, Any], pooled: Sequence[str], sd: float, shared: Mapping[str, Any], legs: Sequence[str]):
    """The ``pooling`` entry of a fit record at one start's free values: ``{"sd", "sigma",
    "values": path → leg → value, "eta": path → leg → η}`` (empty without pooled paths)."""
    if not pooled:
        return {}
    sigma = float(np.exp(np.asarray(free[SIGMA])))
    eta = {p: dict(zip(legs, np.asarray(free[eta_key(p)], float).tolist())) for p in pooled}
    values = {p: {leg: float(np.asarray(shared[p]) * np.exp(sigma * e)) for leg, e in eta[p].items()} for p in pooled}
    return {"sd": sd, "sigma": sigma, "values": values, "eta": eta}


def free_of_record(entry: Mapping[str, Any]) -> dict[str, Any]:
    """The free values of a record's ``pooling`` entry (inverse of :func:`record`)."""
    if not entry:
        return {}
    out: dict[str, Any] = {SIGMA: jnp.log(jnp.asarray(entry["sigma"]))}
    return out | {eta_key(p): jnp.asarray(list(legs.values())) for p, legs in entry["eta"].items()}


def leg_values(entry: Mapping[str, Any], leg: str) -> dict[str, float]:
    """The pooled paths' values of ``leg`` in a record's ``pooling`` entry (empty without one).

    Raises:
        ValueError: the fit pooled mechanics but fitted no trial-leg of this leg.
    """
    if not entry:
        return {}
    values = entry["values"]
    missing = [p for p, legs in values.items() if leg not in legs]
    if missing:
        fitted = sorted({k for legs in values.values() for k in legs})
        raise ValueError(f"the fit's pooled mechanics have no value for leg {leg} (it fitted legs {', '.join(fitted)})")
    return {p: legs[leg] for p, legs in values.items()}


__all__ = [
    "DEFAULT_SD",
    "SIGMA",
    "check_pooled",
    "constraints",
    "eta_key",
    "free_of_record",
    "leg_values",
    "per_trial_values",
    "prior_residuals",
    "record",
    "screen_priors",
    "starts",
]
