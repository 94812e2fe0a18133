"""What a joint fit trains and how (:mod:`stickjax.fit.joint`): :class:`JointSpec` (the shared
and per-trial parameters, their constraints and priors) and :class:`JointOptions` (the
optimiser, the screen, the likelihood and the runs)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Annotated, Literal

import equinox as eqx
import jax
import numpy as np
from pydantic import Field
from pydantic.dataclasses import dataclass

from stickjax.fit.constraints import Bounded, Constraint
from stickjax.fit.drive_levels import LEVEL
from stickjax.fit.fit import DescentOptions
from stickjax.fit.likelihood import LikelihoodSettings, TrialData
from stickjax.fit.measurement import check_per_leg
from stickjax.fit.pooling import DEFAULT_SD, check_pooled
from stickjax.solve.settings import STRICT, numba_is_fastest

if TYPE_CHECKING:
    from stickjax.fit.param_paths import Subject


@dataclass(frozen=True, config=STRICT)
class JointOptions(DescentOptions):
    """Settings of :func:`joint_fit`: :class:`~stickjax.fit.fit.DescentOptions`, the likelihood
    data (:class:`~stickjax.fit.likelihood.LikelihoodSettings`) and ``level_grid``, the number of
    forward runs per drive-level search; ``uncertainty`` asks the fit job for intervals, correlations
    and identifiability at the optimum (:mod:`stickjax.fit.uncertainty`)."""

    likelihood: LikelihoodSettings = LikelihoodSettings()
    level_grid: Annotated[int, Field(ge=3)] = 12
    uncertainty: bool = False  # a Laplace approximation at the optimum (stickjax.fit.uncertainty)
    #: "adam": the gradient descent of stickjax.fit.descent (``steps`` Adam steps);
    #: "lm": Levenberg–Marquardt on the weighted residuals (stickjax.fit.least_squares), from the
    #: ``n_starts`` best of ``screen_points`` Latin-hypercube starts, ``steps`` = its step budget;
    #: "cmaes": CMA-ES (nevergrad; stickjax.fit.cmaes) from the same screened starts, ``steps`` =
    #: its generations per start, step size ``start_spread``, ``cmaes_popsize`` candidates each
    method: Literal["adam", "lm", "cmaes"] = "adam"
    cmaes_popsize: Annotated[int, Field(ge=2)] | None = None  # CMA-ES: None = 4 + ⌊3 ln d⌋
    screen_points: Annotated[int, Field(ge=0)] = 256  # LM: Latin-hypercube starts screened by their loss
    screen_factor: Annotated[float, Field(gt=1)] = 2.0  # LM: box x0/f..x0*f of positive values without a prior
    # LM: Cauchy termination: a step below 0.1 % of the free values and a change below 1e-3
    # standard errors in every residual (the residuals are in units of their bootstrap scales)
    lm_rtol: Annotated[float, Field(gt=0)] = 1e-3
    lm_atol: Annotated[float, Field(gt=0)] = 1e-3
    # LM: the residuals' Jacobian: "forward" (exact, forward mode through the solve) or
    # "central" (central differences at ± lm_fd_step in free coordinates: a secant across the
    # loss's steps where a motoneuron spike count changes, docs/fitting.md)
    lm_jacobian: Literal["forward", "central"] = "forward"
    lm_fd_step: Annotated[float, Field(gt=0)] = 1e-2
    #: the fit job's profile likelihoods (:mod:`stickjax.fit.profile`, by LM whatever the method): these shared
    #: values, each held at ``profile_z`` Laplace standard errors from the optimum with every
    #: other value re-optimised by LM (``profile_steps`` steps a point)
    profile: Annotated[tuple[str, ...], Field(strict=False)] = ()
    profile_z: Annotated[tuple[float, ...], Field(strict=False, min_length=1)] = (-1.645, 1.645)
    profile_steps: Annotated[int, Field(ge=1)] = 25

    @property
    def forward_only(self) -> bool:
        """Whether the fit runs the model forward only (CMA-ES, or LM with central
        differences), never differentiating a run (the Laplace step is apart)."""
        return self.method == "cmaes" or (self.method == "lm" and self.lm_jacobian == "central")

    def resolved(self) -> JointOptions:
        """These options with ``run.backend = "auto"`` made concrete for the fit's own runs:
        ``"numba"`` where the fit runs forward only and the numba loop is the fastest path
        (:func:`stickjax.solve.settings.numba_is_fastest`), else unchanged (the lean loop
        under a trace on the CPU, diffrax on GPUs). The Laplace step differentiates its runs
        through diffrax whatever this says (:func:`stickjax.fit.uncertainty.forward_mode`)."""
        if self.run.backend == "auto" and self.forward_only and numba_is_fastest(self.run):
            return dataclasses.replace(self, run=dataclasses.replace(self.run, backend="numba"))
        return self


@dataclasses.dataclass(frozen=True)
class JointSpec:
    """What a joint fit trains: ``shared`` and ``per_trial`` paths with their constraints,
    ``priors`` (path → standard deviation of ``ln x``, log-normal around the start value), and
    ``per_leg`` values, one per leg (LM, RM) shared by every trial-leg of that leg: the
    measurement model's offset and gain (:data:`stickjax.fit.measurement.MEASUREMENT`, issue
    33's variant b; started at no offset and a gain of 1). ``pooled``: shared paths whose value
    each leg scales by its own factor, partially pooled with a half-normal prior of scale
    ``pooling_sd`` on the legs' spread (:mod:`stickjax.fit.pooling`, variant c)."""

    shared: Mapping[str, Constraint]
    per_trial: Mapping[str, Constraint] = dataclasses.field(default_factory=lambda: {LEVEL: Bounded(-0.15, 0.15)})
    priors: Mapping[str, float] = dataclasses.field(default_factory=dict)
    per_leg: Mapping[str, Constraint] = dataclasses.field(default_factory=dict)
    pooled: tuple[str, ...] = ()
    pooling_sd: float = DEFAULT_SD

    def check(self) -> None:
        """Raise ``ValueError`` naming the entry for an inconsistent spec."""
        check_per_leg(self.per_leg)
        check_pooled(self.pooled, self.pooling_sd, self.shared)
        on_legs = sorted(set(self.priors) & set(self.per_leg))
        if on_legs:
            raise ValueError(f"priors on the per-leg values {', '.join(on_legs)} are not supported")
        both = sorted(set(self.shared) & set(self.per_trial))
        if both:
            raise ValueError(f"{', '.join(both)}: declared both shared and per trial; choose one")
        if not self.shared and not self.per_trial:
            raise ValueError("nothing to train: name at least one shared or per-trial parameter")
        stray = sorted(set(self.priors) - set(self.shared) - set(self.per_trial))
        if stray:
            raise ValueError(f"priors name {', '.join(stray)}, which are not trained")
        bad = sorted(p for p, sd in self.priors.items() if not sd > 0)
        if bad:
            raise ValueError(f"prior widths of {', '.join(bad)} must be > 0")
        commands = sorted(p for p in [*self.shared, *self.per_trial] if p.startswith("commands."))
        if commands:
            raise ValueError(f"{', '.join(commands)}: a joint fit sets the drives through the drive line (drive.*)")


def joint_fingerprint(
    spec: JointSpec, options: JointOptions, data: Sequence[TrialData], subject: Subject, begin: Subject
) -> str:
    """The name of a joint fit (its spec, options, trial-legs, targets and start): an Adam
    checkpoint of another fit is refused."""
    payload = {
        "spec": [
            repr(sorted(spec.shared.items())),
            repr(sorted(spec.per_trial.items())),
            sorted(spec.priors.items()),
            repr(sorted(spec.per_leg.items())),
            *([[list(spec.pooled), spec.pooling_sd]] if spec.pooled else []),  # older fits' names unchanged
        ],
        "options": repr(dataclasses.replace(options, steps=1, checkpoint_every=1, max_wall_s=0.0)),
        "trials": [d.label for d in data],
        "targets": [
            np.asarray(x).round(9).tolist() for d in data for x in jax.tree.leaves((d.targets, d.noise, d.phases))
        ],
        "start": [
            np.asarray(x).round(12).tolist()
            for s in (subject, begin)
            for x in jax.tree.leaves(eqx.filter(s, eqx.is_array))
        ],
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


__all__ = ["JointOptions", "JointSpec", "joint_fingerprint"]
