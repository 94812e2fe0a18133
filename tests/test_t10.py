"""Target T10 on the recorded data: the committed fit (``make fit`` →
``studies/results/fit_fti``) fitted on one flat trial and evaluated on the other.

The fitted parameters are re-evaluated here against the recordings, so the numbers in
``fit.json`` are what the code produces. The checks on the fitted trial are **in-sample**: that
trial was seen by the fit, so they test the fit, not a prediction. The held-out trial's errors
are checked to be those recorded; T10 itself (a held-out prediction from a joint fit) is the
joint-fitting issue's test.
"""

import json
from pathlib import Path

import pytest
from conftest import ROOT

from stickjax.analysis import evaluation as ev
from stickjax.app.jobs import model_from_params
from stickjax.io import recordings as d

FIT = Path(ROOT) / "studies" / "results" / "fit_fti" / "fit.json"
REAL = d.data_root() / d.DATASET / "csv"
pytestmark = pytest.mark.skipif(
    not REAL.is_dir(), reason=f"recorded data not found at {REAL} (set STICKJAX_DATA to the data root)"
)


def _trial(label):
    name, leg = label.split(":")
    return d.load_trial(name, leg)


@pytest.fixture(scope="module")
def record():
    if not FIT.is_file():
        pytest.skip(f"{FIT} missing: run `make fit`")
    return json.loads(FIT.read_text())


def test_in_sample_fit_trial_within_t10_tolerances(record):
    """In-sample: the trial the fit was fitted to, against T10's tolerances."""
    model, cmds, _ = model_from_params(FIT)
    (label,) = record["fit_trials"]
    m, _ = ev.evaluate_trial(model, cmds, _trial(label))
    assert m["fti_range_error_deg"] <= ev.T10_RANGE_DEG
    assert m["period_error_frac"] <= ev.T10_PERIOD_FRAC
    assert m["flexing_fraction_error"] <= ev.T10_FLEXION
    stored = record["metrics"][f"fit: {label}"]
    for k in ("fti_range_error_deg", "period_error_frac", "flexing_fraction_error"):
        assert m[k] == pytest.approx(stored[k], rel=1e-6, abs=1e-9)


def test_held_out_errors_are_those_recorded_in_fit_json(record):
    model, cmds, _ = model_from_params(FIT)
    for label in record["evaluate_trials"]:
        m, _ = ev.evaluate_trial(model, cmds, _trial(label))
        stored = record["metrics"][f"held out: {label}"]
        for k in ("fti_range_error_deg", "period_error_frac", "flexing_fraction_error"):
            assert m[k] == pytest.approx(stored[k], rel=1e-6, abs=1e-9)
