"""Why the fits stop where they stop: the joint loss jumps where a motoneuron spike enters or
leaves the window (issue 32).

The loss of ``stickjax fit configs/fit_fti.toml`` (:func:`stickjax.fit.joint.joint_loss_function`)
is scanned along the steepest-descent direction from a fit's end point, in the free (log or
logit) coordinates the fit trains. At each point of the scan the study also counts, per
trial-leg, the flexor and extensor motoneuron spikes after the transient (upward crossings of
−20 mV on the saved 1 ms grid). Two motoneurons of the model spike (MODEL.md §3), and a spike
more or less in a burst moves the FTi angle by a finite amount, so the loss is piecewise smooth:
smooth between changes of a spike count, with a step at each.

The record lists every step of the scan whose loss change departs from the smooth trend by more
than ``--jump-factor`` times the scan's own noise (the median absolute deviation of the loss
changes), and whether a spike count changed across it. A second, log-spaced scan shows how far
the smooth descent reaches before a larger change of the gait takes over.

Writes ``studies/results/loss_jumps.json`` and ``loss_jumps.png``. Needs the recorded data
(``$STICKJAX_DATA``, default ``../shared/data``). Run: ``make loss-jumps`` (about 3 minutes on
2 CPU cores).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from stickjax.analysis.observables import upward_midpoint_crossings  # noqa: E402
from stickjax.app.records import git_state, versions, write_json  # noqa: E402
from stickjax.fit.joint import joint_loss_function  # noqa: E402
from stickjax.fit.likelihood import trial_likelihood_data  # noqa: E402
from stickjax.fit.param_paths import set_values  # noqa: E402
from stickjax.io.job_files import load_fit_job  # noqa: E402
from stickjax.io.recordings import load_trial  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPIKE_THRESHOLD_MV = -20.0


def end_point(record_path: Path) -> tuple[dict, dict]:
    """``(shared, per_trial)`` values of a fit record: a ``fit.json`` or a ``benchmarks/fit_lm.py``
    record (its first run)."""
    rec = json.loads(record_path.read_text())
    if "runs" in rec:
        rec = rec["runs"][0]
    return rec["shared"], rec["per_trial"]


def spike_count(v_mv: jax.Array, mask: jax.Array) -> jax.Array:
    """Upward crossings of −20 mV by a motoneuron's voltage among the masked samples."""
    keep = (mask[:-1] > 0) & (mask[1:] > 0)
    return jnp.sum(keep & (v_mv[:-1] < SPIKE_THRESHOLD_MV) & (v_mv[1:] >= SPIKE_THRESHOLD_MV))


def find_jumps(alpha: np.ndarray, loss: np.ndarray, factor: float) -> tuple[list[int], float, float]:
    """Indices ``i`` whose change ``loss[i+1] − loss[i]`` departs from the median change by more
    than ``factor`` × the changes' median absolute deviation; also that median change per unit
    of ``alpha`` (the smooth slope) and the deviation (the noise)."""
    d = np.diff(loss)
    med = float(np.median(d))
    mad = float(np.median(np.abs(d - med)))
    jumps = [int(i) for i in np.nonzero(np.abs(d - med) > factor * max(mad, 1e-12))[0]]
    return jumps, med / float(np.median(np.diff(alpha))), mad


def scan(job, subject, free, direction, alphas, loss_fn, labels):
    """Loss, its terms and the diagnostics per trial-leg at ``free + α·direction``."""
    o = job.options
    shared_c, per_c = job.spec.shared, job.spec.per_trial

    def diagnostics(f):
        shared = {p: c.from_free(f[p]) for p, c in shared_c.items()}
        per = {p: c.from_free(f[p]) for p, c in per_c.items()}
        base = set_values(subject, shared)

        def one(vals):
            traj = set_values(base, vals).run(o.run.for_gradients())
            mask = (traj.ts_ms >= o.run.transient_ms).astype(traj.ts_ms.dtype)
            _, _, lo, hi = upward_midpoint_crossings(traj.ts_ms, traj.fti_deg, mask)
            return jnp.stack(
                [
                    spike_count(traj.flexor_mn_v_mv, mask).astype(lo.dtype),
                    spike_count(traj.extensor_mn_v_mv, mask).astype(lo.dtype),
                    lo,
                    hi,
                ]
            )

        return jax.vmap(one)(per)

    def at(a):
        f = {p: free[p] + a * direction[p] for p in free}
        total, aux = loss_fn(f)
        return total, aux["terms"], diagnostics(f)

    total, terms, diag = jax.jit(jax.vmap(at))(jnp.asarray(alphas))
    diag = np.asarray(diag)
    return {
        "alpha": [float(a) for a in alphas],
        "loss": np.asarray(total).tolist(),
        "terms": {k: {lab: np.asarray(v)[:, i].tolist() for i, lab in enumerate(labels)} for k, v in terms.items()},
        "flexor_mn_spikes": {lab: diag[:, i, 0].astype(int).tolist() for i, lab in enumerate(labels)},
        "extensor_mn_spikes": {lab: diag[:, i, 1].astype(int).tolist() for i, lab in enumerate(labels)},
        "gamma_min_deg": {lab: diag[:, i, 2].tolist() for i, lab in enumerate(labels)},
        "gamma_max_deg": {lab: diag[:, i, 3].tolist() for i, lab in enumerate(labels)},
    }


def jump_table(fine: dict, factor: float) -> dict:
    """The jumps of the fine scan, each with the trial-legs whose spike counts changed across it."""
    alpha, loss = np.asarray(fine["alpha"]), np.asarray(fine["loss"])
    jumps, slope, noise = find_jumps(alpha, loss, factor)
    rows = []
    for i in jumps:
        changed = {}
        for kind in ("flexor_mn_spikes", "extensor_mn_spikes"):
            for lab, counts in fine[kind].items():
                if counts[i + 1] != counts[i]:
                    changed[f"{lab} {kind.split('_')[0]}"] = counts[i + 1] - counts[i]
        gmin = {lab: v[i + 1] - v[i] for lab, v in fine["gamma_min_deg"].items()}
        rows.append(
            {
                "alpha_from": float(alpha[i]),
                "alpha_to": float(alpha[i + 1]),
                "loss_change": float(loss[i + 1] - loss[i]),
                "spike_count_changes": changed,
                "largest_gamma_min_change_deg": max(gmin.values(), key=abs),
            }
        )
    n_spike = sum(bool(r["spike_count_changes"]) for r in rows)
    steps_with_spike = sum(
        any(c[i + 1] != c[i] for kind in ("flexor_mn_spikes", "extensor_mn_spikes") for c in fine[kind].values())
        for i in range(len(alpha) - 1)
    )
    return {
        "jump_factor": factor,
        "smooth_slope_per_unit_alpha": slope,
        "noise_loss_change_mad": noise,
        "jumps": rows,
        "n_jumps": len(rows),
        "n_jumps_with_spike_count_change": n_spike,
        "n_steps_with_spike_count_change": int(steps_with_spike),
        "n_steps": len(alpha) - 1,
    }


def draw(record: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fine = record["fine_scan"]
    a = np.asarray(fine["alpha"])
    loss = np.asarray(fine["loss"])
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True, constrained_layout=True)
    ax0.plot(a, loss - loss[0], "o-", ms=3, color="k", label="loss − loss at the end point")
    ax0.plot(a, record["gradient_norm"] * -a, "--", color="tab:blue", label="−|∇| · α (the gradient's prediction)")
    for row in record["jumps"]["jumps"]:
        ax0.axvspan(row["alpha_from"], row["alpha_to"], color="tab:red", alpha=0.15, lw=0)
    ax0.set_ylabel("Δ loss")
    ax0.legend(loc="upper left", fontsize=8)
    ax0.set_title("The joint loss along steepest descent from the fit's end point (shaded: jumps)", fontsize=9)
    for lab, counts in fine["flexor_mn_spikes"].items():
        c = np.asarray(counts)
        ax1.step(a, c - c[0], where="post", label=f"{lab} flexor MN")
    for lab, counts in fine["extensor_mn_spikes"].items():
        c = np.asarray(counts)
        if np.any(c != c[0]):
            ax1.step(a, c - c[0], where="post", ls="--", label=f"{lab} extensor MN")
    ax1.set_xlabel("α: step along −∇/|∇| in free coordinates")
    ax1.set_ylabel("Δ spikes after the transient")
    ax1.legend(loc="upper left", fontsize=7)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "fit_fti.toml"))
    ap.add_argument("--record", default=str(ROOT / "benchmarks" / "results" / "fit_lm_cpu_tol1e-8.json"))
    ap.add_argument("--set", action="append", default=[], help="key=value overrides of the job file")
    ap.add_argument("--alpha-max", type=float, default=4e-4)
    ap.add_argument("--points", type=int, default=41)
    ap.add_argument("--jump-factor", type=float, default=10.0)
    ap.add_argument("--out", default=str(ROOT / "studies" / "results" / "loss_jumps.json"))
    args = ap.parse_args(argv)
    commit = git_state(ROOT)
    t0 = time.perf_counter()
    job = load_fit_job(args.config, args.set)
    try:
        trials = [load_trial(name, leg, root=job.data_root) for name, leg in job.fit]
    except Exception as err:  # noqa: BLE001 - any missing or unreadable trial stops the study
        print(f"loss_jumps: needs the recorded data ({err})", file=sys.stderr)
        return 2
    data = [trial_likelihood_data(t, job.options.likelihood) for t in trials]
    labels = [d.label for d in data]
    model, _ = job.load_model()
    subject = job.subject(model)
    loss_fn, _, _ = joint_loss_function(subject, data, job.spec, job.options)
    shared, per_trial = end_point(Path(args.record))
    free = {p: jnp.asarray(c.to_free(jnp.asarray(shared[p]))) for p, c in job.spec.shared.items()}
    free |= {p: jnp.asarray(c.to_free(jnp.asarray(per_trial[p]))) for p, c in job.spec.per_trial.items()}
    (loss0, _), grad = jax.value_and_grad(loss_fn, has_aux=True)(free)
    gnorm = float(jnp.sqrt(sum(jnp.sum(jnp.square(g)) for g in jax.tree.leaves(grad))))
    direction = jax.tree.map(lambda g: -g / gnorm, grad)
    print(f"loss_jumps: loss {float(loss0):.4f}, gradient norm {gnorm:.1f} at the end point", flush=True)
    fine_alpha = np.linspace(0.0, args.alpha_max, args.points)
    wide_alpha = np.concatenate([[0.0], np.logspace(-6, -1, 11)])
    fine = scan(job, subject, free, direction, fine_alpha, loss_fn, labels)
    wide = scan(job, subject, free, direction, wide_alpha, loss_fn, labels)
    jumps = jump_table(fine, args.jump_factor)
    record = {
        "study": "loss_jumps",
        "config": Path(args.config).name,
        "overrides": args.set,
        "end_point_from": Path(args.record).relative_to(ROOT).as_posix()
        if Path(args.record).resolve().is_relative_to(ROOT)
        else Path(args.record).name,
        "trial_legs": labels,
        "loss_at_end_point": float(loss0),
        "gradient_norm": gnorm,
        "gradient": {p: np.asarray(g).tolist() for p, g in grad.items()},
        "spike_threshold_mv": SPIKE_THRESHOLD_MV,
        "jumps": jumps,
        "fine_scan": fine,
        "wide_scan": wide,
        "wall_s": time.perf_counter() - t0,
        "versions": versions(),
        **commit,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, record)
    draw(record, out.with_suffix(".png"))
    print(
        f"loss_jumps: {jumps['n_jumps']} jumps in {jumps['n_steps']} steps of the fine scan, "
        f"{jumps['n_jumps_with_spike_count_change']} of them where a motoneuron spike count changed; "
        f"smooth slope {jumps['smooth_slope_per_unit_alpha']:.1f}, noise {jumps['noise_loss_change_mad']:.2e} → {out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
