"""Calibrate the reconstructed leg parameters against targets T5–T7 (MODEL.md §8).

Targets (the paper's behaviour; the measures are defined in :mod:`stickjax.analysis.leg_measures`):

* T7 — the sideward command (freeze onto SF and SB, sideward FE drives) given at the end of a
  protractor burst, just after retractor onset, and at the end of a retractor burst holds α at
  28°, 102° and 128° (± 5°);
* Fig. 6 — forward stepping spans β ≈ 30–75° (the CTr axis of the figure);
* T5 — stance (β < β_thrFE) = retraction + depression + flexion: each joint's stance muscle
  set is engaged through stance (a floor of 0.85 on the share of stance).

Method: stickjax's reverse-mode gradients through the whole leg. Each step runs one exact
forward simulation to find the three command times with the current parameters (spike
times, not differentiated), then the three freeze runs as one ``vmap``-ed batch whose smooth
loss is differentiated; optax Adam on reversible coordinates (``stickjax.Bounded`` logits,
``Positive`` logs; the angle maps as gain and the angle at θ_ref = 77.5°). The start is ``configs/params/leg_initial.toml`` and the step count is
fixed, so a rerun reproduces the result (CPU, float64). Trained parameters:

* ``coupling.alpha_gain``, ``coupling.alpha_offset_deg`` — the map α = gain·θ_PR + offset
  from the PR lever angle to the ThC angle (reconstructed geometry);
* ``coupling.beta_gain``, ``coupling.beta_offset_deg`` — likewise for β (CTr);
* ``coupling.beta_threshold_pr_deg`` — β_thrPR, not published;
* ``pr.springs.rate_per_ms``, ``pr.muscles.tau_ms`` — how fast the PR muscles activate and
  their spring sets switch (they set the intermediate α0).

It writes ``configs/params/leg.toml`` (trained values marked ``calibrated:
studies/calibrate_leg.py``) and ``studies/results/calibrate_leg.json`` (resolved job, loss
history, start and final values, and the exact T5–T7 measures of the result).

Run: ``make calibrate-leg`` (or ``python studies/calibrate_leg.py --steps N``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.analysis import leg_measures as stepping
from stickjax.analysis import observables as ob  # noqa: E402
from stickjax.analysis.leg_measures import leg_arrays, leg_metrics
from stickjax.app.records import git_state, write_json  # noqa: E402
from stickjax.fit import losses  # noqa: E402
from stickjax.fit.descent import descend
from stickjax.fit.param_paths import Subject, get_values, set_values  # noqa: E402
from stickjax.io.params import params_to_toml  # noqa: E402
from stickjax.model.leg import LegCommands

ROOT = Path(__file__).resolve().parents[1]
START = ROOT / "configs/params/leg_initial.toml"
OUT_PARAMS = ROOT / "configs/params/leg.toml"
OUT_RECORD = ROOT / "studies/results/calibrate_leg.json"

AFTER_MS = 3000.0  # the freeze cycle is the first protractor burst ending after this
TRANSIENT_MS = 2000.0
T_END_MS = 5200.0  # ≥ 1.5 s frozen for every command time
ALPHA0_WINDOW_MS = 300.0  # α0 = mean α over the last 300 ms
DT_MS = 1.0
ALPHA0_TARGET_DEG = {"end_of_protractor_burst": 28.0, "after_retractor_onset": 102.0, "end_of_retractor_burst": 128.0}
BETA_RANGE_TARGET_DEG = (30.0, 75.0)
COORDINATION_FLOOR = 0.85
LR_DECAY_PER_STEP = 0.96

# The angle maps are trained as (gain, angle at the middle of the lever range θ_ref) rather
# than (gain, offset): offset = angle_ref − gain·θ_ref. Gain and offset alone are strongly
# correlated (every θ is far from 0) and Adam zig-zags between them.
THETA_REF_DEG = 77.5
COORDINATES = {
    "alpha_gain": sj.Bounded(0.5, 3.0),
    "alpha_ref_deg": sj.Bounded(40.0, 160.0),
    "beta_gain": sj.Bounded(-2.0, -0.2),
    "beta_ref_deg": sj.Bounded(20.0, 110.0),
    "beta_threshold_pr_deg": sj.Bounded(30.0, 70.0),
    "pr_switch_rate_per_ms": sj.Positive(),
    "pr_muscle_tau_ms": sj.Bounded(15.0, 60.0),
}
TRAINED = [
    "coupling.alpha_gain",
    "coupling.alpha_offset_deg",
    "coupling.beta_gain",
    "coupling.beta_offset_deg",
    "coupling.beta_threshold_pr_deg",
    "pr.springs.rate_per_ms",
    "pr.muscles.tau_ms",
]


def to_coordinates(values: dict) -> dict:
    """Unconstrained coordinates from parameter values (dotted paths)."""
    v = {k: jnp.asarray(x) for k, x in values.items()}
    natural = {
        "alpha_gain": v["coupling.alpha_gain"],
        "alpha_ref_deg": v["coupling.alpha_offset_deg"] + v["coupling.alpha_gain"] * THETA_REF_DEG,
        "beta_gain": v["coupling.beta_gain"],
        "beta_ref_deg": v["coupling.beta_offset_deg"] + v["coupling.beta_gain"] * THETA_REF_DEG,
        "beta_threshold_pr_deg": v["coupling.beta_threshold_pr_deg"],
        "pr_switch_rate_per_ms": v["pr.springs.rate_per_ms"],
        "pr_muscle_tau_ms": v["pr.muscles.tau_ms"],
    }
    return {k: COORDINATES[k].to_free(x) for k, x in natural.items()}


def from_coordinates(free: dict) -> dict:
    """Parameter values (dotted paths) from the unconstrained coordinates."""
    n = {k: COORDINATES[k].from_free(z) for k, z in free.items()}
    return {
        "coupling.alpha_gain": n["alpha_gain"],
        "coupling.alpha_offset_deg": n["alpha_ref_deg"] - n["alpha_gain"] * THETA_REF_DEG,
        "coupling.beta_gain": n["beta_gain"],
        "coupling.beta_offset_deg": n["beta_ref_deg"] - n["beta_gain"] * THETA_REF_DEG,
        "coupling.beta_threshold_pr_deg": n["beta_threshold_pr_deg"],
        "pr.springs.rate_per_ms": n["pr_switch_rate_per_ms"],
        "pr.muscles.tau_ms": n["pr_muscle_tau_ms"],
    }


def command_times(model: sj.Leg):
    """The three T7 command times of the current model (exact, from a forward run) and the
    state at ``TRANSIENT_MS``, where the differentiated freeze runs start."""
    tr = sj.simulate(
        model,
        LegCommands.forward(),
        t1_ms=AFTER_MS + 1200.0,
        save_ts_ms=np.arange(TRANSIENT_MS, AFTER_MS + 1200.0, DT_MS),
    )
    y0 = jax.tree.map(lambda x: x[0], tr.ys)
    return stepping.freeze_times_ms(leg_arrays(model, tr), AFTER_MS), y0


def _smooth_measures(model: sj.Leg, freeze_ms: jax.Array, y0):
    """Smooth measures of the three freeze runs (batched): α0 per run, and β range and the
    stance coordination of the forward part before the earliest command. The runs start at
    ``TRANSIENT_MS`` from the forward state ``y0`` (a constant: the gradient is truncated to
    the last 3.2 s, which hold 2–3 forward cycles before each command)."""

    def one(t_freeze):
        tr = sj.simulate(
            model, LegCommands.sideward(t_freeze), t0_ms=TRANSIENT_MS, t1_ms=T_END_MS, y0=y0, save_dt_ms=DT_MS
        )
        alpha = model.alpha_deg(tr.ys)
        beta = model.beta_deg(tr.ys)
        t = tr.ts_ms
        last = t >= T_END_MS - ALPHA0_WINDOW_MS
        alpha0 = jnp.sum(jnp.where(last, alpha, 0.0)) / jnp.sum(last)
        return alpha0, beta, tr.ys, t, tr.ok

    alpha0, beta, ys, t, ok = jax.vmap(one)(freeze_ms)
    mask = (t[0] >= TRANSIENT_MS) & (t[0] < jnp.min(freeze_ms))
    beta_lo, beta_hi = ob.smooth_range_deg(beta[0], mask, 0.1)
    c = model.coupling
    stance = jax.nn.sigmoid((c.beta_threshold_fe_deg - beta[0]) / c.gate_width_deg) * mask

    def coordination(w):  # smooth share of stance with the stance muscle set engaged
        return jnp.sum(stance * jax.nn.sigmoid((w - 0.5) / 0.05)) / jnp.sum(stance)

    coord = jnp.stack(
        [
            coordination(ys.pr.spring_switch[0]),
            coordination(ys.ld.spring_switch[0]),
            coordination(ys.fe.spring_switch[0]),
        ]
    )
    return alpha0, beta_lo, beta_hi, coord, jnp.all(ok)


def loss_fn(free: dict, args: tuple, static=None):
    subject, freeze_ms, y0, targets = args
    model = set_values(subject, from_coordinates(free)).model
    alpha0, beta_lo, beta_hi, coord, ok = _smooth_measures(model, freeze_ms, y0)
    terms = {
        "alpha0": jnp.sum(jnp.stack([losses.squared_error(alpha0[i], targets[i], 1.5) for i in range(3)])),
        "beta_min": losses.squared_error(beta_lo, BETA_RANGE_TARGET_DEG[0], 3.0),
        "beta_max": losses.squared_error(beta_hi, BETA_RANGE_TARGET_DEG[1], 3.0),
        "coordination": jnp.sum(jnp.stack([losses.hinge_below(coord[i], COORDINATION_FLOOR, 0.05) for i in range(3)])),
    }
    total = sum(terms.values())
    return total, (terms, alpha0, beta_lo, beta_hi, coord, ok)


def exact_report(model: sj.Leg) -> dict:
    """Exact T5–T7 measures of a parameter set (what the tests check)."""
    fwd = sj.simulate(model, LegCommands.forward(), t1_ms=9000.0)
    a = leg_arrays(model, fwd)
    t5 = {
        **leg_metrics(a, TRANSIENT_MS),
        "joint_periods_ms": stepping.joint_periods_ms(a, TRANSIENT_MS),
        **stepping.stance_coordination(a, TRANSIENT_MS),
        "flexion_onset_lag_ms": stepping.flexion_onset_lags_ms(a, TRANSIENT_MS).tolist(),
    }
    times = stepping.freeze_times_ms(a, AFTER_MS)
    t7 = {}
    for phase, t_cmd in times.items():
        tr = sj.simulate(model, LegCommands.sideward(t_cmd), t1_ms=t_cmd + 3000.0)
        arrays = leg_arrays(model, tr)
        m = leg_metrics(arrays, TRANSIENT_MS, t_cmd)
        t7[phase] = {
            "command_ms": t_cmd,
            "alpha0_deg": m["thc_stationary_deg"],
            "target_deg": ALPHA0_TARGET_DEG[phase],
            "drift_deg_per_step": m["thc_drift_deg_per_step"],
            "settle_ms": stepping.settle_time_ms(arrays, t_cmd),
            "fti_flexion_fraction": m["fti_flexion_fraction"],
            "ctr_range_deg": [m["ctr_min_deg"], m["ctr_max_deg"]],
        }
    return {"T5_forward": t5, "T7_sideward": t7}


def calibrate(steps: int = 50, lr: float = 0.1, log=print):
    """Run the calibration; returns ``(fitted_model, provenance, record)`` without writing files."""
    model, provenance = sj.load_params(START, "leg")
    subject = Subject(model, LegCommands.forward())
    start_values = get_values(subject, TRAINED)
    free0 = jax.tree.map(lambda x: jnp.asarray(x)[None], to_coordinates(start_values))  # one start
    targets = jnp.asarray([ALPHA0_TARGET_DEG[p] for p in stepping.FREEZE_PHASES])
    history: list[dict] = []
    times: dict = {}
    t_start = time.perf_counter()

    def prepare(free):
        """The freeze times follow the parameters (exact, not differentiated)."""
        current = set_values(subject, from_coordinates(jax.tree.map(lambda x: x[0], free))).model
        times_now, y0 = command_times(current)
        times.clear()
        times.update(times_now)
        return subject, jnp.asarray([times_now[p] for p in stepping.FREEZE_PHASES]), y0, targets

    def on_step(i, loss, aux, good):
        terms, alpha0, b_lo, b_hi, coord, ok = jax.tree.map(lambda x: x[0], aux)
        value = float(loss[0])
        if not (bool(ok) and bool(good[0])):
            raise RuntimeError(f"step {i - 1}: the solve failed or the loss is not finite ({value}); lower --lr")
        history.append(
            {"step": i - 1, "loss": value, **{k: float(v) for k, v in terms.items()}, "command_ms": dict(times)}
        )
        log(
            f"[{i:3d}/{steps}] loss {value:8.3f}  α0 {np.round(np.asarray(alpha0), 1).tolist()}  "
            f"β {float(b_lo):5.1f}–{float(b_hi):5.1f}°  coord {np.round(np.asarray(coord), 2).tolist()}  "
            f"({time.perf_counter() - t_start:.0f} s)"
        )

    # stickjax's one Adam loop, one start, a fixed number of steps (no early stopping)
    run = descend(
        loss_fn,
        free0,
        None,
        steps=steps,
        learning_rate=lr,
        lr_decay=LR_DECAY_PER_STEP,
        prepare=prepare,
        on_step=on_step,
    )
    best_free = jax.tree.map(lambda x: x[0], run.state["best_free"])
    fitted_values = {k: np.asarray(v) for k, v in from_coordinates(best_free).items()}
    fitted = set_values(subject, fitted_values).model
    today = datetime.date.today().isoformat()
    for key in TRAINED:
        provenance[key] = f"calibrated: studies/calibrate_leg.py {today} (gradient fit to T5-T7, start {START.name})"
    record = {
        "job": "studies/calibrate_leg.py",
        "date": today,
        "resolved_config": {
            "start": str(START.relative_to(ROOT)),
            "alpha0_targets_deg": ALPHA0_TARGET_DEG,
            "beta_range_target_deg": BETA_RANGE_TARGET_DEG,
            "coordination_floor": COORDINATION_FLOOR,
            "freeze_cycle_after_ms": AFTER_MS,
            "retractor_onset_delay_ms": stepping.RETRACTOR_ONSET_DELAY_MS,
            "t_end_ms": T_END_MS,
            "transient_ms": TRANSIENT_MS,
            "steps": steps,
            "lr": lr,
            "lr_decay_per_step": LR_DECAY_PER_STEP,
            "optimiser": "stickjax.fit.descent (optax Adam, one start) on unconstrained coordinates (Bounded logits, Positive logs)",
            "trained": TRAINED,
            "coordinates": {k: repr(v) for k, v in COORDINATES.items()},
            "theta_ref_deg": THETA_REF_DEG,
            "solver": "tsit5, rtol = atol = 1e-6",
            "kept": "the parameters of the step with the lowest loss",
        },
        "best_loss": float(run.state["best_loss"][0]),
        "start_values": {k: np.asarray(v).tolist() for k, v in start_values.items()},
        "final_values": {k: v.tolist() for k, v in fitted_values.items()},
        "loss_history": history,
        "wall_time_s": time.perf_counter() - t_start,
    }
    record["exact"] = exact_report(fitted)
    return fitted, provenance, record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--steps", type=int, default=50, help="optimiser steps (default 50)")
    parser.add_argument("--lr", type=float, default=0.1, help="Adam learning rate on the unconstrained coordinates")
    parser.add_argument("--dry-run", action="store_true", help="do not write the parameter file")
    parser.add_argument("--report", action="store_true", help="only print the exact T5-T7 measures of the start")
    args = parser.parse_args(argv)
    if args.report:
        model, _ = sj.load_params(START, "leg")
        print(json.dumps(exact_report(model), indent=2))
        return 0
    commit = git_state()  # read before the long run: the tree may change meanwhile
    fitted, provenance, record = calibrate(args.steps, args.lr, log=lambda s: print(s, flush=True))
    print(json.dumps({k: record[k] for k in ("best_loss", "final_values", "exact")}, indent=2))
    if not args.dry_run:
        header = (
            "Three-joint middle leg: CALIBRATED parameters.\n"
            "Written by studies/calibrate_leg.py from configs/params/leg_initial.toml; do not edit by hand,\n"
            "rerun the job (make calibrate-leg). Provenance: the closed vocabulary of docs/model.md (published, derived, analogue, reconstructed, calibrated, fitted, measured, override).\n"
            "Slot order: see stickjax/model/leg.py."
        )
        OUT_PARAMS.write_text(params_to_toml(fitted, provenance, header))
        OUT_RECORD.parent.mkdir(parents=True, exist_ok=True)
        write_json(OUT_RECORD, {**record, **commit})  # the commit the calibration ran at
        print(f"wrote {OUT_PARAMS.relative_to(ROOT)} and {OUT_RECORD.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
