"""T8 against the reconstructed replay body: the curve-walking job on body variants.

The paper does not give its ODE body, so the replay body is reconstructed
(``stickjax.mjx.body.BodyGeometry``, ``docs/replay.md``). This study replays the job's two turns
(``configs/curve_walking.toml``: the same leg simulation for every variant) on bodies that
differ in the two settings T8 is most sensitive to:

* the passive legs' CTr angle β (all four; it sets the body's height, hence how long the
  middle feet touch the ground);
* the yaw drag, as that of a 40 mm thorax (the default) or an 80 mm body (a whole stick
  insect), through ``thorax_length_mm``.

and, on the default body, the sideward command at each of the three freeze phases
(``CurveWalking.sideward_phase``; the job uses "just after retractor onset", α0 ≈ 102°, the
angle of the paper's sideward video).

Nothing here changes a default: it measures. Run ``make t8-variants`` (or
``python studies/t8_body_variants.py``); it writes ``studies/results/t8_body_variants.json``
(each variant's settings and full turn metrics, with machine and versions) and prints a table.
About 5 minutes on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]

# (passive β in deg, thorax length for the yaw drag in mm); the first is the default body
VARIANTS = (
    (30.0, 40.0),
    (35.0, 40.0),
    (40.0, 40.0),
    (45.0, 40.0),
    (50.0, 40.0),
    (30.0, 80.0),
    (40.0, 80.0),
    (45.0, 80.0),
)


def variant_geometry(base, passive_beta_deg: float, thorax_length_mm: float):
    """``base`` with every passive leg at CTr angle ``passive_beta_deg`` (α and γ kept)."""
    pose = tuple((a, passive_beta_deg, g) for a, _, g in base.passive_pose_deg)
    return dataclasses.replace(base, passive_pose_deg=pose, thorax_length_mm=thorax_length_mm)


def stance_vs_contact(result, legs) -> dict:
    """Over the whole replay of each turn, how the left middle foot's ground contact and the
    leg model's stance (retraction) phase overlap."""
    from stickjax.mjx.body import LEGS

    out = {}
    for b, turn in enumerate(("backward", "sideward")):
        stance = legs[f"stance_left_{turn}"] > 0
        contact = result.contact[b][:, LEGS.index("LM")]
        both = stance & contact
        out[turn] = {
            "stance_fraction": float(stance.mean()),
            "contact_fraction": float(contact.mean()),
            "contact_frames_in_stance": float(both.sum() / max(contact.sum(), 1)),
            "stance_frames_with_contact": float(both.sum() / max(stance.sum(), 1)),
        }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--config", default=str(ROOT / "configs/curve_walking.toml"))
    p.add_argument("--out", default=str(ROOT / "studies/results/t8_body_variants.json"))
    args = p.parse_args(argv)

    import stickjax as sj
    from stickjax.io.job_files import load_replay_job
    from stickjax.mjx.curve_walking import curve_walking_inputs, middle_leg_angles, turn_metrics
    from stickjax.mjx.replay import replay

    job = load_replay_job(args.config)
    model, _ = sj.load_params(job.params_path, "leg")
    t0 = time.perf_counter()
    legs = middle_leg_angles(model, job.walking, job.options.frame_dt_s * 1000.0)
    print(f"leg simulations: {time.perf_counter() - t0:.0f} s (period {legs['period_ms']:.1f} ms)", flush=True)
    rows = []
    header = "passive β  yaw drag of | contact LM / RM / both | A heading / stride / arc | B heading / stride / arc | ratio  B farther"
    print(header)
    for beta, length in VARIANTS:
        geometry = variant_geometry(job.geometry, beta, length)
        angles, grip = curve_walking_inputs(legs, geometry)
        t0 = time.perf_counter()
        result = replay(angles, grip, geometry, job.options)
        m = turn_metrics(result, legs)
        a, b, t8 = m["backward"], m["sideward"], m["T8"]
        rows.append(
            {
                "passive_beta_deg": beta,
                "thorax_length_mm": length,
                "wall_s": time.perf_counter() - t0,
                "metrics": m,
                "stance_vs_contact_LM": stance_vs_contact(result, legs),
            }
        )
        print(
            f"{beta:8.0f}°  {length:6.0f} mm  | {100 * a['contact_fraction_LM']:3.0f} / {100 * a['contact_fraction_RM']:3.0f} / "
            f"{100 * a['contact_fraction_both_middle']:2.0f} % | {a['heading_change_deg']:5.0f}° / {a['stride_path_mm']:5.1f} / "
            f"{a['path_length_mm']:5.1f} mm | {b['heading_change_deg']:5.0f}° / {b['stride_path_mm']:5.1f} / "
            f"{b['path_length_mm']:5.1f} mm | {t8['heading_ratio_backward_over_sideward']:4.2f}  {t8['sideward_travels_farther']}"
            + f"  | LM contact in stance {100 * rows[-1]['stance_vs_contact_LM']['backward']['contact_frames_in_stance']:.0f} %, "
            f"stance in contact {100 * rows[-1]['stance_vs_contact_LM']['backward']['stance_frames_with_contact']:.0f} %"
            + ("" if a["ok"] and b["ok"] else "  (a replay failed)"),
            flush=True,
        )
    from stickjax.analysis.leg_measures import FREEZE_PHASES
    from stickjax.mjx.curve_walking import run_curve_walking

    phases = []
    print("sideward phase (default body) | B heading / stride / arc | ratio  B farther")
    for phase in FREEZE_PHASES:
        setup = dataclasses.replace(job.walking, sideward_phase=phase)
        _, _, m = run_curve_walking(model, setup, job.geometry, job.options)
        b, t8 = m["sideward"], m["T8"]
        phases.append({"sideward_phase": phase, "metrics": m})
        print(
            f"{phase:24s} | {b['heading_change_deg']:5.0f}° / {b['stride_path_mm']:5.1f} / {b['path_length_mm']:5.1f} mm | "
            f"{t8['heading_ratio_backward_over_sideward']:4.2f}  {t8['sideward_travels_farther']}",
            flush=True,
        )
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from solvers import machine_info, write_json

    record = {
        "study": "t8_body_variants",
        "config": os.path.relpath(args.config, ROOT),  # no machine paths in results
        "note": "contact fractions are over the turn window (turn A's for the LM/RM/both columns of the printed table)",
        "machine": machine_info(),
        "rows": rows,
        "sideward_phases": phases,
    }
    write_json(args.out, record, announce=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
