"""The fit job behind ``stickjax fit`` (:func:`run_fit`, exported by :mod:`stickjax.app.jobs`):
data, fallback to a synthetic reference, fit, evaluation of every trial."""

from __future__ import annotations

import dataclasses
import datetime
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from stickjax.analysis.evaluation import evaluate_trial
from stickjax.app.records import versions, write_json
from stickjax.fit.fit import FitResult, fit, targets_from_trial
from stickjax.fit.param_paths import Subject, get_values, set_values
from stickjax.io.errors import DataError
from stickjax.io.job_files import FitJob
from stickjax.io.params import params_to_toml
from stickjax.io.recordings import DATASET, RecordedTrial, data_root, load_trial, synthetic_trial
from stickjax.solve.simulate import simulate


def data_available(root: str | Path | None) -> bool:
    """Whether the recorded data set exists under the data root."""
    return (data_root(root) / DATASET / "csv").is_dir()


def synthetic_reference(job: FitJob, model, commands) -> tuple[list[RecordedTrial], dict[str, Any]]:
    """Model-generated stand-ins for the job's trials.

    The "true" parameters are the start values times ``[synthetic] truth_factors``; two runs of
    different length (fit and held-out), with Gaussian noise ``noise_deg``, sampled at 200 Hz.
    Returns the trials and the true values (path → value).
    """
    syn = job.synthetic
    subject = Subject(model, commands)
    start = get_values(subject, list(job.trained))
    truth = {p: start[p] * syn["truth_factors"].get(p, 1.0) for p in job.trained}
    true_subject = set_values(subject, truth)
    transient = job.options.run.transient_ms
    traj = simulate(true_subject.model, true_subject.commands, t1_ms=transient + 2 * syn["duration_ms"], save_dt_ms=1.0)
    if not bool(traj.ok):
        raise RuntimeError("the synthetic reference run failed; change [synthetic] truth_factors")
    t, g = np.asarray(traj.ts_ms), np.asarray(traj.fti_deg)
    half = transient + syn["duration_ms"]
    first = (t >= transient) & (t <= half)
    second = t >= half
    trials = [
        synthetic_trial(t[first], g[first], name="synthetic_fit", noise_deg=syn["noise_deg"], seed=syn["seed"]),
        synthetic_trial(
            t[second], g[second], name="synthetic_heldout", noise_deg=syn["noise_deg"], seed=syn["seed"] + 1
        ),
    ]
    return trials, {p: np.asarray(v).tolist() for p, v in truth.items()}


@dataclasses.dataclass
class FitRecord:
    """A finished fit: ``record`` is ``fit.json``; ``result`` the :class:`~stickjax.FitResult`;
    ``evaluations`` ``(role, metrics, arrays, trial)`` per fitted and held-out trial;
    ``provenance`` that of the start parameter file with the fitted values marked
    ``fitted: <trials>``."""

    job: FitJob
    record: dict[str, Any]
    result: FitResult
    evaluations: list[tuple[str, dict, dict, RecordedTrial]]
    provenance: dict[str, str]

    def write(self, folder: Path, figures: bool = True) -> None:
        """``params.fitted.toml``, the figures and ``fit.json`` into ``folder``."""
        rec = self.record
        header = (
            f"FE parameters fitted by `stickjax fit {self.job.path}` to {', '.join(rec['fit_trials'])}"
            + (" (SYNTHETIC reference)" if rec["synthetic"] else "")
            + f".\nCommands (not part of this file): {rec['commands']}"
        )
        (folder / "params.fitted.toml").write_text(params_to_toml(self.result.subject.model, self.provenance, header))
        if figures:
            from stickjax.app.plotting import fit_figures

            rec["figures"] = fit_figures(folder, self.evaluations, self.result.loss_history, self.result.best_start)
        write_json(folder / "fit.json", rec)


def run_fit(
    job: FitJob,
    *,
    data: str | Path | None = None,
    synthetic_if_missing: bool = False,
    checkpoint: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> FitRecord:
    """Run a fit job.

    ``data`` overrides the job's data root. When the data set is absent,
    ``synthetic_if_missing`` fits a model-generated reference instead (labelled ``synthetic``
    everywhere); otherwise :class:`~stickjax.io.errors.DataError` is raised. ``checkpoint`` and
    ``resume`` are those of :func:`stickjax.fit`.
    """
    root = data if data is not None else job.data_root
    model, provenance = job.load_model()
    commands = job.build_commands()
    truth = None
    if data_available(root):
        fit_trials = [load_trial(n, job.leg, root=root) for n in job.fit_trials]
        held_out = [load_trial(n, job.leg, root=root) for n in job.evaluate_trials]
        source = f"recorded: {data_root(root) / DATASET}"
    elif synthetic_if_missing:
        log(
            f"stickjax: recorded data not found under {data_root(root)} (set STICKJAX_DATA or --data); "
            "fitting a SYNTHETIC reference generated by the model instead"
        )
        trials, truth = synthetic_reference(job, model, commands)
        fit_trials, held_out = trials[:1], trials[1:]
        source = "synthetic: model-generated reference (no recorded data)"
    else:
        raise DataError(
            f"recorded data not found: {data_root(root) / DATASET / 'csv'} does not exist "
            "(set STICKJAX_DATA, pass --data, or use --synthetic-if-missing)"
        )
    targets = [targets_from_trial(t, job.n_bins, job.step_threshold_deg) for t in fit_trials]
    labels = [t.label for t in fit_trials]
    log(f"stickjax: fitting {len(job.trained)} parameters to {', '.join(labels)} ({job.options.n_starts} starts)")
    result = fit(
        model,
        commands,
        targets,
        trained=job.trained,
        options=job.options,
        trial_labels=labels,
        checkpoint=checkpoint,
        resume=resume,
        progress=progress,
        log=None if progress else log,  # without a progress bar, one line per step
    )
    fitted = result.subject
    provenance = {**provenance, **{p: v for p, v in result.provenance.items() if not p.startswith("commands.")}}
    evaluations = []
    for role, trials in (("fit", fit_trials), ("held out", held_out)):
        for trial in trials:
            metrics, arrays = evaluate_trial(
                fitted.model,
                fitted.commands,
                trial,
                transient_ms=job.options.run.transient_ms,
                threshold_deg=job.step_threshold_deg,
                rtol=job.options.run.rtol,
                atol=job.options.run.atol,
            )
            evaluations.append((role, {"role": role, **metrics}, arrays, trial))
    record = {
        "job": job.name,
        "date": datetime.date.today().isoformat(),
        "data_source": source,
        "synthetic": truth is not None,
        "synthetic_truth": truth,
        "leg": job.leg,
        "fit_trials": labels,
        "evaluate_trials": [t.label for t in held_out],
        **result.to_json(),
        "commands": {
            k: result.params[f"commands.{k}"] if f"commands.{k}" in result.params else v
            for k, v in job.commands.items()
        },
        "params_file": "params.fitted.toml",
        "metrics": {f"{m['role']}: {m['trial']}": m for _, m, _, _ in evaluations},
        "config": {"path": job.path, **job.resolved},
    }
    if truth is not None:
        record["recovery_error_frac"] = {p: _rel_err(result.params[p], truth[p]) for p in job.trained}
    record["versions"] = versions()
    return FitRecord(job, record, result, evaluations, provenance)


def _rel_err(fitted: Any, true: Any) -> Any:
    f, t = np.asarray(fitted, float), np.asarray(true, float).reshape(np.shape(fitted))
    e = np.abs(f - t) / np.abs(t)
    return float(e) if e.ndim == 0 else e.tolist()


def t10_summary(record: dict[str, Any]) -> dict[str, Any]:
    """Held-out T10 errors of a fit record (None when there is no held-out trial)."""
    held = [m for m in record["metrics"].values() if m["role"] == "held out"]
    if not held:
        return {}
    worst = {
        k: max((m[k] for m in held if m[k] is not None), default=math.nan)
        for k in ("fti_range_error_deg", "period_error_frac", "flexing_fraction_error")
    }
    return worst


__all__ = ["FitRecord", "data_available", "run_fit", "synthetic_reference", "t10_summary"]
