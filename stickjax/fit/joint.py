"""Joint fits over several recorded trial-legs, with shared and per-trial parameters (T10).

A joint fit trains two kinds of parameter at once:

* **shared** — one value for every trial-leg: spring constants, viscosity, CPG time constants,
  and the drive line's direction and base (:class:`~stickjax.fit.drive.DriveLine`);
* **per trial** — one value per trial-leg: by default the scalar drive level
  ``drive.level_ns``, which moves (g_app5, g_app6) along the shared line. Any named parameter
  may be per trial instead.

The loss is the sum over trial-legs of the Gaussian negative log-likelihood of
:mod:`stickjax.fit.likelihood`, plus a log-normal prior ``½ ((ln x − ln x₀)/σ)²`` for each
parameter that has one (``x₀`` = the start value, e.g. the published spring constant). Starts ×
trial-legs run as one batch: the trial-legs are ``vmap``-ed inside each start's loss, the starts
by :func:`~stickjax.fit.descent.descend`.

Each trial-leg's drive level starts where a grid of forward runs matches its period
(:func:`levels_for_periods`); :func:`refit_drive` does so, then descends, for a held-out one.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from stickjax.fit import pooling
from stickjax.fit.constraints import Constraint, Positive
from stickjax.fit.descent import descend
from stickjax.fit.drive_levels import LEVEL, level_grid, levels_for_periods, pick_level, refit_drive
from stickjax.fit.fit import cycles_in_window, require_float64
from stickjax.fit.gait_phase_loss import has_stance, stance_margin_deg
from stickjax.fit.joint_result import JointResult, joint_result
from stickjax.fit.joint_spec import JointOptions, JointSpec, joint_fingerprint
from stickjax.fit.least_squares import least_squares, screen_candidates, screen_starts, solver_record
from stickjax.fit.likelihood import TrialData, nll_residuals, nll_terms
from stickjax.fit.measurement import NEUTRAL, legs_of, per_trial_measurement, targets_on_model_scale
from stickjax.fit.param_paths import Subject, get_values, set_values
from stickjax.fit.uncertainty import forward_mode


@dataclasses.dataclass(frozen=True)
class _Static:
    shared: tuple[tuple[str, Constraint], ...]
    per_trial: tuple[tuple[str, Constraint], ...]
    priors: tuple[tuple[str, float], ...]
    options: JointOptions
    n_cycles: int
    per_leg: tuple[tuple[str, Constraint], ...] = ()
    pooled: tuple[tuple[str, ...], float] = ((), pooling.DEFAULT_SD)  # paths, the prior's scale of σ


def _values(free: dict[str, jax.Array], pairs) -> dict[str, jax.Array]:
    return {p: c.from_free(free[p]) for p, c in pairs}


def _per_trial_runs(free: dict[str, jax.Array], args, static: _Static, measure):
    """Every trial-leg's run at ``free``, reduced by ``measure(traj, target, sigma, n, margin,
    phases)`` under ``vmap`` (``margin``: the leg's stance margin, ``None`` for the FE system;
    ``phases``: the recorded gait phases, ``None`` without gait-phase terms); also the trained
    values in the constrained space (the priors' arguments). With a measurement model (per-leg
    offset and gain, :mod:`stickjax.fit.measurement`) each trial-leg's targets are compared on
    its leg's scale; with pooled mechanics each trial-leg runs with its leg's values."""
    subject, targets, noise, n_used, _, phases, leg_index = args
    o = static.options
    shared = _values(free, static.shared)
    per = _values(free, static.per_trial)
    runs = per | pooling.per_trial_values(free, static.pooled[0], shared, leg_index)  # not the priors': shared
    legs = _values(free, static.per_leg)
    offset, gain = per_trial_measurement(legs, leg_index)
    base = set_values(subject, shared)

    def one(vals, target, sigma, n, ph, off, g):
        trial = set_values(base, vals)
        traj = trial.run(o.run.for_gradients())
        if static.per_leg:
            target, sigma = targets_on_model_scale(target, sigma, off, g)
        return measure(traj, target, sigma, n, stance_margin_deg(trial.model, traj), ph)

    return jax.vmap(one)(runs, targets, noise, n_used, phases, offset, gain), {**shared, **per, **legs}


def _nll_kwargs(static: _Static) -> dict[str, Any]:
    o = static.options
    return {
        "settings": o.likelihood,
        "transient_ms": o.run.transient_ms,
        "dt_ms": o.run.save_dt_ms,
        "n_cycles": static.n_cycles,
    }


def joint_start_loss(free: dict[str, jax.Array], args, static: _Static):
    """Loss of one start: the summed NLL over trial-legs plus the priors; aux = per-trial terms."""
    centres = args[4]

    def measure(traj, target, sigma, n, margin, phases):
        terms = nll_terms(traj, target, sigma, **_nll_kwargs(static), n_used=n, stance_margin_deg=margin, phases=phases)
        return terms, traj.ok

    (terms, ok), both = _per_trial_runs(free, args, static, measure)
    prior = sum(
        (0.5 * jnp.sum(jnp.square((jnp.log(both[p]) - centres[p]) / sd)) for p, sd in static.priors),
        jnp.zeros(()),
    ) + sum((0.5 * jnp.sum(jnp.square(r)) for r in pooling.prior_residuals(free, *static.pooled)), jnp.zeros(()))
    data = sum(jnp.sum(v) for v in terms.values())
    total = jnp.where(jnp.all(ok), data + prior, jnp.nan)
    return total, {"terms": terms, "prior": prior}


def joint_start_residuals(free: dict[str, jax.Array], args, static: _Static) -> jax.Array:
    """The weighted residuals of :func:`joint_start_loss` (every trial-leg's, then the priors'):
    ``½ Σ r²`` is the loss."""
    centres = args[4]

    def measure(traj, target, sigma, n, margin, phases):
        r = nll_residuals(traj, target, sigma, **_nll_kwargs(static), n_used=n, stance_margin_deg=margin, phases=phases)
        return jnp.where(traj.ok, r, jnp.nan)

    data, both = _per_trial_runs(free, args, static, measure)
    prior = [jnp.reshape((jnp.log(both[p]) - centres[p]) / sd, -1) for p, sd in static.priors]
    prior += pooling.prior_residuals(free, *static.pooled)
    return jnp.concatenate([data.reshape(-1), *prior])


def _stack(data: Sequence[TrialData], options: JointOptions):
    """Targets and scales stacked over trial-legs, how many whole periods of its own each
    trial-leg's model cycle is folded over (so a trial's loss does not depend on the others),
    and, with gait-phase terms, the recorded gait phases."""
    stack = lambda items: jax.tree.map(lambda *xs: jnp.stack(xs), *items)  # noqa: E731
    n_used = jnp.asarray([cycles_in_window([d.targets], options) for d in data])
    phases = None
    if options.likelihood.gait_phase:
        missing = [d.label for d in data if d.phases is None]
        if missing:
            raise ValueError(f"{', '.join(missing)}: no recorded gait phases (trial data made without gait_phase)")
        phases = stack([d.phases for d in data])
    return stack([d.targets for d in data]), stack([d.noise for d in data]), n_used, phases


def _static(spec: JointSpec, options: JointOptions, data: Sequence[TrialData]) -> _Static:
    """The hashable settings of the loss; ``n_cycles`` is the most periods any trial-leg folds."""
    step_options = dataclasses.replace(
        options, steps=1, checkpoint_every=1, n_starts=1, seed=0, start_spread=0.0, max_wall_s=0.0, max_backtracks=0
    )
    return _Static(
        tuple(spec.shared.items()),
        tuple(spec.per_trial.items()),
        tuple(spec.priors.items()),
        step_options,
        max(cycles_in_window([d.targets], options) for d in data),
        tuple(spec.per_leg.items()),
        (tuple(spec.pooled), spec.pooling_sd),
    )


# --------------------------------------------------------------------------------------------
# The fit.


def joint_starts(
    subject: Subject, spec: JointSpec, options: JointOptions, levels0: np.ndarray, n_legs: int = 0
) -> dict[str, jax.Array]:
    """Free-coordinate starts: start 0 is the model (levels from the period search; the
    ``n_legs`` legs' measurement models neutral), the others jitter it by
    ``options.start_spread`` (seeded)."""
    n_trials = levels0.shape[0]
    values = get_values(subject, [*spec.shared, *spec.per_trial])
    for p, c in spec.shared.items():
        c.check(p, values[p])
    base = {p: np.asarray(c.to_free(jnp.asarray(values[p]))) for p, c in spec.shared.items()}
    for p, c in spec.per_trial.items():
        v = levels0 if p == LEVEL else np.broadcast_to(values[p], (n_trials, *np.shape(values[p])))
        c.check(p, np.asarray(v))
        base[p] = np.asarray(c.to_free(jnp.asarray(v)))
    if (spec.per_leg or spec.pooled) and not n_legs:
        raise ValueError("per-leg values need the number of legs (n_legs)")
    for p, c in spec.per_leg.items():
        base[p] = np.asarray(c.to_free(jnp.full((n_legs,), NEUTRAL[p])))
    base |= pooling.starts(spec.pooled, spec.pooling_sd, n_legs)
    rng = np.random.default_rng(options.seed)
    starts = [
        {p: z + (options.start_spread * rng.standard_normal(z.shape) if i else 0.0) for p, z in base.items()}
        for i in range(options.n_starts)
    ]
    return {p: jnp.asarray(np.stack([s[p] for s in starts])) for p in base}


def _screened_starts(begin, spec, options, data, levels0, args, progress, log):
    """The best ``n_starts`` of the screen (or, without one, the usual starts): ``(free0,
    screen record)``."""
    static = _static(spec, options, data)
    if options.screen_points:
        first = joint_starts(begin, spec, dataclasses.replace(options, n_starts=1), levels0, len(legs_of(data)[0]))
        constraints = {**spec.shared, **spec.per_trial, **spec.per_leg, **pooling.constraints(spec.pooled)}
        widths, centres = pooling.screen_priors(spec.pooled)  # each η in its prior's 95 % box
        candidates = screen_candidates(
            first, constraints, {**spec.priors, **widths}, {**args[4], **centres}, options.screen_points,
            options.screen_factor, options.seed,
        )  # fmt: skip
        if log:
            log(f"screen: {options.screen_points} Latin-hypercube starts and the default start, by their loss")
        # one batch on an accelerator (its loops are latency-bound); chunks on the CPU, for the bar
        chunk = 32 if jax.default_backend() == "cpu" else options.screen_points + 1
        free0, picked, screened = screen_starts(
            joint_start_loss, candidates, args, static, options.n_starts, chunk=chunk, progress=progress
        )
    else:
        free0 = joint_starts(begin, spec, options, levels0, len(legs_of(data)[0]))
        picked, screened = np.arange(options.n_starts), np.asarray([])
    return free0, {"picked": picked, "losses": screened}


def least_squares_static(spec: JointSpec, options: JointOptions, data: Sequence[TrialData]) -> _Static:
    """The residuals' settings for LM: solves in forward mode for the exact Jacobian, plain
    forward runs for central differences (``options.lm_jacobian``)."""
    central = options.lm_jacobian == "central"
    return _static(spec, options if central else forward_mode(options), data)


def _least_squares_descent(begin, spec, options, data, levels0, args, progress, log):
    """Screen, then Levenberg–Marquardt from the best ``n_starts`` (the module docstring of
    :mod:`stickjax.fit.least_squares`)."""
    free0, screen = _screened_starts(begin, spec, options, data, levels0, args, progress, log)
    descent = least_squares(
        joint_start_residuals,
        free0,
        args,
        least_squares_static(spec, options, data),
        max_steps=options.steps,
        rtol=options.lm_rtol,
        atol=options.lm_atol,
        jacobian=options.lm_jacobian,
        fd_step=options.lm_fd_step,
        progress=progress,
        log=log,
    )
    return descent, screen


def _cmaes_descent(begin, spec, options, data, levels0, args, progress, log):
    """Screen, then CMA-ES from the best ``n_starts`` (:mod:`stickjax.fit.cmaes`)."""
    from stickjax.fit.cmaes import cmaes

    free0, screen = _screened_starts(begin, spec, options, data, levels0, args, progress, log)
    grad = dataclasses.replace(options, run=dataclasses.replace(options.run, backend="diffrax"))  # numba has no JVP
    descent = cmaes(
        joint_start_loss, free0, args, _static(spec, options, data), generations=options.steps,
        sigma=options.start_spread, popsize=options.cmaes_popsize, patience=options.patience,
        min_delta=options.min_delta, seed=options.seed, progress=progress, log=log,
        grad_static=_static(spec, grad, data),
    )  # fmt: skip
    return descent, screen


def check_trials(data: Sequence[TrialData]) -> None:
    """Raise ``ValueError`` for no trial-legs or one named twice."""
    if not data:
        raise ValueError("a joint fit needs at least one trial-leg")
    labels = [d.label for d in data]
    twice = sorted({x for x in labels if labels.count(x) > 1})
    if twice:
        raise ValueError(f"trial-leg named twice: {', '.join(twice)}")


def joint_loss_function(subject: Subject, data: Sequence[TrialData], spec: JointSpec, options: JointOptions):
    """The loss :func:`joint_fit` minimises, ``loss(free) -> (total, aux)``, and the args it
    closes over (for tests and studies: gradient checks, CMA-ES baselines)."""
    spec.check()
    check_trials(data)
    targets, noise, n_used, phases = _stack(data, options)
    if options.likelihood.gait_phase and not has_stance(subject.model):
        raise ValueError("likelihood.gait_phase needs the leg (system = 'leg'): the FE system has no stance")
    centres = {p: jnp.log(jnp.asarray(get_values(subject, [p])[p])) for p in spec.priors}
    static = _static(spec, options, data)
    args = (subject, targets, noise, n_used, centres, phases, jnp.asarray(legs_of(data)[1]))
    return (lambda free: joint_start_loss(free, args, static)), args, static


def joint_residual_function(subject: Subject, data: Sequence[TrialData], spec: JointSpec, options: JointOptions):
    """``residuals(free) -> r`` with ``½ Σ r²`` = the loss of :func:`joint_loss_function`."""
    _, args, static = joint_loss_function(subject, data, spec, options)
    return lambda free: joint_start_residuals(free, args, static)


def joint_fit(
    subject: Subject,
    data: Sequence[TrialData],
    spec: JointSpec,
    options: JointOptions | None = None,
    *,
    levels0: Sequence[float] | None = None,
    start: Mapping[str, Any] | None = None,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = False,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> JointResult:
    """Fit ``spec`` to the trial-legs ``data`` jointly.

    Args:
        subject: the start: model, commands and a :class:`~stickjax.fit.drive.DriveLine`.
        data: one :class:`~stickjax.fit.likelihood.TrialData` per trial-leg.
        spec: shared and per-trial parameters, priors.
        options: :class:`JointOptions`.
        levels0: start drive levels per trial-leg (default: the period search).
        start: start values of shared parameters (e.g. an earlier fit's), replacing the
            subject's; the priors stay centred on the subject's values.
        checkpoint: as :func:`stickjax.fit` (Adam only).
        resume: as :func:`stickjax.fit` (Adam only).
        progress: progress bars.
        log: a callable that takes one line of text per stage.
    """
    require_float64("joint_fit")
    options = options or JointOptions()
    if options.method != "adam" and resume and checkpoint is not None and os.path.exists(checkpoint):
        raise ValueError(
            f"{checkpoint}: a checkpoint of an Adam fit; method = {options.method!r} keeps none: remove the "
            "file, or resume with --set fit.method=adam"
        )
    if options.method == "adam" and options.run.backend == "numba":
        raise ValueError(
            "fit method 'adam' differentiates the runs, and backend 'numba' has no derivatives: use method 'lm' "
            "with lm_jacobian 'central' (forward runs only), method 'cmaes', or another backend"
        )
    options = options.resolved()  # backend "auto": numba for a forward-only fit on the CPU
    if options.method == "cmaes" and not options.start_spread > 0:
        raise ValueError("fit method 'cmaes' takes its step size from start_spread, which must be > 0")
    loss, args, static = joint_loss_function(subject, data, spec, options)
    t0 = time.perf_counter()
    stray = sorted(set(start or {}) - set(spec.shared))
    if stray:
        raise ValueError(f"start values for {', '.join(stray)}, which are not shared trained parameters")
    begin = set_values(subject, dict(start)) if start else subject
    if LEVEL in spec.per_trial and levels0 is None:
        levels0, _ = levels_for_periods(
            begin, spec.per_trial[LEVEL], [float(d.targets.period_ms) for d in data], options
        )
        if log:
            log("start drive levels (period search): " + ", ".join(f"{x:.4f}" for x in levels0))
    lv = np.asarray(levels0 if levels0 is not None else np.zeros(len(data)), float)
    if options.method in ("lm", "cmaes"):
        run = _least_squares_descent if options.method == "lm" else _cmaes_descent
        descent, screen = run(begin, spec, options, data, lv, args, progress, log)
        wall = time.perf_counter() - t0
        result = joint_result(descent, subject, spec, data, descent.state["best_free"], loss, args, wall)
        if options.method == "lm":
            tolerances = {"rtol": options.lm_rtol, "atol": options.lm_atol, "max_steps": options.steps}
            tolerances |= {"jacobian": options.lm_jacobian}
            if options.lm_jacobian == "central":
                tolerances["fd_step"] = options.lm_fd_step
        else:
            tolerances = {"patience": options.patience, "min_delta": options.min_delta}
            tolerances["max_generations"] = options.steps
        result.solver = solver_record(descent, screen, options.screen_points, tolerances, options.method)
        result.solver["backend"] = options.run.backend  # the forward runs' integrator, "auto" resolved
        if options.method == "cmaes":
            result.solver["evaluations"] = descent.state["evaluations"]
        return result
    free0 = joint_starts(begin, spec, options, lv, len(legs_of(data)[0]))
    descent = descend(
        joint_start_loss,
        free0,
        args,
        static,
        **options.descend_kwargs(),
        checkpoint=checkpoint,
        fingerprint=joint_fingerprint(spec, options, data, subject, begin),
        resume=resume,
        progress=progress,
        log=log,
        failure_hint=f"solver failure (max_steps={options.run.max_steps}) or a diverging run",
    )
    wall = time.perf_counter() - t0
    return joint_result(descent, subject, spec, data, descent.state["best_free"], loss, args, wall)


__all__ = [
    "LEVEL", "JointOptions", "JointResult", "JointSpec", "Positive", "check_trials", "joint_fit",
    "joint_start_loss", "joint_start_residuals", "joint_starts", "joint_loss_function",
    "joint_residual_function", "level_grid", "levels_for_periods", "pick_level", "refit_drive"]  # fmt: skip
