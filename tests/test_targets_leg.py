"""Targets T5, T6 and T7 (MODEL.md section 8) on the calibrated leg (configs/params/leg.toml,
written by studies/calibrate_leg.py). Measures: :mod:`stickjax.analysis.leg_measures`.

Calibrated to, not predicted: T7's three α0 values and T5's stance-muscle coordination (both in
the calibration's loss). Not in the calibration: the joint periods, flexion after touchdown, T6,
and T7's stationarity while LD and FE keep stepping."""

import numpy as np
import pytest
from conftest import FORWARD, ROOT

import stickjax as sj
from stickjax.analysis import leg_measures as stepping
from stickjax.analysis.leg_measures import leg_arrays, leg_metrics
from stickjax.model.leg import LegCommands

LEG = f"{ROOT}/configs/params/leg.toml"
TRANSIENT_MS = 2000.0


@pytest.fixture(scope="module")
def leg():
    model, prov = sj.load_params(LEG, "leg")
    return model, prov


@pytest.fixture(scope="module")
def forward(leg):
    model, _ = leg
    tr = sj.simulate(model, LegCommands.forward(*FORWARD), t1_ms=6000.0)
    assert bool(tr.ok)
    return leg_arrays(model, tr)


def test_calibrated_leg_says_what_was_calibrated(leg):
    _, prov = leg
    for key in ("coupling.alpha_gain", "coupling.beta_threshold_pr_deg", "pr.springs.rate_per_ms"):
        assert prov[key].startswith("calibrated: studies/calibrate_leg.py"), key
    assert prov["coupling.beta_threshold_fe_deg"].startswith("published: ")


def test_t5_forward_joints_lock_at_one_period(forward):
    periods = stepping.joint_periods_ms(forward, TRANSIENT_MS)
    assert all(450.0 <= p <= 550.0 for p in periods.values()), periods
    assert max(periods.values()) - min(periods.values()) <= 0.01 * periods["fti"], periods


# T5 "stance = retraction + depression + flexion", read at the leg calibration's own floor
# (studies/calibrate_leg.py COORDINATION_FLOOR = 0.85): each stance muscle set engaged in at
# least 85 % of stance and in at most 15 % of swing. Measured on configs/params/leg.toml
# (forward, 2-6 s): in stance 0.834 / 0.828 / 0.862, in swing 0.137 / 0.271 / 0.169.
_NOT_MET = "T5 not met at the calibration's 0.85 floor by the calibrated leg (measured {})"
T5_SETS = [
    pytest.param("retraction", "stance", marks=pytest.mark.xfail(strict=True, reason=_NOT_MET.format(0.834))),
    pytest.param("depression", "stance", marks=pytest.mark.xfail(strict=True, reason=_NOT_MET.format(0.828))),
    pytest.param("flexion", "stance"),
    pytest.param("retraction", "swing"),
    pytest.param("depression", "swing", marks=pytest.mark.xfail(strict=True, reason=_NOT_MET.format(0.271))),
    pytest.param("flexion", "swing", marks=pytest.mark.xfail(strict=True, reason=_NOT_MET.format(0.169))),
]


@pytest.mark.parametrize("muscle_set, phase", T5_SETS)
def test_t5_stance_muscle_sets_engaged_in_stance_only(forward, muscle_set, phase):
    c = stepping.stance_coordination(forward, TRANSIENT_MS)
    share = c[f"{muscle_set}_set_in_{phase}"]
    if phase == "stance":
        assert share >= 0.85, c
    else:
        assert share <= 0.15, c


def test_t5_stance_is_retraction_and_flexion_by_the_angles(forward):
    c = stepping.stance_coordination(forward, TRANSIENT_MS)
    assert c["stance_alpha_rising_fraction"] >= 0.85, c
    assert c["stance_gamma_rising_fraction"] >= 0.9, c
    m = leg_metrics(forward, TRANSIENT_MS)
    assert m["retractor_stance_fraction"] >= 0.8 and m["protractor_stance_fraction"] <= 0.1, m


def test_t5_flexion_starts_within_30_ms_of_touchdown(forward):
    lags = stepping.flexion_onset_lags_ms(forward, TRANSIENT_MS)
    assert lags.size >= 6
    assert np.all(np.abs(lags) <= 30.0), lags


def _pattern(arrays, t0, t1):
    """Protractor and retractor spike shares in stance within [t0, t1), and the FTi flexion
    fraction there."""
    from stickjax.analysis import observables as ob

    t = arrays["t_ms"]
    k = (t >= t0) & (t < t1)
    stance = arrays["stance"].astype(bool)

    def share(v):
        s = ob.spike_times_ms(t[k], v[k])
        return float(np.mean(stance[np.searchsorted(t, s)])) if s.size else np.nan

    flex = ob.flexion_fraction(t[k], arrays["fti_deg"][k], arrays["fti_velocity_deg_s"][k])
    return share(arrays["protractor_mn_v_mv"]), share(arrays["retractor_mn_v_mv"]), flex


def test_t6_forward_backward_forward_switches_within_one_period(leg):
    """Paper Fig. 6: backward from 6000 ms, forward again from 9250 ms (configs/leg_switch.toml).
    Each new pattern holds from one period after the switch on; the run goes on 1 s past the
    scenario's 10 s so that the last forward window holds whole steps."""
    model, _ = leg
    scenario = sj.load_scenario(f"{ROOT}/configs/leg_switch.toml")
    assert scenario.params_path.endswith("leg.toml")
    t_end = scenario.t_end_ms + 1000.0
    tr = sj.simulate(model, scenario.build_commands(), t1_ms=t_end)
    assert bool(tr.ok)
    a = leg_arrays(model, tr)
    period = stepping.joint_periods_ms(a, TRANSIENT_MS)["fti"]
    pro_f, ret_f, flex_f = _pattern(a, TRANSIENT_MS, 6000.0)
    pro_b, ret_b, flex_b = _pattern(a, 6000.0 + period, 9250.0)
    pro_f2, ret_f2, _ = _pattern(a, 9250.0 + period, t_end)
    assert ret_f >= 0.8 and pro_f <= 0.1  # forward: retractor in stance
    assert pro_b >= 0.8 and ret_b <= 0.2  # backward: protractor in stance, retractor in swing
    assert ret_f2 >= 0.8 and pro_f2 <= 0.1
    assert abs(flex_b - flex_f) <= 0.05  # FE pattern unchanged
    ctr_f = np.ptp(a["ctr_deg"][(a["t_ms"] >= TRANSIENT_MS) & (a["t_ms"] < 6000.0)])
    ctr_b = np.ptp(a["ctr_deg"][(a["t_ms"] >= 6000.0 + period) & (a["t_ms"] < 9250.0)])
    assert ctr_b == pytest.approx(ctr_f, abs=2.0)  # LD pattern unchanged


@pytest.fixture(scope="module")
def freeze_runs(leg, forward):
    """The three T7 command times of the forward run, and a run frozen at each."""
    import sys

    sys.path.insert(0, f"{ROOT}/studies")
    from calibrate_leg import AFTER_MS

    model, _ = leg
    tr = sj.simulate(model, LegCommands.forward(*FORWARD), t1_ms=AFTER_MS + 1200.0)
    times = stepping.freeze_times_ms(leg_arrays(model, tr), AFTER_MS)
    # Each run is measured up to 2.5 s after its command. They are integrated to the latest of
    # those ends and cut there: one saved grid, so the three share one compiled solve (the steps
    # before a cut are the same as in a run that ended there; the last one differs at the
    # tolerance's level).
    t_end = max(times.values()) + 2500.0
    runs = {}
    for phase, t_cmd in times.items():
        tr = sj.simulate(model, LegCommands.sideward(t_cmd), t1_ms=t_end)
        assert bool(tr.ok)
        a = leg_arrays(model, tr)
        keep = a["t_ms"] <= t_cmd + 2500.0 + 1e-9
        runs[phase] = (t_cmd, {k: v[keep] if np.shape(v)[:1] == keep.shape else v for k, v in a.items()})
    return runs


@pytest.mark.parametrize(
    "phase, target_deg",
    [("end_of_protractor_burst", 28.0), ("after_retractor_onset", 102.0), ("end_of_retractor_burst", 128.0)],
)
def test_t7_alpha0_calibrated_to_its_target_and_alpha_stationary(freeze_runs, phase, target_deg):
    """The three α0 values are calibration targets (calibrated to, not predicted); the
    stationarity within 500 ms and LD/FE stepping on are not in the calibration."""
    t_cmd, a = freeze_runs[phase]
    m = leg_metrics(a, TRANSIENT_MS, t_cmd)
    assert m["thc_stationary_deg"] == pytest.approx(target_deg, abs=5.0), m
    assert m["thc_drift_deg_per_step"] < 2.0
    assert stepping.settle_time_ms(a, t_cmd) <= 500.0
    after = a["t_ms"] > t_cmd + 500.0  # LD and FE keep stepping
    assert np.ptp(a["ctr_deg"][after]) > 30.0 and np.ptp(a["fti_deg"][after]) > 40.0


@pytest.mark.default_codegen  # the committed record, made with the default generator (the older one: 2.6e-4° off)
def test_t7_alpha0_phase_study_is_what_the_code_gives(leg):
    """studies/t7_alpha0_phase.py: at least 12 command times over one PR cycle; one of them,
    on the steep part of the curve, re-simulated here equals the committed record."""
    import json
    import sys

    sys.path.insert(0, f"{ROOT}/studies")
    from t7_alpha0_phase import alpha0_after_command

    record = json.loads(open(f"{ROOT}/studies/results/t7_alpha0_phase.json").read())
    assert len(record["curve"]) >= 12
    assert [d["delay_ms"] for d in record["retractor_onset_delay"]] == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    steep = max(record["curve"], key=lambda r: min(abs(r["alpha0_deg"] - 28.0), abs(r["alpha0_deg"] - 128.0)))
    model, _ = leg
    again = alpha0_after_command(model, steep["command_ms"])  # the record's integrator, diffrax
    assert again["alpha0_deg"] == pytest.approx(steep["alpha0_deg"], abs=1e-6)
    lean = alpha0_after_command(model, steep["command_ms"], backend="lean")  # to the tolerance's error
    assert lean["alpha0_deg"] == pytest.approx(steep["alpha0_deg"], abs=1e-2)


def test_t7_three_command_times_give_three_distinct_angles(freeze_runs):
    alpha0 = sorted(leg_metrics(a, TRANSIENT_MS, t)["thc_stationary_deg"] for t, a in freeze_runs.values())
    assert np.min(np.diff(alpha0)) > 10.0, alpha0
