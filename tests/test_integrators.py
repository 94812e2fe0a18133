"""UnrolledTsit5 is diffrax's Tsit5 with the stage loop written out: same steps, same results."""

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
from conftest import FORWARD, commands

import stickjax as sj
from stickjax.solve.integrators import UnrolledTsit5


def _oscillator(t, y, args):
    # a damped, driven oscillator with a pytree state; args scales the drive
    x, v = y["x"], y["v"]
    return {"x": v, "v": -4.0 * x - 0.3 * v + args * jnp.sin(1.7 * t)}


def _solve(solver, drive, jumps=None):
    y0 = {"x": jnp.asarray([1.0, -0.5]), "v": jnp.asarray([0.0, 2.0])}
    controller = dfx.PIDController(rtol=1e-7, atol=1e-7, jump_ts=jumps)
    sol = dfx.diffeqsolve(
        dfx.ODETerm(_oscillator),
        solver,
        0.0,
        10.0,
        0.05,
        y0,
        args=drive,
        saveat=dfx.SaveAt(ts=jnp.linspace(0.0, 10.0, 137)),  # interpolated: uses the dense output
        stepsize_controller=controller,
    )
    return sol.ys, sol.stats["num_steps"], sol.stats["num_accepted_steps"]


def test_unrolled_tsit5_equals_diffrax_tsit5_adaptive_with_dense_output():
    ys_a, n_a, acc_a = _solve(dfx.Tsit5(), 0.8)
    ys_b, n_b, acc_b = _solve(UnrolledTsit5(), 0.8)
    assert int(n_a) == int(n_b) and int(acc_a) == int(acc_b)
    assert int(n_a) > int(acc_a)  # some steps were rejected: the FSAL state survived rejection
    for k in ("x", "v"):
        np.testing.assert_allclose(ys_b[k], ys_a[k], rtol=0, atol=1e-12)


def test_unrolled_tsit5_after_jumps_under_vmap():
    # Announced jumps force the first stage to be re-evaluated (made_jump), here under vmap
    jumps = jnp.asarray([2.5, 6.0])
    drives = jnp.asarray([0.0, 0.5, 1.5])
    ys_a, _, _ = jax.vmap(lambda d: _solve(dfx.Tsit5(), d, jumps))(drives)
    ys_b, _, _ = jax.vmap(lambda d: _solve(UnrolledTsit5(), d, jumps))(drives)
    for k in ("x", "v"):
        np.testing.assert_allclose(ys_b[k], ys_a[k], rtol=0, atol=1e-12)


def test_unrolled_tsit5_on_the_fe_system_and_its_gradient(fe_model):
    ts = jnp.arange(0.0, 300.5, 1.0)

    def loss(g5, solver):
        tr = sj.simulate(fe_model, commands(g5, FORWARD[1]), t1_ms=300.0, save_ts_ms=ts, solver=solver)
        return jnp.mean(tr.fti_deg), tr.num_steps

    (la, na), ga = jax.value_and_grad(lambda g: loss(g, dfx.Tsit5()), has_aux=True)(FORWARD[0])
    (lb, nb), gb = jax.value_and_grad(lambda g: loss(g, UnrolledTsit5()), has_aux=True)(FORWARD[0])
    assert int(na) == int(nb)
    np.testing.assert_allclose(lb, la, rtol=1e-10)
    np.testing.assert_allclose(gb, ga, rtol=1e-7)
    assert np.isfinite(gb) and gb != 0.0


def test_default_solver_and_state_layout_follow_the_backend(monkeypatch):
    # benchmarks/unrolled_tsit5.py and benchmarks/flat_state.py: unrolled stages and the pytree
    # state on GPUs, diffrax's Tsit5 and the flat state on the CPU
    from stickjax.solve.simulate import default_flat_state, default_solver

    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert isinstance(default_solver(), UnrolledTsit5) and default_flat_state() is False
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert type(default_solver()) is dfx.Tsit5 and default_flat_state() is True
