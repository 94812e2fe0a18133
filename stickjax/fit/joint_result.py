"""The outcome of :func:`stickjax.fit.joint.joint_fit`: shared values, per-trial values, the
likelihood terms per trial-leg, and how far each prior'd (published) value moved."""

from __future__ import annotations

import dataclasses
import datetime
from typing import Any

import jax
import numpy as np

from stickjax.fit import pooling
from stickjax.fit.descent import Descent
from stickjax.fit.likelihood import TrialData
from stickjax.fit.measurement import leg_of, legs_of
from stickjax.fit.param_paths import Subject, get_values, set_values
from stickjax.model.numerics import finite_or_none


@dataclasses.dataclass
class JointResult:
    """A finished joint fit.

    Attributes:
        subject: the start subject with the best start's *shared* values.
        trials: trial-leg labels; ``conditions`` their recorded covariate.
        shared: path → best value; ``per_trial``: path → best value per trial-leg;
        ``per_leg``: path → leg → best value (the measurement model, :mod:`stickjax.fit.measurement`);
        ``pooling``: the pooled mechanics, each leg's values (:func:`stickjax.fit.pooling.record`).
        shared_per_start, per_trial_per_start: every start's best values.
        best_start, best_loss, loss_history, failed, converged, steps_run: as :class:`~stickjax.FitResult`.
        stopped: why the descent ended; backtracks: per start, the non-finite steps it retried
            from its best iterate with half the step.
        terms: per trial-leg, the NLL terms at the best start; ``prior_nll`` the priors' part.
        priors: path → ``{centre, sd_log, value, shift_sd}`` (``shift_sd`` = (ln x − ln x₀)/σ).
        scales: per trial-leg, the bootstrap scales of its targets.
        provenance: path → ``fitted: joint fit to <trials> …``.
    """

    subject: Subject
    trials: list[str]
    conditions: list[str]
    shared: dict[str, Any]
    per_trial: dict[str, list[Any]]
    shared_per_start: dict[str, np.ndarray]
    per_trial_per_start: dict[str, np.ndarray]
    best_start: int
    best_loss: np.ndarray
    loss_history: list[list[float | None]]
    failed: dict[int, str]
    converged: np.ndarray
    steps_run: int
    stopped: str
    backtracks: list[int]
    terms: list[dict[str, float]]
    prior_nll: float
    priors: dict[str, dict[str, float]]
    scales: list[dict[str, Any]]
    provenance: dict[str, str]
    wall_time_s: float
    #: the least-squares fitter's record (exit flags, convergence, the screen); None for Adam
    solver: dict[str, Any] | None = None
    per_leg: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    pooling: dict[str, Any] = dataclasses.field(default_factory=dict)

    def leg_subject(self, leg: str) -> Subject:
        """The fitted subject of ``leg``: the shared values, and the leg's own pooled ones."""
        return set_values(self.subject, pooling.leg_values(self.pooling, leg)) if self.pooling else self.subject

    def trial_subject(self, i: int) -> Subject:
        """The fitted subject of trial-leg ``i`` (shared values, its leg's pooled ones and its own)."""
        base = self.leg_subject(leg_of(self.trials[i])) if self.pooling else self.subject
        return set_values(base, {p: v[i] for p, v in self.per_trial.items()})

    def to_json(self) -> dict[str, Any]:
        ok = [i for i in range(self.best_loss.size) if i not in self.failed]
        spread = {
            p: {"min": float(np.min(v[ok])), "max": float(np.max(v[ok]))} if ok and np.ndim(v[0]) == 0 else None
            for p, v in self.shared_per_start.items()
        }
        return {
            "trials": self.trials,
            "conditions": self.conditions,
            "shared": self.shared,
            "per_trial": self.per_trial,
            "per_leg": self.per_leg,
            "pooling": self.pooling,
            "provenance": self.provenance,
            "best_start": self.best_start,
            "best_loss": [finite_or_none(x) for x in self.best_loss],
            "nll_terms_per_trial": dict(zip(self.trials, self.terms)),
            "prior_nll": self.prior_nll,
            "priors": self.priors,
            "likelihood_scales": dict(zip(self.trials, self.scales)),
            "spread_across_starts": spread,
            "shared_per_start": {p: np.asarray(v).tolist() for p, v in self.shared_per_start.items()},
            "per_trial_per_start": {p: np.asarray(v).tolist() for p, v in self.per_trial_per_start.items()},
            "failed_starts": {str(k): v for k, v in self.failed.items()},
            "converged": np.asarray(self.converged).tolist(),
            "steps_run": self.steps_run,
            "stopped": self.stopped,
            "backtracks_per_start": self.backtracks,
            "loss_history": self.loss_history,
            "wall_time_s": self.wall_time_s,
            "method": "adam" if self.solver is None else self.solver["method"],
            # the starts' record: "least_squares" of method "lm", "cmaes" of method "cmaes"
            "least_squares": self.solver if self.solver is not None and self.solver["method"] == "lm" else None,
            "cmaes": self.solver if self.solver is not None and self.solver["method"] == "cmaes" else None,
        }


def _plain(x: np.ndarray) -> Any:
    x = np.asarray(x)
    return float(x) if x.ndim == 0 else x.tolist()


def joint_result(
    descent: Descent,
    subject: Subject,
    spec,
    data: list[TrialData] | Any,
    best_free,
    loss,
    args,
    wall: float,
):
    """Assemble a :class:`JointResult` (evaluates the loss once more at the best start)."""
    state = descent.state
    best_loss, b = descent.best()
    shared_all = {p: np.asarray(c.from_free(best_free[p])) for p, c in spec.shared.items()}
    per_all = {p: np.asarray(c.from_free(best_free[p])) for p, c in spec.per_trial.items()}
    legs = legs_of(data)[0] if spec.per_leg or spec.pooled else ()
    per_leg = {p: dict(zip(legs, np.asarray(c.from_free(best_free[p][b])).tolist())) for p, c in spec.per_leg.items()}
    fitted = set_values(subject, {p: v[b] for p, v in shared_all.items()})
    _, aux = jax.jit(loss)(jax.tree.map(lambda x: x[b], best_free))
    terms = [{k: float(v[i]) for k, v in aux["terms"].items()} for i in range(len(data))]
    start = get_values(subject, list(spec.priors))
    priors = {}
    for p, sd in spec.priors.items():
        value = shared_all[p][b] if p in shared_all else per_all[p][b]
        shift = (np.log(np.asarray(value, float)) - np.log(start[p])) / sd
        priors[p] = {"centre": _plain(start[p]), "sd_log": sd, "value": _plain(value), "shift_sd": _plain(shift)}
    labels = [d.label for d in data]
    today = datetime.date.today().isoformat()
    note = f"fitted: joint fit to {', '.join(labels)} (stickjax.fit.joint {today})"
    return JointResult(
        subject=fitted,
        trials=labels,
        conditions=[d.condition for d in data],
        shared={p: _plain(v[b]) for p, v in shared_all.items()},
        per_trial={p: np.asarray(v[b]).tolist() for p, v in per_all.items()},
        shared_per_start=shared_all,
        per_trial_per_start=per_all,
        best_start=b,
        best_loss=best_loss,
        loss_history=descent.history,
        failed=descent.failed,
        converged=np.asarray(state["converged"]),
        steps_run=int(state["step"]),
        stopped=descent.stopped,
        backtracks=np.asarray(state["backtracks"]).tolist(),
        terms=terms,
        prior_nll=float(aux["prior"]),
        priors=priors,
        scales=[d.scales() for d in data],
        provenance={p: note for p in [*spec.shared, *spec.per_trial, *spec.per_leg]},
        wall_time_s=wall,
        per_leg=per_leg,
        pooling=pooling.record(
            jax.tree.map(lambda x: x[b], best_free),
            spec.pooled,
            spec.pooling_sd,
            {p: v[b] for p, v in shared_all.items()},
            legs,
        ),
    )


__all__ = ["JointResult", "joint_result"]
