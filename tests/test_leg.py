"""The three-joint leg with its starting parameters (configs/params/leg_initial.toml): structure,
provenance, FE inside the leg, the switch and the freeze command, gradients. The calibrated
parameters are checked against T5-T7 in test_targets_leg.py (T7's three α0 values are
calibrated to, not predicted)."""

import numpy as np
import pytest
from conftest import FORWARD, ROOT, commands

import stickjax as sj
from stickjax.analysis import steps as steps_mod
from stickjax.fit import param_paths as paths  # noqa: F401  (the leg is addressed like the FE system)
from stickjax.model.leg import LegCommands

LEG_PARAMS = f"{ROOT}/configs/params/leg_initial.toml"


@pytest.fixture(scope="module")
def leg():
    model, prov = sj.load_params(LEG_PARAMS, "leg")
    return model, prov


def test_leg_parameters_carry_provenance(leg):
    model, prov = leg
    assert len(prov) > 200
    assert {p.split(":")[0] for p in prov.values()} <= {
        "published",
        "derived",
        "analogue",
        "reconstructed",
        "calibrated",
    }
    assert (
        prov["coupling.beta_threshold_fe_deg"].startswith("published: ")
        and float(model.coupling.beta_threshold_fe_deg) == 50.0
    )
    # PR and LD carry the femur inertia I_FT derived by eq. 3 from published masses and lengths
    for name in ("pr", "ld"):
        assert prov[f"{name}.joint.inertia_tibia_g_mm2"].startswith("derived: eq. 3")
        assert float(getattr(model, name).joint.inertia_tibia_g_mm2) == pytest.approx(0.73103, abs=1e-5)
        assert prov[f"{name}.cpg.g_nap_ns"].startswith("analogue: FE system value")
    assert prov["coupling.beta_threshold_pr_deg"].startswith("reconstructed: hand-chosen start")  # leg_initial.toml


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
        s = steps_mod.summarize_steps(steps_mod.segment_steps(t[k], x[k]))
        assert s.n_steps >= 6 and np.ptp(x[k]) > 40.0, name
        periods[name] = s.period_ms
    assert all(450.0 <= p <= 550.0 for p in periods.values()), periods
    assert max(periods.values()) - min(periods.values()) <= 2.0, periods


def _leg_run(model, commands, t_end_ms=6000.0, freeze_ms=None):
    from stickjax.analysis.leg_measures import leg_arrays, leg_metrics

    tr = sj.simulate(model, commands, t1_ms=t_end_ms)
    assert bool(tr.ok)
    return leg_metrics(leg_arrays(model, tr), 2000.0, freeze_ms)


def test_forward_and_backward_swap_the_pr_muscles_between_stance_and_swing(leg):
    """Measured with the starting parameters (T5/T6 are asserted once calibrated): forward,
    the retractor fires in stance and the protractor in swing; SB instead of SF reverses it."""
    model, _ = leg
    c = sj.Schedule.constant
    fwd = _leg_run(model, LegCommands.forward(*FORWARD))
    bwd = _leg_run(model, LegCommands(c(0.0), c(1.0), c(0.0), c(FORWARD[0]), c(FORWARD[1])))
    assert fwd["retractor_stance_fraction"] > 0.8 and fwd["protractor_stance_fraction"] < 0.1
    assert bwd["protractor_stance_fraction"] > 0.8 and bwd["retractor_stance_fraction"] < 0.1
    # LD and FE patterns do not change with the direction
    assert abs(fwd["fti_flexion_fraction"] - bwd["fti_flexion_fraction"]) < 0.05
    assert fwd["ctr_min_deg"] == pytest.approx(bwd["ctr_min_deg"], abs=1.0)


def test_freeze_command_holds_alpha_while_ld_and_fe_step(leg, tmp_path):
    """The sideward scenario through the CLI: after the freeze command α is stationary."""
    import json

    from stickjax.app.cli import main

    out = tmp_path / "side"
    assert (
        main(["simulate", f"{ROOT}/configs/leg_sideward.toml", "--out", str(out), "--no-progress", "--no-figure"]) == 0
    )
    m = json.loads((out / "summary.json").read_text())["metrics"]
    assert m["thc_drift_deg_per_step"] < 2.0
    assert m["ctr_max_deg"] - m["ctr_min_deg"] > 40.0 and m["fti_max_deg"] - m["fti_min_deg"] > 40.0
    for key in (
        "step_period_ms",
        "thc_min_deg",
        "thc_max_deg",
        "ctr_min_deg",
        "ctr_max_deg",
        "fti_min_deg",
        "fti_max_deg",
        "fti_flexion_fraction",
        "protractor_stance_fraction",
        "retractor_stance_fraction",
        "thc_stationary_deg",
    ):
        assert key in m


@pytest.mark.slow  # about 40 s on 2 cores; the leg's sensitivity map checks its gradients too (make sensitivity)
def test_leg_gradients_match_central_differences(leg):
    """Reverse mode through the whole leg (fixed step, 200 ms) for parameters of each joint
    system, the coupling and the commands, against central differences (1e-4 relative)."""
    import diffrax as dfx
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    model, _ = leg
    getters = [
        lambda m: m.pr.springs.k_flexor_flexion,
        lambda m: m.ld.joint.viscosity_b_v_g_per_s,
        lambda m: m.fe.springs.k_extensor_extension,
        lambda m: m.coupling.beta_to_fe_ns,
        lambda m: m.switching.cross_ns,
    ]

    def loss(theta):
        m = eqx.tree_at(lambda m: [g(m) for g in getters[:4]], model, list(theta[:4]))
        m = eqx.tree_at(getters[4], m, jnp.stack([theta[4], theta[4]]))
        c = sj.Schedule.constant
        cmd = LegCommands(c(1.0), c(0.0), c(0.0), c(theta[5]), c(0.1))
        y0 = m.initial_state()
        tr = sj.simulate(
            m,
            cmd,
            y0=y0,
            t1_ms=200.0,
            save_dt_ms=2.0,
            dt0_ms=0.02,
            stepsize_controller=dfx.ConstantStepSize(),
            max_steps=20_000,
        )
        alpha, beta = m.alpha_deg(tr.ys), m.beta_deg(tr.ys)
        gamma = jnp.rad2deg(tr.ys.fe.gamma_rad)
        return jnp.mean((alpha - 90.0) ** 2 + (beta - 60.0) ** 2 + (gamma - 80.0) ** 2) / 100.0

    theta = jnp.asarray([float(g(model)) if g(model).ndim == 0 else float(g(model)[0]) for g in getters] + [0.2095])
    grad = np.asarray(jax.jit(jax.grad(loss))(theta))
    f = jax.jit(loss)
    for i in range(theta.size):
        # Richardson-extrapolated central differences (O(h^4)); the cross connections barely act
        # in forward stepping, so their step is larger to keep round-off (eps·loss/h) small.
        h = (1e-2 if i == 4 else 1e-4) * abs(float(theta[i]))

        def central(step, i=i):
            return (float(f(theta.at[i].add(step))) - float(f(theta.at[i].add(-step)))) / (2 * step)

        fd = (4.0 * central(h / 2) - central(h)) / 3.0
        assert np.isfinite(grad[i])
        assert grad[i] == pytest.approx(fd, rel=1e-4, abs=1e-12), (i, grad[i], fd)
        assert abs(grad[i]) > 1e-8  # every path is exercised
