"""Where the random campaign's remaining failures spend their step budget (issue 35: "each
remaining failure is explained").

``make random-params`` leaves some sets that no pass of the sweep's fallback finishes (Tsit5,
then Kvaerno5, then Tsit5 at 10x its budget). This study reruns each of them once with Tsit5 at
the campaign's own budget and tolerances, saving every step (``SaveAt(steps=True)``), and
reports how far it got and what held its steps small:

* ``t_reached_ms`` of the run's ``t_end_ms``, and the median step size over the last 1000
  steps (ms);
* ``fastest``: the three state components that moved most per step relative to the tolerance,
  ``|Δy| / (atol + rtol |y|)``, median over the last 1000 steps; for the first of them, how
  often its per-step change flips sign (``flips_per_ms``: an oscillation at about half that
  many kHz, or noise from rejected steps);
* ``ranges``: each named state's minimum and maximum over the run, to see a state out of its
  physical range (a membrane potential far beyond the reversal potentials, say);
* ``finite``: whether every saved state is finite.

Run: ``make step-budget`` (after ``make random-params``). Writes
``studies/results/step_budget.json`` (both systems).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax as dfx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.flatten_util import ravel_pytree  # noqa: E402
from remaining_failures import system_setup  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.app.records import git_state, versions, write_json  # noqa: E402
from stickjax.fit.param_paths import Subject, set_values  # noqa: E402
from stickjax.fit.random_params import random_samples  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GIT_AT_START = git_state()
LAST = 1000  # the steps the summaries look at (the end of the run)


def component_names(state) -> list[str]:
    """A name per entry of the flat state (``fe.mn_v_mv[1]``, say)."""
    names = []
    for path, leaf in jax.tree_util.tree_leaves_with_path(state):
        base = jax.tree_util.keystr(path).lstrip(".")
        size = int(np.size(leaf))
        names += [base] if size == 1 and np.ndim(leaf) == 0 else [f"{base}[{i}]" for i in range(size)]
    return names


def diagnose(model, commands, run: sj.RunSettings) -> dict:
    """One Tsit5 run saving every step (the module docstring's measures)."""
    y0 = model.initial_state()
    flat0, unravel = ravel_pytree(y0)

    def field(t, y, args):
        return ravel_pytree(model(t, unravel(y), args))[0]

    sol = dfx.diffeqsolve(
        dfx.ODETerm(field), dfx.Tsit5(), t0=0.0, t1=run.t_end_ms, dt0=None, y0=flat0, args=commands,
        saveat=dfx.SaveAt(steps=True), stepsize_controller=dfx.PIDController(rtol=run.rtol, atol=run.atol),
        max_steps=run.max_steps, throw=False,
    )  # fmt: skip
    ts, ys = np.asarray(sol.ts), np.asarray(sol.ys)
    keep = np.isfinite(ts)
    ts, ys = ts[keep], ys[keep]
    names = component_names(y0)
    tail = slice(max(0, ts.size - LAST - 1), ts.size)
    t, y = ts[tail], ys[tail]
    dt = np.diff(t)
    dy = np.diff(y, axis=0)
    scale = run.atol + run.rtol * np.abs(y[:-1])
    moved = np.median(np.abs(dy) / scale, axis=0)
    order = np.argsort(moved)[::-1][:3]
    top = dy[:, order[0]]
    flips = int(np.sum(np.sign(top[1:]) * np.sign(top[:-1]) < 0))
    ranges = {}
    for name, lo, hi in zip(names, ys.min(axis=0), ys.max(axis=0)):
        ranges[name] = [float(lo), float(hi)]
    return {
        "result": str(sol.result),
        "num_steps": int(sol.stats["num_steps"]),
        "t_reached_ms": float(ts[-1]) if ts.size else 0.0,
        "median_last_step_ms": float(np.median(dt)) if dt.size else None,
        "fastest": [{"state": names[i], "moved_per_step_in_tolerances": float(moved[i])} for i in order],
        "flips_per_ms": flips / float(t[-1] - t[0]) if t.size > 1 and t[-1] > t[0] else None,
        "finite": bool(np.all(np.isfinite(ys))),
        "ranges": ranges,
    }


def study(system: str) -> dict:
    name = "random_parameters" if system == "fe" else "random_parameters_leg"
    campaign = json.loads((ROOT / "studies" / "results" / f"{name}.json").read_text())
    classes = {
        r["sample"]: r["class"]
        for r in json.loads((ROOT / "studies" / "results" / f"{name}_remaining.json").read_text())["sets"]
    }
    model, commands = system_setup(system)
    samples, _ = random_samples(model, campaign["n"], seed=campaign["seed"], corner_fraction=0.1)
    c = campaign["run"]
    run = sj.RunSettings(t_end_ms=c["t_end_ms"], transient_ms=c["transient_ms"], max_steps=c["max_steps"])
    rows = []
    for r in campaign["remaining_failures"]:
        i = r["sample"]
        s = set_values(Subject(model, commands), {k: jnp.asarray(np.asarray(v)[i]) for k, v in samples.items()})
        t0 = time.perf_counter()
        d = diagnose(s.model, s.effective_commands(), run)
        d.pop("ranges") if system == "leg" else None  # the leg has 100+ states: kept for the FE only
        rows.append({"sample": i, "class": classes.get(i), **d, "wall_time_s": time.perf_counter() - t0})
        top = d["fastest"][0]
        print(
            f"{system} set {i} ({classes.get(i)}): t {d['t_reached_ms']:.1f} of {c['t_end_ms']} ms, last steps "
            f"{d['median_last_step_ms']:.2e} ms, fastest {top['state']} ({top['moved_per_step_in_tolerances']:.2f})",
            flush=True,
        )
    return {"campaign_record": f"studies/results/{name}.json", "run": c, "sets": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "studies" / "results" / "step_budget.json")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    record = {
        "what": "the campaign's remaining failures rerun once with Tsit5 at its budget, every step saved",
        "systems": {s: study(s) for s in ("fe", "leg")},
        "wall_time_s": time.perf_counter() - t0,
        "machine": {"platform": platform.platform(), "processor": platform.processor()},
        "versions": versions(),
        **GIT_AT_START,
    }
    write_json(a.out, record)
    print(f"→ {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
