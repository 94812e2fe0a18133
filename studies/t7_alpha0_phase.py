"""T7: the stationary ThC angle α0 after the sideward command, as a function of the command's
phase in the PR cycle, and of the delay of the "just after retractor onset" command.

The three named command times (end of protractor burst, just after retractor onset, end of
retractor burst) are **calibration targets** of the reconstructed α output map
(``studies/calibrate_leg.py`` trains it with 28°, 102° and 128° in its loss), so their α0 values
are "calibrated to", not predictions. This study shows what the calibration did not fix: α0 at
``--phases`` (default 16) command times spread evenly over one PR cycle (from a protractor
burst onset to the next), and at delays of 0–60 ms after the retractor's first spike.

Writes ``studies/results/t7_alpha0_phase.json`` and ``t7_alpha0_phase.png``. Run:
``make t7-phase`` (about 2 minutes on 2 CPU cores).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)


import stickjax as sj  # noqa: E402
from stickjax.analysis import leg_measures as lm  # noqa: E402
from stickjax.app.records import write_json  # noqa: E402
from stickjax.model.leg import LegCommands  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))
from calibrate_leg import AFTER_MS, ALPHA0_TARGET_DEG  # noqa: E402

SETTLE_MS = 2500.0  # simulated time after the command; α0 is the mean α of its last 500 ms
DELAYS_MS = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0)


BACKEND = "diffrax"  # the integrator of the committed record (it predates the lean loop)


def alpha0_after_command(model: sj.Leg, t_cmd_ms: float, backend: str = BACKEND) -> dict[str, float]:
    """α0 (mean α over the last 500 ms) and the drift per step after a sideward command."""
    tr = sj.simulate(model, LegCommands.sideward(t_cmd_ms), t1_ms=t_cmd_ms + SETTLE_MS, backend=backend)
    if not bool(tr.ok):
        return {"alpha0_deg": float("nan"), "drift_deg_per_step": float("nan"), "ok": False}
    m = lm.leg_metrics(lm.leg_arrays(model, tr), 2000.0, t_cmd_ms)
    return {"alpha0_deg": m["thc_stationary_deg"], "drift_deg_per_step": m["thc_drift_deg_per_step"], "ok": True}


def pr_cycle_ms(arrays: dict, after_ms: float) -> tuple[float, float]:
    """(start, end) of the first complete PR cycle after ``after_ms``: protractor burst onset to
    the next onset."""
    onsets, _ = lm.bursts_ms(arrays["t_ms"], arrays["protractor_mn_v_mv"])
    later = onsets[onsets > after_ms]
    if later.size < 2:
        raise RuntimeError("no complete PR cycle after the transient: is the leg stepping?")
    return float(later[0]), float(later[1])


def run(n_phases: int = 16) -> dict:
    model, _ = sj.load_params(ROOT / "configs" / "params" / "leg.toml", "leg")
    forward = sj.simulate(model, LegCommands.forward(), t1_ms=AFTER_MS + 1200.0, backend=BACKEND)
    arrays = lm.leg_arrays(model, forward)
    start, end = pr_cycle_ms(arrays, AFTER_MS - 600.0)
    named = lm.freeze_times_ms(arrays, AFTER_MS)
    period = end - start
    t0 = time.perf_counter()
    curve = []
    for k in range(n_phases):
        t_cmd = start + period * k / n_phases
        curve.append({"phase": k / n_phases, "command_ms": t_cmd, **alpha0_after_command(model, t_cmd)})
        print(f"phase {k / n_phases:5.3f}  α0 {curve[-1]['alpha0_deg']:6.1f}°", flush=True)
    named_rows = {}
    for name, t_cmd in named.items():
        phase = ((t_cmd - start) / period) % 1.0
        named_rows[name] = {
            "phase": phase,
            "command_ms": t_cmd,
            "target_deg": ALPHA0_TARGET_DEG[name],
            **alpha0_after_command(model, t_cmd),
        }
    delays = []
    for d in DELAYS_MS:
        t_cmd = lm.freeze_times_ms(arrays, AFTER_MS, delay_ms=d)["after_retractor_onset"]
        delays.append({"delay_ms": d, "command_ms": t_cmd, **alpha0_after_command(model, t_cmd)})
        print(f"delay {d:4.0f} ms  α0 {delays[-1]['alpha0_deg']:6.1f}°", flush=True)
    return {
        "study": "studies/t7_alpha0_phase.py",
        "params": "configs/params/leg.toml",
        "note": "the three named command times are calibration targets of the alpha map: calibrated to, not predicted",
        "pr_cycle_ms": [start, end],
        "period_ms": period,
        "curve": curve,
        "named_command_times": named_rows,
        "retractor_onset_delay": delays,
        "wall_time_s": time.perf_counter() - t0,
    }


def figure(record: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), constrained_layout=True)
    ax, bx = fig.subplots(1, 2)
    phase = [r["phase"] for r in record["curve"]]
    alpha = [r["alpha0_deg"] for r in record["curve"]]
    ax.plot(phase + [1.0], alpha + [alpha[0]], "o-", color="k", label="α0 after the command")
    for name, r in record["named_command_times"].items():
        ax.errorbar(r["phase"], r["target_deg"], yerr=5.0, fmt="s", color="tab:red", capsize=4)
        ax.plot(r["phase"], r["alpha0_deg"], "x", color="tab:red", ms=9)
        ax.annotate(
            name.replace("_", " "), (r["phase"], r["target_deg"]), textcoords="offset points", xytext=(4, 8), fontsize=7
        )
    ax.set_xlabel("command phase in the PR cycle (0 = protractor burst onset)")
    ax.set_ylabel("stationary ThC angle α0 (deg)")
    ax.set_title(
        "T7: α0 against the command's phase\n(red: the three calibration targets ± 5°, calibrated to)", fontsize=9
    )
    d = record["retractor_onset_delay"]
    bx.plot([r["delay_ms"] for r in d], [r["alpha0_deg"] for r in d], "o-", color="k")
    bx.axhspan(97.0, 107.0, color="tab:red", alpha=0.15, label="102 ± 5° (calibration target)")
    bx.axvline(20.0, color="tab:red", ls=":", label="delay used (20 ms)")
    bx.set_xlabel("delay after the retractor's first spike (ms)")
    bx.set_ylabel("α0 (deg)")
    bx.set_title('"just after retractor onset": α0 against the delay', fontsize=9)
    bx.legend(fontsize=7)
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--phases", type=int, default=16, help="command times over one PR cycle (at least 12)")
    parser.add_argument("--out", default=str(ROOT / "studies" / "results"), help="output folder")
    args = parser.parse_args(argv)
    if args.phases < 12:
        parser.error("T7 asks for at least 12 command times")
    record = run(args.phases)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "t7_alpha0_phase.json", record)  # with the git commit that made it
    figure(record, out / "t7_alpha0_phase.png")
    print(json.dumps({k: record[k] for k in ("named_command_times", "retractor_onset_delay")}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
