"""Is the stiff fallback as accurate as the explicit solver? (issue: sweeps that finish, item 4)

On random FE parameter sets that both solvers finish and that oscillate, the period and the γ
range of Kvaerno5 (the fallback) and of Tsit5 (the explicit default), both at the sweeps'
tolerance, against Tsit5 at rtol = atol = 1e-9 (the reference). The tolerance's own error is the
explicit run's distance from the reference; the record gives, per set and metric, the
distance between the two solvers beside it, and how many sets have the two within it.

With ``--stiff-factors`` (say ``0.1 0.01``), Kvaerno5 is run again on the same sets at the
tolerance times each factor (``SweepOptions.stiff_tolerance_factor``), and the record's
``tighter`` holds the same comparison for each, with its wall time.

``--stiff-solver kvaerno5_newton`` measures the fallback's second pass, Kvaerno5 with its stages
solved by Newton's method, instead (into ``stiff_fallback_accuracy_newton.json``), and
``--stiff-solver cvode_bdf`` CVODE's BDF method on the numba field (``_cvode.json``).

Run: ``python studies/stiff_fallback_accuracy.py`` (about 15 minutes on 2 cores). Writes
``studies/results/stiff_fallback_accuracy.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.app.records import git_state, versions  # noqa: E402
from stickjax.fit import sweep as S  # noqa: E402
from stickjax.fit.random_params import random_samples  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GIT_AT_START = git_state()
METRICS = ("period_ms", "fti_min_deg", "fti_max_deg")


def _tighter(tight, explicit, ref, samples) -> dict:
    """Kvaerno5 at a tighter tolerance on the chosen sets (``samples``, the draw's indices, in
    the order of ``tight`` and ``ref``), per metric: how many sets have it within the explicit
    run's own error of the explicit result (the issue's reading), how many have it at least as
    close to the reference as the explicit run is (``as_accurate``), its errors set by set (None
    where it did not finish) and their largest; NaN-safe where a set did not finish."""
    done = np.asarray(tight.metrics["ok"] & tight.metrics["oscillating"])
    out: dict = {"n_ok": int(done.sum())}
    for m in METRICS:
        e = np.asarray(explicit.metrics[m])[samples]
        s_, r = np.asarray(tight.metrics[m]), np.asarray(ref.metrics[m])
        err = np.where(done, np.abs(s_ - r), np.nan)
        out[m] = {
            "sets_within_the_tolerance_error": int(np.sum(done & (np.abs(s_ - e) <= np.abs(e - r)))),
            "sets_as_accurate_as_explicit": int(np.sum(done & (err <= np.abs(e - r)))),
            "max_stiff_error": float(np.nanmax(err)),
            "median_ratio_stiff_to_explicit_error": float(np.nanmedian(err / np.maximum(np.abs(e - r), 1e-300))),
            "stiff_error": [None if np.isnan(x) else float(x) for x in err],
        }
    out["median_steps"] = float(np.median(np.asarray(tight.metrics["num_steps"])))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--sets", type=int, default=20)
    ap.add_argument("--draw", type=int, default=600, help="random sets drawn to find --sets that qualify")
    ap.add_argument("--t-end-ms", type=float, default=2000.0)
    ap.add_argument("--tol", type=float, default=1e-6)
    ap.add_argument(
        "--stiff-factors", type=float, nargs="*", default=[], help="tighter runs of the stiff solver: tolerance factors"
    )
    ap.add_argument(
        "--stiff-solver", choices=["kvaerno5", "kvaerno5_newton", "cvode_bdf"], default="kvaerno5",
        help="the fallback's chord stages (kvaerno5), its Newton stages (kvaerno5_newton) or CVODE's BDF (cvode_bdf)",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, default=None, help="default: stiff_fallback_accuracy[_newton|_cvode].json")
    a = ap.parse_args(argv)
    suffix = {"kvaerno5_newton": "_newton", "cvode_bdf": "_cvode"}.get(a.stiff_solver, "")
    a.out = a.out or ROOT / "studies" / "results" / f"stiff_fallback_accuracy{suffix}.json"
    model, _ = sj.load_params(ROOT / "configs" / "params" / "fe.toml")
    commands = sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1))
    samples, _ = random_samples(model, a.draw, seed=1, corner_fraction=0.0)
    run = sj.RunSettings(t_end_ms=a.t_end_ms, transient_ms=a.t_end_ms / 4, rtol=a.tol, atol=a.tol, max_steps=100_000)
    t0 = time.perf_counter()

    def swept(cols, r):
        return S.sweep(
            model, commands, cols, options=S.SweepOptions(run=r, stiff_fallback=False, chunk_size=64), progress=True
        )

    explicit = swept(samples, run)
    keep = np.nonzero(explicit.metrics["ok"] & explicit.metrics["oscillating"])[0]
    cols = {k: v[keep] for k, v in samples.items()}
    stiff = swept(cols, dataclasses.replace(run, solver=a.stiff_solver))
    both = np.nonzero(stiff.metrics["ok"] & stiff.metrics["oscillating"])[0][: a.sets]
    cols = {k: v[both] for k, v in cols.items()}
    ref = swept(cols, dataclasses.replace(run, rtol=1e-9, atol=1e-9, max_steps=1_000_000))
    tighter = {}
    for factor in a.stiff_factors:
        t_f = time.perf_counter()
        tight = swept(cols, dataclasses.replace(run, solver=a.stiff_solver, rtol=a.tol * factor, atol=a.tol * factor))
        tighter[f"{factor:g}"] = _tighter(tight, explicit, ref, keep[both])
        tighter[f"{factor:g}"]["wall_time_s"] = time.perf_counter() - t_f
    rows, within, as_accurate = [], {m: 0 for m in METRICS}, {m: 0 for m in METRICS}
    for j, i in enumerate(both):
        row = {"sample": int(keep[i])}
        for m in METRICS:
            e, s, r = float(explicit.metrics[m][keep[i]]), float(stiff.metrics[m][i]), float(ref.metrics[m][j])
            row[m] = {
                "reference": r,
                "explicit_error": abs(e - r),
                "stiff_error": abs(s - r),
                "stiff_minus_explicit": abs(s - e),
            }
            within[m] += int(abs(s - e) <= abs(e - r))
            as_accurate[m] += int(abs(s - r) <= abs(e - r))
        rows.append(row)
    record = {
        "what": (
            f"{a.stiff_solver} (the sweeps' stiff fallback) against Tsit5 at the same tolerance, on random FE sets "
            "that both finish and that oscillate, each against Tsit5 at 1e-9"
        ),
        "stiff_solver": a.stiff_solver,
        "t_end_ms": a.t_end_ms,
        "tol": a.tol,
        "n_drawn": a.draw,
        "n_explicit_ok_and_oscillating": int(keep.size),
        "n_stiff_also": int(np.sum(stiff.metrics["ok"] & stiff.metrics["oscillating"])),
        "n_sets": int(both.size),
        "sets_with_solvers_within_the_tolerance_error": within,
        # another reading: the fallback at least as close to the reference as the explicit run
        "sets_with_stiff_as_accurate_as_explicit": as_accurate,
        "stiff_median_steps": float(np.median(np.asarray(stiff.metrics["num_steps"])[both])),
        "median_ratio_stiff_to_explicit_error": {
            m: float(np.median([r[m]["stiff_error"] / max(r[m]["explicit_error"], 1e-300) for r in rows]))
            for m in METRICS
        },
        "max_stiff_minus_explicit": {m: float(max(r[m]["stiff_minus_explicit"] for r in rows)) for m in METRICS},
        "max_explicit_error": {m: float(max(r[m]["explicit_error"] for r in rows)) for m in METRICS},
        "rows": rows,
        "tighter": tighter,
        "wall_time_s": time.perf_counter() - t0,
        "versions": versions(),
        **GIT_AT_START,
    }
    a.out.write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps({k: v for k, v in record.items() if k != "rows"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
