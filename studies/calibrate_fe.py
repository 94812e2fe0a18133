"""Calibrate the reconstructed FE-system parameters against targets T3 and T4 (MODEL.md §8).

The paper's drives must give, with no other change:
    forward  (g_app5 = 0.2095, g_app6 = 0.1000 nS): period 500 ± 25 ms, flexion fraction 0.50 ± 0.05,
                                                    γ from 45 ± 3° to 110 ± 3°;
    sideward (g_app5 = 0.1895, g_app6 = 0.1200 nS): flexion fraction ≥ 0.60.

Method: stickjax's own reverse-mode gradients (diffrax RecursiveCheckpointAdjoint) of a loss on
the smooth observables (:mod:`stickjax.fit.losses`), optimised with optax Adam over a reversible
(log) parametrisation of positive parameters. Both drive settings run as one ``vmap``-ed batch.
The job starts from ``configs/params/fe_initial.toml`` with a fixed iteration count, so a rerun
reproduces the result (CPU, float64). It writes

* ``configs/params/fe.toml`` — the calibrated parameter file (trained values marked
  ``calibrated: studies/calibrate_fe.py``), and
* ``studies/results/calibrate_fe.json`` — resolved job config, loss history, start and final
  values, and the exact T3/T4 metrics of the result.

Run: ``make calibrate`` (or ``python studies/calibrate_fe.py --steps N``).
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

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.analysis.metrics import fe_metrics  # noqa: E402
from stickjax.app.records import git_state, write_json  # noqa: E402
from stickjax.fit import losses  # noqa: E402
from stickjax.fit.descent import descend  # noqa: E402
from stickjax.io.params import params_to_toml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
START = ROOT / "configs/params/fe_initial.toml"
OUT_PARAMS = ROOT / "configs/params/fe.toml"
OUT_RECORD = ROOT / "studies/results/calibrate_fe.json"

FORWARD = (0.2095, 0.1000)
SIDEWARD = (0.1895, 0.1200)
T_END_MS, TRANSIENT_MS, DT_MS = 4000.0, 2000.0, 1.0

# Trained parameters (dotted keys into the parameter file) and their reversible constraints:
# positive quantities are trained as log-values; the drive reversal potential E_app (mV) as
# (E_app + 10 mV) / 10 mV so that one Adam step moves every parameter by a similar relative amount.
TRAINED = {
    "cpg.g_leak_ns": (lambda m: m.cpg.g_leak_ns, "log"),
    "cpg.g_nap_ns": (lambda m: m.cpg.g_nap_ns, "log"),
    "cpg.tau_h_max_ms": (lambda m: m.cpg.tau_h_max_ms, "log"),
    "cpg.e_app_mv": (lambda m: m.cpg.e_app_mv, "mv10"),
    "synapses.cpg_mutual_ns": (lambda m: m.synapses.cpg_mutual_ns, "log"),
}
TO_FREE = {"log": jnp.log, "mv10": lambda x: (x + 10.0) / 10.0}
FROM_FREE = {"log": jnp.exp, "mv10": lambda z: 10.0 * z - 10.0}


def to_free(model: sj.FESystem) -> dict[str, jax.Array]:
    """Unconstrained coordinates of the trained parameters."""
    return {k: TO_FREE[kind](get(model)) for k, (get, kind) in TRAINED.items()}


def apply(model: sj.FESystem, free: dict[str, jax.Array]) -> sj.FESystem:
    """Model with the trained leaves replaced by their constrained values."""
    keys = list(TRAINED)
    values = [FROM_FREE[TRAINED[k][1]](free[k]) for k in keys]
    return eqx.tree_at(lambda m: [TRAINED[k][0](m) for k in keys], model, values)


def run_both(model: sj.FESystem) -> losses.FEGaitMetrics:
    """Smooth metrics for the forward and sideward drives, batched with vmap."""

    def one(g5, g6):
        cmd = sj.FECommands(sj.Schedule.constant(g5), sj.Schedule.constant(g6))
        tr = sj.simulate(model, cmd, t1_ms=T_END_MS, save_dt_ms=DT_MS)
        return losses.smooth_fe_metrics(tr, TRANSIENT_MS, DT_MS)

    g5 = jnp.asarray([FORWARD[0], SIDEWARD[0]])
    g6 = jnp.asarray([FORWARD[1], SIDEWARD[1]])
    return jax.vmap(one)(g5, g6)


def loss_fn(free, args, static=None):
    (model,) = args
    m = run_both(apply(model, free))
    terms = {
        "period_fwd": losses.squared_error(m.period_ms[0], 500.0, 10.0),
        "flex_fwd": losses.squared_error(m.flexion_time_fraction[0], 0.50, 0.02),
        "min_fwd": losses.squared_error(m.fti_min_deg[0], 45.0, 1.5),
        "max_fwd": losses.squared_error(m.fti_max_deg[0], 110.0, 1.5),
        "flex_side": losses.hinge_below(m.flexion_time_fraction[1], 0.64, 0.02),
    }
    return sum(terms.values()), (terms, m)


def calibrate(steps: int = 100, lr: float = 0.03, log=print):
    """Run the calibration; returns ``(fitted_model, provenance, record)`` without writing files."""
    model, provenance = sj.load_params(START)
    free0 = jax.tree.map(lambda x: jnp.asarray(x)[None], to_free(model))  # one start
    history = []
    t_start = time.perf_counter()

    def on_step(i, loss, aux, good):
        terms, m = jax.tree.map(lambda x: x[0], aux)
        history.append({"step": i - 1, "loss": float(loss[0]), **{k: float(v) for k, v in terms.items()}})
        log(
            f"[{i:3d}/{steps}] loss {float(loss[0]):9.4f}  period {float(m.period_ms[0]):6.1f} ms  "
            f"flex fwd {float(m.flexion_time_fraction[0]):.3f} side {float(m.flexion_time_fraction[1]):.3f}  "
            f"γ {float(m.fti_min_deg[0]):5.1f}–{float(m.fti_max_deg[0]):5.1f}°  "
            f"({time.perf_counter() - t_start:.0f} s)"
        )

    # stickjax's one Adam loop, one start, a fixed number of steps (no early stopping)
    run = descend(loss_fn, free0, (model,), steps=steps, learning_rate=lr, on_step=on_step)
    if run.failed:
        raise RuntimeError(f"the calibration failed: {run.failed}")
    fitted = apply(model, jax.tree.map(lambda x: x[0], run.state["best_free"]))
    today = datetime.date.today().isoformat()
    for key in TRAINED:
        provenance[key] = f"calibrated: studies/calibrate_fe.py {today} (gradient fit to T3/T4, start {START.name})"
    exact = {
        name: fe_metrics(
            sj.simulate(fitted, sj.FECommands(sj.Schedule.constant(g5), sj.Schedule.constant(g6)), t1_ms=9000.0), 2500.0
        )
        for name, (g5, g6) in {"forward": FORWARD, "sideward": SIDEWARD}.items()
    }
    record = {
        "job": "studies/calibrate_fe.py",
        "date": today,
        "resolved_config": {
            "start": str(START.relative_to(ROOT)),
            "forward_drives_ns": FORWARD,
            "sideward_drives_ns": SIDEWARD,
            "t_end_ms": T_END_MS,
            "transient_ms": TRANSIENT_MS,
            "dt_ms": DT_MS,
            "steps": steps,
            "lr": lr,
            "optimiser": "stickjax.fit.descent (optax Adam, one start) on unconstrained coordinates (log, or (E_app + 10)/10 for E_app)",
            "trained": list(TRAINED),
            "solver": "tsit5, rtol = atol = 1e-6",
            "kept": "the parameters of the step with the lowest loss",
        },
        "best_loss": float(run.state["best_loss"][0]),
        "start_values": {k: np.asarray(get(model)).tolist() for k, (get, _) in TRAINED.items()},
        "final_values": {k: np.asarray(get(fitted)).tolist() for k, (get, _) in TRAINED.items()},
        "exact_metrics_9s": exact,
        "loss_history": history,
        "wall_time_s": time.perf_counter() - t_start,
    }
    return fitted, provenance, record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="optimiser steps (default 100)")
    parser.add_argument("--lr", type=float, default=0.03, help="Adam learning rate on the unconstrained coordinates")
    parser.add_argument("--dry-run", action="store_true", help="do not write the parameter file")
    args = parser.parse_args(argv)
    commit = git_state()  # read before the long run: the tree may change meanwhile
    fitted, provenance, record = calibrate(args.steps, args.lr, log=lambda s: print(s, flush=True))
    print(json.dumps({k: record[k] for k in ("best_loss", "final_values", "exact_metrics_9s")}, indent=2))
    if not args.dry_run:
        header = (
            "Isolated flexor-extensor (FE) system: CALIBRATED parameters.\n"
            "Written by studies/calibrate_fe.py from configs/params/fe_initial.toml; do not edit by hand,\n"
            "rerun the job (make calibrate). Provenance: the closed vocabulary of docs/model.md (published, derived, analogue, reconstructed, calibrated, fitted, measured, override).\n"
            "Array order: CPG [C5, C6]; interneurons [IN9, IN10, IN11, IN12]; MNs [MN5 flexor, MN6 extensor]."
        )
        OUT_PARAMS.write_text(params_to_toml(fitted, provenance, header))
        OUT_RECORD.parent.mkdir(parents=True, exist_ok=True)
        write_json(OUT_RECORD, {**record, **commit})  # the commit the calibration ran at
        print(f"wrote {OUT_PARAMS.relative_to(ROOT)} and {OUT_RECORD.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
