"""Where the leg's remaining random-parameter failures get stuck, and how stiff they are there
(issue 35: "each remaining failure is explained").

``make remaining-failures-numba`` left 14 of the leg campaign's sets that Tsit5 does not finish
in 100 times its budget (``studies/results/random_parameters_leg_numba_remaining.json``). For
each, this study takes the state where the run gets stuck: the initial state for the sets that
never pass the first millisecond, else the last state saved on the 1 ms grid of a numba run
with the same 4 000 000-step budget. There it computes the Jacobian of the vector field
(``jax.jacfwd``, float64) and reports:

* its fastest decay rate (the most negative real part of an eigenvalue, per ms) and the time
  constant ``-1/λ`` it stands for;
* the state variable on the Jacobian's largest diagonal entry, which is where that rate lives;
* how many explicit steps the rest of the run needs at that rate: ``|λ| (t_end − t)`` over
  Tsit5's stability limit on the real axis (about 3.5), to set beside the 4 000 000-step budget;
* the largest positive real part, so that a blow-up would show.

For the sets stuck at the start, the motoneuron gates' time constants come straight from the
formula ``τ = τ_max / cosh((V − V½)/(2 |slope|))`` (:func:`stickjax.model.numerics.tau_cosh`),
which falls towards 1e-26 τ_max when the slope is at the low end of its sampled range and V is
far from V½.

Run: ``python studies/failure_stiffness.py`` (a few minutes on 2 cores). Writes
``studies/results/random_parameters_leg_numba_stiffness.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.flatten_util import ravel_pytree  # noqa: E402
from remaining_failures import system_setup  # noqa: E402  (this folder's study: the campaign's set-up)

import stickjax as sj  # noqa: E402
from stickjax.app.records import git_state, versions  # noqa: E402
from stickjax.fit.param_paths import Subject, set_values  # noqa: E402
from stickjax.fit.random_params import random_samples  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GIT_AT_START = git_state()
REMAINING = ROOT / "studies" / "results" / "random_parameters_leg_numba_remaining.json"


def state_names(y) -> list[str]:
    """One name per element of the flattened state ``y`` (``.fe.mn_h[0]``, …)."""
    names = []
    for path, leaf in jax.tree_util.tree_leaves_with_path(y):
        key, size = jax.tree_util.keystr(path), int(np.size(leaf))
        names += [key] if size == 1 else [f"{key}[{j}]" for j in range(size)]
    return names


#: Tsit5's stability region reaches about this far along the negative real axis (h·λ)
TSIT5_REAL_STABILITY = 3.5


def stiffness_at(model, commands, t_ms: float, y, t_end_ms: float) -> dict:
    """The Jacobian's rates at ``(t_ms, y)``: fastest decay (per ms) and its time constant, where
    it lives, the explicit steps it asks for until ``t_end_ms``, and the largest growth rate."""
    flat, unravel = ravel_pytree(y)
    field = lambda z: ravel_pytree(model(jnp.asarray(t_ms), unravel(z), commands))[0]  # noqa: E731
    jac = np.asarray(jax.jacfwd(field)(flat))
    names = state_names(y)
    if not np.all(np.isfinite(jac)):
        return {"jacobian_finite": False}
    rates = np.linalg.eigvals(jac).real
    decay = rates[rates < 0]
    k = int(np.argmin(np.diag(jac)))
    return {
        "jacobian_finite": True,
        "fastest_decay_per_ms": float(decay.min()) if decay.size else None,
        "fastest_time_constant_ms": float(-1.0 / decay.min()) if decay.size else None,
        "explicit_steps_to_the_end": float(-decay.min() * (t_end_ms - t_ms) / TSIT5_REAL_STABILITY)
        if decay.size
        else None,
        "largest_growth_per_ms": float(rates.max()),
        "fastest_state": names[k],
        "fastest_state_value": float(flat[k]),
        "fastest_state_rate_per_ms": float(jac[k, k]),
    }


def stuck_state(model, commands, t_reached_ms: float, budget: int):
    """``(t_ms, y)`` where a run gets stuck: the initial state below 1 ms, else the last state a
    numba run with ``budget`` steps saved on its 1 ms grid before ``t_reached_ms``."""
    y0 = model.initial_state()
    if t_reached_ms < 1.0:
        return 0.0, y0
    tr = sj.simulate(model, commands, t1_ms=float(t_reached_ms), save_dt_ms=1.0, max_steps=budget, backend="numba")
    t = np.asarray(tr.ts_ms)
    flat = np.concatenate([np.asarray(leaf).reshape(t.size, -1) for leaf in jax.tree.leaves(tr.ys)], axis=1)
    finite = np.all(np.isfinite(flat), axis=1)
    last = int(np.nonzero(finite)[0][-1])
    return float(t[last]), jax.tree.map(lambda leaf: jnp.asarray(leaf[last]), tr.ys)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument(
        "--out", type=Path, default=ROOT / "studies" / "results" / "random_parameters_leg_numba_stiffness.json"
    )
    a = ap.parse_args(argv)
    remaining = json.loads(REMAINING.read_text())
    campaign = json.loads((ROOT / remaining["campaign_record"]).read_text())
    model, commands = system_setup("leg")
    samples, _ = random_samples(model, campaign["n"], seed=campaign["seed"], corner_fraction=0.1)
    t_end = float(campaign["run"]["t_end_ms"])
    t0 = time.perf_counter()
    rows = []
    for s in remaining["sets"]:
        if s["finished_at_factor"] is not None:
            continue
        i = int(s["sample"])
        subject = set_values(Subject(model, commands), {k: jnp.asarray(v[i]) for k, v in samples.items()})
        m, cmd = subject.model, subject.effective_commands()
        t_ms, y = stuck_state(m, cmd, float(s["t_reached_ms"]), int(s["last_budget_steps"]))
        row = {
            "sample": i,
            "t_reached_ms": s["t_reached_ms"],
            "diagnosed_at_ms": t_ms,
            **stiffness_at(m, cmd, t_ms, y, t_end),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    taus = [r["fastest_time_constant_ms"] for r in rows if r.get("fastest_time_constant_ms") is not None]
    record = {
        "what": (
            "the Jacobian of the leg's vector field where each remaining failure of the numba campaign gets stuck "
            "(its initial state, or the last state saved before it stalled)"
        ),
        "remaining_record": str(REMAINING.relative_to(ROOT)),
        "remaining_commit": remaining.get("git_commit"),
        "n_sets": len(rows),
        "fastest_time_constant_ms_range": [min(taus), max(taus)] if taus else None,
        "sets_with_a_time_constant_below_1e-6_ms": sum(t < 1e-6 for t in taus),
        "sets_with_growth_above_1_per_ms": sum(r.get("largest_growth_per_ms", 0.0) > 1.0 for r in rows),
        "sets": rows,
        "wall_time_s": time.perf_counter() - t0,
        "versions": versions(),
        **GIT_AT_START,
    }
    a.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"{len(rows)} sets; fastest time constants {record['fastest_time_constant_ms_range']} ms → {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
