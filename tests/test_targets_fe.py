"""Targets T3 and T4 (MODEL.md section 8) on the calibrated FE system.

Runs 7 s and measures after a 2.5 s transient (about 9 cycles). The tolerances are the
project's targets; see studies/results/calibrate_fe.json for the values on 9 s runs.
"""

import pytest
from conftest import FORWARD, SIDEWARD, commands

import stickjax as sj
from stickjax.analysis.metrics import fe_metrics

T_END_MS, TRANSIENT_MS = 7000.0, 2500.0


@pytest.fixture(scope="module")
def runs(fe_model):
    out = {}
    for name, (g5, g6) in {"forward": FORWARD, "sideward": SIDEWARD}.items():
        traj = sj.simulate(fe_model, commands(g5, g6), t1_ms=T_END_MS)
        assert bool(traj.ok)
        out[name] = fe_metrics(traj, TRANSIENT_MS)
    return out


def test_T3_forward_period_500_ms(runs):
    assert runs["forward"]["step_period_ms"] == pytest.approx(500.0, abs=25.0)


def test_T3_forward_flexion_fraction_half(runs):
    assert runs["forward"]["fti_flexion_fraction"] == pytest.approx(0.50, abs=0.05)


def test_T3_forward_gamma_range_45_to_110(runs):
    m = runs["forward"]
    assert m["fti_min_deg"] == pytest.approx(45.0, abs=3.0)
    assert m["fti_max_deg"] == pytest.approx(110.0, abs=3.0)
    # per-cycle extremes, not only their mean, stay inside the band
    assert m["fti_min_spread_deg"] < 1.0 and m["fti_max_spread_deg"] < 1.0


def test_T3_flexion_starts_after_flexor_mn_fires(runs):
    m = runs["forward"]
    assert m["n_cycles"] >= 7
    assert m["flexion_after_flexor_mn_fraction"] == 1.0  # every checked flexion
    assert m["flexor_lead_ms"] > 0.0


def test_T4_sideward_drives_lengthen_flexion(runs):
    assert runs["sideward"]["fti_flexion_fraction"] >= 0.60
    # extension shorter, flexion longer than in forward stepping
    assert runs["sideward"]["fti_flexion_fraction"] > runs["forward"]["fti_flexion_fraction"]
