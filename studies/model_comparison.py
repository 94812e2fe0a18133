"""Which structure explains the free-walking animal (issue 33): the model variants compared on
held-out trial-legs, with the in-sample loss, AIC and BIC beside them.

A variant is job configuration, not code: ``--set`` overrides of one fit config
(``configs/fit_fti.toml`` by default; :data:`VARIANTS`, documented in ``docs/fitting.md``).
For each variant the study

* runs leave-one-trial-out cross-validation (``stickjax fit CONFIG --cv``, the T10 protocol: the
  held-out trial-leg gets only its drive level refitted, to its period, and its per-leg values
  from the other trials of its leg), and counts the folds that meet T10 and T10b. A variant
  with per-leg values is judged against the null of the same information, the pooled summary
  of the other trials of the same leg; the all-legs null's count stands beside it;
* reads the in-sample fit on every trial-leg of ``[data] fit`` (run here, or an earlier record
  named by ``--in-sample VARIANT=FOLDER``), and gives its penalised loss, the number of fitted
  values k, AIC = 2k + 2·loss and BIC = k ln n + 2·loss, with n the number of weighted residuals
  (each FE trial-leg has ``likelihood.n_bins`` waveform bins and 4 summary terms).

``--set`` applies further overrides to every variant (a cheaper fit for every fold, say); the
record keeps them, so a table made with them says so.

Run: ``python studies/model_comparison.py --variants a_published,b_measurement`` (``make
compare``). Writes ``studies/results/model_comparison/comparison.json`` and ``comparison.png``,
with each variant's CV (and in-sample fit, if run here) in its own folder. ``--rebuild`` remakes
the record from those folders without fitting; ``--keep a_published,b_measurement`` keeps
those variants' entries of the committed record beside the ones run now (each entry keeps its own
``cv_sets`` and its records' commits).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "studies" / "results" / "model_comparison"
CONFIG = ROOT / "configs" / "fit_fti.toml"
#: the summary terms of one FE trial-leg's residuals beside its waveform bins: γ min, γ max, period,
#: flexing fraction (:func:`stickjax.fit.likelihood.nll_residuals`)
SUMMARY_TERMS = 4


@dataclasses.dataclass(frozen=True)
class Variant:
    """One structure: its biological meaning and the ``--set`` overrides that make it."""

    meaning: str
    sets: tuple[str, ...] = ()


_MEASUREMENT = 'fit.per_leg=["measurement.offset_deg", "measurement.gain"]'
# the fit config's own bounds, and the measurement offset's widened from the library's ±30°
# (at which the LM offset of the first variant-b fit stopped) to ±60°
_BOUNDS_WIDE_OFFSET = (
    'fit.bounds={"drive.angle_deg" = [-135.0, 45.0], "drive.offset_ns" = [-0.1, 0.1], '
    '"measurement.offset_deg" = [-60.0, 60.0]}'
)
# the published mechanics the FE fit shares (the springs and the viscosity): variant c gives each
# leg its own, partially pooled (stickjax.fit.pooling)
_POOLED = (
    'fit.pooled=["springs.k_extensor_extension", "springs.k_flexor_extension", "springs.k_extensor_flexion", '
    '"springs.k_flexor_flexion", "joint.viscosity_b_v_g_per_s"]'
)
#: the published structure, set explicitly before each variant's own sets: no measurement model,
#: the config's bounds without the measurement offset's, the drive levels within ±0.08 nS
#: (``configs/fit_fti.toml``'s default is variant bd since issue 33's comparison)
PUBLISHED = (
    "fit.per_leg=[]",
    'fit.bounds={"drive.angle_deg" = [-135.0, 45.0], "drive.offset_ns" = [-0.1, 0.1]}',
    "drive.level_bounds_ns=[-0.08, 0.08]",
)
VARIANTS: dict[str, Variant] = {
    "a_published": Variant("the published structure: the recorded angle is the model's γ"),
    "b_measurement": Variant(
        "a γ offset and gain per leg (LM, RM), shared by every trial of the leg: a marker-based "
        "angle is not the joint's true angle",
        (_MEASUREMENT, _BOUNDS_WIDE_OFFSET),
    ),
    "bd_measurement_wide_drive": Variant(
        "b, and each trial-leg's drive level in ±0.16 nS instead of ±0.08 nS, so that the drive "
        "can slow the CPG to the recorded periods",
        (_MEASUREMENT, _BOUNDS_WIDE_OFFSET, "drive.level_bounds_ns=[-0.16, 0.16]"),
    ),
    "c_pooled": Variant(
        "each leg's springs and viscosity: the shared value × exp(σ η_leg), η ~ N(0, 1), σ half-normal "
        "(scale 0.25): two legs of one animal need not be built alike",
        (_POOLED,),
    ),
    "bc_measurement_pooled": Variant("b and c together", (_MEASUREMENT, _BOUNDS_WIDE_OFFSET, _POOLED)),
}


def n_fitted(record: dict[str, Any]) -> int:
    """The number of values a fit record fitted: shared, per trial-leg, per leg, and the pooled
    mechanics' spread and legs' deviations."""
    k = len(record["shared"])
    k += sum(len(v) for v in record["per_trial"].values())
    k += sum(len(v) for v in (record.get("per_leg") or {}).values())
    pooled = record.get("pooling") or {}
    k += 1 + sum(len(v) for v in pooled["eta"].values()) if pooled else 0  # σ and each leg's η
    return k


def n_residuals(record: dict[str, Any]) -> int:
    """The number of weighted residuals of an FE fit record's data (priors not counted)."""
    n_bins = int(record["config"]["likelihood"]["n_bins"])
    return len(record["fit_trials"]) * (n_bins + SUMMARY_TERMS)


def in_sample(record: dict[str, Any]) -> dict[str, Any]:
    """The in-sample part of a variant's entry: its loss, k, n, AIC and BIC."""
    k, n = n_fitted(record), n_residuals(record)
    loss = float(record["best_loss"][record["best_start"]])
    data_nll = sum(float(sum(t.values())) for t in record["nll_terms_per_trial"].values())
    ls = record.get("least_squares") or {}
    return {
        "in_sample_loss": loss,
        "in_sample_data_nll": data_nll,
        "n_fitted": k,
        "n_residuals": n,
        "aic": 2.0 * k + 2.0 * loss,
        "bic": k * math.log(n) + 2.0 * loss,
        "in_sample_converged_fraction": ls.get("starts_converged_fraction"),
        "in_sample_record_commit": record.get("git_commit"),
        "in_sample_train_waveform_rmse_deg": record.get("train_waveform_rmse_deg"),
        "per_leg": record.get("per_leg") or {},
    }


def held_out(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The held-out part of a variant's entry: T10 and T10b fold counts, and each fold's row."""
    t10b = [r.get("t10b_met") for r in rows]
    keep = (
        "held_out", "fti_min_error_deg", "fti_max_error_deg", "null_fti_range_error_deg",
        "ceiling_fti_range_error_deg", "flexing_fraction_error", "null_flexing_fraction_error",
        "waveform_rmse_deg", "null_waveform_rmse_deg", "ceiling_waveform_rmse_deg", "train_waveform_rmse_deg",
        "period_error_frac", "t10_met", "t10_clauses", "duty_factor_error", "t10b_met",
    )  # fmt: skip
    return {
        "n_folds": len(rows),
        "t10_folds_met": sum(bool(r["t10_met"]) for r in rows),
        # T10b is the leg's (gait phases); an FE-system fit has none, so its count is None
        "t10b_folds_met": None if all(v is None for v in t10b) else sum(bool(v) for v in t10b),
        "folds": [{k: r.get(k) for k in keep} for r in rows],
    }


def same_leg_nulls(folder: Path, job) -> list[dict[str, Any]]:
    """Per fold of the CV in ``folder``: the null made of the other trial-legs of the held-out
    one's own leg (issue 33's held-out rule for a variant with per-leg values: its null uses the
    same information), its errors, and T10's clauses against it. Read from the recordings and
    the folds' records; nothing is fitted."""
    from stickjax.fit.heldout import leg_nulls, null_errors, t10_verdict
    from stickjax.fit.measurement import leg_of
    from stickjax.io.recordings import load_trial

    settings = job.options.likelihood
    trials = {f"{n}:{leg}": load_trial(n, leg, root=job.data_root) for n, leg in job.fit}
    out = []
    for i in range(len(job.fit)):
        record = json.loads((folder / f"fold_{i}" / "fit.json").read_text())
        (m,) = [m for m in record["metrics"].values() if m["role"] == "held out"]
        held = m["trial"]
        null = leg_nulls([t for label, t in trials.items() if label != held], settings)[leg_of(held)]
        errors = null_errors(null, trials[held], settings)
        verdict = t10_verdict({**m, **errors}, m["train_waveform_rmse_deg"])
        out.append({"held_out": held, "null_trials": null["trials"], **errors, "t10_clauses": verdict})
    return out


def _job(config: Path, variant: Variant, sets: list[str]):
    from stickjax.io.job_files import load_fit_job

    # each variant is the published structure plus its own sets, whatever the config's default
    # structure; they are compared by their held-out predictions and in-sample losses: no profiles
    return load_fit_job(config, ["fit.profile=[]", *PUBLISHED, *variant.sets, *sets])


def run_variant(
    name: str, config: Path, sets: list[str], out: Path, workers: int, in_sample_folder: Path | None
) -> dict[str, Any]:
    """Cross-validate one variant (and fit it in sample unless ``in_sample_folder`` is given)."""
    from stickjax.app.cv_job import run_cv
    from stickjax.app.fit_job import run_fit

    variant = VARIANTS[name]
    job = _job(config, variant, sets)
    folder = out / name
    t0 = time.perf_counter()
    if in_sample_folder is None:
        (folder / "fit").mkdir(parents=True, exist_ok=True)
        run_fit(job, progress=False).write(folder / "fit")
    t1 = time.perf_counter()
    (folder / "cv").mkdir(parents=True, exist_ok=True)
    run_cv(job, folder / "cv", workers=workers, progress=False).write(folder / "cv")
    return {"in_sample_wall_s": t1 - t0, "cv_wall_s": time.perf_counter() - t1}


def entry(
    name: str, out: Path, sets: list[str], in_sample_folder: Path | None, same_leg: list[dict[str, Any]] | None = None
) -> dict[str, Any]:
    """A variant's entry of ``comparison.json``, read from its folders; ``same_leg``
    (:func:`same_leg_nulls`) adds T10 against the same-leg null, which is the variant's own
    rule where it has per-leg values."""
    fit_folder = in_sample_folder if in_sample_folder is not None else out / name / "fit"
    record = json.loads((fit_folder / "fit.json").read_text())
    cv = json.loads((out / name / "cv" / "cv.json").read_text())
    per_leg = bool(record.get("per_leg") or record.get("pooling"))  # per-leg values: the same-leg null
    nulls: dict[str, Any] = {"t10_null": "all legs"}
    if same_leg is not None:
        all_legs = sum(bool(r["t10_met"]) for r in cv["rows"])
        own = sum(bool(r["t10_clauses"]["all"]) for r in same_leg)
        nulls = {
            "t10_null": "same leg" if per_leg else "all legs",
            "t10_folds_met_all_legs_null": all_legs,
            "t10_folds_met_same_leg_null": own,
            "same_leg_null": same_leg,
        }
    rel = lambda p: str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else p.name  # noqa: E731
    return {
        "name": name,
        "meaning": VARIANTS[name].meaning,
        "base_sets": list(PUBLISHED),
        "sets": list(VARIANTS[name].sets),
        "cv_sets": list(sets),
        "in_sample_record": rel(fit_folder),
        "in_sample_fitted_with_cv_sets": in_sample_folder is None,
        "cv_record": rel(out / name / "cv"),
        "cv_record_commit": cv.get("git_commit"),
        **in_sample(record),
        **held_out(cv["rows"]),
        **nulls,
        **({"t10_folds_met": nulls["t10_folds_met_same_leg_null"]} if per_leg and same_leg is not None else {}),
    }


def figure(rec: dict[str, Any], path: Path) -> None:
    """Held-out errors per fold and variant, against the null and the split-half ceiling; AIC."""
    from matplotlib.figure import Figure

    variants = rec["variants"]
    fig = Figure(figsize=(12, 4.2), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(1, 3, width_ratios=[2, 2, 1])
    folds = [f["held_out"].replace("Animal12_110415_", "") for f in variants[0]["folds"]]
    x = np.arange(len(folds))
    w = 0.8 / (len(variants) + 2)
    for ax, key, null, ceiling, label in (
        (ax1, "waveform_rmse_deg", "null_waveform_rmse_deg", "ceiling_waveform_rmse_deg", "held-out waveform RMSE (°)"),
        (
            ax2,
            "fti_max_error_deg",
            "null_fti_range_error_deg",
            "ceiling_fti_range_error_deg",
            "held-out |γ max error| (°)",
        ),
    ):
        for i, v in enumerate(variants):
            ax.bar(x + i * w, [abs(f[key]) for f in v["folds"]], w, label=v["name"])
        first = variants[0]["folds"]
        ax.bar(x + len(variants) * w, [abs(f[null]) for f in first], w, color="0.6", label="null (pooled others)")
        ax.plot(x + (len(variants) + 1) * w, [f[ceiling] for f in first], "k_", ms=14, label="split-half ceiling")
        ax.set_xticks(x + 0.4, folds, fontsize=8)
        ax.set_ylabel(label)
    ax1.legend(fontsize=7)
    names = [v["name"] for v in variants]
    ax3.barh(names, [v["aic"] for v in variants], label="AIC")
    ax3.barh(names, [v["bic"] - v["aic"] for v in variants], left=[v["aic"] for v in variants], label="BIC − AIC")
    ax3.set_xlabel("in-sample AIC, BIC")
    ax3.tick_params(axis="y", labelsize=7)
    ax3.legend(fontsize=7)
    met = ", ".join(f"{v['name']}: T10 {v['t10_folds_met']}/{v['n_folds']}" for v in variants)
    fig.suptitle(f"Model variants on held-out trial-legs ({met})", fontsize=10)
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--variants", default="a_published,b_measurement")
    ap.add_argument("--config", type=Path, default=CONFIG)
    ap.add_argument("--set", dest="sets", action="append", default=[], help="an override for every variant")
    ap.add_argument("--in-sample", action="append", default=[], help="VARIANT=FOLDER: an earlier in-sample fit")
    ap.add_argument("--workers", type=int, default=1, help="CV folds run in this many processes")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--rebuild", action="store_true", help="remake the record from the folders; fit nothing")
    ap.add_argument("--keep", default="", help="variants whose entries of the committed record stay (comma-separated)")
    a = ap.parse_args(argv)
    from stickjax.app.cli_common import enable_x64
    from stickjax.app.records import git_state, write_json

    enable_x64()
    names = [n for n in a.variants.split(",") if n]
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        raise SystemExit(f"unknown variant(s) {', '.join(unknown)}; known: {', '.join(VARIANTS)}")
    given = dict(s.split("=", 1) for s in a.in_sample)
    folders = {n: (Path(given[n]) if n in given else None) for n in names}
    for n in names:  # every variant's job must load before any fit starts
        _job(a.config, VARIANTS[n], a.sets)
    commit = git_state(ROOT)  # the code that runs: a long study must not name a commit made meanwhile
    walls: dict[str, Any] = {}
    kept_names = [n for n in a.keep.split(",") if n and n not in names]
    kept = []
    if kept_names:  # earlier entries, each with its own cv_sets and records' commits
        old = json.loads((a.out / "comparison.json").read_text())
        kept = [v for v in old["variants"] if v["name"] in kept_names]
        missing = sorted(set(kept_names) - {v["name"] for v in kept})
        if missing:
            raise SystemExit(f"--keep: {', '.join(missing)} not in {a.out / 'comparison.json'}")
        for v in kept:
            v.setdefault("cv_sets", old["cv_sets"])
            v.setdefault("entry_commit", old.get("git_commit"))
    for n in names:
        if a.rebuild:  # the CV record remade from its folds (it names the folds' commit)
            from stickjax.app.cv_job import rebuild

            rebuild(_job(a.config, VARIANTS[n], a.sets), a.out / n / "cv")
            continue
        print(f"model comparison: variant {n}", flush=True)
        walls[n] = run_variant(n, a.config, a.sets, a.out, a.workers, folders[n])
    rec = {
        "study": "model comparison on held-out trial-legs (issue 33)",
        "config": str(a.config.relative_to(ROOT)) if a.config.is_relative_to(ROOT) else a.config.name,
        "cv_sets": a.sets if not kept else "per variant (each entry's cv_sets)",
        "bic_n": "the number of weighted residuals of the in-sample fit (n_bins + 4 per trial-leg)",
        "variants": kept
        + [
            entry(n, a.out, a.sets, folders[n], same_leg_nulls(a.out / n / "cv", _job(a.config, VARIANTS[n], a.sets)))
            | {"wall_s": walls.get(n)}
            for n in names
        ],
        **commit,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    figure(rec, a.out / "comparison.png")
    write_json(a.out / "comparison.json", rec)
    for v in rec["variants"]:
        print(
            f"{v['name']}: k {v['n_fitted']}, loss {v['in_sample_loss']:.1f}, AIC {v['aic']:.1f}, BIC {v['bic']:.1f}, "
            f"T10 {v['t10_folds_met']}/{v['n_folds']} ({v['t10_null']} null), T10b {v['t10b_folds_met']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
