"""Drive levels from periods: the grid of forward runs that starts each trial-leg's drive level
at its recorded period (:func:`levels_for_periods`), and the held-out refit of one trial-leg's
level to its period alone, by Levenberg–Marquardt (:func:`refit_drive`). Used by :mod:`stickjax.fit.joint`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from stickjax.analysis.observables import crossing_period_ms
from stickjax.fit.constraints import Bounded, Constraint
from stickjax.fit.least_squares import least_squares
from stickjax.fit.param_paths import Subject, set_values
from stickjax.fit.uncertainty import forward_mode

if TYPE_CHECKING:
    from stickjax.fit.joint_spec import JointOptions
    from stickjax.fit.likelihood import TrialData

#: The per-trial drive level's path.
LEVEL = "drive.level_ns"


@eqx.filter_jit  # module level: one compile per shape and run settings, whichever subject
def _grid_periods(subject: Subject, levels: jax.Array, run) -> jax.Array:
    def period(level):
        traj = set_values(subject, {LEVEL: level}).run(run)
        mask = (traj.ts_ms >= run.transient_ms).astype(traj.ts_ms.dtype)
        return jnp.where(traj.ok, crossing_period_ms(traj.ts_ms, traj.fti_deg, mask), jnp.nan)

    return jax.vmap(period)(levels)


def pick_level(levels: np.ndarray, periods_ms: np.ndarray, target_ms: float) -> float:
    """The level whose period matches ``target_ms``: linear interpolation in the grid segment
    that brackets it nearest to level 0, else the grid level with the closest period."""
    levels, periods = np.asarray(levels, float), np.asarray(periods_ms, float)
    ok = np.isfinite(periods)
    if not np.any(ok):
        raise RuntimeError("no drive level on the grid gives an oscillation; widen the level bounds")
    best = None
    for i in range(levels.size - 1):
        a, b = periods[i], periods[i + 1]
        if np.isfinite(a) and np.isfinite(b) and (a - target_ms) * (b - target_ms) <= 0 and a != b:
            lv = levels[i] + (target_ms - a) / (b - a) * (levels[i + 1] - levels[i])
            if best is None or abs(lv) < abs(best):
                best = lv
    if best is not None:
        return float(best)
    return float(levels[ok][np.argmin(np.abs(periods[ok] - target_ms))])


def level_grid(constraint: Constraint, n: int) -> np.ndarray:
    """``n`` levels spread inside the level's constraint (its interval, without the ends)."""
    if isinstance(constraint, Bounded):
        span = constraint.upper - constraint.lower
        return np.linspace(constraint.lower + 0.02 * span, constraint.upper - 0.02 * span, n)
    raise ValueError(f"{LEVEL} needs a Bounded constraint for the level search")


def levels_for_periods(subject: Subject, constraint: Constraint, periods_ms: Sequence[float], options: JointOptions):
    """Per target period, the drive level whose forward run matches it (a grid of
    ``options.level_grid`` forward runs, shared by all targets); also returns the grid."""
    levels = level_grid(constraint, options.level_grid)
    periods = np.asarray(_grid_periods(subject, jnp.asarray(levels), options.run))
    return [pick_level(levels, periods, p) for p in periods_ms], (levels, periods)


def _period_residual(free, args, static):
    """The held-out refit's one residual, ``(P − P*)/σ_P``, as a length-1 vector (NaN where
    the run failed); its solve is differentiated in forward mode."""
    subject, target, sigma = args
    constraint, run = static
    traj = set_values(subject, {LEVEL: constraint.from_free(free[LEVEL])}).run(run)
    mask = (traj.ts_ms >= run.transient_ms).astype(traj.ts_ms.dtype)
    p = crossing_period_ms(traj.ts_ms, traj.fti_deg, mask)
    return jnp.where(traj.ok, (p - target) / sigma, jnp.nan)[None]


def refit_drive(
    subject: Subject,
    constraint: Constraint,
    data: TrialData,
    options: JointOptions,
    *,
    steps: int = 25,
    tolerance: float = 1e-4,
) -> tuple[float, dict[str, Any]]:
    """The drive level of a held-out trial-leg, fitted **to its period only**: the grid pick,
    then Levenberg–Marquardt on the one residual ``(P − P*)/σ_P`` (forward-mode derivative,
    at most ``steps`` steps, Cauchy tolerances ``tolerance``). Everything else stays frozen.

    Returns the level (nS) and a record (grid, steps, exit flag, final period).
    """
    target, sigma = float(data.targets.period_ms), float(data.noise.period_ms)
    (lv0,), (levels, periods) = levels_for_periods(subject, constraint, [target], options)
    z0 = {LEVEL: jnp.asarray([constraint.to_free(jnp.asarray(lv0))])}
    run = forward_mode(options).run.for_gradients()
    d = least_squares(
        _period_residual,
        z0,
        (subject, jnp.asarray(target), jnp.asarray(sigma)),
        (constraint, run),
        max_steps=steps,
        rtol=tolerance,
        atol=tolerance,
    )
    flag = d.state["exit_flags"][0]
    level = lv0 if flag == "non-finite" else float(constraint.from_free(d.state["best_free"][LEVEL][0]))
    return level, {
        "target_period_ms": target,
        "period_scale_ms": sigma,
        "grid_levels_ns": levels.tolist(),
        "grid_periods_ms": [None if not np.isfinite(p) else float(p) for p in periods],
        "grid_pick_ns": lv0,
        "level_ns": level,
        "method": "lm",
        "exit_flag": flag,
        "descent_steps": int(d.state["steps_per_start"][0]),
    }


__all__ = ["LEVEL", "level_grid", "levels_for_periods", "pick_level", "refit_drive"]
