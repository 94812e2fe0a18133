"""T8 re-measured on the recorded animal's body (the replay-body issue, item 5): the scenario
of ``configs/curve_walking.toml`` (3 forward, 6 turning, 2 forward steps) with both middle legs
driven by the calibrated leg, on the body measured from 00_32 with the paper's 12 mm middle-leg
femur and tibia (:func:`stickjax.mjx.animal_replay.animal_curve_walking`).

    python studies/animal_curve_walking.py [--data-root ROOT] [--tarsus none rigid:-60 compliant:-60 configs/replay_recorded.toml]
        [--grip-by-stance] [--others slide|grip|recorded]

``--others`` (:data:`stickjax.mjx.animal_replay.OTHER_LEGS`): the four other legs hold their
recorded median angles and slide (the default, the reconstructed body's scenario) or grip, or
step as recorded on 00_32 at the model's pace, gripping in their recorded stance.

Writes ``studies/results/animal_curve_walking/curve_walking.json`` and ``paths.png``: per foot
variant, T8's criteria (heading ratio, phase-averaged stride path ratio, radii), the arc
lengths, and the realism check: heading change per step of each turn against the straight-walk
replay's and the recording's.
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)


import stickjax as sj  # noqa: E402
from stickjax.app.records import versions, write_json  # noqa: E402
from stickjax.app.replay_job import foot_variant  # noqa: E402
from stickjax.io.recordings import DATASET, data_root  # noqa: E402
from stickjax.mjx.animal_body import LEGS, load_animal_body, read_kinematics  # noqa: E402
from stickjax.mjx.animal_replay import OTHER_LEGS, animal_curve_walking, posture_of  # noqa: E402
from stickjax.mjx.curve_walking import TURNS, CurveWalking  # noqa: E402
from stickjax.mjx.recorded_walking import load_six_legs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BODY_TRIAL = "Animal12_110415_00_32"
OTHERS_TEXT = {
    "slide": "hold their recorded median angles and slide",
    "grip": "hold their recorded median angles and grip",
    "recorded": f"step as recorded on {BODY_TRIAL}, time-scaled to the model's period, gripping in their recorded stance",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--data-root", default=None)
    ap.add_argument("--out", default="studies/results/animal_curve_walking")
    ap.add_argument(
        "--tarsus",
        nargs="+",
        default=["none", "rigid:-60", "compliant:-60", "configs/replay_recorded.toml"],
        help="foot variants (stickjax.app.replay_job.foot_variant); a .toml: that job's [animal] grip",
    )
    ap.add_argument(
        "--grip-by-stance",
        action="store_true",
        help="the middle feet grip only in the model's stance (default: always)",
    )
    ap.add_argument("--others", choices=OTHER_LEGS, default="slide", help="what the four other legs do")
    args = ap.parse_args()
    root = data_root(args.data_root)
    mat = root / DATASET / "mat" / f"{BODY_TRIAL}.mat"
    body, kin = load_animal_body(mat), read_kinematics(mat)
    trial = load_six_legs(BODY_TRIAL, root)
    posture = posture_of(kin, trial.stance.astype(bool), 0.4)
    model, _ = sj.load_params(ROOT / "configs" / "params" / "leg.toml", "leg")
    setup = CurveWalking(forward_steps=3, turn_steps=6, after_steps=2, transient_ms=2000.0)
    straight = Path("studies/results/animal_replay/replay.json")
    straight_rows = json.loads(straight.read_text())["trials"] if straight.is_file() else []
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, results = {}, {}
    for variant in args.tarsus:
        options = foot_variant(variant)
        result, legs, metrics = animal_curve_walking(
            model, body, posture, setup, options, args.grip_by_stance, args.others, trial
        )
        period_s = legs["period_ms"] / 1000.0
        per_step = {turn: metrics[turn]["heading_change_deg"] / (setup.turn_steps + 1) for turn in TURNS}
        # the realism check on the scenario's own straight walk: heading change per step before each command
        before = {}
        for b, turn in enumerate(TURNS):
            on_ms = legs["commands_ms"][turn][0]
            k = int(np.searchsorted(result.t_s * 1000.0, on_ms))
            before[turn] = float(result.heading_deg[b, k] - result.heading_deg[b, 0]) / (on_ms / legs["period_ms"])
        straight_per_step = {
            r["trial"]: {
                "replay_deg_per_step": r["sim_heading_change_deg"] / (r["duration_s"] / period_s),
                "recorded_deg_per_step": r["recorded_heading_change_deg"] / (r["duration_s"] / period_s),
            }
            for r in straight_rows
            if r.get("tarsus") == variant
        }
        rows[variant] = {
            **metrics,
            "heading_change_per_step_deg": per_step,
            "forward_walk_before_the_command_deg_per_step": before,
            "straight_walk_per_step_deg": straight_per_step,
            "period_ms": legs["period_ms"],
        }
        results[variant] = (result, legs)
        t8 = metrics["T8"]
        print(
            f"{variant}: A {metrics['backward']['heading_change_deg']:.1f}°, B {metrics['sideward']['heading_change_deg']:.1f}°, "
            f"heading ratio {t8['heading_ratio_backward_over_sideward']:.2f}, distance ratio "
            f"{t8['distance_ratio_sideward_over_backward']:.2f}, radii A/B "
            f"{metrics['backward']['stride_turn_radius_phase_mean_mm']:.1f}/{metrics['sideward']['stride_turn_radius_phase_mean_mm']:.1f} mm, "
            f"T8 {'met' if t8['met'] else 'not met'}; per step A {per_step['backward']:.1f}°, B {per_step['sideward']:.1f}°"
        )
    write_json(
        out / "curve_walking.json",
        {
            "study": "animal_curve_walking",
            "date": datetime.date.today().isoformat(),
            "versions": versions(),
            "body": f"measured on {BODY_TRIAL}.mat, middle femur and tibia 12 mm (published); the other legs: "
            + OTHERS_TEXT[args.others],
            "scenario": {
                "forward_steps": 3,
                "turn_steps": 6,
                "after_steps": 2,
                "grip_by_stance": args.grip_by_stance,
                "other_legs": args.others,
            },  # fmt: skip
            "legs": list(LEGS),
            "variants": rows,
        },
    )
    figure(results, out / "paths.png")


def figure(results, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5 * len(results), 4.5), squeeze=False)
    for ax, (variant, (res, _legs)) in zip(axes[0], results.items()):
        for b, turn in enumerate(TURNS):
            ax.plot(res.x_mm[b] - res.x_mm[b, 0], res.y_mm[b] - res.y_mm[b, 0], label=f"turn {'AB'[b]} ({turn})")
        ax.set(title=f"tarsus {variant}", xlabel="x (mm)", ylabel="y (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8)
    fig.suptitle("Curve walking on the animal's body (middle femur/tibia 12 mm)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    main()
