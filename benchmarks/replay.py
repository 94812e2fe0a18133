"""MJX replay throughput: body steps per second against batch size, and compile time.

Workload: the six-legged body with both middle legs stepping (a fixed sinusoidal stepping
pattern at the model's 509 ms period, so no leg simulation is timed), 2 s per scenario
(400 frames × 5 engine steps of 1 ms = 2 000 body steps), float64. Each batch size is timed
after its compile; the medians of ``--repeats`` runs are recorded.

Run: ``python benchmarks/replay.py --out benchmarks/results/replay_cpu.json`` (part of
``make bench-replay``); on a GPU machine pass ``--batches 1,64,256,1024,4096``.

``--animal-body BODY.json`` times the recorded animal's body instead
(:class:`stickjax.mjx.animal_body.AnimalBody`, 30 hinges, saved by ``AnimalBody.to_json``; the
measured numbers travel without the recording): the same middle-leg pattern through the
recorded conventions, the other legs at their recorded median angles. ``--tarsus rigid
--adhesion-mN 5`` times the grip chosen by ``studies/grip_sweep.py`` (``configs/replay_recorded.toml``).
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


def animal_scenario(batch: int, body):
    """The same stepping pattern on the animal's body: ``(hinges [batch, frame, 30], grip)``."""
    from stickjax.mjx.animal_body import LEGS, angles_from_csv_columns
    from stickjax.mjx.animal_mjcf import recorded_to_hinges_rad
    from stickjax.mjx.body import BodyGeometry, model_to_recorded

    angles, grip = scenario(batch)
    hinges = np.zeros((batch, FRAMES, 6, 5))
    for i, leg in enumerate(LEGS):
        if leg in ("LM", "RM"):
            a = angles[:, :, i]
            thc, ctr, fti = model_to_recorded(a[..., 0], a[..., 1], a[..., 2], BodyGeometry())
            sup = np.full_like(thc, body.legs[leg].median_angles_deg[1])
            hinges[:, :, i] = recorded_to_hinges_rad(leg, angles_from_csv_columns(body, leg, thc, sup, ctr, fti))
        else:
            hinges[:, :, i] = recorded_to_hinges_rad(leg, np.asarray(body.legs[leg].median_angles_deg))
    return hinges.reshape(batch, FRAMES, 30), grip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "benchmarks/results/replay_cpu.json"))
    p.add_argument("--batches", default="1,4,16,32,64")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--cone", choices=("elliptic", "pyramidal"), default="elliptic", help="MuJoCo friction cone")
    p.add_argument("--animal-body", default=None, help="an AnimalBody.to_json file: time the animal's body")
    p.add_argument("--tarsus", default="none", help="the animal body's tarsus: none, rigid or compliant")
    p.add_argument("--tarsus-angle-deg", type=float, default=-60.0, help="the animal body's tarsus angle")
    p.add_argument("--adhesion-mN", type=float, default=0.0, help="the animal body's adhesion per gripping foot")
    p.add_argument("--grip-friction", type=float, default=1.5, help="the animal body's gripping-foot friction")
    p.add_argument("--hold-slip-mm", type=float, default=0.0, help="the animal body's hold: slip distance (0: none)")
    p.add_argument("--hold-time-constant-ms", type=float, default=10.0, help="the animal body's hold: time constant")
    p.add_argument(
        "--window-frames", type=int, default=None, help="frames per compiled call (ReplayOptions.window_frames)"
    )
    args = p.parse_args(argv)
    from stickjax.mjx.body import BodyGeometry
    from stickjax.mjx.replay import ReplayOptions, replay

    geometry = BodyGeometry(friction_cone=args.cone)

    options = ReplayOptions() if args.window_frames is None else ReplayOptions(window_frames=args.window_frames)
    rows = []
    record = {
        "benchmark": "mjx_replay",
        "workload": f"{FRAMES} frames x {options.substeps} steps of {options.timestep_s} s per scenario, float64",
        "friction_cone": args.cone,
        "window_frames": getattr(options, "window_frames", None),  # None: one scan over all frames (before 03dc6be)
        "machine": machine_info(),
        "versions_mjx": {k: _version(k) for k in ("mujoco", "mujoco-mjx")},
        "rows": rows,
    }
    run_batch = lambda a, g: replay(a, g, geometry, options)  # noqa: E731
    make = scenario
    if args.animal_body:
        from stickjax.mjx.animal_body import AnimalBody
        from stickjax.mjx.animal_mjcf import AnimalModelOptions
        from stickjax.mjx.animal_replay import Posture, replay_body
        from stickjax.mjx.replay import replay_hinges

        animal = AnimalBody.from_json(json.loads(Path(args.animal_body).read_text()))
        # the posture measured on 00_32 (studies/animal_replay.py): pitch -0.0955 rad, height 9.3 mm
        grip_options = AnimalModelOptions(
            tarsus=args.tarsus, tarsus_angle_deg=args.tarsus_angle_deg, adhesion_mN=args.adhesion_mN,
            grip_friction=args.grip_friction, hold_slip_mm=args.hold_slip_mm,
            hold_time_constant_ms=args.hold_time_constant_ms,
        )  # fmt: skip
        spec = replay_body(animal, Posture(-0.0955, 9.3), grip_options)
        record["body"] = f"animal ({animal.source}, tarsus {args.tarsus}), 30 hinges"
        record["grip"] = {
            "tarsus_angle_deg": args.tarsus_angle_deg, "adhesion_mN": args.adhesion_mN,
            "grip_friction": args.grip_friction, "hold_slip_mm": args.hold_slip_mm,
            "hold_time_constant_ms": args.hold_time_constant_ms,
        }  # fmt: skip
        run_batch = lambda a, g: replay_hinges(a, g, spec, options)  # noqa: E731
        make = lambda b: animal_scenario(b, animal)  # noqa: E731
    else:
        record["body"] = "reconstructed (stickjax.mjx.body), 18 hinges"
    for batch in [int(b) for b in args.batches.split(",")]:
        angles, grip = make(batch)
        t0 = time.perf_counter()
        r = run_batch(angles, grip)
        first = time.perf_counter() - t0
        runs = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            run_batch(angles, grip)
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
