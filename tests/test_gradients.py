"""T9: reverse-mode gradients w.r.t. k_E, k_F, b_v, g_app5, g_app6 against central differences.

With a fixed step the discrete solution is a smooth function of the parameters, so the
reverse-mode gradient (diffrax RecursiveCheckpointAdjoint, discretise-then-optimise) must agree
with central finite differences up to the O(h²) truncation of the difference quotient.
Tolerance 1e-4 relative (MODEL.md T9), float64.
"""

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD

import stickjax as sj

NAMES = [
    "k_extensor_extension",
    "k_flexor_extension",
    "k_extensor_flexion",
    "k_flexor_flexion",
    "b_v",
    "g_app5",
    "g_app6",
]


def _loss(theta, model):
    model = eqx.tree_at(
        lambda m: (
            m.springs.k_extensor_extension,
            m.springs.k_flexor_extension,
            m.springs.k_extensor_flexion,
            m.springs.k_flexor_flexion,
            m.joint.viscosity_b_v_g_per_s,
        ),
        model,
        tuple(theta[:5]),
    )
    cmd = sj.FECommands(sj.Schedule.constant(theta[5]), sj.Schedule.constant(theta[6]))
    y0 = eqx.tree_at(
        lambda y: (y.cpg_v_mv, y.cpg_h),
        model.initial_state(70.0),
        (jnp.asarray([-45.0, -50.0]), jnp.asarray([0.2, 0.6])),
    )  # near a CPG switch
    traj = sj.simulate(
        model,
        cmd,
        y0=y0,
        t1_ms=300.0,
        save_dt_ms=2.0,
        dt0_ms=0.02,
        stepsize_controller=dfx.ConstantStepSize(),
        max_steps=20_000,
    )
    # a loss on the angle and on the CPG, so every parameter's path (drives → CPG → MN →
    # muscles → joint) is exercised
    return jnp.mean((traj.fti_deg - 80.0) ** 2) / 100.0 + jnp.mean(traj.c6_v_mv) / 10.0


def test_T9_gradients_match_central_differences(fe_model):
    springs, joint = fe_model.springs, fe_model.joint
    theta = jnp.asarray(
        [
            springs.k_extensor_extension,
            springs.k_flexor_extension,
            springs.k_extensor_flexion,
            springs.k_flexor_flexion,
            joint.viscosity_b_v_g_per_s,
            FORWARD[0],
            FORWARD[1],
        ]
    )
    loss = jax.jit(_loss)
    grad = np.asarray(jax.jit(jax.grad(_loss))(theta, fe_model))
    fd = []
    for i in range(theta.size):
        h = 1e-5 * float(theta[i])
        e = jnp.zeros_like(theta).at[i].set(h)
        fd.append((float(loss(theta + e, fe_model)) - float(loss(theta - e, fe_model))) / (2 * h))
    fd = np.asarray(fd)
    assert np.all(np.abs(fd) > 0), dict(zip(NAMES, fd))  # every parameter matters to the loss
    rel = np.abs(grad - fd) / np.abs(fd)
    assert np.all(rel < 1e-4), dict(zip(NAMES, rel))
    assert np.all(np.isfinite(grad))


@pytest.mark.parametrize("v", [-1e4, -200.0, 0.0, 200.0, 1e4])
def test_rate_functions_nan_safe_at_extreme_voltages(fe_model, v):
    """No NaN or inf in the vector field or its gradient, even far outside physiology."""
    y = fe_model.initial_state()
    y = eqx.tree_at(lambda s: (s.cpg_v_mv, s.in_v_mv, s.mn_v_mv), y, (jnp.full(2, v), jnp.full(4, v), jnp.full(2, v)))
    cmd = sj.FECommands(sj.Schedule.constant(0.2), sj.Schedule.constant(0.1))

    def f(y):
        dy = fe_model(0.0, y, cmd)
        return sum(jnp.sum(x) for x in jax.tree.leaves(dy))

    val, g = jax.value_and_grad(f)(y)
    assert np.isfinite(float(val))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(g))
