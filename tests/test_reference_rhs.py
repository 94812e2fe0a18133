"""The numba reference vector field of benchmarks/reference_rhs.py (used to benchmark against
CVODE and SciPy) equals stickjax's leg vector field to 1e-10 relative at random states."""

import sys

import numpy as np
import pytest
from conftest import ROOT

pytest.importorskip("numba")
sys.path.insert(0, f"{ROOT}/benchmarks")


def test_reference_rhs_matches_the_jax_vector_field():
    import jax
    from jax.flatten_util import ravel_pytree
    from reference_rhs import STATE_SIZE, pack, rhs

    import stickjax as sj
    from stickjax.model.leg import LegCommands

    leg, _ = sj.load_params(f"{ROOT}/configs/params/leg.toml", "leg")
    y0 = leg.initial_state()
    flat0, unravel = ravel_pytree(y0)
    assert flat0.size == STATE_SIZE
    p = pack(leg)
    rng = np.random.default_rng(1)
    field = jax.jit(lambda t, y, c: ravel_pytree(leg(t, unravel(y), c))[0])
    worst = 0.0
    for _ in range(200):
        # random physiological states: voltages −90…+20 mV, gates and activations in [0, 1],
        # angles 20°–130°, angular velocities ±20 rad/s
        y = ravel_pytree(y0)[0].__array__().copy()
        for block in range(3):
            o = 19 * block
            y[o : o + 2] = rng.uniform(-90, 20, 2)
            y[o + 2 : o + 4] = rng.uniform(0, 1, 2)
            y[o + 4 : o + 10] = rng.uniform(-90, 20, 6)
            y[o + 10 : o + 17] = rng.uniform(0, 1, 7)
            y[o + 17] = np.deg2rad(rng.uniform(20, 130))
            y[o + 18] = rng.uniform(-20, 20)
        y[57:59] = rng.uniform(-90, 20, 2)
        cmd = np.asarray(
            [rng.uniform(0, 2), rng.uniform(0, 2), rng.uniform(0, 2), rng.uniform(0.15, 0.25), rng.uniform(0.05, 0.15)]
        )
        c = sj.Schedule.constant
        expected = np.asarray(field(0.0, y, LegCommands(*(c(float(x)) for x in cmd))))
        got = np.empty(STATE_SIZE)
        rhs(0.0, y, p, cmd, got)
        scale = np.maximum(np.abs(expected), 1e-12 * np.max(np.abs(expected)))
        worst = max(worst, float(np.max(np.abs(got - expected) / scale)))
    print("worst relative difference", worst)
    assert worst < 1e-10, worst


def test_reference_fe_rhs_matches_the_isolated_fe_system(fe_model):
    import jax
    from jax.flatten_util import ravel_pytree
    from reference_rhs import pack_system, rhs_fe

    import stickjax as sj

    y0 = fe_model.initial_state()
    flat0, unravel = ravel_pytree(y0)
    p = pack_system(fe_model)
    rng = np.random.default_rng(2)
    c = sj.Schedule.constant
    field = jax.jit(lambda y, g5, g6: ravel_pytree(fe_model(0.0, unravel(y), sj.FECommands(c(g5), c(g6))))[0])
    worst = 0.0
    for _ in range(100):
        y = np.asarray(flat0).copy()
        y[0:2], y[2:4] = rng.uniform(-90, 20, 2), rng.uniform(0, 1, 2)
        y[4:10], y[10:17] = rng.uniform(-90, 20, 6), rng.uniform(0, 1, 7)
        y[17], y[18] = np.deg2rad(rng.uniform(20, 130)), rng.uniform(-20, 20)
        g5, g6 = rng.uniform(0.15, 0.25), rng.uniform(0.05, 0.15)
        expected = np.asarray(field(y, g5, g6))
        got = np.empty(19)
        rhs_fe(0.0, y, p, g5, g6, got)
        scale = np.maximum(np.abs(expected), 1e-12 * np.max(np.abs(expected)))
        worst = max(worst, float(np.max(np.abs(got - expected) / scale)))
    assert worst < 1e-10, worst
