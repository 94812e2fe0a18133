"""studies/model_comparison.py (issue 33): every variant is a loadable fit job, and a variant's
entry (k, AIC, BIC, the T10 and T10b fold counts) follows from its fit and CV records."""

import importlib.util
import json
import math
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def mc():
    spec = importlib.util.spec_from_file_location("model_comparison", f"{ROOT}/studies/model_comparison.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["model_comparison"] = module  # its dataclass looks its module up
    spec.loader.exec_module(module)
    return module


def test_every_variant_is_a_valid_fit_job_and_differs_from_the_published_one(mc):
    from stickjax.fit.measurement import GAIN, OFFSET

    jobs = {n: mc._job(mc.CONFIG, v, ["fit.n_starts=2"]) for n, v in mc.VARIANTS.items()}
    assert jobs["a_published"].spec.per_leg == {}
    b = jobs["b_measurement"].spec.per_leg
    assert set(b) == {OFFSET, GAIN} and (b[OFFSET].lower, b[OFFSET].upper) == (-60.0, 60.0)
    # the config's own bounds survive the override of fit.bounds
    assert jobs["b_measurement"].spec.shared["drive.angle_deg"] == jobs["a_published"].spec.shared["drive.angle_deg"]
    wide = jobs["bd_measurement_wide_drive"].spec.per_trial["drive.level_ns"]
    assert (wide.lower, wide.upper) == (-0.16, 0.16)
    assert all(j.options.n_starts == 2 for j in jobs.values())
    mechanics = [p for p in jobs["a_published"].spec.priors]  # the springs and b_v, published
    assert set(jobs["c_pooled"].spec.pooled) == set(mechanics) and jobs["c_pooled"].spec.per_leg == {}
    both = jobs["bc_measurement_pooled"].spec
    assert set(both.pooled) == set(mechanics) and set(both.per_leg) == {OFFSET, GAIN}
    rec = {"shared": {"a": 1.0}, "per_trial": {"l": [0.0, 0.1]}, "pooling": {"eta": {"a": {"LM": 0.1, "RM": -0.1}}}}
    assert mc.n_fitted(rec) == 1 + 2 + 1 + 2  # shared, levels, σ, two legs' η


def _records(tmp_path, name):
    fit = {
        "shared": {"springs.k_flexor_flexion": 1.0, "cpg.tau_h_max_ms": 700.0},
        "per_trial": {"drive.level_ns": [0.01, 0.02, 0.03]},
        "per_leg": {"measurement.offset_deg": {"LM": -5.0, "RM": 3.0}},
        "config": {"likelihood": {"n_bins": 50}},
        "fit_trials": ["T:LM", "T:RM", "U:LM"],
        "best_start": 1,
        "best_loss": [90.0, 40.0],
        "nll_terms_per_trial": {"T:LM": {"waveform": 10.0, "period": 2.0}, "T:RM": {"waveform": 5.0}},
        "least_squares": {"starts_converged_fraction": 0.5},
        "git_commit": "abc",
    }
    row = {"held_out": "T:LM", "t10_met": False, "t10b_met": None, "waveform_rmse_deg": 3.0}
    rows = [row, {**row, "held_out": "T:RM", "t10_met": True}, {**row, "held_out": "U:LM"}]
    (tmp_path / name / "fit").mkdir(parents=True)
    (tmp_path / name / "cv").mkdir(parents=True)
    (tmp_path / name / "fit" / "fit.json").write_text(json.dumps(fit))
    (tmp_path / name / "cv" / "cv.json").write_text(json.dumps({"rows": rows, "git_commit": "def"}))


def test_a_variants_entry_counts_its_fitted_values_and_folds(mc, tmp_path):
    _records(tmp_path, "b_measurement")
    e = mc.entry("b_measurement", tmp_path, ["fit.steps=3"], None)
    k, n = 2 + 3 + 2, 3 * (50 + 4)  # shared + per trial-leg + per leg; residuals of 3 trial-legs
    assert (e["n_fitted"], e["n_residuals"]) == (k, n)
    assert e["in_sample_loss"] == 40.0 and e["in_sample_data_nll"] == 17.0
    assert e["aic"] == pytest.approx(2 * k + 80.0) and e["bic"] == pytest.approx(k * math.log(n) + 80.0)
    assert (e["t10_folds_met"], e["n_folds"]) == (1, 3)
    assert e["t10b_folds_met"] is None  # an FE fit has no gait phases
    assert e["cv_sets"] == ["fit.steps=3"] and e["in_sample_fitted_with_cv_sets"]
    assert e["per_leg"]["measurement.offset_deg"]["LM"] == -5.0
    # a variant with per-leg values is judged against its same-leg null; the all-legs one beside it
    same_leg = [{"held_out": f, "t10_clauses": {"all": f == "U:LM"}} for f in ("T:LM", "T:RM", "U:LM")]
    e = mc.entry("b_measurement", tmp_path, [], None, same_leg)
    assert (e["t10_null"], e["t10_folds_met"], e["t10_folds_met_all_legs_null"]) == ("same leg", 1, 1)
    same_leg[0]["t10_clauses"]["all"] = True
    e = mc.entry("b_measurement", tmp_path, [], None, same_leg)
    assert (e["t10_folds_met"], e["t10_folds_met_same_leg_null"], e["t10_folds_met_all_legs_null"]) == (2, 2, 1)
    rows = [{"t10_met": True, "t10b_met": True}, {"t10_met": False, "t10b_met": False}]
    assert mc.held_out(rows)["t10b_folds_met"] == 1


def test_a_cv_record_names_the_commit_its_folds_were_made_at(tmp_path):
    """A long CV must not name a commit made while it ran: ``cv.json`` takes its folds' commit
    (each fold's record names the commit checked out when its fit started), ``mixed`` where they
    differ, dirty where any fold was."""
    from stickjax.app.cv_job import folds_commit

    for i, (commit, dirty) in enumerate((("abc", False), ("abc", False))):
        (tmp_path / f"fold_{i}").mkdir()
        (tmp_path / f"fold_{i}" / "fit.json").write_text(json.dumps({"git_commit": commit, "git_dirty": dirty}))
    assert folds_commit(tmp_path, 2) == {"git_commit": "abc", "git_dirty": False, "fold_commits": ["abc", "abc"]}
    (tmp_path / "fold_1" / "fit.json").write_text(json.dumps({"git_commit": "def", "git_dirty": True}))
    assert folds_commit(tmp_path, 2) == {"git_commit": "mixed", "git_dirty": True, "fold_commits": ["abc", "def"]}


def test_every_fold_of_a_cv_names_the_commit_checked_out_when_the_cv_started(tmp_path, monkeypatch):
    """A worker imports the code when it starts; a fold that starts later must not name a commit
    made meanwhile (issue 33's comparison: two folds named one whose held-out code they did not run)."""
    import dataclasses

    import stickjax.app.cv_job as cv_job

    states = iter([{"git_commit": "at-start", "git_dirty": False}])
    monkeypatch.setattr(cv_job, "git_state", lambda: next(states, {"git_commit": "later", "git_dirty": True}))
    seen = []

    class Fold:
        record = {"metrics": {"h": {"role": "held out", "trial": "T:LM"}}}

        def write(self, folder, figures=True):
            pass

    def fake_fit(job, **kwargs):
        seen.append(kwargs["commit"]["git_commit"])
        assert job.options.profile == ()
        return Fold()

    monkeypatch.setattr(cv_job, "run_fit", fake_fit)
    monkeypatch.setattr(cv_job, "_row", lambda label, m: {"held_out": label})

    @dataclasses.dataclass
    class Options:
        profile: tuple = ("springs.k_flexor_flexion",)  # the folds drop the job's profiles

    @dataclasses.dataclass
    class Job:
        fit: list
        evaluate: list = dataclasses.field(default_factory=list)
        options: Options = dataclasses.field(default_factory=Options)

    rows = cv_job.run_cv(Job([("T", "LM"), ("T", "RM"), ("U", "LM")]), tmp_path, progress=False, log=lambda s: None)
    assert seen == ["at-start"] * 3 and len(rows.rows) == 3


def test_the_committed_comparison_is_what_its_folds_and_the_recordings_give(mc, data_root):
    """``studies/results/model_comparison/comparison.json``: each variant's same-leg null is made
    of the other trial of the held-out one's leg, and its T10 counts follow from the folds."""
    path = os.path.join(ROOT, "studies", "results", "model_comparison", "comparison.json")
    rec = json.loads(open(path).read())
    for v in rec["variants"]:
        folder = mc.OUT / v["name"] / "cv"
        job = mc._job(mc.CONFIG, mc.VARIANTS[v["name"]], v["cv_sets"])
        again = mc.same_leg_nulls(folder, job)
        for row, fold in zip(again, v["same_leg_null"]):
            leg = row["held_out"].rsplit(":", 1)[1]
            others = [f"{n}:{g}" for n, g in job.fit if g == leg and f"{n}:{g}" != row["held_out"]]
            assert row["null_trials"] == fold["null_trials"] == others
            assert row["t10_clauses"] == fold["t10_clauses"]
            assert row["null_waveform_rmse_deg"] == pytest.approx(fold["null_waveform_rmse_deg"], rel=1e-9)
        assert v["t10_folds_met_same_leg_null"] == sum(r["t10_clauses"]["all"] for r in again)
