"""The least-squares fitter (stickjax.fit.least_squares): exit flags, the screen, the period
that does not fall off a cliff where a run stops oscillating, and the Laplace step's flat
direction."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, commands, model_trial

from stickjax.analysis.observables import crossing_period_ms, period_or_window_ms
from stickjax.fit.constraints import Bounded, Positive
from stickjax.fit.drive import DriveLine
from stickjax.fit.joint import JointOptions, JointSpec, joint_loss_function
from stickjax.fit.least_squares import (
    best_found_by,
    central_jacobian,
    latin_hypercube_box,
    least_squares,
    screen_candidates,
    screen_starts,
    solver_record,
)
from stickjax.fit.likelihood import LikelihoodSettings, trial_likelihood_data
from stickjax.fit.param_paths import Subject
from stickjax.fit.uncertainty import FlatDirectionError, laplace
from stickjax.solve.settings import RunSettings

X = jnp.linspace(0.0, 1.0, 25)


def _decay(free, args, static):
    """Residuals of a two-parameter exponential against data made at a = 2, b = 3."""
    del static
    return free["a"] * jnp.exp(-free["b"] * X) - args


def _decay_loss(free, args, static):
    r = _decay(free, args, static)
    return 0.5 * jnp.sum(jnp.square(r)), None


DATA = 2.0 * jnp.exp(-3.0 * X)


def test_each_start_ends_with_its_exit_flag():
    """A start that converges says so, one out of steps says 'step budget', a NaN start says
    'non-finite' and does not stop the others; the final loss, gradient and steps are reported."""
    free0 = {"a": jnp.asarray([1.0, 9.0, jnp.nan]), "b": jnp.asarray([1.0, 0.05, 1.0])}
    wide = least_squares(_decay, free0, DATA, max_steps=60, rtol=1e-10, atol=1e-10)
    assert wide.state["exit_flags"][0] == "converged"
    assert wide.state["exit_flags"][2] == "non-finite" and 2 in wide.failed
    assert np.allclose(np.asarray(wide.state["best_free"]["a"])[0], 2.0, rtol=1e-8)
    assert np.allclose(np.asarray(wide.state["best_free"]["b"])[0], 3.0, rtol=1e-8)
    assert wide.state["grad_norm_free"][0] < 1e-8
    short = least_squares(_decay, free0, DATA, max_steps=2, rtol=1e-12, atol=1e-12)
    assert short.state["exit_flags"][:2] == ["step budget", "step budget"]
    assert short.state["steps_per_start"][:2] == [2, 2]
    record = solver_record(wide, {"picked": [0, 1, 2], "losses": [1.0, 2.0, np.nan]}, points=3, tolerances={})
    assert record["starts_converged_fraction"] == pytest.approx(sum(f == "converged" for f in record["exit_flags"]) / 3)
    assert record["screen"]["finite_fraction"] == pytest.approx(2 / 3)
    # the history holds the loss of every start at every step (None where it is not finite)
    assert len(wide.history) >= 2 and wide.history[-1][2] is None and wide.history[-1][0] < 1e-12


def _sawtooth(free, args, static):
    """½ Σ r² = ½ (y − 2)² + 0.3 (½ − frac(3y)) + 10: a smooth bowl at y = 2 on a sawtooth that
    falls inside each tooth and rises 0.3 at each edge, like a loss that steps where a spike
    count changes. The exact derivative sees the fall (−0.9), not the trend (0)."""
    del args, static
    y = free["y"]
    saw = 0.3 * (0.5 - (3.0 * y - jnp.floor(3.0 * y)))
    return jnp.stack([y - 2.0, jnp.sqrt(2.0 * (saw + 10.0))])


def test_central_differences_match_the_exact_jacobian_on_a_smooth_problem():
    flat = jnp.asarray([1.7, 2.4])
    fn = lambda v: _decay({"a": v[0], "b": v[1]}, DATA, None)  # noqa: E731
    assert np.allclose(central_jacobian(fn, flat, 1e-4), jax.jacfwd(fn)(flat), rtol=1e-6, atol=1e-8)
    free0 = {"a": jnp.asarray([1.0]), "b": jnp.asarray([1.0])}
    fit = least_squares(_decay, free0, DATA, max_steps=60, rtol=1e-10, atol=1e-10, jacobian="central", fd_step=1e-4)
    assert fit.state["exit_flags"] == ["converged"]
    assert np.allclose(np.asarray(fit.state["best_free"]["a"]), 2.0, rtol=1e-7)
    assert np.allclose(np.asarray(fit.state["best_free"]["b"]), 3.0, rtol=1e-7)
    with pytest.raises(ValueError, match="jacobian"):
        least_squares(_decay, free0, DATA, max_steps=2, jacobian="backward")


def test_a_secant_jacobian_sees_the_trend_across_steps_the_exact_one_misses():
    """On the sawtooth the exact Jacobian follows the teeth's fall and stops at a tooth's edge,
    y = 7/3; central differences over ± 0.5 (wider than a tooth) find the bowl's bottom, y = 2,
    at a lower loss and in fewer steps."""
    free0 = {"y": jnp.asarray([0.0, -3.0])}
    kw = {"max_steps": 100, "rtol": 1e-6, "atol": 1e-6}
    exact = least_squares(_sawtooth, free0, None, **kw)
    secant = least_squares(_sawtooth, free0, None, **kw, jacobian="central", fd_step=0.5)
    assert np.allclose(np.asarray(exact.state["best_free"]["y"]), 7.0 / 3.0, atol=1e-3)
    assert np.allclose(np.asarray(secant.state["best_free"]["y"]), 2.0, atol=0.05)
    assert np.all(np.asarray(secant.state["best_loss"]) < np.asarray(exact.state["best_loss"]) - 0.05)
    assert max(secant.state["steps_per_start"]) < min(exact.state["steps_per_start"])
    assert secant.state["exit_flags"] == ["converged", "converged"]


def test_best_found_by_counts_the_starts_near_the_best():
    assert best_found_by(np.asarray([10.0, 10.05, 10.2, np.nan, 30.0])) == 2
    assert best_found_by(np.asarray([np.nan])) == 0


def test_the_screen_draws_inside_the_boxes_and_keeps_the_lowest_losses():
    first = {"a": np.asarray([np.log(2.5)]), "b": np.asarray([[0.0, 0.0]])}
    constraints = {"a": Positive(), "b": Bounded(0.0, 4.0)}
    cand = screen_candidates(first, constraints, {"a": 0.25}, {"a": np.log(2.0)}, points=64, factor=2.0, seed=1)
    assert cand["a"].shape == (65,) and cand["b"].shape == (65, 2)
    assert cand["a"][0] == first["a"][0]  # the default start comes first
    assert np.all(np.abs(cand["a"][1:] - np.log(2.0)) <= 1.96 * 0.25 + 1e-12)  # the prior's 95 % box
    b = np.asarray(Bounded(0.0, 4.0).from_free(jnp.asarray(cand["b"][1:])))
    assert np.all((b >= 0.04 - 1e-9) & (b <= 3.96 + 1e-9))
    # a Latin hypercube: each of the 64 strata of each coordinate holds exactly one point
    unit = (latin_hypercube_box(np.zeros(3), np.ones(3), 64, seed=0) * 64).astype(int)
    assert all(sorted(unit[:, j]) == list(range(64)) for j in range(3))
    cands = {"a": np.asarray([1.0, 2.0, 9.0, np.nan]), "b": np.asarray([1.0, 3.0, 0.1, 1.0])}
    starts, picked, loss = screen_starts(_decay_loss, cands, DATA, None, keep=2, chunk=3)
    assert list(picked) == [1, 0] and np.isnan(loss[3])
    assert np.allclose(np.asarray(starts["a"]), [2.0, 1.0])


def test_a_screen_smaller_than_a_chunk_is_not_padded_up_to_one(monkeypatch):
    """Four candidates with the CPU's chunk of 32 run as one batch of four, not of 32."""
    import importlib

    lsq = importlib.import_module("stickjax.fit.least_squares")  # the module (stickjax.fit exports the function)
    widths = []
    real = lsq.batched_loss

    def counting(loss_fn, free, args, static):
        widths.append(int(next(iter(free.values())).shape[0]))
        return real(loss_fn, free, args, static)

    monkeypatch.setattr(lsq, "batched_loss", counting)
    cands = {"a": np.asarray([1.0, 2.0, 9.0, 3.0]), "b": np.asarray([1.0, 3.0, 0.1, 1.0])}
    _, picked, _ = screen_starts(_decay_loss, cands, DATA, None, keep=1, chunk=32)
    assert widths == [4] and list(picked) == [1]
    widths.clear()
    screen_starts(_decay_loss, {k: np.concatenate([v, v]) for k, v in cands.items()}, DATA, None, keep=1, chunk=3)
    assert widths == [3, 3, 3]  # the last chunk padded to the chunk's width: one compile


def test_the_period_has_no_cliff_where_the_oscillation_dies():
    """Below the amplitude threshold the crossing period is NaN (a cliff); the fit's period is
    the window's length there, the crossing period at full amplitude, and continuous between."""
    t = jnp.arange(0.0, 4000.0, 1.0)
    mask = jnp.ones_like(t)
    amps = np.linspace(0.0, 8.0, 161)
    fit, crossing = [], []
    for a in amps:
        g = 60.0 + a * jnp.sin(2 * jnp.pi * t / 700.0)
        fit.append(float(period_or_window_ms(t, g, mask)))
        crossing.append(float(crossing_period_ms(t, g, mask)))
    fit, crossing = np.asarray(fit), np.asarray(crossing)
    assert np.all(np.isnan(crossing[amps * 2 < 5.0]))  # the old period: NaN below 5° of range
    assert np.all(np.isfinite(fit))
    assert np.allclose(fit[amps * 2 >= 5.0], crossing[amps * 2 >= 5.0])
    assert np.allclose(fit[amps * 2 <= 2.5], 3999.0)
    assert np.max(np.abs(np.diff(fit))) < 0.1 * (3999.0 - 700.0)  # no jump: the blend is smooth
    grad = jax.grad(lambda a: period_or_window_ms(t, 60.0 + a * jnp.sin(2 * jnp.pi * t / 700.0), mask))
    assert all(np.isfinite(float(grad(jnp.asarray(a)))) for a in (0.0, 1.5, 3.0, 6.0))


def test_a_flat_direction_is_named_by_the_laplace_step():
    """A loss that depends on a + b alone: no covariance, and the error names the flat direction."""

    def residuals(free):
        s = free["x.a"] + free["x.b"]
        return jnp.stack([s - 1.0, 2.0 * (s - 1.0)])

    def loss(free):
        return 0.5 * jnp.sum(jnp.square(residuals(free))), None

    free = {"x.a": jnp.asarray(0.3), "x.b": jnp.asarray(0.7)}
    with pytest.raises(FlatDirectionError, match="flat") as info:
        laplace(loss, residuals, free, {"x.a": Positive(), "x.b": Positive()}, ["t"])
    assert "ln a" in info.value.direction and "ln b" in info.value.direction
    assert "−" in info.value.direction  # a − b is the flat one


def test_the_joint_loss_and_its_gradient_stay_finite_where_the_cpg_stops(fe_model):
    """Scan g_app5 across the FE system's oscillation onset (near 0.118 nS at g_app6 = 0.1):
    the loss and its gradient are finite on both sides (the crossing period made them NaN below
    the onset: the cliff), the silent side costs more, and its gradient points towards the
    oscillation. (The loss still steps up by about 3e6 within 0.001 nS of the onset: the
    oscillation starts at full amplitude, so the γ range jumps; see docs/fitting.md.)"""
    trial = model_trial(fe_model, commands(*FORWARD), 7000.0)
    options = JointOptions(
        run=RunSettings(t_end_ms=5000.0, transient_ms=1500.0, rtol=1e-5, atol=1e-5),
        likelihood=LikelihoodSettings(n_boot=100),
        n_starts=1,
    )
    level = Bounded(-0.15, 0.15)
    spec = JointSpec(shared={"springs.k_flexor_flexion": Positive()}, per_trial={"drive.level_ns": level})
    subject = Subject(fe_model, commands(*FORWARD), DriveLine(FORWARD, angle_deg=0.0))  # the level moves g_app5
    loss, _, _ = joint_loss_function(subject, [trial_likelihood_data(trial, options.likelihood)], spec, options)
    g5 = np.asarray([0.105, 0.110, 0.115, 0.121, 0.125])
    z = {
        "springs.k_flexor_flexion": jnp.full((g5.size,), jnp.log(fe_model.springs.k_flexor_flexion)),
        "drive.level_ns": level.to_free(jnp.asarray(g5 - FORWARD[0]))[:, None],
    }
    value, grad = jax.jit(jax.vmap(jax.value_and_grad(lambda q: loss(q)[0])))(z)
    value, dlevel = np.asarray(value), np.asarray(grad["drive.level_ns"])[:, 0]
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(dlevel))
    assert np.all(np.isfinite(np.asarray(grad["springs.k_flexor_flexion"])))
    silent, oscillating = value[:3], value[3:]
    assert silent.min() > oscillating.max()
    assert np.all(dlevel[:3] < 0)  # a larger g_app5 (towards the oscillation) lowers the loss


@pytest.fixture(scope="module")
def recovery(fe_model):
    """Two model-made trial-legs at two drive levels (0.5° noise), and a Levenberg–Marquardt fit
    of the two spring constants (priors σ = 0.25) and the levels, started 30 % away."""
    from stickjax.fit.joint import joint_fit, joint_residual_function
    from stickjax.fit.param_paths import get_values, set_values
    from stickjax.fit.uncertainty import forward_mode

    truth = Subject(fe_model, commands(*FORWARD), DriveLine(FORWARD, angle_deg=-45.0))
    trials = []
    for i, lv in enumerate((0.0, 0.02)):
        s = set_values(truth, {"drive.level_ns": lv})
        trials.append(model_trial(s.model, s.effective_commands(), 7000.0, f"model_{i}", i, rtol=1e-8, atol=1e-8))
    run = RunSettings(t_end_ms=4500.0, transient_ms=1500.0, rtol=1e-8, atol=1e-8)
    options = JointOptions(
        run=run,
        likelihood=LikelihoodSettings(n_boot=100),
        n_starts=1,
        steps=15,
        method="lm",
        screen_points=0,
        level_grid=5,
    )
    data = [trial_likelihood_data(t, options.likelihood) for t in trials]
    paths = ("springs.k_flexor_flexion", "springs.k_extensor_extension")
    true = {p: float(np.asarray(get_values(truth, [p])[p])) for p in paths}
    start = set_values(truth, {paths[0]: true[paths[0]] * 1.3, paths[1]: true[paths[1]] * 0.7})
    spec = JointSpec(
        shared={p: Positive() for p in paths},
        per_trial={"drive.level_ns": Bounded(-0.08, 0.08)},
        priors={p: 0.25 for p in paths},
    )
    result = joint_fit(start, data, spec, options, progress=False)
    loss, _, _ = joint_loss_function(start, data, spec, forward_mode(options))
    residuals = joint_residual_function(start, data, spec, forward_mode(options))
    free = {p: jnp.log(jnp.asarray(result.shared[p])) for p in paths}
    free["drive.level_ns"] = Bounded(-0.08, 0.08).to_free(jnp.asarray(result.per_trial["drive.level_ns"]))
    record = laplace(loss, residuals, free, {**spec.shared, **spec.per_trial}, result.trials, spec.priors)
    return result, record, true


@pytest.mark.slow  # 206 s on the 2-core CPU (15 LM steps and the Laplace step at tolerance 1e-8)
def test_the_least_squares_fit_recovers_a_synthetic_truth_from_30_percent_away(recovery):
    """Every shared value ends within 3 Laplace standard errors of the truth, from a start
    that is more than 3 of them away (a fitter that stopped at its first step would fail)."""
    result, record, true = recovery
    assert result.solver is not None and result.steps_run > 1
    for p, x in true.items():
        se = record["values"][p]["se"]
        assert abs(result.shared[p] - x) < 3 * se, (p, result.shared[p], x, se)
        start = x * (1.3 if "flexor_flexion" in p else 0.7)
        assert abs(start - x) > 3 * se  # the start itself would fail


def test_auto_runs_a_forward_only_fit_on_numba_and_a_differentiating_one_on_jax(monkeypatch):
    import importlib.util

    def backend(**kw):
        return JointOptions(**kw).resolved().run.backend

    assert backend(method="lm", lm_jacobian="central") == "numba"  # forward runs only
    assert backend(method="cmaes") == "numba"
    assert backend(method="lm", lm_jacobian="forward") == "auto"  # forward mode through the solve
    assert backend(method="adam") == "auto"  # reverse mode
    assert backend(method="cmaes", run=RunSettings(backend="diffrax")) == "diffrax"  # asked for by name
    assert backend(method="cmaes", run=RunSettings(solver="dopri8")) == "auto"  # numba has Tsitouras 5(4) only
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "numba" else find_spec(name, *a))
    assert backend(method="cmaes") == "auto"  # without numba


def test_resuming_an_adam_checkpoint_with_least_squares_is_refused(tmp_path, fe_model):
    from stickjax.fit.joint import joint_fit

    ckpt = tmp_path / "ckpt.npz"
    ckpt.write_bytes(b"an earlier Adam fit's checkpoint")
    spec = JointSpec(shared={"springs.k_flexor_flexion": Positive()})
    subject = Subject(fe_model, commands(*FORWARD), DriveLine(FORWARD, angle_deg=0.0))
    with pytest.raises(ValueError, match="keeps none"):
        joint_fit(subject, [], spec, JointOptions(method="lm"), checkpoint=ckpt, resume=True)


def test_the_progress_bar_shows_the_lowest_loss_of_any_start(capsys):
    """The bar's "best" is the batch's lowest reported loss, not the first start to report a
    step (a 2-start leg fit showed 490.4 while its record's best was 429.3)."""
    free0 = {"a": jnp.asarray([1.9, 9.0]), "b": jnp.asarray([2.9, 0.05])}  # the first starts near the truth
    fit = least_squares(_decay, free0, DATA, max_steps=3, rtol=1e-12, atol=1e-12, progress=True)
    shown = [float(v) for v in re.findall(r"best=([0-9.e+-]+)", capsys.readouterr().err)]
    reported = [v for row in fit.history[:-1] for v in row if v is not None]
    assert shown and shown[-1] == pytest.approx(min(reported), rel=1e-3)
