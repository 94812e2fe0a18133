"""Which step periods can the fitted FE system reach? (issue 33, variant d: "a drive that
reaches the recorded periods").

The four recorded flat trial-legs step at 825–850 ms (00_32) and 1395–1430 ms (00_22). In the
shipped joint fit (``studies/results/fit_fti``) each trial-leg has its own drive level on one
shared line in the (g_app5, g_app6) plane, within ±0.08 nS, and the CPG's slow time constant
τ_h,max is shared. Its in-sample period errors are 2–39 %. This study asks whether any drive
can do better, at the fit's other values (``params.fitted.toml``):

* **along the fitted line**, levels in ``--levels`` (wider than the fit's bounds), at the
  fitted τ_h,max and at other values of it;
* **over the whole drive plane** (g_app5, g_app6) at the fitted τ_h,max.

Each run is the fit's own run (6.5 s, the first 2 s a transient, Tsit5 at 1e-6), through
``sweep`` on the numba backend (the stiff fallback on). The period is the sweep's
(``period_or_window_ms``: the midpoint-crossing period of γ where it oscillates).

Writes ``studies/results/period_reach.json`` and ``period_reach.png``.
Run: ``python studies/period_reach.py`` (about a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.app.records import git_state, versions, write_json  # noqa: E402
from stickjax.fit import sweep as S  # noqa: E402
from stickjax.fit.drive import DriveLine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GIT_AT_START = git_state()
FIT = ROOT / "studies/results/fit_fti"
RECORDED_MS = {  # median step period of each recorded flat trial-leg (analysis.steps, threshold 15°)
    "Animal12_110415_00_32:RM": 850.0,
    "Animal12_110415_00_32:LM": 825.0,
    "Animal12_110415_00_22:RM": 1430.0,
    "Animal12_110415_00_22:LM": 1395.0,
}
MATCH = 0.05  # variant d's goal: each training period within 5 %


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def run_sweep(model, axes: dict[str, np.ndarray], run: sj.RunSettings, backend: str) -> dict[str, np.ndarray]:
    samples = S.grid(axes)
    cmds = sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1))
    res = S.sweep(model, cmds, samples, options=S.SweepOptions(run=run, backend=backend), progress=True)
    out = {k: np.asarray(v) for k, v in samples.items()}
    out["period_ms"] = np.asarray(res.metrics["period_ms"], float)
    out["oscillating"] = np.asarray(res.metrics["oscillating"], bool)
    out["ok"] = np.asarray(res.metrics["ok"], bool)
    return out


def reach(periods: np.ndarray, oscillating: np.ndarray) -> dict:
    p = periods[oscillating & np.isfinite(periods)]
    got = {"min_ms": float(p.min()) if p.size else None, "max_ms": float(p.max()) if p.size else None}
    got["matched_within_5pct"] = {
        k: bool(p.size and np.any(np.abs(p / v - 1.0) <= MATCH)) for k, v in RECORDED_MS.items()
    }
    return got


def summary(line: dict, scan: dict | None, rec: dict, fitted_tau: float) -> dict:
    """Per trial-leg, at the fit's shared values (the fitted τ_h,max): the levels inside the
    fit's bounds whose period is within 5 % of the recording's, and (with the loss scan) the
    trial-leg's NLL at its fitted level, at the best of those levels and at the best scanned
    level."""
    sel = np.isclose(line["cpg.tau_h_max_ms"], fitted_tau) & (np.abs(line["level_ns"]) < 0.08 - 1e-9)
    lv, p = line["level_ns"][sel], np.where(line["oscillating"][sel], line["period_ms"][sel], np.nan)
    out = {}
    for k, v in RECORDED_MS.items():
        hit = np.abs(p / v - 1.0) <= MATCH
        row: dict = {"recorded_period_ms": v, "matched_levels_ns": lv[hit].tolist()}
        row["fitted_level_ns"] = rec["per_trial"]["drive.level_ns"][list(RECORDED_MS).index(k)]
        row["nll_at_fitted_level"] = float(sum(rec["nll_terms_per_trial"][k].values()))
        if scan is not None:
            levels = np.asarray(scan["levels_ns"])
            nll = np.sum([np.asarray(t[k]) for t in scan["terms"].values()], axis=0)
            row["nll_min_scanned"] = float(np.nanmin(nll))
            row["level_of_nll_min_ns"] = float(levels[np.nanargmin(nll)])
            at = np.isin(levels.round(6), lv[hit].round(6))
            row["nll_min_at_matched_period"] = float(np.nanmin(nll[at])) if at.any() else None
            if at.any():
                best = levels[at][np.nanargmin(nll[at])]
                row["level_of_nll_min_at_matched_period_ns"] = float(best)
                row["terms_at_that_level"] = {
                    t: float(np.asarray(vals[k])[levels == best][0]) for t, vals in scan["terms"].items()
                }
            row["terms_at_fitted_level"] = rec["nll_terms_per_trial"][k]
        out[k] = row
    return out


def trial_legs_of_record(record: dict, fit: dict | None = None) -> dict:
    """:func:`summary` re-derived from a committed record alone (its line scan, its loss scan
    and the fit record it names, or ``fit``: that record as it was when this one was made):
    ``make records-check``."""
    levels = np.asarray(record["levels_ns"])
    taus = [float(t) for t in record["line"]]
    periods = [[np.nan if p is None else p for p in record["line"][t]["periods_ms"]] for t in record["line"]]
    line = {
        "cpg.tau_h_max_ms": np.repeat(taus, levels.size),
        "level_ns": np.tile(levels, len(taus)),
        "period_ms": np.concatenate(periods),
    }
    line["oscillating"] = np.isfinite(line["period_ms"])
    fit = fit if fit is not None else json.loads((ROOT / record["fit_record"]).read_text())
    fitted = min(taus, key=lambda t: abs(t - record["fitted_tau_h_max_ms"]))
    return summary(line, record["loss_scan"], fit, fitted)


def figure(
    line: dict, plane: dict, scan: dict | None, rows: dict, taus: list[float], fitted_tau: float, path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b, c) = plt.subplots(1, 3, figsize=(16, 4.4))
    for tau in taus:
        sel = np.isclose(line["cpg.tau_h_max_ms"], tau)
        p = np.where(line["oscillating"][sel], line["period_ms"][sel], np.nan)
        label = f"τ_h,max {tau:.0f} ms" + (" (fitted)" if np.isclose(tau, fitted_tau) else "")
        a.plot(line["level_ns"][sel], p, "o-", ms=2.5, label=label)
    for v in sorted(set(RECORDED_MS.values())):
        a.axhline(v, color="k", lw=0.7, ls="--")
    a.text(0.01, 0.02, "dashed: the recorded periods (825, 850, 1395, 1430 ms)", transform=a.transAxes, fontsize=7)
    osc = line["level_ns"][line["oscillating"]]
    a.set_xlim(osc.min() - 0.01, osc.max() + 0.01) if osc.size else None
    a.axvline(-0.08, color="0.5", lw=0.8)
    a.axvline(0.08, color="0.5", lw=0.8)
    a.set(xlabel="drive level along the fitted line (nS; grey: the fit's bounds)", ylabel="γ period (ms)")
    a.set_title("periods along the fitted drive line (no oscillation outside)", fontsize=10)
    a.legend(fontsize=7)
    g5, g6 = np.unique(plane["commands.g_app5_ns"]), np.unique(plane["commands.g_app6_ns"])
    p = np.where(plane["oscillating"], plane["period_ms"], np.nan).reshape(g5.size, g6.size)
    m = b.pcolormesh(g5, g6, p.T, shading="nearest", cmap="viridis")
    fig.colorbar(m, ax=b, label="γ period (ms); white: no oscillation")
    b.plot(line["g5_line"], line["g6_line"], "r-", lw=1, label="the fitted line, ±0.08 nS")
    b.set(xlabel="g_app5 (nS)", ylabel="g_app6 (nS)")
    b.set_title(f"the drive plane, τ_h,max {fitted_tau:.0f} ms (fitted)", fontsize=10)
    b.legend(fontsize=7, loc="upper right")
    if scan is not None:
        levels = np.asarray(scan["levels_ns"])
        for k, row in rows.items():
            nll = np.sum([np.asarray(t[k]) for t in scan["terms"].values()], axis=0)
            (ln,) = c.semilogy(levels, nll, lw=1, label=k.split("_", 2)[-1])
            hit = np.isin(levels.round(6), np.round(row["matched_levels_ns"], 6))
            c.semilogy(levels[hit], nll[hit], "o", ms=3, color=ln.get_color())
            c.semilogy(
                [row["fitted_level_ns"]], [row["nll_at_fitted_level"]], "*", ms=11, color=ln.get_color(), mec="k"
            )
        c.set(xlabel="drive level (nS), every trial-leg at the fit's shared values", ylabel="the trial-leg's NLL")
        c.set_title("the likelihood (dots: period within 5 %; star: the fit)", fontsize=10)
        c.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def loss_scan(rec: dict, levels: np.ndarray) -> dict:
    """The job's own likelihood terms (``configs/fit_fti.toml``, the recorded data) of each
    trial-leg at the fit's shared values, with every trial-leg's drive level set to each of
    ``levels`` in turn: what the loss says at the level that matches a recorded period."""
    import jax.numpy as jnp

    from stickjax.fit.joint import joint_loss_function
    from stickjax.fit.likelihood import trial_likelihood_data
    from stickjax.io.job_files import load_fit_job
    from stickjax.io.recordings import load_trial

    job = load_fit_job(ROOT / "configs/fit_fti.toml", [])
    trials = [load_trial(name, leg, root=job.data_root) for name, leg in job.fit]
    labels = [f"{name}:{leg}" for name, leg in job.fit]
    data = [trial_likelihood_data(t, job.options.likelihood) for t in trials]
    model, _ = job.load_model()
    loss_fn, _, _ = joint_loss_function(job.subject(model), data, job.spec, job.options)
    free = {p: jnp.asarray(c.to_free(jnp.asarray(rec["shared"][p]))) for p, c in job.spec.shared.items()}
    level = job.spec.per_trial["drive.level_ns"]
    inside = levels[np.abs(levels) < 0.08 - 1e-9]  # the constraint's open interval

    def at(v):
        _, aux = loss_fn({**free, "drive.level_ns": jnp.full(len(labels), level.to_free(v))})
        return aux["terms"]

    terms = jax.jit(jax.vmap(at))(jnp.asarray(inside))
    return {
        "levels_ns": inside.tolist(),
        "fitted_level_ns": dict(zip(labels, rec["per_trial"]["drive.level_ns"])),
        "terms": {k: {lab: np.asarray(v)[:, i].tolist() for i, lab in enumerate(labels)} for k, v in terms.items()},
    }


def _fitted_index(factors: str) -> int:
    """Which of ``--tau-factors`` is the fitted τ_h,max itself (1.0), else the first."""
    f = _floats(factors)
    return f.index(1.0) if 1.0 in f else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    coarse, fine = np.linspace(-0.25, 0.25, 41), np.linspace(-0.08, 0.08, 81)  # fine inside the fit's bounds
    ap.add_argument("--levels", default=",".join(f"{x:.4f}" for x in np.union1d(coarse.round(4), fine.round(4))))
    ap.add_argument("--tau-factors", default="0.7,1.0,1.4,1.8", help="τ_h,max as multiples of the fitted one")
    ap.add_argument("--g5", default=",".join(f"{x:.3f}" for x in np.linspace(0.05, 0.45, 21)))
    ap.add_argument("--g6", default=",".join(f"{x:.3f}" for x in np.linspace(0.0, 0.3, 16)))
    ap.add_argument("--backend", default="numba", help="sweep backend (numba, vmap)")
    ap.add_argument("--no-loss-scan", dest="loss_scan", action="store_false", help="skip the likelihood's level scan")
    ap.add_argument("--out", default=str(ROOT / "studies/results/period_reach.json"))
    args = ap.parse_args(argv)
    rec = json.loads((FIT / "fit.json").read_text())
    model, _ = sj.load_params(FIT / "params.fitted.toml")
    shared = rec["shared"]
    fitted_tau = float(shared["cpg.tau_h_max_ms"])
    run = sj.RunSettings(t_end_ms=6500.0, transient_ms=2000.0)
    t0 = time.perf_counter()

    levels = np.asarray(_floats(args.levels))
    taus = [round(fitted_tau * f, 3) for f in _floats(args.tau_factors)]
    line_pts = [
        DriveLine(rec["config"]["drive"]["origin_ns"], shared["drive.angle_deg"], shared["drive.offset_ns"], v)
        for v in levels
    ]
    g = np.asarray([np.asarray(p.drives_ns()) for p in line_pts])
    # one sample per (τ, level): the grid's product would pair every g_app5 with every g_app6
    cols = {
        "commands.g_app5_ns": np.tile(g[:, 0], len(taus)),
        "commands.g_app6_ns": np.tile(g[:, 1], len(taus)),
        "cpg.tau_h_max_ms": np.repeat(taus, levels.size),
    }
    res = S.sweep(model, sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1)), cols,
                  options=S.SweepOptions(run=run, backend=args.backend), progress=True)  # fmt: skip
    line = {k: np.asarray(v) for k, v in cols.items()}
    line |= {"level_ns": np.tile(levels, len(taus)), "period_ms": np.asarray(res.metrics["period_ms"], float)}
    line |= {"oscillating": np.asarray(res.metrics["oscillating"], bool), "ok": np.asarray(res.metrics["ok"], bool)}
    inside = np.abs(levels) <= 0.08 + 1e-12
    bounded = [
        DriveLine(rec["config"]["drive"]["origin_ns"], shared["drive.angle_deg"], shared["drive.offset_ns"], v)
        for v in (-0.08, 0.08)
    ]
    bg = np.asarray([np.asarray(p.drives_ns()) for p in bounded])
    line["g5_line"], line["g6_line"] = bg[:, 0], bg[:, 1]

    plane = run_sweep(
        model, {"commands.g_app5_ns": np.asarray(_floats(args.g5)), "commands.g_app6_ns": np.asarray(_floats(args.g6)),
                "cpg.tau_h_max_ms": np.asarray([fitted_tau])}, run, args.backend)  # fmt: skip
    scan = loss_scan(rec, levels) if args.loss_scan else None
    wall = time.perf_counter() - t0
    per_tau = {}
    for tau in taus:
        sel = np.isclose(line["cpg.tau_h_max_ms"], tau)
        per_tau[f"{tau:.1f}"] = {
            "wide_levels": reach(line["period_ms"][sel], line["oscillating"][sel]),
            "within_fit_bounds": reach(line["period_ms"][sel & np.tile(inside, len(taus))], line["oscillating"][sel & np.tile(inside, len(taus))]),
            "periods_ms": [None if not (o and np.isfinite(p)) else float(p) for p, o in zip(line["period_ms"][sel], line["oscillating"][sel])],
        }  # fmt: skip
    out = {
        "what": "the step periods the fitted FE system reaches: along its drive line (wider than the fit's "
        "level bounds) at several tau_h_max, and over the drive plane at the fitted tau_h_max (issue 33, variant d)",
        "fit_record": str((FIT / "fit.json").relative_to(ROOT)),
        "fit_record_git_commit": rec.get("git_commit"),
        "recorded_period_ms": RECORDED_MS,
        "match_tolerance": MATCH,
        "fitted_tau_h_max_ms": fitted_tau,
        "fit_level_bounds_ns": [-0.08, 0.08],
        "levels_ns": levels.tolist(),
        "line": per_tau,
        "plane": {
            "g_app5_ns": np.unique(plane["commands.g_app5_ns"]).tolist(),
            "g_app6_ns": np.unique(plane["commands.g_app6_ns"]).tolist(),
            "periods_ms": [
                None if not (o and np.isfinite(p)) else float(p)
                for p, o in zip(plane["period_ms"], plane["oscillating"])
            ],
            "n_failed": int(np.sum(~plane["ok"])),
            **reach(plane["period_ms"], plane["oscillating"]),
        },
        "n_failed_line": int(np.sum(~line["ok"])),
        "trial_legs": summary(line, scan, rec, taus[_fitted_index(args.tau_factors)]),
        "loss_scan": scan,
        "wall_time_s": wall,
        "backend": args.backend,
        "versions": versions(),
        **GIT_AT_START,
    }
    dest = Path(args.out)
    dest.parent.mkdir(parents=True, exist_ok=True)
    write_json(dest, out)
    figure(line, plane, scan, out["trial_legs"], taus, taus[_fitted_index(args.tau_factors)], dest.with_suffix(".png"))
    print(json.dumps(out["trial_legs"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
