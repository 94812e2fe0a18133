"""studies/interval_coverage.py (T12): each data set's intervals are checked against the truth
the job's synthetic reference was made with, the measurement model's included (the reference
is the model's own γ: no offset, a gain of 1), and the job runs without its profiles."""

from __future__ import annotations

import importlib.util
import json
import subprocess

from conftest import ROOT


def _study():
    spec = importlib.util.spec_from_file_location("interval_coverage", f"{ROOT}/studies/interval_coverage.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_data_set_is_scored_against_its_truth_with_the_measurement_model_neutral(tmp_path, monkeypatch):
    study = _study()
    seen = {}

    def fake_run(cmd, **kwargs):  # the fit job: what it would write, for one trial-leg
        seen["sets"] = [cmd[i + 1] for i, x in enumerate(cmd) if x == "--set"]
        out = tmp_path / "fit_3"
        out.mkdir()
        values = {
            "springs.k_flexor_flexion": {"value": 210.0, "interval_90": [190.0, 230.0]},
            "drive.level_ns[T:LM]": {"value": 0.01, "interval_90": [-0.02, 0.03]},
            "measurement.offset_deg[LM]": {"value": 2.0, "interval_90": [1.0, 3.0]},  # misses 0
            "measurement.gain[LM]": {"value": 1.1, "interval_90": [0.9, 1.3]},  # covers 1
        }
        rec = {
            "synthetic_truth": {"springs.k_flexor_flexion": 200.0, "levels_ns": [0.0]},
            "uncertainty": {"values": values, "covariance_from": "hessian"},
            "fit_trials": ["T:LM"], "best_loss": [12.0], "steps_run": 5,
        }  # fmt: skip
        (out / "fit.json").write_text(json.dumps(rec))
        return subprocess.CompletedProcess(cmd, 0, "", "")

    monkeypatch.setattr(study.subprocess, "run", fake_run)
    row = study.one(3, [6000.0], tmp_path)
    covered = {k: v["covered"] for k, v in row["values"].items()}
    assert covered == {
        "springs.k_flexor_flexion": True, "drive.level_ns[T:LM]": True,
        "measurement.offset_deg[LM]": False, "measurement.gain[LM]": True,
    }  # fmt: skip
    assert row["values"]["measurement.gain[LM]"]["truth"] == 1.0
    assert "fit.profile=[]" in seen["sets"]
