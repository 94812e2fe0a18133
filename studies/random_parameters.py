"""Random parameter sets across the whole sampling ranges of ``configs/params/fe.toml`` (or,
with ``--system leg``, ``leg.toml``; ``stickjax.fit.random_params``), run through ``sweep``: how
often, why and where runs fail.

Every failure is masked and reported with its reason (step budget, non-finite state, solver
failure); the failure rates are given overall, at the corners (every parameter at one end of its
range) and inside, and per parameter in the low and the high half of its range.

Run: ``make random-params`` (1000 FE sets and 200 leg sets). Writes
``studies/results/random_parameters.json`` (``random_parameters_leg.json``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.app.records import git_state, versions  # noqa: E402
from stickjax.fit import sweep as S  # noqa: E402
from stickjax.fit.random_params import failure_by_region, random_samples  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


GIT_AT_START = git_state()


def remaining_failures(res: S.SweepResult, coords: dict[str, np.ndarray]) -> list[dict]:
    """Each sample that no solver finished: why, by which solver, after how many steps, and the
    parameters nearest an end of their ranges (coordinate 0 or 1 in the sampling box)."""
    out = []
    for i in np.nonzero(~res.metrics["ok"])[0]:
        ends = sorted(
            ((float(abs(u[i].reshape(-1)[0] - 0.5)), path, float(u[i].reshape(-1)[0])) for path, u in coords.items()),
            reverse=True,
        )
        out.append(
            {
                "sample": int(i),
                "reason": S.FAILURES[int(res.metrics["failure"][i])],
                "solver": str(res.metrics["solver"][i]),
                "num_steps": int(res.metrics["num_steps"][i]),
                "at_range_ends": [{"path": p, "coordinate": round(u, 3)} for _, p, u in ends[:5]],
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--system", choices=["fe", "leg"], default="fe")
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-end-ms", type=float, default=3000.0)
    ap.add_argument("--max-steps", type=int, default=50_000)
    ap.add_argument("--chunk", type=int, default=100)
    ap.add_argument(
        "--stiff-max-steps", type=int, default=None,
        help="the stiff fallback's own step budget (default: SweepOptions' own; records before commit 2dc41c9 used 10000)",
    )  # fmt: skip
    ap.add_argument(
        "--stiff-solver", choices=["auto", "kvaerno5", "cvode_bdf"], default="auto",
        help="the stiff fallback's solver (SweepOptions.stiff_solver; auto: CVODE's BDF where numba and scikit-sundae are installed)",
    )  # fmt: skip
    ap.add_argument(
        "--no-stiff-fallback", action="store_true", help="the explicit solver alone (as before the fallback)"
    )
    ap.add_argument(
        "--backend", choices=["auto", "vmap", "numba"], default="auto",
        help="the sweep's backend (SweepOptions.backend); numba writes *_numba.json by default",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    c = sj.Schedule.constant
    if a.system == "fe":
        model, _ = sj.load_params(ROOT / "configs" / "params" / "fe.toml")
        commands = sj.FECommands(c(0.2095), c(0.1))
    else:
        from stickjax.model.leg import LegCommands

        model, _ = sj.load_params(ROOT / "configs" / "params" / "leg.toml", system="leg")
        commands = LegCommands(c(0.3), c(0.0), c(0.0), c(0.2095), c(0.1))  # forward walking
    name = "random_parameters" if a.system == "fe" else "random_parameters_leg"
    suffix = "_numba" if a.backend == "numba" else ""
    a.out = a.out or ROOT / "studies" / "results" / f"{name}{suffix}.json"
    corner_fraction = 0.1
    samples, coords = random_samples(model, a.n, seed=a.seed, corner_fraction=corner_fraction)
    run = sj.RunSettings(t_end_ms=a.t_end_ms, transient_ms=min(1000.0, a.t_end_ms / 2), max_steps=a.max_steps)
    t0 = time.perf_counter()
    options = S.SweepOptions(
        chunk_size=a.chunk, run=run, stiff_fallback=not a.no_stiff_fallback, stiff_max_steps=a.stiff_max_steps,
        backend=a.backend, stiff_solver=a.stiff_solver,
    )  # fmt: skip
    res = S.sweep(model, commands, samples, options=options, progress=True)
    wall = time.perf_counter() - t0
    ok = res.metrics["ok"]
    record = {
        "what": f"random parameter sets over {a.system}.toml's sampling ranges (stickjax.fit.random_params)",
        "system": a.system,
        "n": a.n,
        "seed": a.seed,
        "n_corner": int(round(corner_fraction * a.n)),
        "run": {"t_end_ms": run.t_end_ms, "transient_ms": run.transient_ms, "max_steps": run.max_steps},
        "backend": res.backend,
        "crashed": False,
        "n_failed": res.n_failed,
        "failures_by_reason": res.failure_counts(),
        "n_oscillating": int(np.sum(res.metrics["oscillating"])),
        "stiff_fallback": res.fallback,
        "finished_by_solver": res.solver_counts(),
        "remaining_failures": remaining_failures(res, coords),
        **failure_by_region(coords, ~ok, int(round(corner_fraction * a.n))),
        "wall_time_s": wall,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "devices": str(jax.devices())},
        "versions": versions(),
        **GIT_AT_START,
    }
    record["per_parameter"] = record["per_parameter"][:15]  # the 15 most region-dependent
    a.out.write_text(json.dumps(record, indent=2) + "\n")
    print(
        f"{res.n_failed}/{a.n} failed ({record['failures_by_reason']}; fallback {res.fallback}); "
        f"corners {record['failure_rate_corners']:.2f}, "
        f"interior {record['failure_rate_interior']:.2f}; {wall:.0f} s → {a.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
