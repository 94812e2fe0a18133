"""The three-joint leg (work in progress, issue 3): parameters, structure, forward stepping."""

import numpy as np
import pytest
from conftest import FORWARD, ROOT, commands

import stickjax as sj
from stickjax import data as d
from stickjax import paths  # noqa: F401  (the leg is addressed like the FE system)
from stickjax.leg import LegCommands

LEG_PARAMS = f"{ROOT}/configs/params/leg_initial.toml"


@pytest.fixture(scope="module")
def leg():
    model, prov = sj.load_params(LEG_PARAMS, "leg")
    return model, prov


def test_leg_parameters_carry_provenance(leg):
    model, prov = leg
    assert len(prov) > 200
    assert {p.split(":")[0] for p in prov.values()} <= {"published", "analogue", "calibrated"}
    assert prov["coupling.beta_threshold_fe_deg"] == "published" and float(model.coupling.beta_threshold_fe_deg) == 50.0
    # PR and LD carry the published femur inertia I_FT (eq. 3); nothing reconstructed is "published"
    for name in ("pr", "ld"):
        assert prov[f"{name}.joint.inertia_tibia_g_mm2"] == "published"
        assert float(getattr(model, name).joint.inertia_tibia_g_mm2) == pytest.approx(0.73103, abs=1e-5)
        assert prov[f"{name}.cpg.g_nap_ns"].startswith("analogue: FE system value")
    assert prov["coupling.beta_threshold_pr_deg"].startswith("calibrated")


def test_fe_inside_the_leg_equals_the_isolated_system_without_sensory_input(leg, fe_model):
    """With the β pathway off, the leg's FE part is the isolated FE system, state for state."""
    model, _ = leg
    import equinox as eqx

    quiet = eqx.tree_at(lambda m: m.coupling.beta_to_fe_ns, model, np.asarray(0.0))
    tr_leg = sj.simulate(quiet, LegCommands.forward(*FORWARD), t1_ms=2500.0)
    tr_fe = sj.simulate(fe_model, commands(*FORWARD), t1_ms=2500.0)
    assert bool(tr_leg.ok) and bool(tr_fe.ok)
    # The leg's adaptive steps differ (67 states), so compare at solver accuracy.
    np.testing.assert_allclose(np.rad2deg(np.asarray(tr_leg.ys.fe.gamma_rad)), np.asarray(tr_fe.fti_deg), atol=0.05)


def test_forward_stepping_locks_all_joints_at_one_period(leg):
    """T5, first clause only (the leg is not calibrated yet): α, β and γ step at one period
    of 500 ± 50 ms with the starting parameters."""
    model, _ = leg
    tr = sj.simulate(model, LegCommands.forward(*FORWARD), t1_ms=6000.0)
    assert bool(tr.ok)
    t = np.asarray(tr.ts_ms)
    k = t >= 2000.0
    angles = {
        "alpha": np.asarray(model.alpha_deg(tr.ys)),
        "beta": np.asarray(model.beta_deg(tr.ys)),
        "gamma": np.rad2deg(np.asarray(tr.ys.fe.gamma_rad)),
    }
    periods = {}
    for name, x in angles.items():
        s = d.summarize_steps(d.segment_steps(t[k], x[k]))
        assert s.n_steps >= 6 and np.ptp(x[k]) > 40.0, name
        periods[name] = s.period_ms
    assert all(450.0 <= p <= 550.0 for p in periods.values()), periods
    assert max(periods.values()) - min(periods.values()) <= 2.0, periods
