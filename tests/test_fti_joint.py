"""FTi joint mechanics: eq. 13 (T1), square-wave settling (T2), eq. 3 inertia."""

import diffrax as dfx
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CALIBRATED

import stickjax as sj


@pytest.fixture(scope="module")
def joint_and_springs():
    model, prov = sj.load_params(CALIBRATED)
    # every FTi mechanics value is the paper's own (the tibia inertia derived from its Table 2)
    assert all(
        prov[f"joint.{k}"].startswith("published: Knops et al. 2013 Table 1")
        for k in ("lever_d_mm", "viscosity_b_v_g_per_s", "extensor_l0_mm", "flexor_l0_mm")
    )
    assert prov["joint.inertia_tibia_g_mm2"].startswith("derived: I_T = m_T l_T^2 / 3")
    return model.joint, model.springs


def test_T1_eq13_spring_ratios_within_3_percent(joint_and_springs):
    joint, _ = joint_and_springs
    a_e = float(joint.spring_ratio(jnp.deg2rad(45.0)))
    a_f = float(joint.spring_ratio(jnp.deg2rad(110.0)))
    # published a_E = 0.0136, a_F = 0.5808 (section 3.1); tolerance 3 % (MODEL.md T1)
    assert abs(a_e / 0.0136 - 1) < 0.03, a_e
    assert abs(a_f / 0.5808 - 1) < 0.03, a_f


def test_fibre_length_equals_l0_at_90_degrees(joint_and_springs):
    joint, _ = joint_and_springs
    l_e, l_f = joint.fibre_lengths_mm(jnp.deg2rad(90.0))
    np.testing.assert_allclose([l_e, l_f], [1.41, 2.11], rtol=1e-12)


def test_T2_square_wave_settles_at_45_and_110(joint_and_springs):
    """Switch the published constant sets every 250 ms; γ settles before each switch."""
    joint, springs = joint_and_springs
    period = 500.0

    def field(t, y, args):
        flexing = (jnp.floor(t / (period / 2)) % 2) == 1  # piecewise constant: jumps announced below
        k_e = jnp.where(flexing, springs.k_extensor_flexion, springs.k_extensor_extension)
        k_f = jnp.where(flexing, springs.k_flexor_flexion, springs.k_flexor_extension)
        return jnp.stack(joint.vector_field(y[0], y[1], k_e, k_f))

    ts = jnp.arange(0.0, 2000.0 + 1e-9, 1.0)
    jumps = jnp.arange(250.0, 2000.0, 250.0)
    sol = dfx.diffeqsolve(
        dfx.ODETerm(field),
        dfx.Tsit5(),
        0.0,
        2000.0,
        0.01,
        jnp.asarray([jnp.deg2rad(45.0), 0.0]),
        saveat=dfx.SaveAt(ts=ts),
        stepsize_controller=dfx.ClipStepSizeController(dfx.PIDController(rtol=1e-9, atol=1e-9), jump_ts=jumps),
    )
    gamma = np.rad2deg(np.asarray(sol.ys[:, 0]))
    t = np.asarray(ts)
    for end in np.arange(500.0, 2000.0 + 1, 250.0):  # the state just before each switch
        value = gamma[np.searchsorted(t, end) - 1]
        target = 110.0 if int(end / 250) % 2 == 0 else 45.0
        assert abs(value - target) <= 1.0, (end, value)
        # settled: it moved less than 0.5° over the last 50 ms before the switch
        assert abs(value - gamma[np.searchsorted(t, end - 50.0)]) < 0.5


def test_effective_femur_inertia_eq3():
    i_ft = sj.effective_femur_inertia_g_mm2(0.006, 12.0, 0.002, 12.0, jnp.pi / 4, 1.92)
    assert float(i_ft) == pytest.approx(0.73103, abs=5e-5)


def test_t1_holds_with_either_reading_of_the_rest_pennation():
    """docs/model.md: the rest pennation derived from h/l0 (used) and the printed Table 1 angles
    both meet T1; the study's derived reading is the library's eq. 13."""
    import importlib.util

    from conftest import ROOT

    spec = importlib.util.spec_from_file_location("pennation_t1", f"{ROOT}/studies/pennation_t1.py")
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    model, _ = sj.load_params(CALIBRATED)
    j = model.joint
    assert study.spring_ratio(j, 45.0, None) == pytest.approx(float(j.spring_ratio(jnp.deg2rad(45.0))), rel=1e-12)
    assert study.spring_ratio(j, 110.0, None) == pytest.approx(float(j.spring_ratio(jnp.deg2rad(110.0))), rel=1e-12)
    for phi0 in (None, study.PRINTED_DEG):
        assert abs(study.spring_ratio(j, 45.0, phi0) / 0.0136 - 1) < 0.03
        assert abs(study.spring_ratio(j, 110.0, phi0) / 0.5808 - 1) < 0.03
