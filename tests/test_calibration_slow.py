"""The FE calibration job reproduces its stored result when rerun (slow: about 5 minutes)."""

import importlib.util
import json
import os

import numpy as np
import pytest
from conftest import ROOT


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason=(
        "rerun at commit 6810cc6 (2026-12-24, the 2-core CPU) the job ends elsewhere: cpg.tau_h_max_ms "
        "416.20 against the stored 433.73, cpg.g_nap_ns [0.18662, 0.18655] against [0.18457, 0.19285], "
        "best loss 3.885 against 4.620; the stored calibration (2026-12-12) predates the solver and "
        "loss changes since, and the parameter files still hold it (rerun at 1ddf4b3, where its record "
        "was first committed, that commit's script reproduces it bit for bit: the record names 1ddf4b3)"
    ),
)
def test_rerunning_calibrate_fe_reproduces_the_stored_parameters():
    spec = importlib.util.spec_from_file_location("calibrate_fe", os.path.join(ROOT, "studies", "calibrate_fe.py"))
    job = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(job)
    stored = json.loads(open(os.path.join(ROOT, "studies", "results", "calibrate_fe.json")).read())
    cfg = stored["resolved_config"]
    _, _, record = job.calibrate(cfg["steps"], cfg["lr"], log=lambda s: None)
    for key, value in stored["final_values"].items():
        # same start, same fixed iteration count, deterministic CPU float64: equal to round-off
        np.testing.assert_allclose(record["final_values"][key], value, rtol=1e-6, err_msg=key)
