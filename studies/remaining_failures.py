"""Why the random-parameter campaign's remaining failures fail (issue 35: "each remaining failure
is explained").

``make random-params`` leaves some sets that neither Tsit5 (its step budget) nor the stiff
fallback (Kvaerno5, its own smaller budget) finished. This study reruns exactly those sets, read
from the committed campaign record, with each solver at ``--factor`` times its budget, and
classifies each set by which solver finishes it:

* ``fast, not stiff``: Tsit5 finishes with more steps than its budget, Kvaerno5 does not finish
  (or needs more steps): the dynamics are fast (many MN spikes) but an explicit method is stable;
* ``stiff``: Kvaerno5 finishes and Tsit5 does not;
* ``both``: both finish at the larger budgets (the one with fewer steps is named);
* ``neither``: neither finishes at ``factor`` times its budget.

For each set it also counts the FE motoneurons' spikes (upward crossings of −20 mV on the 1 ms
grid) in the run that finished: fast spiking is what costs the steps. The same sets, budgets
and tolerances as the campaign, the sweep's own code path (``vmap``, no fallback).

Run: ``make remaining-failures`` (after ``make random-params``). Writes
``studies/results/random_parameters_remaining.json`` (``_leg`` with ``--system leg``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.app.records import git_state, versions  # noqa: E402
from stickjax.fit import sweep as S  # noqa: E402
from stickjax.fit.param_paths import Subject, set_values  # noqa: E402
from stickjax.fit.random_params import random_samples  # noqa: E402
from stickjax.solve.settings import SolverName  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GIT_AT_START = git_state()
SPIKE_MV = -20.0


def system_setup(system: str):
    """The campaign's model and commands (as ``studies/random_parameters.py`` sets them)."""
    c = sj.Schedule.constant
    if system == "fe":
        model, _ = sj.load_params(ROOT / "configs" / "params" / "fe.toml")
        return model, sj.FECommands(c(0.2095), c(0.1))
    from stickjax.model.leg import LegCommands

    model, _ = sj.load_params(ROOT / "configs" / "params" / "leg.toml", system="leg")
    return model, LegCommands(c(0.3), c(0.0), c(0.0), c(0.2095), c(0.1))


def classify(tsit5_ok: bool, kvaerno5_ok: bool) -> str:
    """The class of a set by which solver finished it at the larger budgets (module docstring)."""
    if tsit5_ok and kvaerno5_ok:
        return "both"
    if tsit5_ok:
        return "fast, not stiff"
    if kvaerno5_ok:
        return "stiff"
    return "neither"


def mn_spikes(model, commands, values: dict, run: sj.RunSettings, solver: str) -> list[int]:
    """The FE system's two MNs' spikes after the transient (the leg's FE block for the leg) in
    one run of the set with ``solver``."""
    import diffrax as dfx

    s = set_values(Subject(model, commands), {k: jnp.asarray(v) for k, v in values.items()})
    method = {"tsit5": dfx.Tsit5(), "kvaerno5": dfx.Kvaerno5()}[solver]
    tr = sj.simulate(
        s.model, s.effective_commands(), t1_ms=run.t_end_ms, save_dt_ms=1.0, solver=method, max_steps=run.max_steps
    )
    t = np.asarray(tr.ts_ms)
    v = np.asarray(tr.fe.mn_v_mv)[t >= run.transient_ms]
    return [int(np.sum((v[1:, j] > SPIKE_MV) & (v[:-1, j] <= SPIKE_MV))) for j in range(v.shape[1])]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--system", choices=["fe", "leg"], default="fe")
    ap.add_argument("--factor", type=int, default=10, help="each solver's budget × this")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    name = "random_parameters" if a.system == "fe" else "random_parameters_leg"
    campaign = json.loads((ROOT / "studies" / "results" / f"{name}.json").read_text())
    a.out = a.out or ROOT / "studies" / "results" / f"{name}_remaining.json"
    idx = [r["sample"] for r in campaign["remaining_failures"]]
    model, commands = system_setup(a.system)
    samples, _ = random_samples(model, campaign["n"], seed=campaign["seed"], corner_fraction=0.1)
    subset = {k: np.asarray(v)[idx] for k, v in samples.items()}
    c = campaign["run"]
    budgets: dict[SolverName, int] = {
        "tsit5": c["max_steps"] * a.factor,
        "kvaerno5": campaign_stiff_budget(campaign) * a.factor,
    }
    t0 = time.perf_counter()
    runs, rows = {}, []
    for solver, budget in budgets.items():
        run = sj.RunSettings(t_end_ms=c["t_end_ms"], transient_ms=c["transient_ms"], max_steps=budget, solver=solver)
        options = S.SweepOptions(run=run, chunk_size=max(1, len(idx)), stiff_fallback=False, backend="vmap")
        res = S.sweep(model, commands, subset, options=options, progress=True)
        runs[solver] = (run, res)
        print(f"{solver} at {budget} steps: {int(np.sum(res.metrics['ok']))}/{len(idx)} finished", flush=True)
    for j, i in enumerate(idx):
        ok = {s: bool(r.metrics["ok"][j]) for s, (_, r) in runs.items()}
        steps = {s: int(r.metrics["num_steps"][j]) for s, (_, r) in runs.items()}
        kind = classify(ok["tsit5"], ok["kvaerno5"])
        finisher = None if kind == "neither" else min((s for s in ok if ok[s]), key=lambda s: steps[s])
        spikes = None
        if finisher is not None:
            spikes = mn_spikes(model, commands, {k: v[j] for k, v in subset.items()}, runs[finisher][0], finisher)
        rows.append(
            {
                "sample": i,
                "class": kind,
                "finished_by": finisher,
                "ok": ok,
                "num_steps": steps,
                "mn_spikes_after_transient": spikes,
                "mn_rate_hz": None
                if spikes is None
                else [round(n / ((c["t_end_ms"] - c["transient_ms"]) / 1000.0), 1) for n in spikes],
            }
        )
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["class"]] = counts.get(r["class"], 0) + 1
    record = {
        "what": f"the remaining failures of {name}.json rerun with each solver at {a.factor}x its budget",
        "system": a.system,
        "campaign_record": f"studies/results/{name}.json",
        "campaign_commit": campaign.get("git_commit"),
        "n_remaining": len(idx),
        "budgets": budgets,
        "campaign_budgets": {"tsit5": c["max_steps"], "kvaerno5": campaign_stiff_budget(campaign)},
        "classes": counts,
        "would_finish_at_factor": sum(r["class"] != "neither" for r in rows),
        "sets": rows,
        "wall_time_s": time.perf_counter() - t0,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "devices": str(jax.devices())},
        "versions": versions(),
        **GIT_AT_START,
    }
    a.out.write_text(json.dumps(record, indent=2) + "\n")
    print(f"{len(idx)} remaining failures: {counts}; {record['wall_time_s']:.0f} s → {a.out}")
    return 0


def campaign_stiff_budget(campaign: dict) -> int:
    """The fallback's step budget in the campaign (its remaining failures all stopped there)."""
    steps = {r["num_steps"] for r in campaign["remaining_failures"] if r["solver"] == "kvaerno5"}
    if len(steps) != 1:
        raise ValueError(f"the campaign's Kvaerno5 failures stop at several step counts: {sorted(steps)}")
    return steps.pop()


if __name__ == "__main__":
    raise SystemExit(main())
