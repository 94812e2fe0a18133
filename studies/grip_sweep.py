"""Feet that grip (issue 36): the recorded flat trials 00_32 and 00_22 replayed on the animal's
body over a grid of adhesion force, grip friction and tarsus, one batch per tarsus and trial,
against T11's replay clauses for one set of settings on both trials.

    python studies/grip_sweep.py [--data-root ROOT] [--out studies/results/grip_sweep]
        [--tarsus none rigid:-60 compliant:-60] [--adhesion-mn 0 2 5 10 20] [--friction 0.8 1.5 3]
        [--hold-slip-mm 0] [--hold-time-constant-ms 5]

Each gripping foot (stance in the gait file) that touches the ground is pulled onto it by
``adhesion_mN`` (:mod:`stickjax.mjx.replay`; MJX supports no ``adhesion`` actuator) and has
friction ``grip_friction``; with a hold (``hold_slip_mm`` above 0) it is also held at its
touchdown point (a soft connect equality with time constant ``hold_time_constant_ms``): pulled
farther than ``hold_slip_mm`` along the ground it slips, lifted more than that it lets go; a
foot in swing slides. These values and the tarsus are ``reconstructed``: the grid is the
evidence for the choice. The body and its posture are measured on 00_32, as in
``studies/animal_replay.py``.

Per setting and trial: the heading change and mean speed against the recorded ones, the median
slip per stance over all feet, the fraction of frames whose stance flag agrees with contact,
and ``ok``. A setting meets T11's replay half (issue 36) when, on both trials, it is ``ok``, its
heading change is within 10° and its speed within 15 % of the recording, its median slip per
stance is at most 1 mm and stance and contact agree on at least 90 % of frames. The chosen
setting is the one that meets most clauses on both trials, then has the smallest worse heading
error: chosen on these two trials, before any other is replayed.

Writes ``grip_sweep.json`` and ``grip_sweep.png``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from stickjax.app.records import git_state, versions, write_json  # noqa: E402
from stickjax.io.recordings import data_root  # noqa: E402
from stickjax.mjx.animal_mjcf import AnimalModelOptions  # noqa: E402
from stickjax.mjx.animal_replay import measured_body, replay_on_animal, replay_report, trial_hinges_rad  # noqa: E402
from stickjax.mjx.recorded_walking import load_six_legs  # noqa: E402

BODY_TRIAL = "Animal12_110415_00_32"
TRIALS = ("Animal12_110415_00_32", "Animal12_110415_00_22")
GRIP_KEYS = ("grip_friction", "adhesion_mN", "hold_slip_mm", "hold_time_constant_ms")
CLAUSES = (
    "ok",
    "heading_within_10_deg",
    "speed_within_15_percent",
    "median_slip_at_most_1_mm",
    "agreement_at_least_90",
)


def tarsus_options(text: str) -> AnimalModelOptions:
    """``none``, ``rigid:ANGLE`` or ``compliant:ANGLE[:STIFFNESS]`` (deg, nN·mm per rad)."""
    kind, *rest = text.split(":")
    kw: dict = {"tarsus": kind}
    if rest:
        kw["tarsus_angle_deg"] = float(rest[0])
    if len(rest) > 1:
        kw["tarsus_stiffness_nmm_per_rad"] = float(rest[1])
    return AnimalModelOptions(**kw)


def scenario_row(report: dict) -> dict:
    """One replay's T11 numbers and clauses (module docstring)."""
    slips = [s["median_mm_per_stance"] for s in report["slip"].values() if s["median_mm_per_stance"] is not None]
    agreement = float(np.mean(list(report["stance_contact_agreement"].values())))
    row = {
        "heading_change_error_deg": report["heading_change_error_deg"],
        "speed_ratio": report["speed_ratio"],
        "median_slip_mm_per_stance": float(np.median(slips)) if slips else None,
        "stance_contact_agreement": agreement,
        "tracking_error_deg": report["tracking_error_deg"],
        "ok": report["ok"],
    }
    row["clauses"] = {
        "ok": bool(report["ok"]),
        "heading_within_10_deg": bool(report["heading_change_within_10_deg"]),
        "speed_within_15_percent": bool(report["speed_within_15_percent"]),
        "median_slip_at_most_1_mm": row["median_slip_mm_per_stance"] is not None
        and row["median_slip_mm_per_stance"] <= 1.0,
        "agreement_at_least_90": agreement >= 0.9,
    }
    return row


def choose(settings: list[dict]) -> dict:
    """The setting that meets most clauses on both trials, then the smallest worse heading error."""

    def key(s):
        met = sum(all(s["trials"][t]["clauses"][c] for t in s["trials"]) for c in CLAUSES)
        worst = max(abs(r["heading_change_error_deg"]) for r in s["trials"].values())
        return (-met, worst)

    return min(settings, key=key)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--data-root", default=None)
    ap.add_argument("--out", type=Path, default=Path("studies/results/grip_sweep"))
    ap.add_argument("--tarsus", nargs="+", default=["none", "rigid:-60", "compliant:-60"])
    ap.add_argument("--adhesion-mn", nargs="+", type=float, default=[0.0, 2.0, 5.0, 10.0, 20.0])
    ap.add_argument("--friction", nargs="+", type=float, default=[0.8, 1.5, 3.0])
    ap.add_argument(
        "--hold-slip-mm", nargs="+", type=float, default=[0.0], help="the hold's slip distance (0: no hold)"
    )
    ap.add_argument("--hold-time-constant-ms", nargs="+", type=float, default=[5.0], help="the hold's softness")
    ap.add_argument("--trials", nargs="+", default=list(TRIALS))
    ap.add_argument("--window-frames", type=int, default=None, help="frames per compiled call (default: the engine's)")
    ap.add_argument("--figure-only", action="store_true", help="redraw grip_sweep.png from grip_sweep.json")
    ap.add_argument("--merge", nargs="+", type=Path, help="join these sweeps' records (same grid, other trials)")
    ap.add_argument(
        "--drop-without-hold",
        metavar="WHY",
        help="with --merge: leave out the settings without a hold, and record why (for example a defect they ran with)",
    )
    a = ap.parse_args(argv)
    if a.figure_only:
        figure(json.loads((a.out / "grip_sweep.json").read_text()), a.out / "grip_sweep.png")
        return 0
    if a.merge:
        settings, extra = merge(a.merge)
        first = json.loads(a.merge[0].read_text())
        head = {"body": first["body"], "body_weight_mN": first["body_weight_mN"], "grid": extra["grid"]}
        if a.drop_without_hold:
            n = len(settings)
            settings = [s for s in settings if s.get("hold_slip_mm", 0.0) > 0]
            head["grid"] = dict(head["grid"], hold_slip_mm=[v for v in head["grid"]["hold_slip_mm"] if v > 0])
            head["dropped"] = {"settings_without_a_hold": n - len(settings), "why": a.drop_without_hold}
        return finish(a.out, settings, head | {"merged_from": extra["merged_from"]})
    variants = {v: tarsus_options(v) for v in a.tarsus}  # bad tarsus text fails before anything runs
    grid = list(itertools.product(a.adhesion_mn, a.friction, a.hold_slip_mm, a.hold_time_constant_ms))
    if any(x < 0 for x in a.adhesion_mn + a.friction + a.hold_slip_mm + a.hold_time_constant_ms):
        raise SystemExit("adhesion, friction and the hold must be >= 0")
    root = data_root(a.data_root)
    body, posture = measured_body(root, BODY_TRIAL)
    trials = {name: load_six_legs(name, root) for name in a.trials}
    for trial in trials.values():
        trial_hinges_rad(trial, body)  # bad columns fail before the engine compiles
    settings: list[dict] = []
    walls = {}
    for variant, options in variants.items():
        rows = [
            {"tarsus": variant, "adhesion_mN": ad, "grip_friction": fr, "hold_slip_mm": slip,
             "hold_time_constant_ms": tc, "trials": {}}
            for ad, fr, slip, tc in grid
        ]  # fmt: skip
        columns = {key: np.array([row[key] for row in rows]) for key in GRIP_KEYS}
        for name, trial in trials.items():
            t0 = time.perf_counter()
            result = replay_on_animal(trial, body, posture, options, **columns, window_frames=a.window_frames)
            walls[f"{variant} {name}"] = time.perf_counter() - t0
            for i, row in enumerate(rows):
                row["trials"][name] = scenario_row(replay_report(result.scenario(i), trial))
            print(f"{variant} {name}: {len(grid)} settings in {walls[f'{variant} {name}']:.0f} s", flush=True)
        settings.extend(rows)
    head = {
        "body": f"measured on {BODY_TRIAL}.mat; posture pitch {np.rad2deg(posture.pitch_rad):.2f}°, height "
        f"{posture.height_mm:.2f} mm",
        "body_weight_mN": body_weight_mn(variants[a.tarsus[0]]),
        "grid": {
            "tarsus": a.tarsus,
            "adhesion_mN": a.adhesion_mn,
            "grip_friction": a.friction,
            "hold_slip_mm": a.hold_slip_mm,
            "hold_time_constant_ms": a.hold_time_constant_ms,
        },  # fmt: skip
        f"replay_wall_s_{jax.default_backend()}": walls,
        "device": str(jax.devices()[0].device_kind),
    }
    return finish(a.out, settings, head)


def finish(out: Path, settings: list[dict], head: dict) -> int:
    """The clauses met on every trial, the choice, the record and its figure."""
    for row in settings:
        row["met_on_every_trial"] = {c: all(r["clauses"][c] for r in row["trials"].values()) for c in CLAUSES}
        row["t11_replay_met"] = all(row["met_on_every_trial"].values())
    chosen = choose(settings)
    record = {
        "study": "grip sweep (issue 36): adhesion, grip friction, the feet's hold and the tarsus on the recorded "
        "flat trials",
        "provenance": {key: "reconstructed" for key in (*GRIP_KEYS, "tarsus")},
        "clauses": list(CLAUSES),
        **head,
        "settings": settings,
        "n_settings_meeting_t11_replay": sum(s["t11_replay_met"] for s in settings),
        "chosen": chosen,
        "versions": versions(),
        **git_state(),
    }
    out.mkdir(parents=True, exist_ok=True)
    figure(record, out / "grip_sweep.png")
    write_json(out / "grip_sweep.json", record)
    c = chosen
    print(
        f"chosen: tarsus {c['tarsus']}, adhesion {c['adhesion_mN']} mN, friction {c['grip_friction']}, "
        f"hold: slip {c.get('hold_slip_mm', 0.0)} mm, time constant {c.get('hold_time_constant_ms', 0.0)} ms; "
        f"met on both trials: {[k for k, v in c['met_on_every_trial'].items() if v]}; "
        f"{record['n_settings_meeting_t11_replay']} of {len(settings)} settings meet every clause"
    )
    return 0


def body_weight_mn(options: AnimalModelOptions) -> float:
    """The body's weight (mN): thorax and six legs' coxa, femur and tibia (the feet's 0.5 mg aside)."""
    per_leg = options.coxa_mass_g + options.femur_mass_g + options.tibia_mass_g
    return (options.thorax_mass_g + 6 * per_leg) * 9.81


def figure(record: dict, path: Path) -> None:
    """Per tarsus: the worse heading error of the two trials for each (adhesion, friction) row
    and hold column, and how many clauses each setting meets on both (``python
    studies/grip_sweep.py --figure-only`` redraws it from the record)."""
    from matplotlib.figure import Figure

    g = record["grid"]
    rows_of = list(itertools.product(g["adhesion_mN"], g["grip_friction"]))
    holds = list(itertools.product(g.get("hold_slip_mm", [0.0]), g.get("hold_time_constant_ms", [5.0])))
    fig = Figure(figsize=(max(4.2, 0.55 * len(holds) + 1.6) * len(g["tarsus"]), 0.4 * len(rows_of) + 2.4))
    fig.set_layout_engine("constrained")
    axes = np.atleast_1d(fig.subplots(1, len(g["tarsus"])))
    for ax, variant in zip(axes, g["tarsus"]):
        z = np.full((len(rows_of), len(holds)), np.nan)
        for s in (s for s in record["settings"] if s["tarsus"] == variant):
            i = rows_of.index((s["adhesion_mN"], s["grip_friction"]))
            j = holds.index((s.get("hold_slip_mm", 0.0), s.get("hold_time_constant_ms", 5.0)))
            errors = [abs(r["heading_change_error_deg"]) for r in s["trials"].values()]
            z[i, j] = np.nan if not np.all(np.isfinite(errors)) else max(errors)  # NaN: a run diverged
            clauses = sum(s["met_on_every_trial"].values())
            ax.text(j, i, f"{z[i, j]:.0f}°\n{clauses}/{len(CLAUSES)}", ha="center", va="center", fontsize=6)
        im = ax.imshow(z, origin="lower", cmap="viridis_r", vmin=0, vmax=30, aspect="auto")
        ax.set_xticks(range(len(holds)), [f"{sl:g} mm\n{tc:g} ms" if sl > 0 else "no\nhold" for sl, tc in holds])
        ax.set_yticks(range(len(rows_of)), [f"{ad:g} mN, {fr:g}" for ad, fr in rows_of])
        ax.tick_params(labelsize=6)
        ax.set(title=f"tarsus {variant}", xlabel="hold: slip distance, time constant", ylabel="adhesion, grip friction")
    fig.colorbar(im, ax=list(axes), label="worse |heading error| (°)")
    fig.suptitle("Each cell: the worse heading change error of the trials; the clauses met on all of them", fontsize=9)
    fig.savefig(path, dpi=120)


def merge(paths: list[Path]) -> tuple[list[dict], dict]:
    """The settings of sweeps over the same grid on other trials (one record each, for example
    one per call on a GPU), joined per setting; and the records' commits and walls."""
    records = [json.loads(p.read_text()) for p in paths]
    grid = records[0]["grid"]
    if any(r["grid"] != grid for r in records[1:]):
        raise SystemExit("the records to merge must share one grid")
    settings = [dict(s, trials=dict(s["trials"])) for s in records[0]["settings"]]
    for r in records[1:]:
        for s, other in zip(settings, r["settings"]):
            if any(s[k] != other[k] for k in ("tarsus", *GRIP_KEYS) if k in s):
                raise SystemExit("the records to merge list their settings in other orders")
            s["trials"].update(other["trials"])
    sources = {str(p): {k: r.get(k) for k in ("git_commit", "git_dirty", "device")} for p, r in zip(paths, records)}
    for p, r in zip(paths, records):
        sources[str(p)]["walls_s"] = next((v for k, v in r.items() if k.startswith("replay_wall_s")), None)
    return settings, {"grid": grid, "merged_from": sources}


if __name__ == "__main__":
    raise SystemExit(main())
