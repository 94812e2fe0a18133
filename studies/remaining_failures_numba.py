"""The numba campaign's remaining failures, explained (issue 35: "each remaining failure is
explained").

``make random-params-numba`` leaves sets that neither the explicit solver (Tsit5, its budget),
nor Kvaerno5, nor Tsit5 at ten times the budget finished. The numba loop makes long explicit
runs cheap, so this study reruns exactly those sets (read from the committed campaign record)
with Tsit5 on the numba backend at each of ``--factors`` times the campaign's budget, and
reports per set:

* the smallest factor at which it finishes, with its step count (``None``: none did);
* at the largest factor, how far it got (``t_reached_ms``, the last saved time with a finite
  state) and its mean step there (ms);
* the spike rates (upward crossings of −20 mV on the 1 ms grid, after the transient where the
  run got past it, else over what it ran) of every membrane voltage of the model, the fastest
  three named: fast spiking is what costs an explicit solver its steps.

Run: ``make remaining-failures-numba``. Writes
``studies/results/random_parameters_leg_numba_remaining.json`` (``--system fe`` for the FE
system's campaign).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.app.records import git_state, versions  # noqa: E402
from stickjax.fit.param_paths import Subject, set_values  # noqa: E402
from stickjax.fit.random_params import random_samples  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "studies"))
from remaining_failures import SPIKE_MV, system_setup  # noqa: E402

GIT_AT_START = git_state()


def spike_rates_hz(traj: sj.Trajectory, t_from_ms: float) -> dict[str, float]:
    """Spikes per second of every membrane voltage (a state leaf named ``*v_mv``), counted on the
    saved grid from ``t_from_ms`` up to the last finite saved time."""
    t = np.asarray(traj.ts_ms)
    leaves = jax.tree_util.tree_flatten_with_path(traj.ys)[0]
    finite = np.all(np.stack([np.all(np.isfinite(np.asarray(x).reshape(len(t), -1)), 1) for _, x in leaves]), 0)
    last = int(np.nonzero(finite)[0].max()) if finite.any() else 0
    keep = (t >= t_from_ms) & (np.arange(len(t)) <= last)
    span_s = max((t[keep][-1] - t[keep][0]) / 1000.0, 1e-9) if keep.sum() > 1 else None
    out = {}
    for path, x in leaves:
        name = jax.tree_util.keystr(path)
        if not name.endswith("v_mv"):
            continue
        v = np.asarray(x).reshape(len(t), -1)[keep]
        for j in range(v.shape[1]):
            n = int(np.sum((v[1:, j] > SPIKE_MV) & (v[:-1, j] <= SPIKE_MV)))
            out[f"{name}[{j}]" if v.shape[1] > 1 else name] = round(n / span_s, 1) if span_s else 0.0
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--system", choices=["fe", "leg"], default="leg")
    ap.add_argument("--factors", default="10,100", help="Tsit5's budget × these, in turn")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    name = "random_parameters_numba" if a.system == "fe" else "random_parameters_leg_numba"
    campaign = json.loads((ROOT / "studies" / "results" / f"{name}.json").read_text())
    a.out = a.out or ROOT / "studies" / "results" / f"{name}_remaining.json"
    factors = [int(f) for f in a.factors.split(",")]
    idx = [r["sample"] for r in campaign["remaining_failures"]]
    model, commands = system_setup(a.system)
    samples, _ = random_samples(model, campaign["n"], seed=campaign["seed"], corner_fraction=0.1)
    c = campaign["run"]
    t0 = time.perf_counter()
    rows = []
    for i in idx:
        s = set_values(Subject(model, commands), {k: jnp.asarray(np.asarray(v)[i]) for k, v in samples.items()})
        row: dict = {"sample": i, "finished_at_factor": None, "num_steps": None}
        for f in factors:
            tr = sj.simulate(
                s.model, s.effective_commands(), t1_ms=c["t_end_ms"], save_dt_ms=1.0, max_steps=c["max_steps"] * f,
                backend="numba",
            )  # fmt: skip
            if bool(tr.ok):
                row.update(finished_at_factor=f, num_steps=int(tr.num_steps))
                break
        t = np.asarray(tr.ts_ms)
        finite = np.all([np.all(np.isfinite(np.asarray(x).reshape(len(t), -1)), 1) for x in jax.tree.leaves(tr.ys)], 0)
        reached = float(t[np.nonzero(finite)[0].max()]) if finite.any() else 0.0
        rates = spike_rates_hz(tr, c["transient_ms"] if reached > c["transient_ms"] else 0.0)
        fastest = sorted(rates.items(), key=lambda kv: -kv[1])[:3]
        row.update(
            last_budget_steps=int(tr.num_steps),
            rejected_steps=int(tr.num_rejected_steps),
            t_reached_ms=reached,
            mean_step_ms=reached / max(int(tr.num_steps) - int(tr.num_rejected_steps), 1),
            fastest_spiking_hz=dict(fastest),
            at_range_ends=next(r["at_range_ends"] for r in campaign["remaining_failures"] if r["sample"] == i),
        )
        rows.append(row)
        print(
            json.dumps({k: row[k] for k in ("sample", "finished_at_factor", "num_steps", "t_reached_ms")}), flush=True
        )
    record = {
        "what": f"the remaining failures of {name}.json rerun with Tsit5 on the numba backend at {factors}x its budget",
        "system": a.system,
        "campaign_record": f"studies/results/{name}.json",
        "campaign_commit": campaign.get("git_commit"),
        "campaign_budget": c["max_steps"],
        "factors": factors,
        "n_remaining": len(idx),
        "finished": {str(f): sum(r["finished_at_factor"] == f for r in rows) for f in factors},
        "sets": rows,
        "wall_time_s": time.perf_counter() - t0,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "devices": str(jax.devices())},
        "versions": versions(),
        **GIT_AT_START,
    }
    a.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"{len(idx)} remaining failures: finished {record['finished']}; {record['wall_time_s']:.0f} s → {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
