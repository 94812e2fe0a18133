"""Do the stair trials share the flat trials' mechanics? A likelihood-ratio comparison of three
joint fits with the same settings (issue "joint fitting", deliverable 4).

* ``flat``   — ``configs/fit_fti.toml`` with the published structure (``studies/results/fit_fti_published``,
  since the default job became variant bd): the four flat trial-legs alone;
* ``stairs`` — ``configs/fit_fti_stairs.toml``: the 18 stair trial-legs (8, 24, 48 mm) alone;
* ``all``    — ``configs/fit_fti_all.toml``: all 22, one shared set.

The condition (flat, 8, 24, 48 mm) is a recorded covariate. If the stair trials share the flat
trials' mechanics, one shared set (``all``) explains the data almost as well as two (``flat`` +
``stairs``). With Gaussian likelihoods the statistic

    D = 2 [NLL_all − (NLL_flat + NLL_stairs)]

is, under "shared" and near the optimum, χ² with as many degrees of freedom as the second fit
adds (the shared parameters). It is computed on the data part of the NLL and, separately, on the
penalised loss (the priors counted once per fit). D is only as good as the fits: a fit stopped
before convergence inflates its NLL, so each fit's ``stopped`` and ``converged`` are reported
beside it, and D from unconverged fits is an estimate, not a test.

Also reported: how much the stair trials pull the flat trial-legs (their NLL under ``all``
against under ``flat``), the shared values of the three fits side by side, and the NLL per
condition.

Run: ``python studies/stairs_vs_flat.py --flat DIR --stairs DIR --all DIR`` (the fit output
folders; defaults are the committed records under ``studies/results``). Writes
``studies/results/stairs_vs_flat.json`` and ``.png``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy import stats

from stickjax.app.records import git_state, write_json

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "studies" / "results"


def _load(folder: Path) -> dict:
    return json.loads((folder / "fit.json").read_text())


def _data_nll(rec: dict) -> dict[str, float]:
    """Per trial-leg, the summed NLL terms at the best start."""
    return {t: float(sum(v for v in terms.values())) for t, terms in rec["nll_terms_per_trial"].items()}


def _summary(rec: dict) -> dict:
    nll = _data_nll(rec)
    best = rec["best_start"]
    return {
        "trials": len(rec["fit_trials"]),
        "data_nll": sum(nll.values()),
        "prior_nll": float(rec["prior_nll"]),
        "loss": float(rec["best_loss"][best]),
        "steps_run": rec["steps_run"],
        "stopped": rec["stopped"],
        "converged": rec["converged"],
        "wall_time_s": rec["wall_time_s"],
        "started_from": (rec.get("started_from") or {}).get("fit_json"),
        "shared": rec["shared"],
    }


def compare(flat: dict, stairs: dict, both: dict) -> dict:
    """The comparison record of the three fit records."""
    shared = [p for p in both["shared"] if p in flat["shared"] and p in stairs["shared"]]
    fits = {"flat": _summary(flat), "stairs": _summary(stairs), "all": _summary(both)}
    d_data = 2.0 * (fits["all"]["data_nll"] - fits["flat"]["data_nll"] - fits["stairs"]["data_nll"])
    d_loss = 2.0 * (fits["all"]["loss"] - fits["flat"]["loss"] - fits["stairs"]["loss"])
    df = len(shared)
    nll_all, nll_own = _data_nll(both), {**_data_nll(flat), **_data_nll(stairs)}
    conditions = dict(zip(both["fit_trials"], both["conditions"]))
    per_condition = {}
    for c in sorted(set(conditions.values())):
        legs = [t for t in conditions if conditions[t] == c]
        per_condition[c] = {
            "trial_legs": len(legs),
            "nll_all": sum(nll_all[t] for t in legs),
            "nll_own_condition_fit": sum(nll_own[t] for t in legs),
        }
    converged = all(any(f["converged"]) for f in fits.values())
    return {
        "question": "do the stair trials share the flat trials' mechanics?",
        "fits": fits,
        "shared_parameters": shared,
        "lr_statistic_data": d_data,
        "lr_statistic_penalised": d_loss,
        "df": df,
        "p_value_data": float(stats.chi2.sf(d_data, df)) if d_data > 0 else 1.0,
        "chi2_95_threshold": float(stats.chi2.ppf(0.95, df)),
        "all_fits_converged": converged,
        "per_trial_leg_nll": {t: {"all": nll_all[t], "own_condition_fit": nll_own.get(t)} for t in nll_all},
        "per_condition": per_condition,
        "flat_pull": {
            "flat_nll_under_all": sum(nll_all[t] for t in _data_nll(flat)),
            "flat_nll_under_flat": fits["flat"]["data_nll"],
        },
        "shared_side_by_side": {p: {k: fits[k]["shared"][p] for k in fits} for p in shared},
    }


def figure(rec: dict, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2, width_ratios=[2, 1])
    legs = list(rec["per_trial_leg_nll"])
    own = [rec["per_trial_leg_nll"][t]["own_condition_fit"] for t in legs]
    al = [rec["per_trial_leg_nll"][t]["all"] for t in legs]
    x = np.arange(len(legs))
    ax1.bar(x - 0.2, own, 0.4, label="flat-only / stairs-only fit")
    ax1.bar(x + 0.2, al, 0.4, label="one shared fit (all)")
    ax1.set_xticks(x, [t.replace("Animal12_110415_", "") for t in legs], rotation=70, fontsize=7)
    ax1.set_ylabel("data NLL at the best start")
    ax1.set_yscale("log")
    ax1.legend(fontsize=8)
    ax1.set_title(
        f"D = 2ΔNLL = {rec['lr_statistic_data']:.1f} (df {rec['df']}, χ²₀.₉₅ = {rec['chi2_95_threshold']:.1f})",
        fontsize=9,
    )
    shared = [p for p in rec["shared_parameters"] if p.startswith(("springs", "joint", "cpg"))]  # the mechanics
    y = np.arange(len(shared))
    for k, m in (("stairs", "o"), ("all", "s")):
        ratio = [rec["shared_side_by_side"][p][k] / rec["shared_side_by_side"][p]["flat"] for p in shared]
        ax2.plot(ratio, y, m, label=f"{k} / flat")
    ax2.axvline(1.0, color="0.5", lw=0.8)
    ax2.set_yticks(y, [p.split(".")[-1] for p in shared], fontsize=7)
    ax2.set_xlabel("shared value relative to the flat-only fit")
    ax2.legend(fontsize=8)
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--flat", type=Path, default=RESULTS / "fit_fti_published")  # the same structure as the two others
    ap.add_argument("--stairs", type=Path, default=RESULTS / "fit_fti_stairs")
    ap.add_argument("--all", type=Path, default=RESULTS / "fit_fti_all")
    ap.add_argument("--out", type=Path, default=RESULTS / "stairs_vs_flat.json")
    a = ap.parse_args(argv)
    commit = git_state(ROOT)  # before the figure is written into the tree
    rec = compare(_load(a.flat), _load(a.stairs), _load(a.all)) | commit
    rec["records"] = {
        k: str(Path(v).relative_to(ROOT)) if Path(v).is_relative_to(ROOT) else Path(v).name
        for k, v in (("flat", a.flat), ("stairs", a.stairs), ("all", a.all))
    }
    figure(rec, a.out.with_suffix(".png"))
    write_json(a.out, rec)  # with the git commit
    print(
        f"D(data) = {rec['lr_statistic_data']:.1f}, D(penalised) = {rec['lr_statistic_penalised']:.1f}, df {rec['df']}, "
        f"p = {rec['p_value_data']:.3g}; converged: {rec['all_fits_converged']} → {a.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
