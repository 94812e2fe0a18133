"""Per-step wall time of the all-trial-legs joint fit (``configs/fit_fti_all.toml``) on one device.

The job fits 22 recorded trial-legs with 256 starts: 5 632 runs of 6.5 s per Adam step, forward
and reverse mode. This script runs the fit job's own entry point
(:func:`stickjax.app.fit_job.run_fit`) for a few steps, without the Laplace step, profiles or
figures, and times every line the job logs. A step's time is the gap between two of its
``[k/steps]`` lines; the first step, timed from the end of the drive levels' period search,
includes compilation. The evaluation of the fitted trial-legs afterwards (one batch on an
accelerator) is timed as the rest of the call. Writes JSON with the machine, the versions, the git commit and the median
step time after compilation::

    python benchmarks/fit_all_gpu.py --out benchmarks/results/fit_fti_all_gpu_h100.json

Needs the recorded data (``STICKJAX_DATA`` or ``--data``). Meant for a GPU: on the 2-core CPU
one step of 5 632 runs takes far longer than a device call (use ``--starts`` to shrink it).
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import solvers  # noqa: E402

from stickjax.app.fit_job import run_fit  # noqa: E402
from stickjax.io.job_files import load_fit_job  # noqa: E402

STEP_LINE = re.compile(r"^\[(\d+)/(\d+)\] loss per start: (.*)$")


def step_times(lines: list[tuple[float, str]], t_fit_start: float) -> tuple[list[float], list[float | None]]:
    """``(seconds per step, best loss after each step)`` from the job's time-stamped log lines.

    ``lines`` are ``(seconds since the call began, line)``; the first step is timed from
    ``t_fit_start``. A start's entry ``--`` (done or failed) does not count towards the best."""
    times, best = [], []
    previous = t_fit_start
    for t, line in lines:
        m = STEP_LINE.match(line)
        if m is None:
            continue
        times.append(t - previous)
        previous = t
        values = [float(v) for v in m.group(3).split() if v != "--"]
        best.append(min(values) if values else None)
    return times, best


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "fit_fti_all.toml"))
    ap.add_argument("--steps", type=int, default=4, help="Adam steps (default 4)")
    ap.add_argument("--starts", type=int, default=None, help="starts (default: the job's 256)")
    ap.add_argument("--data", default=None, help="data root (default: STICKJAX_DATA or ../shared/data)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    sets = [f"fit.steps={a.steps}", "fit.max_wall_s=0", "fit.uncertainty=false", "fit.profile=[]"]
    if a.starts is not None:
        sets.append(f"fit.n_starts={a.starts}")
    job = load_fit_job(a.config, sets)
    lines: list[tuple[float, str]] = []
    t0 = time.perf_counter()

    def log(message: str) -> None:
        t = time.perf_counter() - t0
        lines.append((t, message))
        print(f"[{t:8.2f} s] {message}", flush=True)

    record = run_fit(job, data=a.data, progress=False, log=log, commit=solvers.GIT_AT_START)
    total = time.perf_counter() - t0
    # the fit starts after the job's own announcement; the period search is the time up to the first step
    announce = next(t for t, m in lines if m.startswith("stickjax: joint fit of"))
    searched = next((t for t, m in lines if m.startswith("start drive levels")), None)
    fit_start = announce if searched is None else searched
    steps, best = step_times(lines, fit_start)
    n_trials = len(record.record["fit_trials"])
    starts = job.options.n_starts
    out = {
        "benchmark": "fit_all_gpu",
        "what": (
            f"per-step wall time of `stickjax fit {Path(a.config).relative_to(ROOT)}` with "
            f"{' '.join('--set ' + s for s in sets)}, through run_fit, its log lines time-stamped "
            f"({n_trials} trial-legs x {starts} starts = {n_trials * starts} runs of "
            f"{job.options.run.t_end_ms / 1000:g} s per Adam step, forward and reverse mode)"
        ),
        "machine": solvers.machine_info(),
        "trial_legs": n_trials,
        "starts": starts,
        "runs_per_step": n_trials * starts,
        "start_to_fit_s": announce,
        "step_s": steps,
        "period_search_s": None if searched is None else searched - announce,
        "step_1_includes_compilation": True,
        "median_step_s_after_compilation": statistics.median(steps[1:]) if len(steps) > 1 else None,
        "best_loss_per_step": best,
        "evaluation_and_record_s": total - (fit_start + sum(steps)) if steps else None,  # after the last step
        "total_s": total,
        "failed_starts": len(record.record.get("failed_starts") or []),
        "log": [[round(t, 3), m] for t, m in lines],
    }
    solvers.write_json(a.out, out, announce=True)


if __name__ == "__main__":
    main()
