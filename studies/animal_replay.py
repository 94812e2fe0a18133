"""T11's second half: the flat trials 00_32 and 00_22 replayed on the recorded animal's body
(:mod:`stickjax.mjx.animal_replay`), against the recorded heading and speed; beside them the
ideal-grip stance odometry of the same kinematics (:mod:`stickjax.mjx.odometry`), the bound
that no contact model can beat.

    python studies/animal_replay.py [--data-root ROOT] [--out studies/results/animal_replay]
        [--tarsus none rigid:-60 compliant:-60 configs/replay_recorded.toml]

Each ``--tarsus`` variant (``none``, or ``rigid``/``compliant`` with the tarsus angle in deg,
:class:`~stickjax.mjx.animal_mjcf.AnimalModelOptions`, no adhesion; or a replay job file,
whose ``[animal]`` table is the grip: ``configs/replay_recorded.toml`` holds the one chosen by
``studies/grip_sweep.py``; :func:`stickjax.app.replay_job.foot_variant`) replays both trials.

The body and its posture are measured on 00_32 (the only trial with a .mat file) and used for
both trials (one animal, one session). Writes ``replay.json`` and ``body_paths.png``.
"""

from __future__ import annotations

import argparse
import datetime
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from stickjax.app.records import versions, write_json  # noqa: E402
from stickjax.app.replay_job import foot_variant  # noqa: E402
from stickjax.io.recordings import data_root  # noqa: E402
from stickjax.mjx.animal_body import LEGS, tarsus_in_body_mm  # noqa: E402
from stickjax.mjx.animal_replay import (  # noqa: E402
    measured_body,
    replay_on_animal,
    replay_report,
    trial_hinges_rad,
)
from stickjax.mjx.body import LEGS as BODY_LEGS  # noqa: E402
from stickjax.mjx.odometry import stance_odometry  # noqa: E402
from stickjax.mjx.recorded_walking import FRAME_DT_S, load_six_legs  # noqa: E402

BODY_TRIAL = "Animal12_110415_00_32"
TRIALS = ("Animal12_110415_00_32", "Animal12_110415_00_22")


def recorded_path(trial) -> tuple[np.ndarray, np.ndarray]:
    """The recorded body path integrated from the speed and heading files (start at 0,
    heading 0 = +x)."""
    ok = np.isfinite(trial.heading_deg)
    h = np.interp(np.arange(trial.t_s.size), np.flatnonzero(ok), np.unwrap(np.deg2rad(trial.heading_deg[ok])))
    h = h - h[0]
    v = np.nan_to_num(trial.speed_mm_s)
    return np.cumsum(v * np.cos(h)) * FRAME_DT_S, np.cumsum(v * np.sin(h)) * FRAME_DT_S


def odometry(trial, body):
    from stickjax.mjx.animal_body import angles_from_csv_columns

    feet = []
    for leg in LEGS:
        i = BODY_LEGS.index(leg)
        a = angles_from_csv_columns(body, leg, *(trial.raw[k][:, i] for k in ("ThC", "sup", "CTr", "FTi")))
        feet.append(tarsus_in_body_mm(body.legs[leg], a))
    order = [LEGS.index(leg) for leg in BODY_LEGS]
    return stance_odometry(np.stack(feet, axis=1)[:, order], trial.stance.astype(bool), FRAME_DT_S)


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--data-root", default=None)
    ap.add_argument("--out", default="studies/results/animal_replay")
    ap.add_argument(
        "--tarsus",
        nargs="+",
        default=["none", "rigid:-60", "compliant:-60", "configs/replay_recorded.toml"],
        help="foot variants (stickjax.app.replay_job.foot_variant); a .toml: that job's [animal] grip",
    )
    args = ap.parse_args()
    variants = {}
    for v in args.tarsus:
        variants[v] = foot_variant(v)
    root = data_root(args.data_root)
    body, posture = measured_body(root, BODY_TRIAL)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, paths = [], {}
    trials = {name: load_six_legs(name, root) for name in TRIALS}
    for trial in trials.values():
        trial_hinges_rad(trial, body)  # bad columns fail before the engine compiles
    for variant, options in variants.items():
        for name, trial in trials.items():
            t0 = time.perf_counter()
            result = replay_on_animal(trial, body, posture, options)
            row = {"tarsus": variant} | replay_report(result, trial) | {"replay_wall_s_cpu": time.perf_counter() - t0}
            od = odometry(trial, body)
            row["odometry"] = {
                "heading_change_deg": od.heading_change_deg(),
                "mean_speed_mm_s": od.mean_speed_mm_s(),
                "speed_ratio": od.mean_speed_mm_s() / row["recorded_mean_speed_mm_s"],
            }
            rows.append(row)
            paths.setdefault(name, (recorded_path(trial), od, {}))[2][variant] = result
            print(
                f"{variant} {name}: heading change {row['sim_heading_change_deg']:.1f}° "
                f"(recorded {row['recorded_heading_change_deg']:.1f}°, odometry {od.heading_change_deg():.1f}°), "
                f"speed ratio {row['speed_ratio']:.3f} (odometry {row['odometry']['speed_ratio']:.3f}), "
                f"mean |heading error| {row['heading_error_mean_abs_deg']:.1f}°, tracking {row['tracking_error_deg']:.1f}°"
            )
    record = {
        "study": "animal_replay",
        "date": datetime.date.today().isoformat(),
        "versions": versions(),
        "body": f"measured on {BODY_TRIAL}.mat (stickjax.mjx.animal_body); posture: pitch "
        f"{np.rad2deg(posture.pitch_rad):.2f}° (MuJoCo sign), height {posture.height_mm:.2f} mm",
        "target": "T11 second half: heading change within 10° of the recorded one and mean speed within 15 %",
        "trials": rows,
        "met_per_variant": {
            v: all(r["heading_change_within_10_deg"] and r["speed_within_15_percent"] for r in rows if r["tarsus"] == v)
            for v in variants
        },
    }
    write_json(out / "replay.json", record)
    figure(paths, out / "body_paths.png")


def figure(paths, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(paths), figsize=(6 * len(paths), 4.5))
    for ax, (name, ((rx, ry), od, results)) in zip(np.atleast_1d(axes), paths.items()):
        ax.plot(rx, ry, "k", lw=2, label="recorded (speed × heading)")
        for k, (variant, res) in enumerate(results.items()):
            x, y = res.x_mm[0] - res.x_mm[0, 0], res.y_mm[0] - res.y_mm[0, 0]
            ax.plot(x, y, f"C{k + 1}", label=f"replay, tarsus {variant}")
        ax.plot(od.x_mm, od.y_mm, "C0--", lw=1, label="ideal-grip odometry")
        ax.set(title=name, xlabel="x (mm)", ylabel="y (mm)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    main()
