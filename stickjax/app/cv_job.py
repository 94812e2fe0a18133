"""Leave-one-trial-out cross-validation of a joint fit (``stickjax fit CONFIG --cv``).

Each trial-leg of ``[data] fit`` is held out in turn: the others are fitted jointly, and the
held-out one is predicted by the T10 protocol (:func:`stickjax.app.fit_job.predict_heldout`).
The record is one row per held-out trial-leg — the model's errors, the null's, the split-half
ceiling and each T10 clause — written as ``cv.json``, ``cv.csv``, ``cv.md`` and ``cv.png``, with
each fold's own fit record in ``fold_<i>/``.
"""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

from stickjax.app.fit_job import run_fit
from stickjax.app.records import git_state, versions, write_json
from stickjax.io.job_files import FitJob

COLUMNS = (
    "held_out",
    "fti_min_error_deg",
    "fti_max_error_deg",
    "null_fti_range_error_deg",
    "flexing_fraction_error",
    "null_flexing_fraction_error",
    "waveform_rmse_deg",
    "train_waveform_rmse_deg",
    "null_waveform_rmse_deg",
    "ceiling_waveform_rmse_deg",
    "period_error_frac",
    "t10_met",
)
#: T10b's columns, filled where the model is the leg and the trial-leg has a gait file.
T10B_COLUMNS = (
    "flexion_onset_phase_error",
    "null_flexion_onset_phase_error",
    "duty_factor_error",
    "null_duty_factor_error",
    "t10b_met",
)


def _row(label: str, m: dict[str, Any]) -> dict[str, Any]:
    return {
        "held_out": label,
        **{k: m.get(k) for k in COLUMNS[1:-2] if k != "ceiling_waveform_rmse_deg"},
        "ceiling_waveform_rmse_deg": m["noise_ceiling"]["waveform_rmse_deg"],
        "ceiling_fti_range_error_deg": m["noise_ceiling"]["fti_range_error_deg"],
        "ceiling_flexing_fraction_error": m["noise_ceiling"]["flexing_fraction_error"],
        "period_error_frac": m.get("period_error_frac"),
        "t10_met": m["t10_met"]["all"],
        "t10_clauses": m["t10_met"],
        "null_trials": m.get("null_trials"),
        "t10_met_all_legs_null": (m.get("all_legs_null") or {}).get("t10_met", {}).get("all"),
        **{k: m.get(k) for k in T10B_COLUMNS[:-1]},
        "t10b_met": None if m.get("t10b_met") is None else m["t10b_met"]["all"],
        "t10b_clauses": m.get("t10b_met"),
    }


@dataclasses.dataclass
class CVRecord:
    """Cross-validation: ``rows`` (one per held-out trial-leg); each fold's fit record is
    already written to ``fold_<i>/`` of the output folder by :func:`run_cv`."""

    job: FitJob
    rows: list[dict[str, Any]]

    def write(self, folder: Path, figures: bool = True) -> None:
        with (folder / "cv.csv").open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(COLUMNS) + list(T10B_COLUMNS), extrasaction="ignore")
            w.writeheader()
            w.writerows(self.rows)
        (folder / "cv.md").write_text(markdown_table(self.rows))
        record = {
            "job": self.job.name,
            "kind": "leave-one-trial-out cross-validation",
            "trials": [f"{n}:{leg}" for n, leg in self.job.fit],
            "rows": self.rows,
            "folds": [f"fold_{i}" for i in range(len(self.rows))],
            "versions": versions(),
        }
        if figures:
            from stickjax.app.fit_plots import cv_figure

            record["figures"] = [cv_figure(folder / "cv.png", self.rows)]
        write_json(folder / "cv.json", record | folds_commit(folder, len(self.rows)))


def folds_commit(folder: Path, n: int) -> dict[str, Any]:
    """The commit that made the CV: its folds' (each fold's record names the commit checked out
    when its fit started, so a long CV does not name one made while it ran), with every fold's
    beside it; ``"mixed"`` where they differ."""
    import json

    states = [json.loads((folder / f"fold_{i}" / "fit.json").read_text()) for i in range(n)]
    commits = [s.get("git_commit") for s in states]
    return {
        "git_commit": commits[0] if len(set(commits)) == 1 else "mixed",
        "git_dirty": any(bool(s.get("git_dirty")) for s in states),
        "fold_commits": commits,
    }


def _f(x: Any, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The CV table as Markdown: model / null / ceiling for each T10 error."""
    head = (
        "| held out | γ min err (°) | γ max err (°) | null range err (°) | flexing err | null flexing err | "
        "waveform RMSE (°) | train RMSE (°) | null RMSE (°) | ceiling RMSE (°) | period err | T10 met |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    body = "".join(
        f"| {r['held_out']} | {_f(r['fti_min_error_deg'], 1)} | {_f(r['fti_max_error_deg'], 1)} | "
        f"{_f(r['null_fti_range_error_deg'], 1)} | {_f(r['flexing_fraction_error'], 3)} | "
        f"{_f(r['null_flexing_fraction_error'], 3)} | {_f(r['waveform_rmse_deg'], 1)} | "
        f"{_f(r['train_waveform_rmse_deg'], 1)} | {_f(r['null_waveform_rmse_deg'], 1)} | "
        f"{_f(r['ceiling_waveform_rmse_deg'], 1)} | {_f(r['period_error_frac'], 3)} | "
        f"{'yes' if r['t10_met'] else 'no'} |\n"
        for r in rows
    )
    if any(r.get("t10b_met") is not None for r in rows):
        head_b = (
            "\n| held out | flexion-onset phase err (cycles) | null | duty factor err | null | T10b met |\n"
            "|---|---|---|---|---|---|\n"
        )
        body_b = "".join(
            f"| {r['held_out']} | {_f(r.get('flexion_onset_phase_error'), 3)} | "
            f"{_f(r.get('null_flexion_onset_phase_error'), 3)} | {_f(r.get('duty_factor_error'), 3)} | "
            f"{_f(r.get('null_duty_factor_error'), 3)} | "
            f"{'—' if r.get('t10b_met') is None else 'yes' if r['t10b_met'] else 'no'} |\n"
            for r in rows
        )
        return head + body + head_b + body_b
    return head + body


def rebuild(job: FitJob, folder: Path, figures: bool = True) -> CVRecord:
    """The CV record of ``folder`` remade from its folds' ``fit.json`` (after a change of the
    table's columns, say): nothing is fitted again."""
    import json

    rows = []
    for i in range(len(job.fit)):
        record = json.loads((Path(folder) / f"fold_{i}" / "fit.json").read_text())
        (m,) = [m for m in record["metrics"].values() if m["role"] == "held out"]
        rows.append(_row(m["trial"], m))
    cv = CVRecord(job, rows)
    cv.write(Path(folder), figures=figures)
    return cv


def _fold(job: FitJob, i: int, folder: Path, data, progress: bool, figures: bool, commit) -> dict[str, Any]:
    """Fit fold ``i`` (trial-leg ``i`` held out), write it to ``folder/fold_i``, return its row.
    The fold names ``commit``, the CV's: a worker process imports the code when it starts, so a
    fold started later must not name a commit made meanwhile."""
    from stickjax.app.cli_common import enable_x64

    enable_x64()
    held = job.fit[i]
    rest = [e for e in job.fit if e != held]
    options = dataclasses.replace(job.options, profile=())  # a fold is judged by its prediction: no profiles
    fold = run_fit(
        dataclasses.replace(job, fit=rest, evaluate=[held], options=options), data=data, progress=progress,
        log=lambda s: None, commit=commit,
    )  # fmt: skip
    sub = folder / f"fold_{i}"
    sub.mkdir(parents=True, exist_ok=True)
    fold.write(sub, figures=figures)
    (m,) = [m for m in fold.record["metrics"].values() if m["role"] == "held out"]
    return _row(m["trial"], m)


def run_cv(
    job: FitJob,
    folder: Path,
    *,
    data: str | Path | None = None,
    workers: int = 1,
    figures: bool = True,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> CVRecord:
    """Hold out each trial-leg of ``job.fit`` in turn (the job's own ``evaluate`` list is not
    used), writing each fold's record to ``folder/fold_<i>``; ``workers`` > 1 runs the folds in
    that many processes."""
    if len(job.fit) < 2:
        raise ValueError(f"cross-validation needs at least 2 trial-legs in data.fit, got {len(job.fit)}")
    n = len(job.fit)
    commit = git_state()  # the code every fold runs, imported now
    if workers <= 1:
        rows = []
        for i, (name, leg) in enumerate(job.fit):
            log(f"stickjax: fold {i + 1}/{n}: holding out {name}:{leg}")
            rows.append(_fold(job, i, folder, data, progress, figures, commit))
        return CVRecord(job, rows)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    log(f"stickjax: {n} folds in {workers} processes")
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(_fold, job, i, folder, data, False, figures, commit) for i in range(n)]
        rows = [f.result() for f in futures]
    return CVRecord(job, rows)


__all__ = ["COLUMNS", "CVRecord", "T10B_COLUMNS", "folds_commit", "markdown_table", "rebuild", "run_cv"]
