"""Variant e of issue 33: the LD → FE pathway signalling swing instead of stance.

In the published leg (Knops et al. 2013) the stance (β below β_thrFE) excites IN12 of the FE
system, so the FTi switches from extension to flexion at touchdown: the treadmill pattern. The
recorded free-walking middle legs extend the FTi in stance and flex it in swing (T10b).
``coupling.fe_pathway_in_swing`` moves the pathway's gate from stance (0) to swing (1).

This study runs the calibrated leg (``configs/params/leg.toml``, forward stepping, 9 s, Tsit5
at 1e-6) with each value of ``--weights`` and reports its gait phases after a 2 s transient
(:func:`stickjax.analysis.steps.gait_phases`: flexion and extension onsets in cycles after
touchdown, and the duty factor), beside those of the four recorded flat trial-legs (their
gait files), and draws γ and the stance of both over the same cycles.

Writes ``studies/results/free_walking_coordination.json`` and ``.png``.
Run: ``python studies/free_walking_coordination.py`` (about a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.analysis.steps import gait_phases, segment_steps, summarize_steps  # noqa: E402
from stickjax.analysis.trial_leg import summarize_trial_leg  # noqa: E402
from stickjax.app.records import git_state, versions, write_json  # noqa: E402
from stickjax.fit.heldout import model_stance  # noqa: E402
from stickjax.io.recordings import load_trial  # noqa: E402
from stickjax.model.leg import LegCommands  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
GIT_AT_START = git_state()
TRIAL_LEGS = [("Animal12_110415_00_32", "RM"), ("Animal12_110415_00_32", "LM"),
              ("Animal12_110415_00_22", "RM"), ("Animal12_110415_00_22", "LM")]  # fmt: skip
T_END_MS, TRANSIENT_MS = 9000.0, 2000.0


def model_run(model, w: float) -> dict:
    m = eqx.tree_at(lambda x: x.coupling.fe_pathway_in_swing, model, np.asarray(w, float))
    tr = sj.simulate(m, LegCommands.forward(), t1_ms=T_END_MS, save_dt_ms=1.0)
    t, g, stance = np.asarray(tr.ts_ms), np.asarray(tr.fti_deg), model_stance(m, tr.ys)
    assert stance is not None  # the leg has stance
    keep = t >= TRANSIENT_MS
    steps = segment_steps(t[keep], g[keep], stance[keep], threshold_deg=15.0)
    s = summarize_steps(steps)
    return {
        "fe_pathway_in_swing": w,
        "ok": bool(tr.ok),
        "period_ms": s.period_ms,
        "fti_min_deg": s.fti_min_deg,
        "fti_max_deg": s.fti_max_deg,
        "gait_phases": gait_phases(steps),
        "_trace": (t[keep], g[keep], stance[keep]),
    }


def _cycles(t, g, stance, n: int = 2):
    """The first ``n`` cycles from a touchdown: time from it (ms), γ, stance."""
    td = np.nonzero(stance[1:] & ~stance[:-1])[0] + 1
    if td.size < n + 1:
        return t - t[0], g, stance
    a, b = td[0], td[n]
    return t[a:b] - t[a], g[a:b], stance[a:b]


def figure(rows: list[dict], recorded: dict, traces: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(traces) + 1, figsize=(4.2 * (len(traces) + 1), 3.6))
    for ax, (name, (t, g, st)) in zip(axes, traces.items()):
        t, g, st = _cycles(t, g, st)
        ax.fill_between(t, g.min() - 3, g.max() + 3, where=st, color="0.88", step="post", label="stance")
        ax.plot(t, g, "k" if name.startswith("recorded") else "C3", lw=1.2)
        ax.set(xlabel="time from touchdown (ms)", ylabel="γ (deg)", title=name)
        ax.legend(fontsize=7, loc="lower right")
    ax = axes[-1]
    for i, ph in enumerate(recorded.values()):
        ax.plot(
            ph["duty_factor"],
            ph["flexion_onset_phase"],
            "ks",
            ms=6,
            label="recorded flat trial-legs" if i == 0 else None,
        )
    for r in rows:
        ph = r["gait_phases"]
        ax.plot(
            ph["duty_factor"],
            ph["flexion_onset_phase"],
            "o",
            ms=8,
            label=f"model, fe_pathway_in_swing = {r['fe_pathway_in_swing']:g}",
        )
    ax.plot([0, 1], [0, 1], ":", color="0.5", lw=0.8, label="flexion at lift-off")
    ax.set(xlabel="duty factor", ylabel="flexion onset (cycles after touchdown)", xlim=(0.3, 0.85), ylim=(-0.05, 0.9))
    ax.set_title("T10b's two phases", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


PARAMS_OUT = ROOT / "configs/params/leg_free_walking.toml"


def write_params(path: Path = PARAMS_OUT) -> None:
    """The calibrated leg with the pathway in swing (variant e), as a parameter file for fit jobs
    (which take no ``params.*`` overrides): ``--set 'params="params/leg_free_walking.toml"'``."""
    from stickjax.io.params import params_to_toml

    model, prov = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    model = eqx.tree_at(lambda x: x.coupling.fe_pathway_in_swing, model, np.asarray(1.0))
    prov["coupling.fe_pathway_in_swing"] = (
        "reconstructed: issue 33 variant e, the free-walking coordination (studies/free_walking_coordination.py)"
    )
    header = (
        "The three-joint leg of configs/params/leg.toml with the LD -> FE pathway gated by swing\n"
        "(coupling.fe_pathway_in_swing = 1, issue 33's variant e). Written by\n"
        "`python studies/free_walking_coordination.py --write-params`; do not edit by hand."
    )
    path.write_text(params_to_toml(model, prov, header))
    print(f"wrote {path}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--weights", default="0,1", help="values of coupling.fe_pathway_in_swing")
    ap.add_argument("--out", default=str(ROOT / "studies/results/free_walking_coordination.json"))
    ap.add_argument("--write-params", action="store_true", help=f"write {PARAMS_OUT.name} (variant e) and stop")
    args = ap.parse_args(argv)
    if args.write_params:
        write_params()
        return 0
    t0 = time.perf_counter()
    model, _ = sj.load_params(ROOT / "configs/params/leg.toml", "leg")
    rows = [model_run(model, float(w)) for w in args.weights.split(",")]
    traces = {f"model, fe_pathway_in_swing = {r['fe_pathway_in_swing']:g}": r.pop("_trace") for r in rows}
    recorded, rec_traces = {}, {}
    for name, leg in TRIAL_LEGS:
        tr = load_trial(name, leg)
        s = summarize_trial_leg(tr)
        recorded[tr.label] = s.gait_phases
        if not rec_traces:
            rec_traces[f"recorded {tr.label.split('_', 2)[-1]}"] = (tr.t_ms, tr.gamma_deg, tr.stance)
    rec_flex = np.asarray([p["flexion_onset_phase"] for p in recorded.values()])
    rec_duty = np.asarray([p["duty_factor"] for p in recorded.values()])
    for r in rows:
        ph = r["gait_phases"]
        r["flexion_onset_after_liftoff"] = ph["flexion_onset_phase"] - ph["duty_factor"]
        r["t10b_flexion_onset_error"] = [float(abs(ph["flexion_onset_phase"] - x)) for x in rec_flex]
        r["t10b_duty_factor_error"] = [float(abs(ph["duty_factor"] - x)) for x in rec_duty]
    out = {
        "what": "the calibrated leg's gait phases with the LD -> FE pathway gated by stance (0, published) "
        "and by swing (1, variant e), beside the recorded flat trial-legs' (issue 33, variant e)",
        "params": "configs/params/leg.toml",
        "t_end_ms": T_END_MS,
        "transient_ms": TRANSIENT_MS,
        "model": rows,
        "recorded": recorded,
        "recorded_flexion_onset_after_liftoff": (rec_flex - rec_duty).tolist(),
        "wall_time_s": time.perf_counter() - t0,
        "versions": versions(),
        **GIT_AT_START,
    }
    dest = Path(args.out)
    dest.parent.mkdir(parents=True, exist_ok=True)
    write_json(dest, out)
    figure(rows, recorded, {**rec_traces, **traces}, dest.with_suffix(".png"))
    print(json.dumps({k: out[k] for k in ("model", "recorded", "recorded_flexion_onset_after_liftoff")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
