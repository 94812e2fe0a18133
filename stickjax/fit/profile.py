"""Profile likelihoods of a joint fit: each profiled value held at points around the optimum,
every other trained value re-optimised by the fit's own Levenberg–Marquardt.

For a value ``P`` with free coordinate ``z_P`` (``ln x`` for a positive value, the logit for a
bounded one) and step ``s`` (its Laplace standard error in that coordinate where the Laplace
step gave one, else :data:`DEFAULT_STEP_FREE`), the profile at ``k`` is

    rise(k) = min over the others of loss(z_P = ẑ_P + k·s) − loss(ẑ),

each point's re-optimisation started at the optimum's other values and ending with its own
exit flag (:data:`stickjax.fit.least_squares.EXIT_FLAGS`). Where the Laplace approximation
holds, ``rise(k) = k²/2``. The 90 % profile interval is where the rise stays below
``χ²₁(0.90)/2`` (:data:`THRESHOLD_90`), read by linear interpolation between the optimum and
the sampled points on each side; an end that the sampled points do not reach is ``None``, with
the farthest value sampled there (``lower_beyond``, ``upper_beyond``). A point whose rise is
negative found a lower loss than the optimum: the fit did not end at the optimum, and
:func:`profile_value` says so (``below_optimum``).

As Data2Dynamics and pyPESTO do, each profile point is a fit of its own, so a profile costs
``len(zs)`` least-squares fits of one start.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import chi2

from stickjax.fit.constraints import Constraint
from stickjax.fit.joint import JointOptions, joint_start_residuals
from stickjax.fit.least_squares import least_squares

#: χ²₁'s 0.90 quantile
CHI2_1_90 = float(chi2.ppf(0.90, 1))
#: the loss rise (a negative log-likelihood's) at the ends of a 90 % profile interval
THRESHOLD_90 = CHI2_1_90 / 2
#: the profile's step in free coordinates where no Laplace standard error exists (0.1 = ±10 %
#: of a positive value per unit of ``z``)
DEFAULT_STEP_FREE = 0.1


def pinned_residuals(free: dict[str, jax.Array], args: Any, static: Any) -> jax.Array:
    """Residuals with one value held: ``args = (the residuals' args, the held free value)``,
    ``static = (their static, its path, the residual function)``."""
    (inner_args, held), (inner_static, path, residual_fn) = args, static
    return residual_fn({**free, path: held}, inner_args, inner_static)


def interval_90(optimum: float, points: Sequence[Mapping[str, Any]]) -> dict[str, float | None]:
    """The 90 % profile interval in the value's own units (module docstring): ``lower`` and
    ``upper``, each ``None`` where the points do not reach the threshold, then with
    ``lower_beyond`` / ``upper_beyond`` the farthest value sampled on that side."""
    out: dict[str, float | None] = {}
    for side, sign in (("lower", -1), ("upper", 1)):
        pts = sorted((r for r in points if np.sign(r["z"]) == sign), key=lambda r: abs(r["z"]))
        prev_v, prev_rise, end = optimum, 0.0, None
        for r in pts:
            if r["profile_rise"] >= THRESHOLD_90 > prev_rise:
                w = (THRESHOLD_90 - prev_rise) / (r["profile_rise"] - prev_rise)
                end = prev_v + w * (r["value"] - prev_v)
                break
            prev_v, prev_rise = r["value"], r["profile_rise"]
        out[side] = end
        if end is None and pts:
            out[f"{side}_beyond"] = pts[-1]["value"]
    return out


def profile_value(
    path: str,
    free_hat: Mapping[str, jax.Array],
    loss_hat: float,
    constraint: Constraint,
    args: Any,
    static: Any,
    options: JointOptions,
    *,
    step_free: float | None = None,
    residual_fn: Callable[..., jax.Array] = joint_start_residuals,
    log: Callable[[str], None] | None = None,
    on_point: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """The profile of the shared value ``path`` around the optimum ``free_hat`` (one start's
    free coordinates, loss ``loss_hat``): at ``options.profile_z`` steps of ``step_free`` (the
    Laplace SE in free coordinates; ``None``: :data:`DEFAULT_STEP_FREE`), each point
    re-optimised by ``options``' least squares with ``options.profile_steps`` steps. ``args``
    and ``static`` are ``residual_fn``'s (for the joint residuals, the default, those of
    :func:`~stickjax.fit.joint.joint_loss_function` and
    :func:`~stickjax.fit.joint.least_squares_static`). ``log`` gets a line per point,
    ``on_point`` each point's row as it is done (a progress bar's hook)."""
    if path not in free_hat or np.ndim(free_hat[path]) != 0:
        raise ValueError(f"profile: {path} is not a shared scalar value of the fit")
    step = float(step_free) if step_free is not None and np.isfinite(step_free) else DEFAULT_STEP_FREE
    others = {k: jnp.asarray(v)[None] for k, v in free_hat.items() if k != path}
    rows = []
    for z in options.profile_z:
        held = jnp.asarray(free_hat[path]) + z * step
        end = least_squares(
            pinned_residuals, others, (args, held), (static, path, residual_fn), max_steps=options.profile_steps,
            rtol=options.lm_rtol, atol=options.lm_atol, jacobian=options.lm_jacobian, fd_step=options.lm_fd_step,
        )  # fmt: skip
        loss = float(np.asarray(end.state["best_loss"])[0])
        rows.append({
            "z": float(z), "value": float(constraint.from_free(held)), "laplace_rise": 0.5 * z * z,
            "profile_rise": loss - loss_hat if np.isfinite(loss) else None, "exit_flag": end.state["exit_flags"][0],
            "steps": int(end.state["steps_per_start"][0]), "grad_norm_free": end.state["grad_norm_free"][0],
        })  # fmt: skip
        if on_point:
            on_point(rows[-1])
        if log:
            rise = rows[-1]["profile_rise"]
            log(f"profile {path} at z = {z:+.3f}: rise {rise if rise is None else round(rise, 3)} "
                f"({rows[-1]['exit_flag']}, {rows[-1]['steps']} steps; Laplace {0.5 * z * z:.3f})")  # fmt: skip
    optimum = float(constraint.from_free(jnp.asarray(free_hat[path])))
    finite = [r for r in rows if r["profile_rise"] is not None]
    return {
        "optimum": optimum,
        "step_free": step,
        "step_from": "laplace" if step_free is not None and np.isfinite(step_free) else "default",
        "points": rows,
        "interval_90": interval_90(optimum, finite),
        "converged": sum(r["exit_flag"] == "converged" for r in rows),
        "below_optimum": [r["z"] for r in finite if r["profile_rise"] < 0],
    }


__all__ = ["CHI2_1_90", "DEFAULT_STEP_FREE", "THRESHOLD_90", "interval_90", "pinned_residuals", "profile_value"]
