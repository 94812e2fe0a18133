"""``fit``: gradient-based fitting of FE-system parameters and commands to recorded gait.

A fit trains a chosen set of leaves of ``(model, commands)``, addressed by dotted paths such as
``springs.k_extensor_extension`` or ``commands.g_app5_ns``, each through a reversible
constraint (:class:`Positive`, :class:`Bounded`). Several starts run as one ``vmap``-ed batch;
a start whose loss, gradient or solve is not finite is masked (its parameters stay at its best
step) and reported. Each start stops when its best loss has not improved by ``min_delta``
(relative) for ``patience`` steps. The fit state can be checkpointed and resumed.

Loss (see :mod:`stickjax.fit.losses`): per target trial, the angle-range, gait-phase (period,
flexing fraction) and phase-aligned waveform terms of one simulated run; averaged over trials.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Annotated, Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from pydantic import Field
from pydantic.dataclasses import dataclass

from stickjax.analysis.steps import phase_average, summarize_steps, trial_steps
from stickjax.fit import losses as losses
from stickjax.fit.constraints import Bounded, Constraint, Positive
from stickjax.fit.descent import Descent, adam, descend
from stickjax.fit.param_paths import Subject, get_values, set_values
from stickjax.fit.result import FitResult
from stickjax.io.recordings import RecordedTrial
from stickjax.model.fe import FECommands, FESystem
from stickjax.solve.settings import STRICT, RunSettings

#: The parameters a recorded-FTi fit trains by default: both spring-constant sets, the
#: viscosity and the two CPG drives.
DEFAULT_TRAINED: dict[str, Constraint] = {
    "springs.k_extensor_extension": Positive(),
    "springs.k_flexor_extension": Positive(),
    "springs.k_extensor_flexion": Positive(),
    "springs.k_flexor_flexion": Positive(),
    "joint.viscosity_b_v_g_per_s": Positive(),
    "commands.g_app5_ns": Positive(),
    "commands.g_app6_ns": Positive(),
}


# --------------------------------------------------------------------------------------------
# Targets from recorded trials.


def targets_from_trial(trial: RecordedTrial, n_bins: int = 50, threshold_deg: float = 15.0) -> losses.GaitTargets:
    """Median period, flexing fraction and γ range, and the mean cycle, of a trial's steps."""
    steps = trial_steps(trial, threshold_deg=threshold_deg)
    if len(steps) < 2:
        raise ValueError(f"{trial.label}: found {len(steps)} complete steps, need at least 2 to fit")
    s = summarize_steps(steps)
    _, mean, _ = phase_average(trial.t_ms, trial.gamma_deg, steps, n_bins)
    f = lambda x: jnp.asarray(x, dtype=float)  # noqa: E731
    cycle = losses.rise_aligned_cycle(mean)
    return losses.GaitTargets(f(s.period_ms), f(s.flexing_fraction), f(s.fti_min_deg), f(s.fti_max_deg), f(cycle))


# --------------------------------------------------------------------------------------------
# Options, state and result.


@dataclass(frozen=True, config=STRICT)
class DescentOptions:
    """The descent of a fit (shared by :class:`FitOptions` and
    :class:`stickjax.fit.joint.JointOptions`); the run itself (time span, solver, tolerances)
    is ``run``.

    ``run.t_end_ms − run.transient_ms`` must hold at least two periods of the slowest target;
    the mean model cycle is folded over as many whole target periods as fit in it (with 30 %
    headroom).
    """

    steps: Annotated[int, Field(ge=1)] = 100
    learning_rate: Annotated[float, Field(gt=0)] = 0.03
    lr_decay: Annotated[float, Field(gt=0, le=1)] = 1.0  # learning rate × lr_decay per step (1 = constant)
    n_starts: Annotated[int, Field(ge=1)] = 4
    start_spread: Annotated[float, Field(ge=0)] = 0.1  # std of the start jitter in free coordinates
    seed: Annotated[int, Field(ge=0)] = 0
    patience: Annotated[int, Field(ge=1)] = 15
    min_delta: Annotated[float, Field(ge=0)] = 1e-3  # relative improvement of the best loss that resets patience
    checkpoint_every: Annotated[int, Field(ge=1)] = 10
    max_wall_s: Annotated[float, Field(ge=0)] = 0.0  # stop after this much wall time (s); 0 = no limit
    max_backtracks: Annotated[int, Field(ge=0)] = 3  # non-finite steps in a row retried at half the step
    run: RunSettings = RunSettings()

    def descend_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of :func:`~stickjax.fit.descent.descend` these options set."""
        names = (
            "steps",
            "learning_rate",
            "lr_decay",
            "patience",
            "min_delta",
            "checkpoint_every",
            "max_wall_s",
            "max_backtracks",
        )
        return {k: getattr(self, k) for k in names}


@dataclass(frozen=True, config=STRICT)
class FitOptions(DescentOptions):
    """Settings of :func:`fit`: :class:`DescentOptions` and the loss ``weights``."""

    weights: losses.LossWeights = dataclasses.field(default_factory=losses.LossWeights)

    def optimizer(self) -> optax.GradientTransformation:
        """Adam with an exponentially decaying learning rate (:func:`stickjax.fit.descent.adam`)."""
        return adam(self.learning_rate, self.lr_decay)


# --------------------------------------------------------------------------------------------
# The fit, in named steps.


@dataclasses.dataclass(frozen=True)
class _Static:
    """Everything about a fit that fixes the compiled step (hashable, so a second fit with the
    same settings and shapes reuses the compiled step)."""

    paths: tuple[str, ...]
    constraints: tuple[Constraint, ...]
    options: FitOptions
    n_cycles: int


def _loss_one(free: dict[str, jax.Array], args: tuple[Subject, losses.GaitTargets], static: _Static):
    """Loss of one start (free coordinates) against the stacked targets, and its terms."""
    subject, targets = args
    o = static.options
    s = set_values(subject, {p: c.from_free(free[p]) for p, c in zip(static.paths, static.constraints)})
    traj = s.run(o.run.for_gradients())
    per_target = jax.vmap(
        lambda tg: losses.gait_loss_terms(traj, tg, o.weights, o.run.transient_ms, o.run.save_dt_ms, static.n_cycles)
    )(targets)
    terms = {k: jnp.mean(v) for k, v in per_target.items()}
    total = jnp.where(traj.ok, sum(terms.values()), jnp.nan)
    return total, terms


def _trained_constraints(trained: Mapping[str, Constraint] | Sequence[str] | None) -> dict[str, Constraint]:
    """Path → constraint; a list of paths trains each as :class:`Positive`."""
    if trained is None:
        return dict(DEFAULT_TRAINED)
    out = dict(trained) if isinstance(trained, Mapping) else {p: Positive() for p in trained}
    if not out:
        raise ValueError("nothing to train: pass at least one parameter path")
    return out


def _free_starts(
    subject: Subject,
    trained: dict[str, Constraint],
    options: FitOptions,
    starts: Sequence[Mapping[str, Any]] | None,
) -> dict[str, jax.Array]:
    """The starts in free coordinates, stacked on a leading axis: start 0 is the model, the
    others jitter it by ``options.start_spread`` (seeded), unless ``starts`` are given."""
    start_values = get_values(subject, list(trained))
    for p, c in trained.items():
        c.check(p, start_values[p])
    n = options.n_starts if starts is None else len(starts)
    if n < 1:
        raise ValueError("fit needs at least one start")
    rng = np.random.default_rng(options.seed)
    free_starts = []
    for i in range(n):
        vals = (
            dict(start_values)
            if starts is None
            else {**start_values, **{k: np.asarray(v, float) for k, v in starts[i].items()}}
        )
        unknown = set(vals) - set(trained)
        if unknown:
            raise ValueError(f"start {i} sets untrained parameters: {sorted(unknown)}")
        z = {}
        for p, c in trained.items():
            c.check(p, np.asarray(vals[p]))
            zi = np.asarray(c.to_free(jnp.asarray(vals[p], float)))
            if starts is None and i > 0:
                zi = zi + options.start_spread * rng.standard_normal(zi.shape)
            z[p] = jnp.asarray(zi)
        free_starts.append(z)
    return jax.tree.map(lambda *xs: jnp.stack(xs), *free_starts)


def require_float64(what: str) -> None:
    """``RuntimeError`` unless JAX runs in float64: a fit's likelihood scales (about 1° on γ
    ranges near 100°, periods to 20 ms in 6 s runs) and its reverse-mode gradients through
    thousands of adaptive steps lose their meaning in float32."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            f"{what} needs float64 (JAX is in float32): the loss's scales and the adjoint's sums over "
            "thousands of solver steps are below float32's resolution. Call "
            "jax.config.update('jax_enable_x64', True) before creating any array (the CLI does)."
        )


def cycles_in_window(targets: Sequence[losses.GaitTargets], options: DescentOptions) -> int:
    """How many whole periods of the slowest target the fit window holds (30 % headroom)."""
    longest = max(float(t.period_ms) for t in targets)
    window = options.run.t_end_ms - options.run.transient_ms
    n_cycles = int(window // (1.3 * longest))
    if n_cycles < 1:
        raise ValueError(
            f"the fit window t_end_ms − transient_ms = {window:g} ms cannot hold a target period of {longest:g} ms "
            "with headroom; raise t_end_ms"
        )
    return n_cycles


def _loss_inputs(
    trained: dict[str, Constraint], options: FitOptions, targets: list[losses.GaitTargets]
) -> tuple[_Static, losses.GaitTargets]:
    """The hashable settings of the loss and the targets stacked on a leading axis."""
    paths = list(trained)
    # Settings that do not enter the step are normalised so that they never force a recompile.
    step_options = dataclasses.replace(
        options, steps=1, checkpoint_every=1, n_starts=1, seed=0, start_spread=0.0, max_wall_s=0.0, max_backtracks=0
    )
    static = _Static(tuple(paths), tuple(trained[p] for p in paths), step_options, cycles_in_window(targets, options))
    return static, jax.tree.map(lambda *xs: jnp.stack(xs), *targets)


def _fingerprint(trained, options: FitOptions, targets, subject) -> str:
    payload = {
        "trained": {k: repr(v) for k, v in trained.items()},
        # The step budget and checkpoint interval may change between a run and its resumption.
        "options": repr(dataclasses.replace(options, steps=1, checkpoint_every=1, max_wall_s=0.0)),
        "targets": [np.asarray(leaf).round(9).tolist() for t in targets for leaf in jax.tree.leaves(t)],
        "start": [np.asarray(leaf).round(12).tolist() for leaf in jax.tree.leaves(eqx.filter(subject, eqx.is_array))],
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def _result(
    descent: Descent,
    subject: Subject,
    trained: dict[str, Constraint],
    labels: list[str],
    wall_time_s: float,
) -> FitResult:
    """The best start's values and the record of every start."""
    state = descent.state
    best_loss, best_start = descent.best()
    paths = list(trained)
    values = {p: np.asarray(trained[p].from_free(state["best_free"][p])) for p in paths}
    fitted = set_values(subject, {p: v[best_start] for p, v in values.items()})
    today = datetime.date.today().isoformat()
    return FitResult(
        subject=fitted,
        trained=paths,
        best_start=best_start,
        values=values,
        best_loss=best_loss,
        loss_history=descent.history,
        failed=descent.failed,
        converged=np.asarray(state["converged"]),
        steps_run=int(state["step"]),
        trials=labels,
        provenance={p: f"fitted: {', '.join(labels)} (stickjax.fit {today})" for p in paths},
        wall_time_s=wall_time_s,
    )


def loss_function(
    model: FESystem,
    commands: FECommands,
    targets: losses.GaitTargets | Sequence[losses.GaitTargets],
    *,
    trained: Mapping[str, Constraint] | Sequence[str] | None = None,
    options: FitOptions | None = None,
) -> tuple[Callable[[dict[str, jax.Array]], tuple[jax.Array, dict[str, jax.Array]]], dict[str, jax.Array]]:
    """The loss that :func:`fit` minimises, as a function of the free coordinates of the
    trained parameters, and the start point (the model's values) in those coordinates.

    ``loss(free) -> (total, terms)``; differentiate it with ``jax.grad(lambda z: loss(z)[0])``.
    """
    require_float64("stickjax.fit")
    options = options or FitOptions()
    trained = _trained_constraints(trained)
    target_list = [targets] if isinstance(targets, losses.GaitTargets) else list(targets)
    subject = Subject(model, commands)
    static, stacked = _loss_inputs(trained, options, target_list)
    free0 = jax.tree.map(lambda x: x[0], _free_starts(subject, trained, dataclasses.replace(options, n_starts=1), None))
    return (lambda free: _loss_one(free, (subject, stacked), static)), free0


def fit(
    model: FESystem,
    commands: FECommands,
    targets: losses.GaitTargets | Sequence[losses.GaitTargets],
    *,
    trained: Mapping[str, Constraint] | Sequence[str] | None = None,
    options: FitOptions | None = None,
    trial_labels: Sequence[str] = (),
    starts: Sequence[Mapping[str, Any]] | None = None,
    checkpoint: str | os.PathLike | None = None,
    resume: bool = False,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit the ``trained`` parameters of ``(model, commands)`` to recorded gait ``targets``.

    Args:
        model: the start.
        commands: the start's commands; constant schedules where trained.
        targets: one :class:`~stickjax.fit.losses.GaitTargets` per trial (see
            :func:`targets_from_trial`); the loss is their mean.
        trained: path → constraint, or a list of paths (all :class:`Positive`); default
            :data:`DEFAULT_TRAINED`.
        options: :class:`FitOptions`.
        trial_labels: names of the target trials, recorded in the result and the provenance.
        starts: explicit start values (one mapping path → value per start, missing paths take
            the model's value); default: start 0 is the model, the others jitter it in free
            coordinates by ``options.start_spread`` (seeded).
        checkpoint: file to write the fit state to every ``options.checkpoint_every`` steps and
            at the end; with ``resume=True`` an existing checkpoint of the same fit is continued.
        progress: show a tqdm progress bar.
        log: called with a line of text per step (e.g. ``print``); default silent.

    Returns:
        :class:`FitResult`.

    Raises:
        ValueError: unknown paths, values outside a constraint, a checkpoint of another fit.
    """
    require_float64("stickjax.fit")
    options = options or FitOptions()
    trained = _trained_constraints(trained)
    target_list = [targets] if isinstance(targets, losses.GaitTargets) else list(targets)
    if not target_list:
        raise ValueError("fit needs at least one target")
    subject = Subject(model, commands)
    free0 = _free_starts(subject, trained, options, starts)
    static, stacked = _loss_inputs(trained, options, target_list)
    t_start = time.perf_counter()
    descent = descend(
        _loss_one,
        free0,
        (subject, stacked),
        static,
        **options.descend_kwargs(),
        checkpoint=checkpoint,
        fingerprint=_fingerprint(trained, options, target_list, subject),
        resume=resume,
        progress=progress,
        log=log,
        failure_hint=(
            f"solver failure, e.g. step budget max_steps={options.run.max_steps} exhausted, or a diverging run"
        ),
    )
    labels = list(trial_labels) or [f"target {i}" for i in range(len(target_list))]
    return _result(descent, subject, trained, labels, time.perf_counter() - t_start)


__all__ = [
    "DEFAULT_TRAINED",
    "Bounded",
    "DescentOptions",
    "FitOptions",
    "FitResult",
    "Positive",
    "fit",
    "loss_function",
    "targets_from_trial",
    "cycles_in_window",
]
