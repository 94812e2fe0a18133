"""The joint fit job with the least-squares fitter (``[fit] method = "lm"``), timed end to end.

Runs ``configs/fit_fti.toml`` (or ``--config``) through :func:`stickjax.app.fit_job.run_fit`, as
``stickjax fit`` does, with ``--set`` overrides (for example ``fit.n_starts=64`` on a GPU), and
records the wall time of the whole job (screen, least squares, evaluation; compilation
included), and the least-squares record: exit flags, ``starts_converged_fraction``,
``best_found_by``, gradient norms, and the fitted shared values. With ``--repeat 2`` the job runs
twice in the same process, and the record compares the two runs' shared values (the goal: they
agree to 1 %). Writes JSON with the machine, the versions and the git commit.

Needs the recorded data (``$STICKJAX_DATA``, default ``../shared/data``), or ``--synthetic``.

    python benchmarks/fit_lm.py --out benchmarks/results/fit_lm_cpu.json
    python benchmarks/fit_lm.py --set fit.n_starts=64 --out benchmarks/results/fit_lm_gpu_h100.json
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

import numpy as np  # noqa: E402

from stickjax.app.fit_job import run_fit  # noqa: E402
from stickjax.app.records import git_state, versions  # noqa: E402
from stickjax.io.job_files import load_fit_job  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def machine() -> dict:
    dev = jax.devices()[0]
    return {
        "host": platform.node(),
        "processor": platform.processor() or platform.machine(),
        "backend": jax.default_backend(),
        "device": getattr(dev, "device_kind", str(dev)),
        "python": sys.version.split()[0],
    }


def one_run(config: Path, sets: list[str], synthetic: bool) -> dict:
    job = load_fit_job(config, ["fit.method=lm", "fit.uncertainty=false", "fit.profile=[]", *sets])
    t0 = time.perf_counter()
    record = run_fit(job, synthetic_if_missing=synthetic, progress=True, log=lambda m: print(m, flush=True))
    wall = time.perf_counter() - t0
    rec = record.record
    lsq = rec["least_squares"]
    return {
        "wall_s": wall,
        "fit_wall_s": rec["wall_time_s"],
        "data_source": rec["data_source"],
        "best_loss": min(v for v in lsq["final_loss"] if v is not None),
        "shared": rec["shared"],
        "per_trial": rec["per_trial"],
        "least_squares": lsq,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "fit_fti.toml"))
    ap.add_argument("--set", action="append", default=[], help="key=value overrides of the job file")
    ap.add_argument("--repeat", type=int, default=1, help="run the job this many times (compare the values)")
    ap.add_argument("--synthetic", action="store_true", help="fit the synthetic reference when the data are absent")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    commit = git_state(ROOT)  # the code that runs: taken before the runs, which are long
    runs = [one_run(Path(args.config), args.set, args.synthetic) for _ in range(args.repeat)]
    out = {
        "benchmark": "fit_lm",
        "config": Path(args.config).name,
        "overrides": ["fit.method=lm", "fit.uncertainty=false", "fit.profile=[]", *args.set],
        "machine": machine(),
        "versions": versions(),
        **commit,
        "runs": runs,
        "wall_s_median": float(np.median([r["wall_s"] for r in runs])),
    }
    if len(runs) > 1:
        a, b = runs[0]["shared"], runs[1]["shared"]
        out["shared_rel_diff_runs_0_1"] = {p: abs(a[p] - b[p]) / max(abs(a[p]), 1e-300) for p in a}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: out[k] for k in ("wall_s_median", "git_commit")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
