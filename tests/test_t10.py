"""Target T10 on the recorded data: the committed joint fit (``make fit`` →
``studies/results/fit_fti``) and the committed leave-one-out cross-validation
(``make cv`` → ``studies/results/cv_fti``).

The fitted trial-legs are **in-sample** (the fit saw them); only the CV's held-out rows are
predictions. These tests re-run the code on the recordings and check that the committed numbers
are what it produces; T10 itself is reported (met or not) in ``docs/fitting.md``.
"""

import json
from pathlib import Path

import pytest
from conftest import ROOT

from stickjax.app.fit_job import predict_heldout
from stickjax.app.heldout_record import heldout_subject
from stickjax.fit.heldout import trial_metrics
from stickjax.fit.measurement import leg_measurement, leg_of
from stickjax.io import recordings as d
from stickjax.io.params import load_params

FIT = Path(ROOT) / "studies" / "results" / "fit_fti" / "fit.json"
CV = Path(ROOT) / "studies" / "results" / "cv_fti" / "cv.json"
REAL = d.data_root() / d.DATASET / "csv"
pytestmark = pytest.mark.skipif(
    not REAL.is_dir(), reason=f"recorded data not found at {REAL} (set STICKJAX_DATA to the data root)"
)


def _trial(label):
    name, leg = label.split(":")
    return d.load_trial(name, leg)


def _load(path: Path):
    if not path.is_file():
        pytest.skip(f"{path} missing: run `make fit` / `make cv`")
    return json.loads(path.read_text())


def test_the_committed_joint_fit_reproduces_its_in_sample_errors():
    record = _load(FIT)
    model, _ = load_params(FIT.parent / record["params_file"])
    subject, _, options, _, _ = heldout_subject(record, model)
    from stickjax.fit.param_paths import set_values

    label = record["fit_trials"][0]
    s = set_values(subject, {"drive.level_ns": record["per_trial"]["drive.level_ns"][0]})
    on_leg = leg_measurement(record.get("per_leg") or {}, label)  # the fit's measurement model, where it has one
    m, _ = trial_metrics(
        s.model, s.effective_commands(), _trial(label), options.likelihood, options.run, measurement=on_leg
    )
    stored = record["metrics"][f"fit: {label}"]
    for k in ("fti_range_error_deg", "flexing_fraction_error", "waveform_rmse_deg", "period_error_frac"):
        assert m[k] == pytest.approx(stored[k], rel=1e-6, abs=1e-9), k


@pytest.mark.slow
def test_a_committed_cv_prediction_is_what_the_code_predicts():
    """Fold 0's held-out trial-leg, predicted again from its fold's fit.json (drive refit)."""
    cv = _load(CV)
    fold = CV.parent / cv["folds"][0]
    record = json.loads((fold / "fit.json").read_text())
    model, _ = load_params(fold / record["params_file"])
    subject, constraint, options, train, null = heldout_subject(record, model)
    row = cv["rows"][0]
    on_leg = leg_measurement(record.get("per_leg") or {}, row["held_out"])  # as `evaluate --refit drive` reads it
    by_leg = record["heldout_protocol"].get("null_per_leg")
    own, beside = (null, None) if not by_leg else (by_leg[leg_of(row["held_out"])], null)
    m, _ = predict_heldout(subject, constraint, _trial(row["held_out"]), options, train, own, on_leg, beside)
    for k in ("waveform_rmse_deg", "null_waveform_rmse_deg", "flexing_fraction_error"):
        assert m[k] == pytest.approx(row[k], rel=1e-6, abs=1e-9), k
    assert m["t10_met"]["all"] == row["t10_met"]
