"""The recorded animal's body against its recording (T11, first half): the joint angles of
trial 00_32 through each leg's chain give tarsus positions; their RMS distance to the recorded
``tar.pos`` per leg, and a figure of both paths from the top and the side.

    python studies/animal_body_fk.py [--data-root ROOT] [--out studies/results/animal_body_fk]

Writes ``fk.json`` (errors, segment lengths, coxa positions, thorax pitch, provenance) and
``tarsus_paths.png``. The data stay under the data root ($STICKJAX_DATA, else ../shared/data).
"""

from __future__ import annotations

import argparse
import datetime
from pathlib import Path

import numpy as np

from stickjax.app.records import versions, write_json
from stickjax.io.recordings import DATASET, data_root
from stickjax.mjx.animal_body import LEGS, fk_errors_mm, load_animal_body, read_kinematics, tarsus_in_lab_mm

TRIAL = "Animal12_110415_00_32"


def figure(body, kin, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, side) = plt.subplots(2, 1, figsize=(10, 8), sharex=True)
    colours = dict(zip(LEGS, plt.get_cmap("tab10").colors))
    for leg in LEGS:
        rec, mod = kin.tarsus_mm[leg], tarsus_in_lab_mm(body, kin, leg)
        c = colours[leg]
        top.plot(rec[:, 0], rec[:, 1], color=c, lw=2.5, alpha=0.35, label=f"{leg} recorded")
        top.plot(mod[:, 0], mod[:, 1], color=c, lw=0.8, label=f"{leg} body")
        side.plot(rec[:, 0], rec[:, 2], color=c, lw=2.5, alpha=0.35)
        side.plot(mod[:, 0], mod[:, 2], color=c, lw=0.8)
    top.plot(kin.body_position_mm[:, 0], kin.body_position_mm[:, 1], "k--", lw=0.8, label="T3 origin")
    side.plot(kin.body_position_mm[:, 0], kin.body_position_mm[:, 2], "k--", lw=0.8)
    top.set(ylabel="y (mm)", title=f"{TRIAL}: tarsus paths, recorded (thick) and through the body's chain (thin)")
    top.set_aspect("equal", adjustable="datalim")
    side.set(xlabel="x (mm, lab)", ylabel="z (mm)")
    top.legend(ncol=4, fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--data-root", default=None)
    ap.add_argument("--out", default="studies/results/animal_body_fk")
    args = ap.parse_args()
    mat = data_root(args.data_root) / DATASET / "mat" / f"{TRIAL}.mat"
    body, kin = load_animal_body(mat), read_kinematics(mat)
    errors = fk_errors_mm(body, kin)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {
        "study": "animal_body_fk",
        "date": datetime.date.today().isoformat(),
        "versions": versions(),
        "trial": TRIAL,
        "frames": int(kin.t_s.size),
        "target": "T11 first half: tarsus within 1.5 mm RMS per leg of tar.pos over the whole trial",
        "fk_error_mm": errors,
        "met": all(e["rms_mm"] <= 1.5 for e in errors.values()),
        "segment_lengths_mm": body.segment_lengths_mm(),
        "coxa_positions_mm_T3_frame": {k: np.round(v.coxa_position_mm, 4).tolist() for k, v in body.legs.items()},
        "thorax_pitch_deg": body.thorax_pitch_deg,
        "provenance": body.provenance,
    }
    write_json(out / "fk.json", record)
    figure(body, kin, out / "tarsus_paths.png")
    for leg, e in errors.items():
        print(f"{leg}: RMS {e['rms_mm']:.3g} mm, max {e['max_mm']:.3g} mm")
    print(f"T11 first half {'met' if record['met'] else 'not met'} → {out}")


if __name__ == "__main__":
    main()
