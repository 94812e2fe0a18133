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
from pathlib import Path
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
from stickjax.fit.param_paths import Subject, get_values, set_values
from stickjax.io.recordings import RecordedTrial
from stickjax.model.fe import FECommands, FESystem
from stickjax.model.numerics import finite_or_none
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
class FitOptions:
    """Settings of :func:`fit`; the run itself (time span, solver, tolerances) is ``run``.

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
    run: RunSettings = RunSettings()
    weights: losses.LossWeights = dataclasses.field(default_factory=losses.LossWeights)

    def optimizer(self) -> optax.GradientTransformation:
        """Adam with an exponentially decaying learning rate."""
        return optax.adam(optax.exponential_decay(self.learning_rate, 1, self.lr_decay))


@dataclasses.dataclass
class FitResult:
    """The outcome of :func:`fit`.

    Attributes:
        subject: model and commands with the best start's values.
        trained: the trained paths.
        best_start: index of the start with the lowest loss.
        values: per-path best values, shape ``(n_starts, *leaf_shape)``.
        best_loss: per-start best loss (NaN for a start that never produced a finite loss).
        loss_history: per step, the loss of every start (None where masked or not finite).
        failed: start index → reason, for starts that were masked.
        converged: per start, whether early stopping ended it.
        steps_run: optimiser steps taken.
        trials: labels of the target trials.
        provenance: path → ``fitted: <trials> ...`` for every trained value.
        wall_time_s: time of this call (a resumed fit counts only the resumed part).
    """

    subject: Subject
    trained: list[str]
    best_start: int
    values: dict[str, np.ndarray]
    best_loss: np.ndarray
    loss_history: list[list[float | None]]
    failed: dict[int, str]
    converged: np.ndarray
    steps_run: int
    trials: list[str]
    provenance: dict[str, str]
    wall_time_s: float

    @property
    def params(self) -> dict[str, Any]:
        """Best-start value of every trained path (scalars as floats)."""
        return {p: _jsonable(_squeeze_command(p, v[self.best_start])) for p, v in self.values.items()}

    def spread(self) -> dict[str, dict[str, Any]]:
        """Across the starts that did not fail: min, max and relative std of each value."""
        ok = [i for i in range(self.best_loss.size) if i not in self.failed]
        out = {}
        for p, v in self.values.items():
            v = v.reshape(v.shape[0]) if p.startswith("commands.") and v[0].size == 1 else v
            sel = v[ok] if ok else v[:0]
            out[p] = {
                "min": _jsonable(sel.min(axis=0)) if ok else None,
                "max": _jsonable(sel.max(axis=0)) if ok else None,
                "rel_std": _jsonable(sel.std(axis=0) / np.abs(sel.mean(axis=0))) if ok else None,
            }
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "params": self.params,
            "provenance": self.provenance,
            "trials": self.trials,
            "best_start": self.best_start,
            "best_loss": [finite_or_none(x) for x in self.best_loss],
            "spread_across_starts": self.spread(),
            "values_per_start": {
                p: _jsonable(v.reshape(v.shape[0], -1).squeeze(-1) if p.startswith("commands.") else v)
                for p, v in self.values.items()
            },
            "failed_starts": {str(k): v for k, v in self.failed.items()},
            "converged": self.converged.tolist(),
            "steps_run": self.steps_run,
            "loss_history": self.loss_history,
            "wall_time_s": self.wall_time_s,
        }


def _squeeze_command(path: str, x: np.ndarray) -> np.ndarray:
    """A constant command's value has shape (1,); report it as a scalar."""
    return np.asarray(x).reshape(()) if path.startswith("commands.") and np.size(x) == 1 else x


def _jsonable(x: np.ndarray) -> Any:
    x = np.asarray(x)
    return float(x) if x.ndim == 0 else x.tolist()


# --------------------------------------------------------------------------------------------
# The fit.


def _fingerprint(trained, options: FitOptions, targets, subject) -> str:
    payload = {
        "trained": {k: repr(v) for k, v in trained.items()},
        # The step budget and checkpoint interval may change between a run and its resumption.
        "options": repr(dataclasses.replace(options, steps=1, checkpoint_every=1)),
        "targets": [np.asarray(leaf).round(9).tolist() for t in targets for leaf in jax.tree.leaves(t)],
        "start": [np.asarray(leaf).round(12).tolist() for leaf in jax.tree.leaves(eqx.filter(subject, eqx.is_array))],
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def _save_checkpoint(path: Path, state: dict[str, Any], meta: dict[str, Any]) -> None:
    leaves = jax.tree.leaves(state)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        np.savez(fh, meta=np.asarray(json.dumps(meta)), **{f"leaf_{i}": np.asarray(x) for i, x in enumerate(leaves)})
    os.replace(tmp, path)


def _load_checkpoint(path: Path, template: dict[str, Any], fingerprint: str) -> tuple[dict[str, Any], dict[str, Any]]:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        if meta.get("fingerprint") != fingerprint:
            raise ValueError(
                f"{path}: checkpoint belongs to a different fit (trained set, options, targets or start "
                "values differ); remove it or choose another checkpoint path"
            )
        leaves, treedef = jax.tree.flatten(template)
        loaded = [jnp.asarray(z[f"leaf_{i}"]) for i in range(len(leaves))]
    for a, b in zip(leaves, loaded):
        if np.shape(a) != np.shape(b):
            raise ValueError(f"{path}: checkpoint shapes do not match this fit")
    return jax.tree.unflatten(treedef, loaded), meta


@dataclasses.dataclass(frozen=True)
class _Static:
    """Everything about a fit that fixes the compiled step (hashable, so a second fit with the
    same settings and shapes reuses the compiled step)."""

    paths: tuple[str, ...]
    constraints: tuple[Constraint, ...]
    options: FitOptions
    n_cycles: int


def _loss_one(free: dict[str, jax.Array], subject: Subject, targets: losses.GaitTargets, static: _Static):
    """Loss of one start (free coordinates) against the stacked targets, and its terms."""
    o = static.options
    s = set_values(subject, {p: c.from_free(free[p]) for p, c in zip(static.paths, static.constraints)})
    traj = s.run(o.run)
    per_target = jax.vmap(
        lambda tg: losses.gait_loss_terms(traj, tg, o.weights, o.run.transient_ms, o.run.save_dt_ms, static.n_cycles)
    )(targets)
    terms = {k: jnp.mean(v) for k, v in per_target.items()}
    total = jnp.where(traj.ok, sum(terms.values()), jnp.nan)
    return total, terms


def _per_start(mask: jax.Array, new: jax.Array, old: jax.Array) -> jax.Array:
    """``new`` where ``mask`` (one flag per start, leading axis), else ``old``."""
    return jnp.where(mask.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)


@eqx.filter_jit
def _step(state: dict[str, Any], subject: Subject, targets: losses.GaitTargets, static: _Static):
    """One optimiser step of every start (vmapped), with masking and early-stopping flags."""
    o = static.options
    opt = o.optimizer()
    value_and_grad = jax.vmap(jax.value_and_grad(_loss_one, has_aux=True), in_axes=(0, None, None, None))
    (loss, terms), grads = value_and_grad(state["free"], subject, targets, static)
    leaves = jax.tree.leaves(grads)
    finite_grad = jnp.all(jnp.stack([jnp.all(jnp.isfinite(g), axis=tuple(range(1, g.ndim))) for g in leaves]), axis=0)
    good = jnp.isfinite(loss) & finite_grad
    active = good & ~state["failed"] & ~state["converged"]
    updates, new_opt = jax.vmap(opt.update)(grads, state["opt"], state["free"])
    new_free = optax.apply_updates(state["free"], updates)
    best = state["best_loss"]
    improved = good & (loss < best - o.min_delta * jnp.abs(jnp.where(jnp.isfinite(best), best, 0.0)))
    better = good & (loss < best)
    since = jnp.where(improved, 0, state["since_improved"] + 1)
    failed = state["failed"] | (~good & ~state["converged"])
    out = {
        "free": jax.tree.map(lambda n, old: _per_start(active, n, old), new_free, state["free"]),
        "opt": jax.tree.map(lambda n, old: _per_start(active, n, old), new_opt, state["opt"]),
        "best_free": jax.tree.map(lambda b, f: _per_start(better, f, b), state["best_free"], state["free"]),
        "best_loss": jnp.where(better, loss, best),
        "since_improved": since,
        "failed": failed,
        "converged": state["converged"] | ((since >= o.patience) & ~failed),
        "step": state["step"] + 1,
    }
    return out, loss, terms, good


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
        model, commands: the start; commands must be constant schedules where trained.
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
    options = options or FitOptions()
    if trained is None:
        trained = dict(DEFAULT_TRAINED)
    elif not isinstance(trained, Mapping):
        trained = {p: Positive() for p in trained}
    trained = dict(trained)
    if not trained:
        raise ValueError("nothing to train: pass at least one parameter path")
    target_list = [targets] if isinstance(targets, losses.GaitTargets) else list(targets)
    if not target_list:
        raise ValueError("fit needs at least one target")
    subject = Subject(model, commands)
    start_values = get_values(subject, list(trained))
    for p, c in trained.items():
        c.check(p, start_values[p])

    # Starts in free coordinates, stacked on a leading axis.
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
    free0 = jax.tree.map(lambda *xs: jnp.stack(xs), *free_starts)

    longest = max(float(t.period_ms) for t in target_list)
    window = options.run.t_end_ms - options.run.transient_ms
    n_cycles = int(window // (1.3 * longest))
    if n_cycles < 1:
        raise ValueError(
            f"the fit window t_end_ms − transient_ms = {window:g} ms cannot hold a target period of {longest:g} ms "
            "with headroom; raise t_end_ms"
        )
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *target_list)
    paths = list(trained)
    # Settings that do not enter the step are normalised so that they never force a recompile.
    step_options = dataclasses.replace(options, steps=1, checkpoint_every=1, n_starts=1, seed=0, start_spread=0.0)
    static = _Static(tuple(paths), tuple(trained[p] for p in paths), step_options, n_cycles)
    opt = options.optimizer()

    state = {
        "free": free0,
        "opt": jax.vmap(opt.init)(free0),
        "best_free": free0,
        "best_loss": jnp.full((n,), jnp.inf),
        "since_improved": jnp.zeros((n,), jnp.int32),
        "failed": jnp.zeros((n,), bool),
        "converged": jnp.zeros((n,), bool),
        "step": jnp.asarray(0, jnp.int32),
    }
    fingerprint = _fingerprint(trained, options, target_list, subject)
    history: list[list[float | None]] = []
    reasons: dict[int, str] = {}
    ckpt = Path(checkpoint) if checkpoint is not None else None
    if ckpt is not None and resume and ckpt.exists():
        state, meta = _load_checkpoint(ckpt, state, fingerprint)
        history = meta["history"]
        reasons = {int(k): v for k, v in meta["failed"].items()}
        if log:
            log(f"resumed {ckpt} at step {int(state['step'])}")

    def save():
        if ckpt is not None:
            ckpt.parent.mkdir(parents=True, exist_ok=True)
            _save_checkpoint(ckpt, state, {"fingerprint": fingerprint, "history": history, "failed": reasons})

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=options.steps, initial=int(state["step"]), desc="fit", unit="step")
    t_start = time.perf_counter()
    while int(state["step"]) < options.steps and not bool(jnp.all(state["failed"] | state["converged"])):
        was_failed = np.asarray(state["failed"])
        was_done = np.asarray(state["converged"]) | was_failed
        state, loss, terms, good = _step(state, subject, stacked, static)
        loss_np, good_np = np.asarray(loss), np.asarray(good)
        history.append([None if was_done[i] or not good_np[i] else float(loss_np[i]) for i in range(n)])
        for i in np.nonzero(np.asarray(state["failed"]) & ~was_failed)[0]:
            reasons[int(i)] = (
                f"step {int(state['step'])}: non-finite loss or gradient (solver failure, e.g. step budget "
                f"max_steps={options.run.max_steps} exhausted, or a diverging run)"
            )
        step_i = int(state["step"])
        best = np.asarray(state["best_loss"])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                best=f"{np.nanmin(np.where(np.isfinite(best), best, np.nan)) if np.any(np.isfinite(best)) else float('nan'):.4g}"
            )
        if log:
            parts = " ".join("--" if v is None else f"{v:.4g}" for v in history[-1])
            log(f"[{step_i}/{options.steps}] loss per start: {parts}")
        if step_i % options.checkpoint_every == 0:
            save()
    if bar is not None:
        bar.close()
    save()

    best_loss = np.where(np.isfinite(np.asarray(state["best_loss"])), np.asarray(state["best_loss"]), np.nan)
    if np.all(np.isnan(best_loss)):
        raise RuntimeError(f"every start failed: {reasons}")
    best_start = int(np.nanargmin(best_loss))
    values = {p: np.asarray(trained[p].from_free(state["best_free"][p])) for p in paths}
    fitted = set_values(subject, {p: v[best_start] for p, v in values.items()})
    labels = list(trial_labels) or [f"target {i}" for i in range(len(target_list))]
    today = datetime.date.today().isoformat()
    provenance = {p: f"fitted: {', '.join(labels)} (stickjax.fit {today})" for p in paths}
    return FitResult(
        subject=fitted,
        trained=paths,
        best_start=best_start,
        values=values,
        best_loss=best_loss,
        loss_history=history,
        failed=reasons,
        converged=np.asarray(state["converged"]),
        steps_run=int(state["step"]),
        trials=labels,
        provenance=provenance,
        wall_time_s=time.perf_counter() - t_start,
    )


__all__ = [
    "DEFAULT_TRAINED",
    "Bounded",
    "FitOptions",
    "FitResult",
    "Positive",
    "fit",
    "targets_from_trial",
]
