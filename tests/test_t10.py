"""Target T10 on the recorded data: the committed fit (``make fit`` →
``studies/results/fit_fti``) fitted on one flat trial and evaluated on the other.

The fitted parameters are re-evaluated here against the recordings, so the numbers in
``fit.json`` are what the code produces. Held-out T10 is *reported*, not asserted: the two flat
trials differ by more than T10's tolerances themselves (see ``test_recorded_trials_differ``).
"""

import json
from pathlib import Path

import pytest
from conftest import ROOT

from stickjax.analysis import evaluation as ev
from stickjax.analysis import steps as steps_mod
from stickjax.app.cli import _model_from_params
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


def test_fit_trial_meets_t10_tolerances(record):
    model, cmds, _ = _model_from_params(FIT, None, None)
    (label,) = record["fit_trials"]
    m, _ = ev.evaluate_trial(model, cmds, _trial(label))
    assert m["fti_range_error_deg"] <= ev.T10_RANGE_DEG
    assert m["period_error_frac"] <= ev.T10_PERIOD_FRAC
    assert m["flexing_fraction_error"] <= ev.T10_FLEXION
    stored = record["metrics"][f"fit: {label}"]
    for k in ("fti_range_error_deg", "period_error_frac", "flexing_fraction_error"):
        assert m[k] == pytest.approx(stored[k], rel=1e-6, abs=1e-9)


def test_held_out_errors_are_those_recorded(record):
    model, cmds, _ = _model_from_params(FIT, None, None)
    for label in record["evaluate_trials"]:
        m, _ = ev.evaluate_trial(model, cmds, _trial(label))
        stored = record["metrics"][f"held out: {label}"]
        for k in ("fti_range_error_deg", "period_error_frac", "flexing_fraction_error"):
            assert m[k] == pytest.approx(stored[k], rel=1e-6, abs=1e-9)


def test_recorded_trials_differ_by_more_than_t10(record):
    """Why held-out T10 cannot be met by a model without a speed input: the recordings of the
    two flat trials differ from each other by more than the tolerances."""
    (fit_label,) = record["fit_trials"]
    a = steps_mod.summarize_steps(steps_mod.trial_steps(_trial(fit_label)))
    for label in record["evaluate_trials"]:
        b = steps_mod.summarize_steps(steps_mod.trial_steps(_trial(label)))
        c = ev.compare(a, b)
        assert c["period_error_frac"] > ev.T10_PERIOD_FRAC
