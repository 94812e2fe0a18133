"""Wall time of the leg's joint fit (``configs/fit_leg.toml``, gait-phase terms on): seconds per
Adam step of :func:`stickjax.fit.joint.joint_fit` over four trial-legs, on whatever device JAX
sees.

The trial-legs are the job's synthetic stand-ins (``[synthetic]``, made by the model), so the
benchmark needs no recorded data and runs on a machine without them; a step's cost depends on
the run length (``simulation.t_end_ms``), the trial count and the starts, not on the data.

Each step's time is the interval between the descent's per-step log lines; the first step
(compilation) is reported apart, the median of the others is the step time. Writes JSON with
the machine, the versions and the medians::

    python benchmarks/leg_fit_wall.py --steps 4 --out benchmarks/results/leg_fit_wall_cpu.json
    JAX_PLATFORMS=cpu python benchmarks/leg_fit_wall.py ...   # the CPU of a GPU machine
"""

from __future__ import annotations

import argparse
import json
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

from stickjax.app.fit_job import synthetic_reference  # noqa: E402
from stickjax.fit.joint import joint_fit  # noqa: E402
from stickjax.fit.likelihood import trial_likelihood_data  # noqa: E402
from stickjax.io.job_files import load_fit_job  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "fit_leg.toml"))
    ap.add_argument("--steps", type=int, default=4, help="Adam steps (the first one compiles)")
    ap.add_argument("--starts", type=int, default=1)
    ap.add_argument("--t-end-ms", type=float, default=6500.0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if a.steps < 2:
        ap.error("--steps must be at least 2 (the first step compiles)")
    sets = [
        f"fit.steps={a.steps}",
        f"fit.n_starts={a.starts}",
        "fit.uncertainty=false",
        "fit.patience=1000",
        f"simulation.t_end_ms={a.t_end_ms}",
        "synthetic.duration_ms=4500.0",
    ]
    job = load_fit_job(a.config, sets)
    model, _ = job.load_model()
    t0 = time.perf_counter()
    trials, _, _ = synthetic_reference(job, model)
    data = [trial_likelihood_data(t, job.options.likelihood) for t in trials]
    prepare_s = time.perf_counter() - t0
    stamps: list[float] = []

    def log(line: str) -> None:
        if "loss per start" in line:
            stamps.append(time.perf_counter())

    t_fit = time.perf_counter()
    result = joint_fit(job.subject(model), data, job.spec, job.options, progress=False, log=log)
    steps = [b - a_ for a_, b in zip([t_fit, *stamps[:-1]], stamps)]
    record = {
        "benchmark": "leg_fit_wall",
        "machine": solvers.machine_info(),
        "device": str(jax.devices()[0].device_kind),
        "config": Path(a.config).name,
        "trial_legs": len(data),
        "starts": a.starts,
        "t_end_ms": a.t_end_ms,
        "gait_phase_terms": bool(job.options.likelihood.gait_phase),
        "prepare_s": prepare_s,
        "first_step_s_with_level_search_and_compile": steps[0] if steps else None,
        "step_s": steps[1:],
        "median_step_s": statistics.median(steps[1:]) if len(steps) > 1 else None,
        "fit_wall_s": result.wall_time_s,
        "steps_run": result.steps_run,
    }
    solvers.write_json(Path(a.out), record)  # with the commit the run started at
    print(json.dumps({k: record[k] for k in ("device", "median_step_s", "first_step_s_with_level_search_and_compile")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
