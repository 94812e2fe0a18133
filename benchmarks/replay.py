"""MJX replay throughput: body steps per second against batch size, and compile time.

Workload: the six-legged body with both middle legs stepping (a fixed sinusoidal stepping
pattern at the model's 509 ms period, so no leg simulation is timed), 2 s per scenario
(400 frames × 5 engine steps of 1 ms = 2 000 body steps), float64. Each batch size is timed
after its compile; the medians of ``--repeats`` runs are recorded.

Run: ``python benchmarks/replay.py --out benchmarks/results/replay_cpu.json`` (part of
``make bench-replay``); on a GPU machine pass ``--batches 1,64,256,1024,4096``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from solvers import _version, machine_info, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PERIOD_S = 0.509
FRAMES = 400


def scenario(batch: int):
    from stickjax.mjx.body import LEGS, BodyGeometry

    g = BodyGeometry()
    t = np.arange(FRAMES) * 0.005
    angles = np.zeros((batch, FRAMES, 6, 3))
    grip = np.zeros((batch, FRAMES, 6))
    for i, leg in enumerate(LEGS):
        angles[:, :, i] = g.passive_pose_deg[g.pose_index(leg)]
    for i, shift in ((LEGS.index("LM"), 0.0), (LEGS.index("RM"), np.pi)):
        phase = 2 * np.pi * t / PERIOD_S + shift + np.linspace(0, 0.5, batch)[:, None]
        angles[:, :, i, 0] = 77.0 - 50.0 * np.cos(phase)
        angles[:, :, i, 1] = 31.0 + 40.0 * np.clip(np.sin(phase), 0.0, None)
        angles[:, :, i, 2] = 78.0 - 32.0 * np.cos(phase)
        grip[:, :, i] = 1.0
    return angles, grip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "benchmarks/results/replay_cpu.json"))
    p.add_argument("--batches", default="1,4,16,32,64")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--cone", choices=("elliptic", "pyramidal"), default="elliptic", help="MuJoCo friction cone")
    args = p.parse_args(argv)
    from stickjax.mjx.body import BodyGeometry
    from stickjax.mjx.replay import ReplayOptions, replay

    geometry = BodyGeometry(friction_cone=args.cone)

    options = ReplayOptions()
    rows = []
    record = {
        "benchmark": "mjx_replay",
        "workload": f"{FRAMES} frames x {options.substeps} steps of {options.timestep_s} s per scenario, float64",
        "friction_cone": args.cone,
        "machine": machine_info(),
        "versions_mjx": {k: _version(k) for k in ("mujoco", "mujoco-mjx")},
        "rows": rows,
    }
    for batch in [int(b) for b in args.batches.split(",")]:
        angles, grip = scenario(batch)
        t0 = time.perf_counter()
        r = replay(angles, grip, geometry, options)
        first = time.perf_counter() - t0
        runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            replay(angles, grip, geometry, options)
            runs.append(time.perf_counter() - t0)
        run = float(np.median(runs))
        steps = batch * (FRAMES - 1) * options.substeps
        row = {
            "batch": batch,
            "first_call_s": first,
            "compile_s": first - run,
            "run_s_median": run,
            "body_steps_per_s": steps / run,
            "scenarios_ok": int(r.ok.sum()),
            "tracking_error_deg_max": float(r.tracking_error_deg.max()),
            "tracking_error_deg_median": float(np.median(r.tracking_error_deg)),
            "failed": r.failed[:20],
            "chunk": options.resolved_chunk(batch, jax.default_backend()),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
        write_json(args.out, record)  # after every batch size: a cut-off run keeps what it measured
    write_json(args.out, record, announce=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
