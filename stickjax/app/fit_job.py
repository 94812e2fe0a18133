"""The fit job behind ``stickjax fit`` (:func:`run_fit`, :func:`run_cv`) and the held-out
protocol behind ``stickjax evaluate --refit drive`` (:func:`predict_heldout`).

A fit job is a joint fit (:func:`stickjax.fit.joint.joint_fit`) over the trial-legs of
``[data] fit``; afterwards every fitted trial-leg is evaluated at its own drive level, and every
trial-leg of ``[data] evaluate`` is predicted: its drive level alone is refitted to its period,
and the T10 errors are reported beside the null prediction and the split-half ceiling.
"""

from __future__ import annotations

import dataclasses
import datetime
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from stickjax.analysis.trial_leg import TrialLegSummary
from stickjax.app.fit_laplace import fit_uncertainty, uncertainty_steps
from stickjax.app.records import git_state, versions, write_json
from stickjax.fit import pooling
from stickjax.fit.heldout import (
    evaluation_runs,
    leg_nulls,
    model_stance,
    null_errors,
    plain,
    pooled_null,
    split_half_ceiling,
    summary_of,
    t10_verdict,
    t10b_verdict,
    trial_metrics,
)
from stickjax.fit.joint import LEVEL, JointOptions, JointResult, joint_fit, refit_drive
from stickjax.fit.likelihood import trial_likelihood_data
from stickjax.fit.measurement import leg_measurement, leg_of, legs_of
from stickjax.fit.param_paths import Subject, get_values, set_values
from stickjax.io.errors import DataError
from stickjax.io.job_files import FitJob
from stickjax.io.params import params_to_toml
from stickjax.io.recordings import DATASET, RecordedTrial, data_root, load_trial, synthetic_trial
from stickjax.solve.simulate import simulate


def data_available(root: str | Path | None) -> bool:
    """Whether the recorded data set exists under the data root."""
    return (data_root(root) / DATASET / "csv").is_dir()


def synthetic_reference(job: FitJob, model) -> tuple[list[RecordedTrial], list[RecordedTrial], dict[str, Any]]:
    """Model-generated stand-ins for the job's trial-legs.

    The true shared values are the start values × ``[synthetic] truth_factors``; trial-leg ``i``
    runs at drive level ``levels_ns[i]`` (default evenly spaced in [0, 0.03] nS). Each gets a
    ``duration_ms`` run with Gaussian noise ``noise_deg``, sampled at 200 Hz and low-passed like
    the recordings. Held-out entries get levels beyond the fitted ones.
    """
    syn = job.synthetic
    subject = job.subject(model)
    shared = [p for p in job.spec.shared]
    start = get_values(subject, shared)
    truth = {p: start[p] * syn["truth_factors"].get(p, 1.0) for p in shared}
    true_subject = set_values(subject, truth)
    n_fit, n_eval = len(job.fit), len(job.evaluate)
    levels = list(syn["levels_ns"]) or np.linspace(0.0, 0.03, n_fit).tolist()
    extra = [0.015 + 0.005 * k for k in range(n_eval)]
    transient = job.options.run.transient_ms
    trials = []
    durations = list(syn.get("durations_ms") or [])
    if durations and len(durations) != n_fit + n_eval:
        raise DataError(
            f"synthetic.durations_ms has {len(durations)} entries; it needs one per trial-leg ({n_fit + n_eval})"
        )
    for i, (level, (name, leg)) in enumerate(zip(levels + extra, job.fit + job.evaluate)):
        s = set_values(true_subject, {LEVEL: level})
        length = durations[i] if durations else syn["duration_ms"]
        traj = simulate(s.model, s.effective_commands(), t1_ms=transient + length, save_dt_ms=1.0)
        if not bool(traj.ok):
            raise RuntimeError(f"the synthetic reference run {i} failed; change [synthetic]")
        t, g = np.asarray(traj.ts_ms), np.asarray(traj.fti_deg)
        stance = model_stance(s.model, traj.ys)  # the leg's stance flags (None for the FE system)
        keep = t >= transient
        trials.append(
            synthetic_trial(
                t[keep],
                g[keep],
                name=f"synthetic_{name}",
                leg=leg,
                noise_deg=syn["noise_deg"],
                seed=syn["seed"] + i,
                stance=None if stance is None else stance[keep],
            )
        )
    truth_record = {p: np.asarray(v).tolist() for p, v in truth.items()} | {"levels_ns": levels}
    return trials[:n_fit], trials[n_fit:], truth_record


def load_trial_legs(entries: list[tuple[str, str]], root) -> list[RecordedTrial]:
    """The recorded trial-legs ``(trial, leg)`` under the data root ``root``; a file that cannot
    be read names its entry (:class:`DataError`)."""
    out = []
    for name, leg in entries:
        try:
            out.append(load_trial(name, leg, root=root))
        except DataError as err:
            raise DataError(f"data: {name}:{leg}: {err}") from err
    return out


def likelihood_data(trials: Sequence[RecordedTrial | TrialLegSummary], options: JointOptions):
    """Each trial-leg's likelihood inputs (target, scales, phases) under ``options.likelihood``."""
    return [trial_likelihood_data(t, options.likelihood) for t in trials]


def predict_heldout(
    subject: Subject,
    level_constraint,
    trial: RecordedTrial | TrialLegSummary,
    options: JointOptions,
    train_waveform_rmse_deg: float,
    null: dict[str, Any],
    measurement: tuple[float, float] | None = None,
    all_legs_null: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """T10 on one held-out trial-leg: refit its drive level **to its period only**, everything
    else frozen; then its errors (on the recording's scale where the fit has a measurement
    model: its leg's ``(offset_deg, gain)``), the null's, the split-half ceiling and the verdict.
    A fit with per-leg values passes its leg's null and, reported beside it, ``all_legs_null``.
    The recording is segmented once (:func:`stickjax.fit.heldout.summary_of`)."""
    trial = summary_of(trial, options.likelihood)
    data = trial_likelihood_data(trial, options.likelihood)
    level, refit = refit_drive(subject, level_constraint, data, options)
    s = set_values(subject, {LEVEL: level})
    lk, run = options.likelihood, options.run
    metrics, arrays = trial_metrics(s.model, s.effective_commands(), trial, lk, run, measurement=measurement)
    metrics["measurement"] = None if measurement is None else dict(zip(("offset_deg", "gain"), measurement))
    metrics.update(null_errors(null, trial, options.likelihood))
    metrics["train_waveform_rmse_deg"] = train_waveform_rmse_deg
    metrics["noise_ceiling"] = split_half_ceiling(trial, options.likelihood)
    metrics["refit"] = refit
    metrics["drive_ns"] = np.asarray(s.drive.drives_ns()).tolist()  # type: ignore[union-attr]
    metrics["t10_met"] = t10_verdict(metrics, train_waveform_rmse_deg)
    metrics["t10b_met"] = t10b_verdict(metrics)
    metrics["null_trials"] = null["trials"]
    if all_legs_null is not None:
        beside = null_errors(all_legs_null, trial, options.likelihood)
        verdict = t10_verdict({**metrics, **beside}, train_waveform_rmse_deg)
        metrics["all_legs_null"] = {**beside, "trials": all_legs_null["trials"], "t10_met": verdict}
    arrays["null_cycle_deg"] = np.asarray(null["cycle_deg"])
    return plain(metrics), arrays


@dataclasses.dataclass
class FitRecord:
    """A finished fit: ``record`` is ``fit.json``; ``result`` the
    :class:`~stickjax.fit.joint_result.JointResult`; ``evaluations`` ``(role, metrics, arrays,
    trial)`` per fitted and held-out trial-leg; ``provenance`` that of the start parameter file
    with the fitted values marked ``fitted: …``."""

    job: FitJob
    record: dict[str, Any]
    result: JointResult
    evaluations: list[tuple[str, dict, dict, RecordedTrial]]
    provenance: dict[str, str]

    def write(self, folder: Path, figures: bool = True) -> None:
        """``params.fitted.toml``, the figures and ``fit.json`` into ``folder``."""
        rec = self.record
        header = (
            f"FE parameters fitted jointly by `stickjax fit {Path(self.job.path).name}` to "
            f"{', '.join(rec['fit_trials'])}"
            + (" (SYNTHETIC reference)" if rec["synthetic"] else "")
            + ".\nPer-trial drive levels and the drive line are in fit.json (not part of this file)."
        )
        (folder / "params.fitted.toml").write_text(params_to_toml(self.result.subject.model, self.provenance, header))
        if figures:
            from stickjax.app.fit_plots import fit_figures

            rec["figures"] = fit_figures(folder, self.evaluations, self.result.loss_history, self.result.best_start)
            starts = rec.get("least_squares") or rec.get("cmaes")
            if starts:
                from stickjax.app.fit_plots import waterfall_figure

                rec["figures"].append(waterfall_figure(folder, starts))
            if rec.get("profile"):
                from stickjax.app.fit_plots import profile_figure

                rec["figures"].append(profile_figure(folder / "profile.png", rec["profile"]))
            if rec.get("uncertainty") and "values" in rec["uncertainty"]:
                from stickjax.app.fit_plots import uncertainty_figures

                centres = {p: float(np.asarray(v["centre"])) for p, v in self.result.priors.items()}
                rec["figures"] += uncertainty_figures(folder, rec["uncertainty"], self.job.spec.priors, centres)
        write_json(folder / "fit.json", rec)


def run_fit(
    job: FitJob,
    *,
    data: str | Path | None = None,
    synthetic_if_missing: bool = False,
    checkpoint: str | Path | None = None,
    resume: bool = False,
    start_from: str | Path | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
    commit: dict[str, Any] | None = None,
) -> FitRecord:
    """Run a joint fit job, then evaluate every fitted and held-out trial-leg.

    ``data`` overrides the job's data root. When the data set is absent,
    ``synthetic_if_missing`` fits a model-generated reference instead (labelled ``synthetic``
    everywhere); otherwise :class:`~stickjax.io.errors.DataError` is raised. ``checkpoint`` and
    ``resume`` are those of :func:`stickjax.fit`. ``start_from`` names an earlier ``fit.json``
    whose shared values start this fit (those this job shares), and, when it fitted the same
    trial-legs, its drive levels too; the priors stay centred on the parameter file. ``commit``
    (default: the checkout now) is the git state the record names.
    """
    commit = commit or git_state()  # the code that runs: a long fit must not name a commit made meanwhile
    root = data if data is not None else job.data_root
    start, start_record = start_values(start_from, job) if start_from is not None else (None, {})
    model, provenance = job.load_model()
    truth = None
    if data_available(root):
        fit_trials, held_out = load_trial_legs(job.fit, root), load_trial_legs(job.evaluate, root)
        source = f"recorded: {DATASET}"
    elif synthetic_if_missing:
        log(
            f"stickjax: recorded data not found under {data_root(root)} (set STICKJAX_DATA or --data); "
            "fitting a SYNTHETIC reference generated by the model instead"
        )
        fit_trials, held_out, truth = synthetic_reference(job, model)
        source = "synthetic: model-generated reference (no recorded data)"
    else:
        raise DataError(
            f"recorded data not found: {data_root(root) / DATASET / 'csv'} does not exist "
            "(set STICKJAX_DATA, pass --data, or use --synthetic-if-missing)"
        )
    # each recording segmented and summarised once, for the likelihood, the metrics and the nulls
    fit_legs = [summary_of(t, job.options.likelihood) for t in fit_trials]
    held_legs = [summary_of(t, job.options.likelihood) for t in held_out]
    trial_data = likelihood_data(fit_legs, job.options)  # raises before any fitting
    legs = legs_of(trial_data)[0]
    for t in held_legs:
        trial_likelihood_data(t, job.options.likelihood)
        if (job.spec.per_leg or job.spec.pooled) and leg_of(t.label) not in legs:
            raise DataError(
                f"{t.label}: held out, but no trial-leg of its leg is fitted (fit.per_leg and fit.pooled are per leg)"
            )
    labels = [d.label for d in trial_data]
    n_free = len(job.spec.shared) + len(job.spec.per_trial) * len(labels) + len(job.spec.per_leg) * len(legs)
    n_free += len(job.spec.pooled) * len(legs) + 1 if job.spec.pooled else 0  # each leg's η, and σ
    log(f"stickjax: joint fit of {n_free} values to {len(labels)} trial-legs ({job.options.n_starts} starts)")
    # The same trial-legs as the earlier fit: their drive levels start where it ended, too.
    same = start_record.get("fit_trials") == labels and LEVEL in start_record.get("per_trial", {})
    result = joint_fit(
        job.subject(model),
        trial_data,
        job.spec,
        job.options,
        start=start,
        levels0=start_record["per_trial"][LEVEL] if same else None,
        checkpoint=checkpoint,
        resume=resume,
        progress=progress,
        log=None if progress else log,
    )
    provenance = {**provenance, **{p: v for p, v in result.provenance.items() if not p.startswith("drive.")}}
    uncertainty, profile = uncertainty_steps(job, result, trial_data, provenance, log, progress)
    evaluations = []
    lk, run = job.options.likelihood, job.options.run
    subjects = [result.trial_subject(i) for i in range(len(fit_trials))]
    # On an accelerator one run at a time is slow (22 trial-legs took minutes on an H200): run
    # them as one batch there. On the CPU one run each, as the committed records were made
    # (the batch agrees to the solver's tolerance, not bit for bit).
    gaits: list[Any] = [None] * len(subjects)
    if jax.default_backend() != "cpu" and not result.pooling:  # one model for all: not with per-leg mechanics
        gaits = evaluation_runs(result.subject.model, [s.effective_commands() for s in subjects], fit_legs, lk, run)
    for s, trial, leg, gait in zip(subjects, fit_trials, fit_legs, gaits):
        on_leg = leg_measurement(result.per_leg, trial.label)
        metrics, arrays = trial_metrics(s.model, s.effective_commands(), leg, lk, run, gait=gait, measurement=on_leg)
        evaluations.append(("fit", plain({"role": "fit", **metrics}), arrays, trial))
    rmse = [m["waveform_rmse_deg"] for _, m, _, _ in evaluations if m["waveform_rmse_deg"] is not None]
    train_rmse = float(np.mean(rmse)) if rmse else float("nan")
    null = pooled_null(fit_legs, lk)
    by_leg = leg_nulls(fit_legs, lk) if job.spec.per_leg or job.spec.pooled else None  # per leg: its leg's null
    for trial, held_leg in zip(held_out, held_legs):
        on_leg = leg_measurement(result.per_leg, trial.label)
        own, beside = (null, None) if by_leg is None else (by_leg[leg_of(trial.label)], null)
        metrics, arrays = predict_heldout(
            result.leg_subject(leg_of(trial.label)),
            job.level_constraint,
            held_leg,
            job.options,
            train_rmse,
            own,
            on_leg,
            beside,
        )
        if result.pooling:  # the leg's pooled mechanics it ran with
            metrics["pooled"] = pooling.leg_values(result.pooling, leg_of(trial.label))
        evaluations.append(("held out", {"role": "held out", **metrics}, arrays, trial))
    drive = result.subject.drive
    record = {
        "job": job.name,
        "kind": "joint fit",
        "date": datetime.date.today().isoformat(),
        "data_source": source,
        "synthetic": truth is not None,
        "synthetic_truth": truth,
        "fit_trials": labels,
        "evaluate_trials": [t.label for t in held_out],
        "started_from": None if start is None else {"fit_json": _shown(start_from), "shared": start},  # type: ignore[arg-type]
        **result.to_json(),
        "uncertainty": uncertainty,
        "profile": profile,
        "params_file": "params.fitted.toml",
        "train_waveform_rmse_deg": train_rmse,
        "heldout_protocol": {
            "system": job.system,
            "drive": {
                "origin_ns": np.asarray(drive.origin_ns).tolist(),  # type: ignore[union-attr]
                "angle_deg": float(drive.angle_deg),  # type: ignore[union-attr]
                "offset_ns": float(drive.offset_ns),  # type: ignore[union-attr]
            },
            "level_bounds_ns": [job.level_constraint.lower, job.level_constraint.upper],  # type: ignore[union-attr]
            "run": dataclasses.asdict(job.options.run),
            "likelihood": dataclasses.asdict(job.options.likelihood),
            "level_grid": job.options.level_grid,
            "train_waveform_rmse_deg": train_rmse,
            "null": null,
            "null_per_leg": by_leg,
        },
        "metrics": {f"{m['role']}: {m['trial']}": m for _, m, _, _ in evaluations},
        "config": {"path": Path(job.path).name, **job.resolved},
    }
    if truth is not None:
        signed = [p for p in job.spec.shared if p.startswith("drive.")]
        record["recovery_error_frac"] = {
            p: abs(float(result.shared[p]) - float(truth[p])) / abs(float(truth[p]))
            for p in job.spec.shared
            if p not in signed
        }
        record["recovery_error_abs"] = {p: abs(float(result.shared[p]) - float(truth[p])) for p in signed} | {
            "drive.level_ns": [abs(a - b) for a, b in zip(result.per_trial.get(LEVEL, []), truth["levels_ns"])]
        }
    record |= {"versions": versions(), **commit}
    return FitRecord(job, record, result, evaluations, provenance)


def _shown(path: str | Path | None) -> str:
    """A path as a record shows it: as given when relative, else its last two parts (no
    machine's absolute paths in a record)."""
    p = Path(str(path))
    return str(p) if not p.is_absolute() else str(Path(*p.parts[-2:]))


def start_values(path: str | Path, job: FitJob) -> tuple[dict[str, Any], dict[str, Any]]:
    """The shared values of an earlier joint ``fit.json`` that ``job`` also shares, and the
    record itself; :class:`~stickjax.io.errors.ConfigError` naming the file when it holds none."""
    import json

    from stickjax.io.errors import ConfigError

    try:
        record = json.loads(Path(path).read_text())
        shared = record["shared"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ConfigError(f"{path}: not a joint fit record with shared values ({err})") from err
    start = {p: v for p, v in shared.items() if p in job.spec.shared}
    if not start:
        raise ConfigError(f"{path}: shares none of this job's shared parameters")
    return start, record


__all__ = [
    "FitRecord",
    "data_available",
    "fit_uncertainty",
    "likelihood_data",
    "load_trial_legs",
    "predict_heldout",
    "run_fit",
    "synthetic_reference",
]
