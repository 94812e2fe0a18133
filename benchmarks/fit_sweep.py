"""Fitting and sweep benchmark: gradient cost, fit step time and sweep throughput.

* gradient cost: one forward 9 s simulation of the FE system vs the reverse-mode gradient
  (``RecursiveCheckpointAdjoint``) of a fit loss on the same 9 s, with respect to the seven
  default fit parameters; medians of repeated calls after compilation, plus the compiled
  programs' memory (XLA ``memory_analysis``: temporaries + arguments + outputs) and the process's
  peak resident memory;
* fit step: seconds per optimiser step of :func:`stickjax.fit` with 4 starts (5 s runs);
* sweep throughput: simulations per second of :func:`stickjax.sweep` (5 s runs) against the
  batch (chunk) size, on whatever devices JAX sees, next to one plain ``simulate`` call (the
  cost per run of a Python loop).

Writes JSON with machine, versions and medians:

    python benchmarks/fit_sweep.py --out benchmarks/results/fit_sweep_cpu.json
    python benchmarks/fit_sweep.py --out benchmarks/results/fit_sweep_gpu.json --batches 1 16 64 256 1024 4096
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import solvers  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.fit import fit as F  # noqa: E402
from stickjax.fit import losses  # noqa: E402
from stickjax.fit import param_paths as paths
from stickjax.fit import sweep as S  # noqa: E402
from stickjax.fit.sweep_samples import SweepBackend  # noqa: E402
from stickjax.io.recordings import synthetic_trial  # noqa: E402

FORWARD = (0.2095, 0.1000)


def machine_info() -> dict:
    """The solver benchmark's machine record, plus optax and the dtype."""
    info = solvers.machine_info()
    info["versions"]["optax"] = solvers._version("optax")
    info["dtype"] = "float64"
    return info


def median_time(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def memory_bytes(jitted, *args) -> int | None:
    try:
        m = jitted.lower(*args).compile().memory_analysis()
        return int(m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes)
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None


def gradient_cost(model, cmd, repeats: int) -> dict:
    """Forward 9 s vs gradient of a fit loss on 9 s."""
    subject = paths.Subject(model, cmd)
    trained = list(F.DEFAULT_TRAINED)
    base = paths.get_values(subject, trained)
    tr = sj.simulate(model, cmd, t1_ms=9000.0)
    t = np.asarray(tr.ts_ms)
    k = t >= 2000.0
    target = F.targets_from_trial(synthetic_trial(t[k], np.asarray(tr.fti_deg)[k]))
    weights = losses.LossWeights()

    def forward(values):
        s = paths.set_values(subject, values)
        return sj.simulate(s.model, s.commands, t1_ms=9000.0).fti_deg

    def loss(values):
        s = paths.set_values(subject, values)
        traj = sj.simulate(s.model, s.commands, t1_ms=9000.0)
        return sum(losses.gait_loss_terms(traj, target, weights, 2000.0, 1.0, 8).values())

    values = {p: jnp.asarray(v) for p, v in base.items()}
    f_jit = jax.jit(forward)
    g_jit = jax.jit(jax.grad(loss))
    t0 = time.perf_counter()
    jax.block_until_ready(f_jit(values))
    f_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(g_jit(values))
    g_compile = time.perf_counter() - t0
    f_med, f_all = median_time(lambda: f_jit(values), repeats)
    g_med, g_all = median_time(lambda: g_jit(values), repeats)
    return {
        "simulated_ms": 9000.0,
        "trained": trained,
        "forward_s": f_med,
        "forward_all_s": f_all,
        "gradient_s": g_med,
        "gradient_all_s": g_all,
        "gradient_over_forward": g_med / f_med,
        "forward_compile_s": f_compile - f_med,
        "gradient_compile_s": g_compile - g_med,
        "forward_memory_bytes": memory_bytes(f_jit, values),
        "gradient_memory_bytes": memory_bytes(g_jit, values),
        "process_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def fit_step(model, cmd, steps: int) -> dict:
    tr = sj.simulate(model, cmd, t1_ms=8000.0)
    t = np.asarray(tr.ts_ms)
    k = t >= 2000.0
    target = F.targets_from_trial(synthetic_trial(t[k], np.asarray(tr.fti_deg)[k] * 1.02))
    opts = F.FitOptions(steps=steps, n_starts=4, run=sj.RunSettings(t_end_ms=5000.0), patience=10 * steps)
    t0 = time.perf_counter()
    res = F.fit(model, cmd, target, options=opts, progress=False)
    total = time.perf_counter() - t0
    # time per step after the first (compiling) one: rerun with the compiled step cached
    t0 = time.perf_counter()
    F.fit(model, cmd, target, options=opts, progress=False)
    warm = time.perf_counter() - t0
    return {
        "n_starts": 4,
        "simulated_ms_per_start": 5000.0,
        "steps": res.steps_run,
        "first_call_s": total,
        "warm_call_s": warm,
        "s_per_step": warm / res.steps_run,
        "compile_s": total - warm,
    }


def sequential_baseline(model, cmd, repeats: int) -> dict:
    """One plain ``simulate`` call of 5 s (no vmap): the cost a Python loop of runs would pay."""
    go = lambda: sj.simulate(model, cmd, t1_ms=5000.0).fti_deg  # noqa: E731
    jax.block_until_ready(go())
    med, all_s = median_time(go, repeats)
    return {"simulated_ms": 5000.0, "median_s": med, "all_s": all_s, "sims_per_s": 1.0 / med}


def sweep_throughput(model, cmd, batches: list[int], repeats: int, backend: SweepBackend = "auto") -> list[dict]:
    out = []
    for b in batches:
        record_start = time.perf_counter()
        n_dev = jax.local_device_count()
        n = max(b, n_dev)
        rng = np.random.default_rng(0)
        samples = {"commands.g_app5_ns": rng.uniform(0.15, 0.28, n), "commands.g_app6_ns": rng.uniform(0.06, 0.14, n)}
        opts = S.SweepOptions(run=sj.RunSettings(t_end_ms=5000.0), chunk_size=n, backend=backend)
        first = S.sweep(model, cmd, samples, options=opts, progress=False)
        walls = [S.sweep(model, cmd, samples, options=opts, progress=False).wall_time_s for _ in range(repeats)]
        med = statistics.median(walls)
        out.append(
            {
                "batch": n,
                "backend": first.backend,
                "devices": n_dev,
                "median_s": med,
                "all_s": walls,
                "first_call_s": first.wall_time_s,
                "sims_per_s": n / med,
                "simulated_s_per_s": n * 5.0 / med,
                "failed": first.n_failed,
            }
        )
        print(
            f"batch {n:5d}: {n / med:8.2f} sims/s ({med:.2f} s; {time.perf_counter() - record_start:.0f} s in all)",
            flush=True,
        )
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32])
    p.add_argument("--sweep-backend", default="auto", help="the sweeps' SweepOptions.backend (auto: numba on the CPU)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--fit-steps", type=int, default=5)
    p.add_argument("--skip", nargs="*", default=[], choices=["gradient", "fit", "sweep"])
    args = p.parse_args(argv)
    model, _ = sj.load_params(ROOT / "configs/params/fe.toml")
    cmd = sj.FECommands(sj.Schedule.constant(FORWARD[0]), sj.Schedule.constant(FORWARD[1]))
    record: dict = {"benchmark": "fit_sweep", "machine": machine_info(), "date": time.strftime("%Y-%m-%d")}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def save():  # after every section, so a run cut short keeps what it measured (and the commit)
        solvers.write_json(out, record)

    if "sweep" not in args.skip:
        record["sequential_simulate_5s"] = sequential_baseline(model, cmd, args.repeats)
        print(f"plain simulate, 5 s: {record['sequential_simulate_5s']['median_s']:.3f} s", flush=True)
        record["sweep_throughput"] = sweep_throughput(model, cmd, args.batches, args.repeats, args.sweep_backend)
        save()
    if "gradient" not in args.skip:
        record["gradient_cost"] = gradient_cost(model, cmd, args.repeats)
        print(json.dumps(record["gradient_cost"], indent=1), flush=True)
        save()
    if "fit" not in args.skip:
        record["fit_step"] = fit_step(model, cmd, args.fit_steps)
        print(json.dumps(record["fit_step"], indent=1), flush=True)
        save()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
