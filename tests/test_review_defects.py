"""Defects found in the review of the old flat layout; each test failed before its fix."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import stickjax as sj
from stickjax.io.errors import DataError
from stickjax.io.recordings import MAX_NAN_GAP, fill_nan_gaps


@pytest.mark.parametrize(
    "build",
    [
        lambda: sj.RunSettings(t_end_ms=1000.0, transient_ms=2000.0),
        lambda: sj.FitOptions(run=sj.RunSettings(t_end_ms=1000.0, transient_ms=1000.0)),
        lambda: sj.SweepOptions(run=sj.RunSettings(t_end_ms=500.0, transient_ms=2000.0)),
    ],
)
def test_a_transient_past_the_end_is_refused(build):
    """FitOptions checked ``transient_ms < t_end_ms`` after its ``return``: the check never ran."""
    with pytest.raises(ValueError, match="transient_ms < t_end_ms"):
        build()


def test_option_objects_are_strict():
    with pytest.raises(ValueError, match="valid integer"):
        sj.FitOptions(steps=2.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="greater than 0"):
        sj.RunSettings(rtol=0.0)
    with pytest.raises(ValueError, match="solver"):
        sj.RunSettings(solver="euler")  # type: ignore[arg-type]
    assert type(sj.RunSettings(solver="dopri5").make_solver()).__name__ == "Dopri5"


def test_drawing_a_figure_leaves_the_users_backend_alone():
    """plotting called ``matplotlib.use("Agg")``, switching the backend of the whole process."""
    matplotlib = pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from stickjax.app.plotting import sweep_heatmap

    previous = matplotlib.get_backend()
    matplotlib.use("svg")
    try:
        open_before = plt.get_fignums()
        axis = np.array([0.1, 0.2, 0.1, 0.2])
        metrics = {
            "period_ms": np.array([500.0, 510, 520, 530]),
            "flexion_time_fraction": np.array([0.5, 0.52, 0.54, 0.56]),
            "oscillating": np.ones(4, bool),
        }
        sweep_heatmap("/dev/null", axis, np.array([0.1, 0.1, 0.2, 0.2]), metrics, "a", "b")
        assert matplotlib.get_backend() == "svg"
        assert plt.get_fignums() == open_before
    finally:
        matplotlib.use(previous)


def _six_leg_files(tmp_path, gap: int):
    """A minimal six-leg trial (angles, gait, speed, heading) with a run of ``gap`` missing
    frames in one column."""
    from stickjax.mjx.body import LEGS

    n = 300
    t = np.arange(n) / 200.0
    cols = {
        f"{leg}_{j}": base + 10 * np.sin(2 * np.pi * t)
        for leg in LEGS
        for j, base in (("ThC", 0.0), ("CTr", 20.0), ("FTi", 100.0))
    }
    cols["LM_FTi"][100 : 100 + gap] = np.nan

    def write(name, table):
        header = ",".join(table)
        rows = [",".join("" if np.isnan(v) else f"{v:.6f}" for v in row) for row in zip(*table.values())]
        (tmp_path / name).write_text(header + "\n" + "\n".join(rows) + "\n")

    write("trial.csv", cols)
    write("trial_gait.csv", {leg: (np.sin(2 * np.pi * t) > 0).astype(float) for leg in LEGS})
    write("trial_vel.csv", {"vel": np.full(n, 40.0)})
    write("trial_direction.csv", {"direction": np.zeros(n)})
    return tmp_path / "trial.csv"


def test_one_nan_gap_rule_for_every_loader(tmp_path):
    """load_trial refused gaps over 2 frames while the six-leg loader filled gaps of any length."""
    from stickjax.mjx.recorded_walking import load_six_legs

    short = load_six_legs(str(_six_leg_files(tmp_path, MAX_NAN_GAP)))
    assert np.all(np.isfinite(short.raw["FTi"]))
    with pytest.raises(DataError, match=r"LM_FTi' has a run of 3 NaN samples"):
        load_six_legs(str(_six_leg_files(tmp_path, MAX_NAN_GAP + 1)))
    with pytest.raises(DataError, match="LM_FTi"):
        sj.load_trial(str(_six_leg_files(tmp_path, MAX_NAN_GAP + 1)), "LM")
    with pytest.raises(DataError, match="at rows 2–2"):
        fill_nan_gaps(np.array([np.nan, 1.0, 2.0]), "f.csv", "x")  # a gap at an end is never filled


def test_the_one_adam_loop_is_plain_adam_for_one_start():
    """fit and both calibrations run through stickjax.fit.descent.descend; with one start and
    no early stopping it is exactly optax's Adam, keeping the best iterate."""
    from stickjax.fit.descent import descend

    def loss_fn(free, args, static):
        target, scale = args
        return jnp.sum(scale * (free["x"] - target) ** 2), {"x": free["x"]}

    args = (jnp.asarray([1.0, -2.0]), jnp.asarray([1.0, 3.0]))
    x0 = jnp.asarray([0.0, 0.0])
    run = descend(loss_fn, {"x": x0[None]}, args, steps=25, learning_rate=0.1, lr_decay=0.97)

    opt = optax.adam(optax.exponential_decay(0.1, 1, 0.97))
    x, state, best = x0, opt.init(x0), (np.inf, x0)
    for _ in range(25):
        loss, g = jax.value_and_grad(lambda x: loss_fn({"x": x}, args, None)[0])(x)
        if loss < best[0]:
            best = (float(loss), x)
        updates, state = opt.update(g, state, x)
        x = optax.apply_updates(x, updates)
    np.testing.assert_allclose(run.state["best_free"]["x"][0], best[1], rtol=1e-12)
    assert float(run.state["best_loss"][0]) == pytest.approx(best[0], rel=1e-12)
    assert int(run.state["step"]) == 25 and not run.failed


def test_the_descent_masks_a_start_whose_loss_is_not_finite():
    from stickjax.fit.descent import descend

    def loss_fn(free, args, static):
        return jnp.sum(jnp.log(free["x"])), None  # NaN for x < 0

    run = descend(loss_fn, {"x": jnp.asarray([[1.0], [-1.0]])}, None, steps=3, learning_rate=0.1)
    assert list(run.failed) == [1] and "non-finite" in run.failed[1]
    assert run.history[0][1] is None and run.history[0][0] is not None


def test_finite_or_none():
    from stickjax.model.numerics import finite_or_none

    assert finite_or_none(np.float64(2.5)) == 2.5 and isinstance(finite_or_none(np.float64(2.5)), float)
    assert finite_or_none(float("nan")) is None and finite_or_none(np.inf) is None and finite_or_none(None) is None


def test_the_two_flexion_measures_have_names_that_say_the_difference():
    from stickjax.analysis import observables as ob

    assert not hasattr(ob, "smooth_flexion_fraction") and not hasattr(ob, "smooth_flexing_fraction")
    # a hold (γ̇ = 0) counts as time in one, not as moving in the other
    v = jnp.asarray([100.0, 100.0, 0.0, 0.0, -100.0])
    mask = jnp.ones(5)
    time_share = float(ob.smooth_flexion_time_fraction(v, mask, 0.01))
    moving_share = float(ob.smooth_flexing_share_of_moving(v, mask, 10.0, 0.01))
    assert time_share == pytest.approx(0.4 + 0.2, abs=1e-6)  # σ(0) = 1/2 for each hold
    assert moving_share == pytest.approx(2 / 3, abs=1e-6)


def test_cli_prints_values_rounded_to_what_they_mean():
    from stickjax.app.cli import format_value

    assert format_value(509.2335694759081, 1, " ms") == "509.2 ms"
    assert format_value(0.5234042553191489) == "0.523"
    assert format_value(None) == "n/a"
    assert re.fullmatch(r"\d+\.\d°", format_value(46.21, 1, "°"))


def test_the_descent_compiles_its_step_once():
    """The start state's best loss was weak-typed, so the second step's state differed in type
    from the first's and the step compiled twice (33 s against 18 s per step in the leg fit)."""
    from stickjax.fit.descent import descend

    traces = []

    def loss_fn(free, args, static):
        traces.append(1)  # runs once per trace, not per step
        return jnp.sum((free["x"] - args) ** 2), {}

    descend(loss_fn, {"x": jnp.zeros((2, 3))}, jnp.asarray([1.0, 2.0, 3.0]), steps=4, learning_rate=0.1)
    assert len(traces) == 1
