"""Where the random campaign's remaining failures spend their step budget (issue 35: "each
remaining failure is explained").

``make random-params`` leaves some sets that no pass of the sweep's fallback finishes (Tsit5,
then Kvaerno5, then Tsit5 at 10x its budget). This study reruns each of them once with Tsit5 at
the campaign's own budget and tolerances, saving every step (``SaveAt(steps=True)``), and
reports how far it got and what held its steps small:

* ``t_reached_ms`` of the run's ``t_end_ms`` when the budget ran out, and the median step
  size over the last 1000 steps (ms);
* ``fastest_rates``: at the last state reached, the three state components whose rate of
  change is largest relative to the tolerance, ``|dy/dt| / (atol + rtol |y|)`` per ms (its
  inverse is the time scale an explicit step has to resolve);
* ``fastest_moves`` (where steps were saved): the three components that moved most per step
  relative to the tolerance, median over the last 1000 steps, and for the first of them how
  often its per-step change flips sign (``flips_per_ms``); ``median_last_step_ms`` is at most
  the width of the window those steps were made in;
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


WINDOW_MS = 100.0  # diffrax keeps no step of a solve that ran out of steps: solve in windows
MIN_WINDOW_MS = 1e-3  # narrowed by 10x down to this where one window alone needs the whole budget


def diagnose(model, commands, run: sj.RunSettings) -> dict:
    """The run of one set, saving every step (the module docstring's measures).

    diffrax returns no saved step of a solve that ran out of steps, so the run is made in
    windows of :data:`WINDOW_MS`, each with the whole budget, the next one starting from the
    state where the last one ended (its first step size chosen anew); a window that alone needs
    more than the budget is narrowed tenfold (down to :data:`MIN_WINDOW_MS`, where the run
    ends). The budget runs out at the step where the windows' steps add up to it."""
    y0 = model.initial_state()
    flat0, unravel = ravel_pytree(y0)

    def field(t, y, args):
        return ravel_pytree(model(t, unravel(y), args))[0]

    @jax.jit
    def window(y, t0, t1):
        sol = dfx.diffeqsolve(
            dfx.ODETerm(field), dfx.Tsit5(), t0=t0, t1=t1, dt0=None, y0=y, args=commands,
            saveat=dfx.SaveAt(steps=True), stepsize_controller=dfx.PIDController(rtol=run.rtol, atol=run.atol),
            max_steps=run.max_steps, throw=False,
        )  # fmt: skip
        return sol.ts, sol.ys, sol.result == dfx.RESULTS.successful, sol.stats["num_steps"]

    t_list, y_list, used, t, y, stuck = [np.zeros(1)], [np.asarray(flat0)[None]], 0, 0.0, flat0, False
    width = WINDOW_MS
    while t < run.t_end_ms and used < run.max_steps:
        t1 = min(t + width, run.t_end_ms)
        ts, ys, ok, n = window(y, t, t1)
        if not bool(ok):  # this window alone needs more than the whole budget: a narrower one
            if width <= MIN_WINDOW_MS:
                stuck = True
                break
            width /= 10.0
            continue
        keep = np.isfinite(np.asarray(ts))
        t_list.append(np.asarray(ts)[keep])
        y_list.append(np.asarray(ys)[keep])
        used += int(n)
        t, y = t1, ys[int(np.sum(keep)) - 1]
    ts, ys = np.concatenate(t_list), np.concatenate(y_list)
    ts, ys = ts[: run.max_steps + 1], ys[: run.max_steps + 1]  # where the campaign's budget ran out
    names = component_names(y0)
    # the rates at the last state reached, in tolerances per ms: 1/rate is the time scale an
    # explicit step must resolve
    rate = np.abs(np.asarray(field(ts[-1], jnp.asarray(ys[-1]), commands))) / (run.atol + run.rtol * np.abs(ys[-1]))
    by_rate = np.argsort(rate)[::-1][:3]
    out = {
        "finished": bool(ts[-1] >= run.t_end_ms),
        "steps_counted": int(ts.size - 1),
        "budget_spent_within_min_window": stuck,
        "t_reached_ms": float(ts[-1]),
        "fastest_rates": [{"state": names[i], "rate_in_tolerances_per_ms": float(rate[i])} for i in by_rate],
        "median_last_step_ms": None,
        "fastest_moves": None,
        "flips_per_ms": None,
        "finite": bool(np.all(np.isfinite(ys))),
        "ranges": {n: [float(lo), float(hi)] for n, lo, hi in zip(names, ys.min(axis=0), ys.max(axis=0))},
    }
    if ts.size > 2:
        tail = slice(max(0, ts.size - LAST - 1), ts.size)
        tt, yy = ts[tail], ys[tail]
        dy = np.diff(yy, axis=0)
        moved = np.median(np.abs(dy) / (run.atol + run.rtol * np.abs(yy[:-1])), axis=0)
        order = np.argsort(moved)[::-1][:3]
        top = dy[:, order[0]]
        flips = int(np.sum(np.sign(top[1:]) * np.sign(top[:-1]) < 0))
        out["median_last_step_ms"] = float(np.median(np.diff(tt)))
        out["fastest_moves"] = [{"state": names[i], "moved_per_step_in_tolerances": float(moved[i])} for i in order]
        out["flips_per_ms"] = flips / float(tt[-1] - tt[0]) if tt[-1] > tt[0] else None
    return out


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
        top = d["fastest_rates"][0]
        print(
            f"{system} set {i} ({classes.get(i)}): {d['steps_counted']} steps, t {d['t_reached_ms']:.4g} of "
            f"{c['t_end_ms']} ms, last steps {d['median_last_step_ms']} ms, fastest rate {top['state']} "
            f"({top['rate_in_tolerances_per_ms']:.3g}/ms)",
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
