"""What the data determine: a Laplace approximation at a joint fit's optimum.

At the best start's free coordinates ``z*`` (``ln x`` for a :class:`~stickjax.fit.constraints.Positive`
value, ``logit`` of its place in the interval for a :class:`~stickjax.fit.constraints.Bounded`
one) the loss ``L`` (negative log-likelihood plus priors) is approximated by a quadratic:

* **Hessian** ``H = ∂²L/∂z²`` by forward-over-forward mode (``jax.jacfwd(jax.jacfwd(L))``
  through the solve with ``diffrax.ForwardMode``: the checkpointed reverse-mode solve has no
  forward mode, so ``jax.hessian`` cannot run through it);
* **Gauss–Newton** ``G = JᵀJ`` from the Jacobian ``J`` of the weighted residuals
  (``L = ½ Σ r²``; :func:`~stickjax.fit.joint.joint_residual_function`).

The covariance of ``z`` is ``H⁻¹`` (``G⁻¹`` where ``H`` is not positive definite). Each value
gets a standard error (delta method: ``|dx/dz| · SE(z)``) and a 90 % interval, the image of
``z* ± 1.645 SE(z)`` through the constraint's transform (so it stays inside the constraint).

**Identifiability.** The eigenvectors of ``H`` are the parameter combinations the data stiffly
or sloppily determine: an eigenvalue ``λ`` gives a standard deviation ``1/√λ`` along its
direction (in e-folds for ``ln x``). Directions are named by their largest components, e.g.
``+0.71 ln k_E,ext − 0.70 ln b_v``. The priors' part of ``H`` is known exactly (``1/σ²`` on the
diagonal in ``ln x``), so the data's own curvature is ``H − H_prior``; a published value whose
data-only standard deviation (the marginal one, from ``(H − H_prior)⁻¹``) exceeds its prior's σ
is one the data do not determine beyond what the prior says.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

Z90 = 1.6448536269514722  # the standard normal's 95th percentile: a two-sided 90 % interval


def forward_mode(options: Any) -> Any:
    """``options`` (with a ``run``) whose solves are differentiated in forward mode: through
    diffrax, whatever forward-only backend (``"lean"``, ``"numba"``) the runs had."""
    backend = "diffrax" if options.run.backend in ("lean", "numba") else options.run.backend
    return dataclasses.replace(
        options, run=dataclasses.replace(options.run, adjoint=dfx.ForwardMode(), backend=backend)
    )


def labels(
    free: Mapping[str, Any], trials: Sequence[str], entries: Mapping[str, Sequence[str]] | None = None
) -> list[str]:
    """One label per entry of ``ravel_pytree(free)`` (its key order): ``path``, or
    ``path[name]`` with the names ``entries[path]`` (the legs of a per-leg value, say), or
    ``path[trial]`` for a per-trial value, ``path[i]`` for another vector."""
    out = []
    for p in sorted(free):
        v = np.asarray(free[p])
        if entries and p in entries:
            if len(entries[p]) != v.size:
                raise ValueError(f"{p}: {v.size} values, but {len(entries[p])} entry names")
            out += [f"{p}[{n}]" for n in entries[p]]
        elif v.ndim == 0:
            out.append(p)
        elif v.shape[0] == len(trials) and v.ndim == 1:
            out += [f"{p}[{t}]" for t in trials]
        else:
            out += [f"{p}[{i}]" for i in range(v.size)]
    return out


def _inverse(m: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """The inverse of a symmetric matrix where it is positive definite (else None), and its
    eigenvalues."""
    m = 0.5 * (m + m.T)
    eig = np.linalg.eigvalsh(m)
    return (np.linalg.inv(m) if eig.min() > 0 else None), eig


def name_direction(vector: np.ndarray, names: Sequence[str], keep: float = 0.25, most: int = 4) -> str:
    """A direction as its largest components: ``+0.71 ln k_E,ext − 0.70 ln b_v`` (components
    above ``keep`` of the largest, at most ``most``)."""
    v = np.asarray(vector, float)
    v = v * np.sign(v[np.argmax(np.abs(v))])
    order = [i for i in np.argsort(-np.abs(v)) if abs(v[i]) >= keep * np.abs(v).max()][:most]
    return " ".join(f"{'+' if v[i] >= 0 else '−'}{abs(v[i]):.2f} {names[i]}" for i in order)


class FlatDirectionError(RuntimeError):
    """Neither the Hessian nor Gauss–Newton is positive definite at the optimum: ``direction``
    names the flattest direction (:func:`name_direction`), ``eigenvalue`` its curvature."""

    def __init__(self, message: str, direction: str | None = None, eigenvalue: float | None = None):
        super().__init__(message)
        self.direction = direction
        self.eigenvalue = eigenvalue


def laplace(
    loss: Callable[[Any], Any],
    residuals: Callable[[Any], jax.Array],
    free: Mapping[str, Any],
    constraints: Mapping[str, Any],
    trials: Sequence[str],
    priors: Mapping[str, float] | None = None,
    log: Callable[[str], None] | None = None,
    entries: Mapping[str, Sequence[str]] | None = None,
) -> dict[str, Any]:
    """The Laplace approximation at the free coordinates ``free`` (one start; module docstring).

    Args:
        loss: ``free -> (loss, aux)``; residuals: ``free -> r`` with ``½ Σ r² = loss`` (both
            built with :func:`forward_mode` options).
        constraints: path → constraint of every trained value; priors: path → σ of ``ln x``.
        entries: path → the names of a vector value's entries (:func:`labels`).

    Returns a JSON-able record: per value ``value``, ``se``, ``interval_90``, ``se_free``;
    the ``correlation`` matrix; both matrices' eigenvalues and the covariance's source; the
    identifiability spectrum with named stiff and sloppy directions; per prior'd value its
    prior σ, posterior σ and data-only σ (all in ``ln x``).
    """
    z, unravel = ravel_pytree(dict(free))
    names = labels(free, trials, entries)
    f = lambda v: loss(unravel(v))[0]  # noqa: E731
    say = log or (lambda _: None)
    t0 = time.perf_counter()
    say(f"Laplace 1/2: the Hessian of {z.size} free values (forward over forward mode) …")
    hessian = np.asarray(jax.jit(jax.jacfwd(jax.jacfwd(f)))(z))
    say(f"Laplace 2/2: the residuals' Jacobian (Gauss–Newton) … ({time.perf_counter() - t0:.0f} s so far)")
    jac = np.asarray(jax.jit(jax.jacfwd(lambda v: residuals(unravel(v))))(z))
    say(f"Laplace: done in {time.perf_counter() - t0:.0f} s")
    gauss_newton = jac.T @ jac
    if not (np.all(np.isfinite(hessian)) and np.all(np.isfinite(gauss_newton))):
        raise RuntimeError("the loss is not twice differentiable at the optimum (a non-finite Hessian)")
    cov_h, eig_h = _inverse(hessian)
    cov_g, eig_g = _inverse(gauss_newton)
    source = "hessian" if cov_h is not None else "gauss_newton" if cov_g is not None else None
    if source is None:
        lam, vec = np.linalg.eigh(0.5 * (gauss_newton + gauss_newton.T))
        short = [_short(n, constraints[n.split("[")[0]]) for n in names]
        flat = name_direction(vec[:, 0], short)
        raise FlatDirectionError(
            f"neither the Hessian nor Gauss–Newton is positive definite: the direction {flat} is flat "
            f"(Gauss–Newton eigenvalue {lam[0]:.3g})",
            direction=flat,
            eigenvalue=float(lam[0]),
        )
    cov = cov_h if cov_h is not None else cov_g
    assert cov is not None
    se_z = np.sqrt(np.diag(cov))
    corr = cov / np.outer(se_z, se_z)

    paths_of = [n.split("[")[0] for n in names]
    zs = np.asarray(z)
    values = {}
    for i, (n, p) in enumerate(zip(names, paths_of)):
        c = constraints[p]
        x = float(c.from_free(jnp.asarray(zs[i])))
        slope = float(jax.grad(c.from_free)(jnp.asarray(zs[i])))
        lo, hi = (float(c.from_free(jnp.asarray(zs[i] + s * Z90 * se_z[i]))) for s in (-1.0, 1.0))
        values[n] = {
            "value": x,
            "se": abs(slope) * float(se_z[i]),
            "interval_90": [min(lo, hi), max(lo, hi)],
            "se_free": float(se_z[i]),
            "coordinate": _COORDINATES.get(type(c).__name__, "x"),
        }

    # Identifiability: the Hessian's eigen-directions (Gauss–Newton's where H is indefinite).
    m = hessian if source == "hessian" else gauss_newton
    lam, vec = np.linalg.eigh(0.5 * (m + m.T))
    order = np.argsort(-lam)
    lam, vec = lam[order], vec[:, order]
    short = [_short(n, constraints[q]) for n, q in zip(names, paths_of)]
    directions = [
        {
            "eigenvalue": float(lam[k]),
            "sd_along": float(1 / np.sqrt(lam[k])) if lam[k] > 0 else None,
            "direction": name_direction(vec[:, k], short),
            "vector": vec[:, k].tolist(),
        }
        for k in range(lam.size)
    ]
    prior_part = np.zeros_like(hessian)
    for p, sd in (priors or {}).items():
        if type(constraints[p]).__name__ == "Positive":
            for i, q in enumerate(paths_of):
                if q == p:
                    prior_part[i, i] = 1.0 / sd**2
    data_only = m - prior_part
    data_cov, _ = _inverse(data_only)
    published = {}
    for p, sd in (priors or {}).items():
        i = paths_of.index(p)
        if data_cov is not None:  # the data's own marginal σ
            data_sd, how = float(np.sqrt(data_cov[i, i])), "marginal"
        else:  # the data alone leave some direction flat: σ with the others held, a lower bound
            curv = float(data_only[i, i])
            data_sd, how = (
                (1 / np.sqrt(curv) if curv > 0 else float("inf")),
                "conditional (data-only curvature is not positive definite)",
            )
        published[p] = {
            "prior_sd_log": sd,
            "posterior_sd_log": float(se_z[i]),
            "data_only_sd_log": None if not np.isfinite(data_sd) else data_sd,
            "data_only_sd_kind": how,
            "determined_by_data": bool(np.isfinite(data_sd) and data_sd < sd),
        }
    return {
        "names": names,
        "values": values,
        "covariance_from": source,
        "correlation": corr.tolist(),
        "hessian_eigenvalues": eig_h.tolist(),
        "gauss_newton_eigenvalues": eig_g.tolist(),
        "hessian_vs_gauss_newton": {
            "se_free_hessian": None if cov_h is None else np.sqrt(np.diag(cov_h)).tolist(),
            "se_free_gauss_newton": None if cov_g is None else np.sqrt(np.diag(cov_g)).tolist(),
        },
        "identifiability": {
            "coordinates": "free coordinates: ln x for positive values, logit for bounded ones",
            "stiffest": directions[0]["direction"],
            "sloppiest": directions[-1]["direction"],
            "spectrum": directions,
        },
        "published_values": published,
    }


def _short(name: str, constraint: Any) -> str:
    """``springs.k_extensor_extension`` → ``ln k_extensor_extension``; a bounded value
    ``logit level_ns[…]``."""
    path, bracket, rest = name.partition("[")
    tail = path.split(".")[-1] + bracket + rest
    return {"Positive": "ln ", "Bounded": "logit "}.get(type(constraint).__name__, "") + tail


#: the free coordinate of each constraint type (an unbounded value is trained as itself)
_COORDINATES = {"Positive": "ln x", "Bounded": "logit of the place in its bounds"}


def strongest_pairs(record: Mapping[str, Any], n: int = 3) -> list[tuple[str, str, float]]:
    """The ``n`` pairs of values with the largest |correlation|."""
    corr = np.asarray(record["correlation"])
    names = record["names"]
    pairs = [(names[i], names[j], float(corr[i, j])) for i in range(len(names)) for j in range(i + 1, len(names))]
    return sorted(pairs, key=lambda x: -abs(x[2]))[:n]


__all__ = ["Z90", "FlatDirectionError", "forward_mode", "labels", "laplace", "name_direction", "strongest_pairs"]
