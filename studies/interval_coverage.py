"""T12: do the fit's 90 % Laplace intervals cover the truth 90 % of the time?

Each synthetic data set is made by the fit job's own synthetic reference (``[synthetic]`` of
``configs/fit_fti.toml``): the four flat trial-legs, each as long as its recording
(``--durations-ms``, measured from the data when they are present), 0.5° noise, sampled at
200 Hz and low-passed at 20 Hz like the recordings. The true values of the five published
constants are drawn from their priors (``ln x ~ N(ln x₀, 0.25²)``, seeded by the data set's
number); the values without a prior (τ_h,max, the drive line) stay at the file's, and the
drive levels at the reference's defaults. Each data set is then fitted by the real job
(``stickjax fit configs/fit_fti.toml --synthetic-if-missing``, its own settings, with the
Laplace step), and each trained value's 90 % interval is checked against its truth.

Runs in parallel processes (``--workers``), one CPU each; ``--first`` and ``--n`` pick a slice
of the data sets (so that the study can be split over several calls); ``--combine`` merges the
parts into ``studies/results/coverage.json``::

    python studies/interval_coverage.py --first 0 --n 10 --workers 10 --part studies/results/coverage_parts/a.json
    python studies/interval_coverage.py --combine studies/results/coverage_parts/*.json
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "configs" / "fit_fti.toml"
PRIOR_SD = 0.25


def recorded_durations_ms() -> list[float] | None:
    """The lengths (ms) of the job's four flat trial-legs, when the data are present."""
    from stickjax.app.fit_job import data_available
    from stickjax.io.job_files import load_fit_job
    from stickjax.io.recordings import load_trial

    job = load_fit_job(CFG)
    if not data_available(job.data_root):
        return None
    return [float(np.ptp(load_trial(n, leg, root=job.data_root).t_ms)) for n, leg in job.fit]


def truth_factors(k: int, priors: dict[str, float]) -> dict[str, float]:
    """Data set ``k``'s true values as factors of the file's: ln-normal draws from the priors."""
    rng = np.random.default_rng(1000 + k)
    return {p: float(np.exp(sd * rng.standard_normal())) for p, sd in sorted(priors.items())}


def one(k: int, durations: list[float], out: Path, job_sets: list[str] | None = None) -> dict:
    from stickjax.fit.measurement import NEUTRAL
    from stickjax.io.job_files import load_fit_job

    priors = load_fit_job(CFG).spec.priors
    factors = truth_factors(k, priors)
    table = "{ " + ", ".join(f'"{p}" = {v!r}' for p, v in factors.items()) + " }"
    sets = [f"synthetic.truth_factors={table}", f"synthetic.seed={k}", f"synthetic.durations_ms={durations!r}"]
    # the job's profiles (12 re-optimisations, about as long as the fit) only where asked for:
    # --job-set 'fit.profile=[...]' after this one
    sets += ["fit.profile=[]", *(job_sets or [])]  # e.g. solver.backend="numba": the same job on a faster path
    cmd = [sys.executable, "-m", "stickjax.app.cli", "fit", str(CFG), "--data", str(out / "no-data")]
    cmd += ["--synthetic-if-missing", "--no-figure", "--no-progress", "--out", str(out / f"fit_{k}")]
    cmd += [x for s in sets for x in ("--set", s)]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false"}
    t0 = time.perf_counter()
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if run.returncode != 0:
        return {"dataset": k, "ok": False, "error": run.stderr[-2000:], "wall_time_s": wall}
    rec = json.loads((out / f"fit_{k}" / "fit.json").read_text())
    truth = rec["synthetic_truth"]
    unc = rec["uncertainty"]
    rows = {}
    for name, u in unc["values"].items():
        path = name.split("[")[0]
        if path == "drive.level_ns":
            i = rec["fit_trials"].index(name.split("[", 1)[1][:-1])
            true = truth["levels_ns"][i]
        elif path in NEUTRAL:  # the synthetic reference is the model's own γ: no offset, a gain of 1
            true = NEUTRAL[path]
        else:
            true = float(np.asarray(truth[path]).reshape(-1)[0])
        lo, hi = u["interval_90"]
        rows[name] = {"truth": true, "estimate": u["value"], "interval_90": [lo, hi], "covered": lo <= true <= hi}
    return {
        "dataset": k,
        "ok": True,
        "truth_factors": factors,
        "values": rows,
        "covariance_from": unc["covariance_from"],
        "best_loss": min(x for x in rec["best_loss"] if x is not None),
        "steps_run": rec["steps_run"],
        "wall_time_s": wall,
    }


def git_state() -> dict:
    from stickjax.app.records import git_state as state

    return state()


def run_part(
    first: int, n: int, workers: int, durations: list[float], part: Path, job_sets: list[str] | None = None
) -> None:
    """Fit data sets ``first … first + n − 1``; the part file is rewritten (atomically) as each
    finishes, so a run stopped early keeps the finished ones."""
    part.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "first": first,
        "n": n,
        "durations_ms": durations,
        "job_sets": job_sets or [],
        **git_state(),  # the commit the part started at (each fit job records its own too)
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "datasets": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            futures = [pool.submit(one, k, durations, Path(tmp), job_sets) for k in range(first, first + n)]
            for f in concurrent.futures.as_completed(futures):
                d = f.result()
                record["datasets"].append(d)
                record["datasets"].sort(key=lambda d: d["dataset"])
                staged = part.with_name(part.name + ".tmp")
                staged.write_text(json.dumps(record, indent=1))
                os.replace(staged, part)
                print(
                    f"data set {d['dataset']}: {'ok' if d['ok'] else 'FAILED'} in {d['wall_time_s']:.0f} s", flush=True
                )
    ok = sum(r["ok"] for r in record["datasets"])
    print(f"{ok} of {n} fits finished → {part}")


def combine(parts: list[Path], out: Path) -> None:
    from stickjax.app.records import versions

    datasets = [d for p in parts for d in json.loads(p.read_text())["datasets"]]
    done = [d for d in datasets if d["ok"]]
    per: dict[str, list[bool]] = {}
    for d in done:
        for name, v in d["values"].items():
            key = name.split("[")[0]  # the drive levels of all trial-legs pooled
            per.setdefault(key, []).append(bool(v["covered"]))
    coverage = {k: float(np.mean(v)) for k, v in sorted(per.items())}
    record = {
        "target": "T12: coverage of the 90 % intervals between 0.75 and 0.98 for each parameter",
        "n_datasets": len(done),
        "n_failed": len(datasets) - len(done),
        "coverage_90": coverage,
        "n_intervals": {k: len(v) for k, v in sorted(per.items())},
        "met": {k: 0.75 <= c <= 0.98 for k, c in coverage.items()},
        "t12_measured": len(done) >= 20,  # T12 asks for at least 20 data sets
        "t12_met": (len(done) >= 20 and all(0.75 <= c <= 0.98 for c in coverage.values())) if len(done) >= 20 else None,
        "pooled_coverage_90": float(np.mean([c for v in per.values() for c in v])) if per else None,
        "design": (__doc__ or "").split("\n\n")[1],
        "datasets": datasets,
        "versions": versions(),
        "parts_git_commits": sorted({str(json.loads(p.read_text()).get("git_commit")) for p in parts}),
        **git_state(),
    }
    out.write_text(json.dumps(record, indent=1))
    print(
        json.dumps(
            {k: record[k] for k in ("n_datasets", "n_failed", "coverage_90", "t12_measured", "t12_met")}, indent=1
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--durations-ms", type=float, nargs="*", default=None)
    ap.add_argument("--part", type=Path, default=ROOT / "studies" / "results" / "coverage_parts" / "part.json")
    ap.add_argument("--combine", type=Path, nargs="*", default=None)
    ap.add_argument("--job-set", action="append", default=[], help="a --set passed on to every fit job")
    ap.add_argument("--out", type=Path, default=ROOT / "studies" / "results" / "coverage.json")
    a = ap.parse_args()
    if a.combine is not None:
        combine(a.combine, a.out)
        return
    durations = a.durations_ms or recorded_durations_ms()
    if not durations:
        sys.exit("give --durations-ms (the recorded trials' lengths): the data are not here")
    run_part(a.first, a.n, a.workers, list(durations), a.part, a.job_set)


if __name__ == "__main__":
    main()
