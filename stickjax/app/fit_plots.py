"""Figures of the fit jobs: a fit's traces, cycles and loss (:func:`fit_figures`) and the
cross-validation summary (:func:`cv_figure`). matplotlib is imported lazily (through
:func:`stickjax.app.plotting.figure_axes`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stickjax.app.plotting import figure_axes


def fit_figures(
    out_dir: str | Path,
    evaluations: list[tuple[str, dict, dict[str, np.ndarray], object]],
    loss_history: list[list[float | None]],
    best_start: int,
) -> list[str]:
    """The figures of a fit, one PNG each; returns the file names.

    * ``gamma_time.png``: model and recorded γ over time, one row per trial;
    * ``cycle.png``: phase-averaged cycle, model and recorded (mean and the 10–90 % band of
      the recorded steps), rise-aligned; held-out trial-legs also show the null prediction;
    * ``touchdown_cycle.png`` (the leg, where the trial-leg has a gait file): the mean cycle
      from touchdown, model and recorded, with lift-off and flexion onset marked (T10b);
    * ``loss.png``: loss per start over the optimiser steps (log scale).

    Args:
        evaluations: ``(role, metrics, arrays, trial)`` per trial-leg, from
            :func:`stickjax.fit.heldout.trial_metrics` (``role`` is "fit" or "held out").
    """
    out = Path(out_dir)
    names = []

    n = len(evaluations)
    fig, axes = figure_axes(n, 1, figsize=(9, 2.6 * n), squeeze=False, constrained_layout=True)
    for ax, (role, metrics, arrays, trial) in zip(axes[:, 0], evaluations):
        t_rec = trial.t_ms / 1000.0
        ax.plot(t_rec, trial.gamma_deg, color="k", lw=0.9, label=f"recorded {trial.label}")
        if trial.stance is not None:
            ax.fill_between(
                t_rec, 0, 1, where=trial.stance, color="0.85", transform=ax.get_xaxis_transform(), lw=0, label="stance"
            )
        tm = arrays["model_t_ms"]
        tm = (tm - tm[0]) / 1000.0
        show = tm <= t_rec[-1]
        ax.plot(
            tm[show], arrays["model_gamma_deg"][show], color="tab:red", lw=0.9, label="model (steady state, own phase)"
        )
        if "model_stance" in arrays:  # the leg's stance, a strip along the bottom
            ax.fill_between(
                tm[show], 0, 0.06, where=arrays["model_stance"][show].astype(bool), color="tab:red", alpha=0.35,
                transform=ax.get_xaxis_transform(), lw=0, label="model stance",
            )  # fmt: skip
        ax.set_ylabel("γ (deg)")
        err = metrics.get("fti_range_error_deg")
        per = metrics.get("period_error_frac")
        ax.set_title(
            f"{role}: {trial.label} — range error {err if err is None else round(err, 1)}°, "
            f"period error {per if per is None else round(100 * per, 1)} %",
            fontsize=9,
        )
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.savefig(out / "gamma_time.png", dpi=110)
    names.append("gamma_time.png")

    fig, axes = figure_axes(1, n, figsize=(4.2 * n, 3.4), squeeze=False, constrained_layout=True)
    for ax, (role, _, arrays, trial) in zip(axes[0], evaluations):
        rec = arrays["recorded_cycle_deg"]
        ph = np.arange(rec.size) / rec.size
        ax.fill_between(
            ph,
            arrays["recorded_cycle_lo_deg"],
            arrays["recorded_cycle_hi_deg"],
            color="0.8",
            lw=0,
            label="recorded steps (10–90 %)",
        )
        ax.plot(ph, rec, color="k", label="recorded mean")
        if "model_cycle_deg" in arrays:
            ax.plot(ph, arrays["model_cycle_deg"], color="tab:red", label="model")
        if "null_cycle_deg" in arrays:
            ax.plot(ph, arrays["null_cycle_deg"], color="tab:blue", ls="--", label="null (pooled training)")
        ax.set_xlabel("phase (0 = mid-rise of γ)")
        ax.set_ylabel("γ (deg)")
        ax.set_title(f"{role}: {trial.label}", fontsize=9)
        ax.legend(fontsize=7)
    fig.savefig(out / "cycle.png", dpi=110)
    names.append("cycle.png")

    staged = [e for e in evaluations if "model_stance" in e[2] and e[3].stance is not None]  # type: ignore[attr-defined]
    if staged:
        names.append(_touchdown_cycles(out / "touchdown_cycle.png", staged))

    fig, ax = figure_axes(figsize=(6, 3.6), constrained_layout=True)
    hist = np.asarray([[np.nan if v is None else v for v in row] for row in loss_history], float)
    for i in range(hist.shape[1] if hist.ndim == 2 else 0):
        ax.plot(
            np.arange(1, hist.shape[0] + 1),
            hist[:, i],
            lw=1.6 if i == best_start else 0.8,
            label=f"start {i}" + (" (best)" if i == best_start else ""),
        )
    ax.set_yscale("log")
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("loss")
    ax.legend(fontsize=7)
    fig.savefig(out / "loss.png", dpi=110)
    names.append("loss.png")
    return names


def waterfall_figure(folder: Path, record: dict) -> str:
    """``waterfall.png``: the least-squares starts' final losses, sorted, converged starts
    filled and the others open (as Data2Dynamics and pyPESTO draw them)."""
    loss = np.asarray([np.nan if v is None else v for v in record["final_loss"]], float)
    flags = np.asarray(record["exit_flags"])
    order = np.argsort(np.where(np.isfinite(loss), loss, np.inf), kind="stable")
    fig, ax = figure_axes(figsize=(5.5, 3.4), constrained_layout=True)
    rank = np.arange(1, loss.size + 1)
    done = flags[order] == "converged"
    ax.plot(rank, loss[order], color="0.6", lw=0.8)
    ax.plot(rank[done], loss[order][done], "o", color="C0", label="converged")
    ax.plot(
        rank[~done],
        loss[order][~done],
        "o",
        mfc="none",
        color="C3",
        label="not converged (stalled, step budget or non-finite)",
    )
    if np.any(np.isfinite(loss)) and np.nanmin(loss) > 0:
        ax.set_yscale("log")
    ax.set_xlabel("start, by final loss")
    ax.set_ylabel("final loss (NLL + priors)")
    ax.set_title(
        f"{record['best_found_by']} of {loss.size} starts within {record['best_found_within']:g} of the best",
        fontsize=9,
    )
    ax.legend(fontsize=7)
    fig.savefig(folder / "waterfall.png", dpi=110)
    return "waterfall.png"


def profile_figure(path: Path, record: dict) -> str:
    """The profile likelihoods of ``record`` (a fit job's ``profile``, :mod:`stickjax.fit.profile`):
    per value the loss rise against ``z`` (steps from the optimum), the Laplace parabola ``z²/2``
    dashed, the 90 % threshold red, points that did not converge crossed. Written to ``path``."""
    values = record["values"]
    cols = min(3, len(values))
    rows = -(-len(values) // cols)
    fig, axes = figure_axes(rows, cols, figsize=(4.2 * cols, 3.4 * rows), constrained_layout=True, squeeze=False)
    for ax in axes.ravel()[len(values) :]:
        ax.set_visible(False)
    for ax, (name, prof) in zip(axes.ravel(), values.items()):
        pts = [r for r in prof["points"] if r["profile_rise"] is not None]
        z, rise = (np.asarray(v) for v in zip(*sorted([(0.0, 0.0)] + [(r["z"], r["profile_rise"]) for r in pts])))
        zz = np.linspace(min(z.min(), -1.0), max(z.max(), 1.0), 100)
        ax.plot(zz, 0.5 * zz**2, "k--", lw=1, label="Laplace z²/2")
        ax.plot(z, rise, "o-", label="profile (others re-optimised)")
        stopped = [r for r in pts if r["exit_flag"] != "converged"]
        if stopped:
            ax.plot([r["z"] for r in stopped], [r["profile_rise"] for r in stopped], "rx", ms=9, label="not converged")
        ax.axhline(record["threshold_rise_90"], color="tab:red", lw=0.8, label="90 % threshold")
        ax.set_xlabel(f"z (steps of {prof['step_free']:.3g} in free coordinates, {prof['step_from']})")
        ax.set_ylabel("loss rise above the optimum")
        ax.set_title(name, fontsize=9)
    axes.ravel()[0].legend(fontsize=7)
    fig.savefig(path, dpi=110)
    return Path(path).name


def _touchdown_cycles(path: Path, evaluations: list) -> str:
    """T10b's figure: the mean γ cycle from touchdown (phase 0) to the next, model and
    recorded, with each one's duty factor (end of stance) and flexion onset marked."""
    from stickjax.analysis.steps import gait_phases, phase_average, segment_steps, stance_steps

    n = len(evaluations)
    fig, axes = figure_axes(1, n, figsize=(4.2 * n, 3.4), squeeze=False, constrained_layout=True)
    for ax, (role, _, arrays, trial) in zip(axes[0], evaluations):
        runs = (
            ("recorded", "k", trial.t_ms, trial.gamma_deg, trial.stance),
            ("model", "tab:red", arrays["model_t_ms"], arrays["model_gamma_deg"], arrays["model_stance"].astype(bool)),
        )
        for label, color, t, g, stance in runs:
            steps = stance_steps(t, g, stance)
            if not len(steps):
                continue
            ph, mean, _ = phase_average(t, g, steps)
            phases = gait_phases(segment_steps(t, g, stance))
            ax.plot(ph, mean, color=color, label=f"{label} ({len(steps)} steps)")
            ax.axvline(phases["duty_factor"], color=color, ls=":", lw=1)
            ax.axvline(phases["flexion_onset_phase"], color=color, ls="--", lw=1)
        ax.set_xlabel("phase from touchdown (dotted: lift-off; dashed: flexion onset)", fontsize=8)
        ax.set_ylabel("γ (deg)")
        ax.set_title(f"{role}: {trial.label}", fontsize=9)
        ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)
    return path.name


def cv_figure(path: str | Path, rows: list[dict]) -> str:
    """``cv.png``: per held-out trial-leg, the model's T10 errors beside the null's and the
    split-half ceiling (range at the worse end, flexing fraction, waveform RMSE)."""
    panels = (
        ("γ range error, worse end (°)", "fti_range", 5.0),
        ("flexing fraction error", "flexing_fraction", 0.05),
        ("waveform RMSE (°)", "waveform", None),
    )
    fig, axes = figure_axes(1, 3, figsize=(13, 3.8), constrained_layout=True)
    x = np.arange(len(rows))
    labels = [r["held_out"].replace("Animal12_110415_", "") for r in rows]
    for ax, (title, key, tol) in zip(axes, panels):
        if key == "fti_range":
            model = [max(abs(r["fti_min_error_deg"] or np.nan), abs(r["fti_max_error_deg"] or np.nan)) for r in rows]
        else:
            model = [r[f"{key}_error" if key != "waveform" else "waveform_rmse_deg"] for r in rows]
        null = [
            r[
                f"null_{key}_error_deg"
                if key == "fti_range"
                else (f"null_{key}_error" if key != "waveform" else "null_waveform_rmse_deg")
            ]
            for r in rows
        ]
        ceiling = [
            r[
                f"ceiling_{key}_error_deg"
                if key == "fti_range"
                else (f"ceiling_{key}_error" if key != "waveform" else "ceiling_waveform_rmse_deg")
            ]
            for r in rows
        ]
        vals = [np.asarray([np.nan if v is None else v for v in col], float) for col in (model, null, ceiling)]
        for k, (v, name, color) in enumerate(
            zip(
                vals,
                ("model (refit drive)", "null (pooled training)", "split-half ceiling"),
                ("tab:red", "tab:blue", "0.6"),
            )
        ):
            ax.bar(x + (k - 1) * 0.27, v, width=0.27, color=color, label=name)
        if tol is not None:
            ax.axhline(tol, color="k", ls=":", lw=1, label="T10 tolerance")
        if key == "waveform":
            train = np.asarray([r["train_waveform_rmse_deg"] for r in rows], float)
            ax.scatter(x, 1.5 * train, marker="_", s=300, color="k", label="1.5 × train RMSE", zorder=3)
        ax.set_xticks(x, labels, rotation=20, fontsize=8)
        ax.set_title(title, fontsize=9)
    axes[0].legend(fontsize=7)
    axes[2].legend(fontsize=7)
    fig.savefig(path, dpi=110)
    return Path(path).name


def uncertainty_figures(folder: Path, record: dict, priors: dict[str, float], start: dict[str, float]) -> list[str]:
    """``identifiability.png`` (the Hessian's spectrum, stiff and sloppy directions named) and
    ``posterior.png`` (each prior'd value's Laplace interval against its prior, and the pair
    plots of the three strongest correlations). Returns the file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    from stickjax.fit.uncertainty import Z90, strongest_pairs

    spec = record["identifiability"]["spectrum"]
    lam = np.asarray([d["eigenvalue"] for d in spec])
    fig, ax = plt.subplots(figsize=(9, 5.5))
    fig.subplots_adjust(bottom=0.28)
    ax.semilogy(np.arange(1, lam.size + 1), np.where(lam > 0, lam, np.nan), "o-", color="k")
    ax.set_xlabel("direction (stiffest first)")
    which = "Hessian" if record["covariance_from"] == "hessian" else "Gauss–Newton matrix"
    ax.set_ylabel(f"eigenvalue of the {which}\n(1/σ² along the direction)")
    ax.set_title(f"identifiability: {which} at the optimum, free coordinates", fontsize=9)
    lines = [f"stiffest {k + 1}: {spec[k]['direction']}" for k in range(min(2, lam.size))]
    lines += [f"sloppiest {lam.size - k}: {spec[-1 - k]['direction']}" for k in range(min(2, lam.size))]
    fig.text(0.01, 0.02, "\n".join(lines), fontsize=5.5, family="monospace", va="bottom")
    fig.savefig(folder / "identifiability.png", dpi=120)
    plt.close(fig)

    pairs = strongest_pairs(record, 3)
    names = record["names"]
    fig, axes = plt.subplots(1, 1 + len(pairs), figsize=(4 * (1 + len(pairs)), 4), constrained_layout=True)
    ax = axes[0]
    for i, (p, sd) in enumerate(priors.items()):
        v = record["values"][p]
        c = np.log(start[p])
        ax.errorbar(i - 0.1, c, yerr=Z90 * sd, fmt="s", color="0.6", label="prior (90 %)" if i == 0 else None)
        z = np.log(v["value"])
        ax.errorbar(i + 0.1, z, yerr=Z90 * v["se_free"], fmt="o", color="k", label="Laplace (90 %)" if i == 0 else None)
    ax.set_xticks(range(len(priors)), [p.split(".")[-1] for p in priors], rotation=60, fontsize=7)
    ax.set_ylabel("ln value")
    ax.legend(fontsize=7)
    cov_se = {n: record["values"][n]["se_free"] for n in names}
    corr = np.asarray(record["correlation"])
    for ax, (a, b, r) in zip(axes[1:], pairs):
        i, j = names.index(a), names.index(b)
        sa, sb = cov_se[a], cov_se[b]
        cov = np.asarray([[sa**2, r * sa * sb], [r * sa * sb, sb**2]])
        w, vec = np.linalg.eigh(cov)
        angle = np.degrees(np.arctan2(vec[1, 1], vec[0, 1]))
        k = np.sqrt(4.605)  # the 90 % contour of a 2-D normal
        ax.add_patch(Ellipse((0, 0), 2 * k * np.sqrt(w[1]), 2 * k * np.sqrt(w[0]), angle=angle, fill=False))
        lim = 1.2 * k * max(sa, sb)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel(f"Δ free {a.split('.')[-1]}", fontsize=7)
        ax.set_ylabel(f"Δ free {b.split('.')[-1]}", fontsize=7)
        ax.set_title(f"correlation {corr[i, j]:+.2f}", fontsize=8)
    fig.savefig(folder / "posterior.png", dpi=120)
    plt.close(fig)
    return ["identifiability.png", "posterior.png"]
