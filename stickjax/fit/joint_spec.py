"""What a joint fit trains and how (:mod:`stickjax.fit.joint`): :class:`JointSpec` (the shared
and per-trial parameters, their constraints and priors) and :class:`JointOptions` (the
optimiser, the screen, the likelihood and the runs)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Annotated, Literal

from pydantic import Field
from pydantic.dataclasses import dataclass

from stickjax.fit.constraints import Bounded, Constraint
from stickjax.fit.drive_levels import LEVEL
from stickjax.fit.fit import DescentOptions
from stickjax.fit.likelihood import LikelihoodSettings
from stickjax.solve.settings import STRICT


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


@dataclasses.dataclass(frozen=True)
class JointSpec:
    """What a joint fit trains: ``shared`` and ``per_trial`` paths with their constraints, and
    ``priors`` (path → standard deviation of ``ln x``, log-normal around the start value)."""

    shared: Mapping[str, Constraint]
    per_trial: Mapping[str, Constraint] = dataclasses.field(default_factory=lambda: {LEVEL: Bounded(-0.15, 0.15)})
    priors: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def check(self) -> None:
        """Raise ``ValueError`` naming the entry for an inconsistent spec."""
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


__all__ = ["JointOptions", "JointSpec"]
