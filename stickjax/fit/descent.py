"""The one gradient-descent loop of stickjax: Adam over several starts at once.

:func:`descend` minimises ``loss_fn(free, args, static) -> (loss, aux)`` from a stack of starts
(leading axis = start) with optax Adam, in one ``vmap``-ed, jit-compiled step:

* a start whose loss or gradient is not finite goes back to its best iterate and halves its
  step for the rest of the descent; a start that cannot (it never had a finite loss, or
  ``max_backtracks`` steps in a row were non-finite) is masked — its parameters stay at its best
  step — and reported. The step after a retry re-evaluates the best iterate, which is finite, so
  a start facing a wall keeps halving its step, and stops by its patience (a retried step does
  not count towards it, the re-evaluation does);
* each start keeps its best iterate; it stops (converges) when its best loss has not improved
  by ``min_delta`` (relative) for ``patience`` steps;
* the state can be checkpointed every ``checkpoint_every`` steps and resumed;
* under ``jax.distributed`` the starts are shared among the processes in whole blocks of 8
  (each runs its own, with its own checkpoint file) and gathered at the end
  (:mod:`stickjax.fit.processes`). The starts are independent, so every start follows the
  path it follows in one process, up to rounding: XLA's CPU code rounds a start's reverse pass
  differently with other starts beside it, and the rough loss can amplify that over many
  steps (docs/fitting.md). The processes keep step (a two-flag gather per step), so a lost
  process is noticed within one step and a wall-time budget stops all of them together.

:func:`stickjax.fit` and both calibration studies (``studies/calibrate_fe.py``,
``studies/calibrate_leg.py``) run through it. ``loss_fn`` should be a module-level function
and ``static`` hashable, so that a second descent with the same settings and shapes reuses the
compiled step.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from stickjax.fit import processes


def adam(learning_rate: float, lr_decay: float = 1.0) -> optax.GradientTransformation:
    """Adam with the learning rate × ``lr_decay`` per step (1 = constant)."""
    return optax.adam(optax.exponential_decay(learning_rate, 1, lr_decay))


@dataclasses.dataclass(frozen=True)
class _Rule:
    """What fixes the compiled step besides shapes: the loss, its static settings, the optimiser."""

    loss_fn: Callable[..., Any]
    static: Any
    learning_rate: float
    lr_decay: float
    min_delta: float
    patience: int
    max_backtracks: int = 3


@dataclasses.dataclass
class Descent:
    """The end of a descent: the final ``state`` (``best_free``, ``best_loss``, ``failed``,
    ``converged``, ``step`` …), the per-step loss of every start (None where masked), the
    reason each failed start was masked, and why the descent stopped."""

    state: dict[str, Any]
    history: list[list[float | None]]
    failed: dict[int, str]
    stopped: str = "steps"  # why it ended: the step budget, convergence, or the wall-time budget

    def best(self) -> tuple[np.ndarray, int]:
        """Each start's best loss (NaN where it never had a finite one) and the best start;
        ``RuntimeError`` when every start failed."""
        loss = np.asarray(self.state["best_loss"], float)
        loss = np.where(np.isfinite(loss), loss, np.nan)
        if np.all(np.isnan(loss)):
            raise RuntimeError(f"every start failed: {self.failed}")
        return loss, int(np.nanargmin(loss))


def _per_start(mask: jax.Array, new: jax.Array, old: jax.Array) -> jax.Array:
    """``new`` where ``mask`` (one flag per start, leading axis), else ``old``."""
    return jnp.where(mask.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)


@eqx.filter_jit
def _step(state: dict[str, Any], args: Any, rule: _Rule):
    """One optimiser step of every start (vmapped), with masking and early-stopping flags."""
    opt = adam(rule.learning_rate, rule.lr_decay)
    value_and_grad = jax.vmap(jax.value_and_grad(rule.loss_fn, has_aux=True), in_axes=(0, None, None))
    (loss, aux), grads = value_and_grad(state["free"], args, rule.static)
    leaves = jax.tree.leaves(grads)
    finite_grad = jnp.all(jnp.stack([jnp.all(jnp.isfinite(g), axis=tuple(range(1, g.ndim))) for g in leaves]), axis=0)
    good = jnp.isfinite(loss) & finite_grad
    active = good & ~state["failed"] & ~state["converged"]
    updates, new_opt = jax.vmap(opt.update)(grads, state["opt"], state["free"])
    scale = state["step_scale"]
    updates = jax.tree.map(lambda u: u * scale.reshape((-1,) + (1,) * (u.ndim - 1)), updates)
    new_free = optax.apply_updates(state["free"], updates)
    best = state["best_loss"]
    improved = good & (loss < best - rule.min_delta * jnp.abs(jnp.where(jnp.isfinite(best), best, 0.0)))
    better = good & (loss < best)
    since = jnp.where(improved, 0, state["since_improved"] + 1)
    bad = ~good & ~state["failed"] & ~state["converged"]
    # Back to the best iterate with half the step, where there is one and retries are left.
    retry = bad & jnp.isfinite(best) & (state["bad_in_a_row"] < rule.max_backtracks)
    failed = state["failed"] | (bad & ~retry)
    since = jnp.where(retry, state["since_improved"], since)  # a retried step does not use up patience
    back = jax.tree.map(lambda b, f: _per_start(retry, b, f), state["best_free"], state["free"])
    out = {
        "free": jax.tree.map(lambda n, old: _per_start(active, n, old), new_free, back),
        "opt": jax.tree.map(lambda n, old: _per_start(active, n, old), new_opt, state["opt"]),
        "step_scale": jnp.where(retry, 0.5 * state["step_scale"], state["step_scale"]),
        "bad_in_a_row": jnp.where(retry, state["bad_in_a_row"] + 1, jnp.where(good, 0, state["bad_in_a_row"])),
        "backtracks": state["backtracks"] + retry.astype(jnp.int32),
        "best_free": jax.tree.map(lambda b, f: _per_start(better, f, b), state["best_free"], state["free"]),
        "best_loss": jnp.where(better, loss, best),
        "since_improved": since,
        "failed": failed,
        "converged": state["converged"] | ((since >= rule.patience) & ~failed),
        "step": state["step"] + 1,
    }
    return out, loss, aux, good


def save_checkpoint(path: Path, state: dict[str, Any], meta: dict[str, Any]) -> None:
    """The state's leaves and ``meta`` (JSON) in one ``.npz``, replaced atomically."""
    leaves = jax.tree.leaves(state)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        np.savez(fh, meta=np.asarray(json.dumps(meta)), **{f"leaf_{i}": np.asarray(x) for i, x in enumerate(leaves)})
    os.replace(tmp, path)


def _unreadable(path: Path, err: BaseException) -> ValueError:
    return ValueError(
        f"{path}: not a readable stickjax checkpoint (truncated, or another file): {err}; remove it to start afresh"
    )


_READ_ERRORS = (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile)


def check_checkpoint(path: Path) -> dict[str, Any]:
    """The metadata of a checkpoint file, or ``ValueError`` naming it when it is not a readable
    stickjax checkpoint (checked before a resumed fit computes anything)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
        if not isinstance(meta, dict) or "fingerprint" not in meta:
            raise ValueError("no fingerprint in its metadata")
    except _READ_ERRORS as err:
        raise _unreadable(path, err) from err
    return meta


def load_checkpoint(path: Path, template: dict[str, Any], fingerprint: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """A checkpoint written by :func:`save_checkpoint` for the descent named ``fingerprint``."""
    meta = check_checkpoint(path)
    if meta["fingerprint"] != fingerprint:
        raise ValueError(
            f"{path}: checkpoint belongs to a different fit (trained set, options, targets or start "
            "values differ); remove it or choose another checkpoint path"
        )
    leaves, treedef = jax.tree.flatten(template)
    try:
        with np.load(path, allow_pickle=False) as z:
            loaded = [jnp.asarray(z[f"leaf_{i}"]) for i in range(len(leaves))]
    except _READ_ERRORS as err:
        raise _unreadable(path, err) from err
    for a, b in zip(leaves, loaded):
        if np.shape(a) != np.shape(b):
            raise ValueError(f"{path}: checkpoint shapes do not match this fit")
    return jax.tree.unflatten(treedef, loaded), meta


def descend(
    loss_fn: Callable[..., Any],
    free0: dict[str, jax.Array],
    args: Any,
    static: Any = None,
    *,
    steps: int,
    learning_rate: float,
    lr_decay: float = 1.0,
    patience: int | None = None,
    min_delta: float = 0.0,
    prepare: Callable[[dict[str, jax.Array]], Any] | None = None,
    on_step: Callable[[int, np.ndarray, Any, np.ndarray], None] | None = None,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_every: int = 10,
    fingerprint: str = "",
    resume: bool = False,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
    failure_hint: str = "a solver failure or a diverging run",
    max_wall_s: float = 0.0,
    max_backtracks: int = 3,
) -> Descent:
    """Minimise ``loss_fn`` from the starts ``free0`` (each leaf has a leading start axis).

    Args:
        loss_fn: ``(free, args, static) -> (loss, aux)`` for one start.
        args: arrays shared by every start (vmapped with ``in_axes=None``).
        static: hashable settings of ``loss_fn``.
        steps, learning_rate, lr_decay: the Adam schedule.
        patience, min_delta: early stopping per start (``None``: never).
        prepare: called before each step with the current starts; its return value replaces
            ``args`` (for inputs that follow the parameters without being differentiated).
        on_step: called after each step with ``(step, loss per start, aux, good per start)``.
        checkpoint, checkpoint_every, fingerprint, resume: the checkpoint file, its interval,
            the name of this descent (a checkpoint of another is refused) and whether to
            continue an existing checkpoint.
        progress: a tqdm bar; log: one line per step.
        max_wall_s: stop after the step during which this much wall time (s) has passed since
            the call began (0 = no limit); the descent's ``stopped`` says why it ended.
        max_backtracks: how many non-finite steps in a row a start may retry from its best
            iterate, each with half the previous step, before it is masked (0 = mask at once;
            see the module docstring for why a wall ends by patience instead);
            ``state["backtracks"]`` counts each start's retries.
    """
    import time

    t_begin = time.perf_counter()
    n_all = int(jax.tree.leaves(free0)[0].shape[0])
    first, last = processes.share(n_all, block=processes.LANES)  # this process's starts (all, with one)
    n = last - first
    if processes.count() > 1:
        free0 = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[first:last]), free0)
        fingerprint = f"{fingerprint}|starts {first}:{last} of {n_all}"
        if log is not None:
            inner = log
            tag = f"process {processes.index()} " + (f"(starts {first}–{last - 1}): " if n else "(no starts): ")
            log = lambda message: inner(tag + message)  # noqa: E731
    rule = _Rule(
        loss_fn, static, float(learning_rate), float(lr_decay), float(min_delta), patience or steps + 1, max_backtracks
    )
    state = {
        "free": free0,
        "opt": jax.vmap(adam(learning_rate, lr_decay).init)(free0),
        "best_free": free0,
        # a strong dtype: a weak-typed start would make the second step compile again
        "best_loss": jnp.full((n,), jnp.inf, dtype=jnp.result_type(float)),
        "since_improved": jnp.zeros((n,), jnp.int32),
        "failed": jnp.zeros((n,), bool),
        "converged": jnp.zeros((n,), bool),
        "step": jnp.asarray(0, jnp.int32),
        "step_scale": jnp.ones((n,)),
        "bad_in_a_row": jnp.zeros((n,), jnp.int32),
        "backtracks": jnp.zeros((n,), jnp.int32),
    }
    history: list[list[float | None]] = []
    reasons: dict[int, str] = {}
    ckpt = processes.per_process_path(Path(checkpoint)) if checkpoint is not None else None
    if ckpt is not None and resume and ckpt.exists():
        state, meta = load_checkpoint(ckpt, state, fingerprint)
        history, reasons = meta["history"], {int(k): v for k, v in meta["failed"].items()}
        if log:
            log(f"resumed {ckpt} at step {int(state['step'])}")

    def save():
        if ckpt is not None:
            ckpt.parent.mkdir(parents=True, exist_ok=True)
            save_checkpoint(ckpt, state, {"fingerprint": fingerprint, "history": history, "failed": reasons})

    bar = None
    if progress and processes.index() == 0:  # one bar (process 0's starts) for a cluster
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, initial=int(state["step"]), desc="fit", unit="step")
    stopped = "steps"
    while True:
        going = bool(n) and int(state["step"]) < steps and not bool(jnp.all(state["failed"] | state["converged"]))
        late = bool(max_wall_s) and time.perf_counter() - t_begin >= max_wall_s
        if processes.count() > 1:  # in step: a lost process is noticed within one step, and all stop together
            flags = processes.gather_arrays({"go": np.asarray([going, late])}, f"step {int(state['step']) + 1}")
            going_anywhere = any(bool(f["go"][0]) for f in flags)
            late = any(bool(f["go"][1]) for f in flags) and going_anywhere
            if not going_anywhere or (late and not going):
                break
        elif not going:
            break
        if late:
            stopped = f"wall-time budget of {max_wall_s:g} s"
            break
        if not going:
            continue  # this process's starts are done: it only keeps step with the others
        was_failed = np.asarray(state["failed"])
        was_done = np.asarray(state["converged"]) | was_failed
        if prepare is not None:
            args = prepare(state["free"])
        state, loss, aux, good = _step(state, args, rule)
        loss_np, good_np = np.asarray(loss), np.asarray(good)
        history.append([None if was_done[i] or not good_np[i] else float(loss_np[i]) for i in range(n)])
        step_i = int(state["step"])
        for i in np.nonzero(np.asarray(state["failed"]) & ~was_failed)[0]:
            reasons[first + int(i)] = f"step {step_i}: non-finite loss or gradient ({failure_hint})"
        if log:
            for i in np.nonzero(~good_np & ~was_done & ~np.asarray(state["failed"]))[0]:
                log(
                    f"[{step_i}/{steps}] start {first + i}: non-finite step ({failure_hint}); back to its best, half the step"
                )
        if on_step is not None:
            on_step(step_i, loss_np, aux, good_np)
        if bar is not None:
            best = np.asarray(state["best_loss"])
            shown = np.nanmin(np.where(np.isfinite(best), best, np.nan)) if np.any(np.isfinite(best)) else float("nan")
            bar.update(1)
            bar.set_postfix(best=f"{shown:.4g}")
        if log:
            log(
                f"[{step_i}/{steps}] loss per start: "
                + " ".join("--" if v is None else f"{v:.4g}" for v in history[-1])
            )
        if step_i % checkpoint_every == 0:
            save()
    if bar is not None:
        bar.close()
    save()
    if stopped == "steps" and bool(jnp.all(state["failed"] | state["converged"])) and int(state["step"]) < steps:
        stopped = "every start converged or failed"
    if processes.count() > 1:
        return _gathered(Descent(state, history, reasons, stopped), n_all)
    return Descent(state, history, reasons, stopped)


def _gathered(local: Descent, n_all: int) -> Descent:
    """Every process's share of the starts, put back together in start order (on every process)."""
    shares = [processes.share(n_all, p, block=processes.LANES) for p in range(processes.count())]
    width = max(b - a for a, b in shares)
    leaves, treedef = jax.tree.flatten(local.state)

    def padded(x):  # every process sends the same shapes; the rows past its share are dropped
        x = np.asarray(x)
        return x if x.ndim == 0 else np.concatenate([x, np.zeros((width - x.shape[0], *x.shape[1:]), x.dtype)])

    parts = processes.gather_arrays({str(i): padded(x) for i, x in enumerate(leaves)}, "the fit's starts")
    notes = processes.gather_json([local.history, local.failed, local.stopped], "the fit's histories")
    merged = []
    for i, leaf in enumerate(leaves):
        if np.ndim(leaf) == 0:  # the step counter: the longest-running process's
            merged.append(jnp.asarray(max(np.asarray(part[str(i)]) for part in parts)))
        else:
            merged.append(jnp.asarray(np.concatenate([part[str(i)][: b - a] for part, (a, b) in zip(parts, shares)])))
    length = max(len(h) for h, _, _ in notes)
    history = [
        [v for (h, _, _), (a, b) in zip(notes, shares) for v in (h[t] if t < len(h) else [None] * (b - a))]
        for t in range(length)
    ]
    failed = {int(k): v for _, f, _ in notes for k, v in f.items()}
    ends = [s for (_, _, s), (a, b) in zip(notes, shares) if b > a]
    stopped = next((s for s in ends if s.startswith("wall")), "steps" if "steps" in ends else ends[0])
    return Descent(jax.tree.unflatten(treedef, merged), history, dict(sorted(failed.items())), stopped)


__all__ = ["Descent", "adam", "check_checkpoint", "descend", "load_checkpoint", "save_checkpoint"]
