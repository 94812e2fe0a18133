"""The per-lane Pallas kernel (``SweepOptions(backend="kernel")``) against the ``vmap``-ed diffrax
sweep, side by side in one run on one GPU (issue 20, items 3-5).

Phases (``--phases``, comma-separated, run in this order):

* ``check``: ``--check-n`` random parameter sets (8 FE values log-uniform in /3..x3 of the
  calibrated ones: the four springs, b_v, tau_h,max and the two drives) of the FE system and
  of the leg (the same values of its FE system), each swept by both backends and by diffrax at
  tolerance 1e-8 (the tolerance's own error); the metric differences and the failure flags.
* ``speed``: the leg, ``--leg-n`` x 9 s, and the FE system, ``--fe-n`` x 9 s, by both backends
  (each timed on a second, warm call; the first call's extra time is its compile time); the
  kernel at each of ``--blocks`` lanes per program; one lane alone (latency). With ``--cuda``,
  the numba CUDA kernel (``backend="cuda"``) at each of ``--threads`` threads per block too,
  and the leg at ``--leg-big-n`` through it alone (chunks of ``--chunk``).
* ``--check-backends``: which runs the check phase compares (``kernel`` or ``cuda`` against
  ``vmap`` and ``vmap_tol1e-8``).
* ``cvode``: CVODE Adams (numba right-hand side) in a process pool over all the host's cores,
  ``--cvode-n`` leg runs of 9 s (``benchmarks/ensemble.py``'s worker).

Run through the device tool: ``python benchmarks/kernel_gpu.py --out $OUT/kernel_gpu.json``.
The JSON records ``machine.device_kind``, ``leg_10000x9s_wall_s`` and ``speedup_vs_diffrax``
(the leg at ``--leg-n``, same run).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from solvers import machine_info, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FE_PATHS = (
    "springs.k_extensor_extension", "springs.k_flexor_extension", "springs.k_extensor_flexion",
    "springs.k_flexor_flexion", "joint.viscosity_b_v_g_per_s", "cpg.tau_h_max_ms",
)  # fmt: skip


def _system(name: str):
    import stickjax as sj
    from stickjax.model.fe import FECommands
    from stickjax.model.leg import LegCommands

    if name == "fe":
        model, _ = sj.load_params(ROOT / "configs/params/fe.toml")
        return model, FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1)), ""
    model, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    return model, LegCommands.forward(), "fe."


def _random_samples(name: str, n: int, seed: int = 0) -> dict[str, np.ndarray]:
    from stickjax.fit.param_paths import Subject, get_values

    model, commands, prefix = _system(name)
    paths = [prefix + p for p in FE_PATHS] + ["commands.g_app5_ns", "commands.g_app6_ns"]
    base = get_values(Subject(model, commands), paths)
    rng = np.random.default_rng(seed)
    return {
        p: (np.asarray(base[p], float).reshape(-1)[0] * np.exp(rng.uniform(-np.log(3), np.log(3), n))) for p in paths
    }


def _sweep(name, samples, backend, t_end_ms, transient_ms, chunk, tol=1e-6, block=None, max_steps=None,
           fallback=True, warps=0):  # fmt: skip
    """One timed sweep; ``warps``: a ``"cuda"`` sweep's SweepOptions.cuda_warps (0: its default)."""
    if backend == "cuda" and block is None:
        block = 32
    from stickjax.fit.sweep import SweepOptions, sweep
    from stickjax.solve.settings import RunSettings

    model, commands, _ = _system(name)
    steps = {} if max_steps is None else {"max_steps": int(max_steps)}
    run = RunSettings(t_end_ms=t_end_ms, transient_ms=transient_ms, rtol=tol, atol=tol, backend="diffrax", **steps)
    options = SweepOptions(
        run=run, chunk_size=chunk, backend=backend, kernel_block=block, stiff_fallback=fallback,
        cuda_warps=warps if backend == "cuda" and warps else None,
    )  # fmt: skip
    t0 = time.perf_counter()
    res = sweep(model, commands, samples, options=options, progress=False)
    return res, time.perf_counter() - t0


def _compare(a, b) -> dict:
    """Metric differences of the samples both call ok, and the failure-flag agreement."""
    both = a.metrics["ok"] & b.metrics["ok"]
    osc = both & a.metrics["oscillating"] & b.metrics["oscillating"]
    rel = lambda k, m: float(np.max(np.abs(a.metrics[k][m] / b.metrics[k][m] - 1), initial=0.0))  # noqa: E731
    ab = lambda k, m: float(np.max(np.abs(a.metrics[k][m] - b.metrics[k][m]), initial=0.0))  # noqa: E731
    return {
        "n": int(a.n),
        "n_ok": [int(a.metrics["ok"].sum()), int(b.metrics["ok"].sum())],
        "ok_agree": int(np.sum(a.metrics["ok"] == b.metrics["ok"])),
        "failure_agree": int(np.sum(a.metrics["failure"] == b.metrics["failure"])),
        "oscillating_agree": int(np.sum(a.metrics["oscillating"] == b.metrics["oscillating"])),
        "period_max_rel": rel("period_ms", osc),
        "period_median_rel": float(np.median(np.abs(a.metrics["period_ms"][osc] / b.metrics["period_ms"][osc] - 1)))
        if osc.any()
        else None,
        "period_rel_above_1e-4": int(
            np.sum(np.abs(a.metrics["period_ms"][osc] / b.metrics["period_ms"][osc] - 1) > 1e-4)
        ),
        "n_oscillating_both": int(osc.sum()),
        "flexion_time_fraction_max_abs": ab("flexion_time_fraction", osc),
        "fti_min_deg_max_abs": ab("fti_min_deg", both),
        "fti_max_deg_max_abs": ab("fti_max_deg", both),
    }


def _check(out, rows, args):
    for name in ("fe", "leg"):
        samples = _random_samples(name, args.check_n)
        runs = {}
        lanes = args.check_backends.split(",")[0]
        for label, backend, tol in ((lanes, lanes, 1e-6), ("vmap", "vmap", 1e-6), ("vmap_tol1e-8", "vmap", 1e-8)):
            res, wall = _sweep(name, samples, backend, args.check_t_ms, min(2000.0, args.check_t_ms / 2), args.check_n,
                               tol=tol, max_steps=args.check_max_steps, fallback=args.check_fallback,
                               warps=args.cuda_warps)  # fmt: skip
            runs[label] = res
            print(f"check {name} {label}: {wall:.1f} s, failed {res.n_failed}", flush=True)
        row = {
            "phase": "check",
            "system": name,
            "t_end_ms": args.check_t_ms,
            "max_steps": args.check_max_steps,
            "stiff_fallback": args.check_fallback,
            "lanes_backend": lanes,
            "kernel_vs_vmap": _compare(runs[lanes], runs["vmap"]),
            "tolerance_error_vmap_vs_tol1e-8": _compare(runs["vmap"], runs["vmap_tol1e-8"]),
            "kernel_vs_tol1e-8": _compare(runs[lanes], runs["vmap_tol1e-8"]),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
        write_json(args.out, out)


def _speed(out, rows, args):
    for name, n in (("leg", args.leg_n), ("fe", args.fe_n)):
        if n <= 0:
            continue
        g5 = np.linspace(0.19, 0.23, n)
        samples = {"commands.g_app5_ns": g5}
        configs = [("vmap", None)] + [("kernel", b) for b in args.blocks]
        if args.cuda:
            configs = [("cuda", b) for b in args.threads] + configs[: 1 + args.pallas]
        if args.kernel_first:  # its compile time is the unknown: measured first on a short lease
            configs = configs[1:] + configs[:1]
        if name == "fe" and not args.fe_vmap:
            configs = [c for c in configs if c[0] != "vmap"]
        for backend, block in configs:
            try:
                first = _sweep(name, samples, backend, 9000.0, 2000.0, n, block=block, warps=args.cuda_warps)[1]
            except Exception as err:  # recorded, and the other rows still run
                rows.append({"phase": "speed", "system": name, "backend": backend, "block": block, "error": repr(err)})
                print(json.dumps(rows[-1]), flush=True)
                continue
            res, wall = _sweep(name, samples, backend, 9000.0, 2000.0, n, block=block, warps=args.cuda_warps)
            row = {
                "phase": "speed",
                "system": name,
                "backend": backend,
                "block": block,
                "n": n,
                "wall_s": wall,
                "compile_s": max(first - wall, 0.0),
                "sims_per_s": n / wall,
                "n_failed": res.n_failed,
                "median_steps": float(np.median(res.metrics["num_steps"])),
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
            write_json(args.out, out)
        if name == "leg" and args.cuda and args.leg_big_n:
            big = {"commands.g_app5_ns": np.linspace(0.19, 0.23, args.leg_big_n)}
            res, wall = _sweep(
                name, big, "cuda", 9000.0, 2000.0, args.chunk, block=args.threads[0], warps=args.cuda_warps
            )
            rows.append({
                "phase": "speed", "system": name, "backend": "cuda", "block": args.threads[0], "n": args.leg_big_n,
                "chunk": args.chunk, "wall_s": wall, "sims_per_s": args.leg_big_n / wall, "n_failed": res.n_failed,
                "median_steps": float(np.median(res.metrics["num_steps"])),
            })  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
            write_json(args.out, out)
        if name == "leg" and args.pallas:
            one = {"commands.g_app5_ns": g5[:1]}
            _sweep(name, one, "kernel", 9000.0, 2000.0, 1)
            res, wall = _sweep(name, one, "kernel", 9000.0, 2000.0, 1)
            rows.append({"phase": "latency", "system": name, "backend": "kernel", "n": 1, "wall_s": wall})
            print(json.dumps(rows[-1]), flush=True)
    legs = {
        r["backend"]: r for r in rows if r.get("phase") == "speed" and r["system"] == "leg" and r["backend"] == "vmap"
    }
    lane_backend = "cuda" if args.cuda else "kernel"
    kern = [
        r for r in rows
        if r.get("phase") == "speed" and r["system"] == "leg" and r["backend"] == lane_backend
        and r.get("n") == args.leg_n and "wall_s" in r
    ]  # fmt: skip
    if legs and kern:
        best = min(kern, key=lambda r: r["wall_s"])
        out["leg_10000x9s_wall_s"] = best["wall_s"]
        out["leg_n"] = args.leg_n
        out["best_block"] = best["block"]
        out["speedup_vs_diffrax"] = legs["vmap"]["wall_s"] / best["wall_s"]
        out["lanes_backend"] = lane_backend
    write_json(args.out, out)


def _cuda_scaling(out, rows, args):
    """The numba CUDA kernel alone (``solve_cuda``, no sweep metrics) on the leg at each of
    ``--scaling-n`` runs of 9 s, after a short warm-up that compiles it: where its time goes
    (flattening against the kernel) and how throughput grows with the batch."""
    import equinox as eqx
    import jax.numpy as jnp

    from stickjax.fit.param_paths import Subject, set_values
    from stickjax.fit.sweep_samples import observed_states
    from stickjax.solve.cuda_lanes import import_numba_cuda, kernel_resources, solve_cuda

    sizes_of = {"fe": args.scaling_fe_n, "leg": args.scaling_n}
    for name, sizes in ((s, sizes_of[s]) for s in args.scaling_systems.split(",") if s):
        if not sizes:
            continue
        model, commands, _ = _system(name)
        subject = Subject(model, commands)

        def batch(n, subject=subject):
            g5 = jnp.asarray(np.linspace(0.19, 0.23, n))
            s = eqx.filter_vmap(lambda v: set_values(subject, {"commands.g_app5_ns": v}))(g5)
            return s.model, eqx.filter_vmap(lambda x: x.effective_commands())(s)

        t0 = time.perf_counter()
        solve_cuda(*batch(64), t1_ms=200.0, save_ts_ms=np.arange(0.0, 200.5, 1.0), observe=observed_states)
        rows.append({"phase": "cuda_scaling", "system": name, "warm_up_s": time.perf_counter() - t0,
                     "resources": kernel_resources()})  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
        device = getattr(import_numba_cuda(), "get_current_device", None)  # None in the simulator
        sms = device().MULTIPROCESSOR_COUNT if device else 1
        for warps in args.scaling_warps:  # 1: one thread a run; more: the field split over warps
            for cap in args.scaling_max_registers:  # 0: the compiler's choice
                cap = cap or None
                if cap is not None or warps > 1:  # its own kernel: compiled here, outside the timings
                    t0 = time.perf_counter()
                    solve_cuda(*batch(64), t1_ms=200.0, save_ts_ms=np.arange(0.0, 200.5, 1.0),
                               observe=observed_states, max_registers=cap, warps=warps)  # fmt: skip
                    rows.append({"phase": "cuda_scaling", "system": name, "max_registers": cap, "warps": warps,
                                 "warm_up_s": time.perf_counter() - t0, "resources": kernel_resources()})  # fmt: skip
                    print(json.dumps(rows[-1]), flush=True)
                _scaling_runs(out, rows, args, name, batch, sizes, sms, cap, warps)


def _scaling_runs(out, rows, args, name, batch, sizes, sms, cap, warps=1):
    """The timed runs of the cuda_scaling phase for one register cap ``cap`` (None: none)."""
    from stickjax.fit.sweep_samples import observed_states
    from stickjax.solve.cuda_lanes import solve_cuda

    for n in sizes:
        m, c = batch(n)
        for threads in args.scaling_threads:
            for per_sm in args.scaling_blocks_per_sm:  # 0: one thread per run
                timings: dict = {}
                blocks = per_sm * sms if per_sm else None
                t0 = time.perf_counter()
                _, res = solve_cuda(m, c, t1_ms=args.scaling_t_ms, save_ts_ms=np.arange(0.0, args.scaling_t_ms + 0.5, 1.0),
                                    observe=observed_states, threads=threads, blocks=blocks, max_registers=cap,
                                    warps=warps, timings=timings)  # fmt: skip
                wall = time.perf_counter() - t0
                rows.append({
                    "phase": "cuda_scaling", "system": name, "n": n, "threads": threads, "blocks": blocks,
                    "max_registers": cap, "warps": warps, "t_ms": args.scaling_t_ms,
                    "multiprocessors": sms, "wall_s": wall, **timings, "sims_per_s": n / wall,
                    "n_failed": int(np.sum(np.asarray(res.result_code) != 0)),
                    "median_steps": float(np.median(np.asarray(res.num_steps))),
                })  # fmt: skip
                print(json.dumps(rows[-1]), flush=True)
                write_json(args.out, out)
                del res


def _cvode(out, rows, args):
    from multiprocessing import get_context

    from ensemble import _cvode_one

    workers = os.cpu_count() or 1
    jax.devices()
    os.environ["JAX_PLATFORMS"] = "cpu"
    with get_context("spawn").Pool(workers) as pool:
        pool.map(_cvode_one, [(0.21, 1e-7)] * workers)
        g5 = np.linspace(0.19, 0.23, args.cvode_n)
        t0 = time.perf_counter()
        res = pool.map(_cvode_one, [(float(g), 1e-7) for g in g5])
        wall = time.perf_counter() - t0
    row = {
        "phase": "cvode",
        "tool": f"CVODE Adams 1e-7 (numba RHS), process pool of {workers}",
        "n": args.cvode_n,
        "wall_s": wall,
        "sims_per_s": args.cvode_n / wall,
        "n_ok": int(sum(ok for ok, _ in res)),
    }
    rows.append(row)
    print(json.dumps(row), flush=True)
    kern = [r for r in rows if r.get("phase") == "speed" and r["system"] == "leg" and r["backend"] == "kernel"]
    if kern:
        out["speedup_vs_cvode_pool"] = max(r["sims_per_s"] for r in kern) / row["sims_per_s"]
    write_json(args.out, out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--phases", default="check,speed,cvode")
    ap.add_argument("--check-n", type=int, default=1000)
    ap.add_argument("--check-t-ms", type=float, default=5000.0)
    ap.add_argument("--check-max-steps", type=int, default=100_000, help="check phase: the step budget of every run")
    ap.add_argument("--check-fallback", action="store_true",
                    help="check phase: let the sweeps rerun their failures with the stiff solver (default: compare the explicit solvers' own failure flags)")  # fmt: skip
    ap.add_argument("--leg-n", type=int, default=10000)
    ap.add_argument("--fe-n", type=int, default=100000)
    ap.add_argument("--fe-vmap", action="store_true", help="also time the FE sweep through vmap")
    ap.add_argument("--blocks", default="32,64")
    ap.add_argument("--kernel-first", action="store_true", help="time the kernel before vmap (speed phase)")
    ap.add_argument("--cvode-n", type=int, default=64)
    ap.add_argument("--cuda", action="store_true", help="time the numba CUDA kernel (backend='cuda') as well")
    ap.add_argument("--threads", default="32,64", help="threads per block of the CUDA kernel")
    ap.add_argument("--pallas", type=int, default=1, help="with --cuda: 0 leaves the Pallas kernel out")
    ap.add_argument("--leg-big-n", type=int, default=0, help="with --cuda: the leg at this N through it alone")
    ap.add_argument("--chunk", type=int, default=25000, help="chunk size of the --leg-big-n sweep")
    ap.add_argument("--scaling-n", default="1000,10000,100000", help="cuda_scaling phase: leg batch sizes")
    ap.add_argument("--scaling-t-ms", type=float, default=9000.0, help="cuda_scaling phase: run length")
    ap.add_argument("--scaling-fe-n", default="100000", help="cuda_scaling phase: FE batch sizes")
    ap.add_argument("--scaling-threads", default="32", help="cuda_scaling phase: threads per block")
    ap.add_argument("--scaling-blocks-per-sm", default="0",
                    help="cuda_scaling phase: blocks per multiprocessor (grid-stride); 0 = one thread per run")  # fmt: skip
    ap.add_argument("--scaling-max-registers", default="0",
                    help="cuda_scaling phase: register caps per thread, each its own kernel; 0 = the compiler's choice")  # fmt: skip
    ap.add_argument(
        "--scaling-warps",
        default="1",
        help="cuda_scaling phase: warps the field is split over (1: one thread a run; cuda_warps)",
    )
    ap.add_argument(
        "--cuda-warps",
        type=int,
        default=0,
        help="speed and check phases: the cuda sweeps' warps a run (0: SweepOptions' default; 1: one thread a run)",
    )
    ap.add_argument("--scaling-systems", default="fe,leg", help="cuda_scaling phase: the systems, in this order")
    ap.add_argument("--check-backends", default="kernel", help="kernel or cuda: what the check phase compares")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/kernel_gpu.json"))
    args = ap.parse_args(argv)
    args.blocks = [int(b) for b in args.blocks.split(",") if b]
    args.threads = [int(b) for b in args.threads.split(",") if b]
    args.scaling_n = [int(b) for b in args.scaling_n.split(",") if b]
    args.scaling_fe_n = [int(b) for b in args.scaling_fe_n.split(",") if b]
    args.scaling_threads = [int(b) for b in args.scaling_threads.split(",") if b]
    args.scaling_blocks_per_sm = [int(b) for b in args.scaling_blocks_per_sm.split(",") if b]
    args.scaling_max_registers = [int(b) for b in args.scaling_max_registers.split(",") if b]
    args.scaling_warps = [int(b) for b in args.scaling_warps.split(",") if b]
    machine = machine_info()
    try:
        smi = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=30).stdout.strip()
        machine["nvidia_smi"] = smi
    except (OSError, subprocess.SubprocessError):
        pass
    rows: list[dict] = []
    out = {
        "benchmark": "kernel_vs_vmap_sweep",
        "tol": 1e-6,
        "cuda_warps": args.cuda_warps,
        "machine": machine,
        "rows": rows,
    }
    if args.cuda:  # a short smoke run first: a kernel that does not build costs seconds, not the lease
        t0 = time.perf_counter()
        try:
            res, _ = _sweep(
                "leg",
                {"commands.g_app5_ns": np.linspace(0.19, 0.23, 64)},
                "cuda",
                500.0,
                100.0,
                64,
                warps=args.cuda_warps,
            )
            rows.append({"phase": "smoke", "backend": "cuda", "n": 64, "wall_s": time.perf_counter() - t0,
                         "n_failed": res.n_failed})  # fmt: skip
        except Exception as err:
            rows.append({"phase": "smoke", "backend": "cuda", "error": repr(err)})
            write_json(args.out, out, announce=True)
            raise
        print(json.dumps(rows[-1]), flush=True)
    for phase in args.phases.split(","):
        {"check": _check, "speed": _speed, "cvode": _cvode, "cuda_scaling": _cuda_scaling}[phase](out, rows, args)
    write_json(args.out, out, announce=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
