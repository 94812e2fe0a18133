"""The stiff fallback: samples the explicit solver gives up on are run again with Kvaerno5, those
it gives up on too with Kvaerno5's stages solved by Newton's method, and those that leaves with
Tsit5 at ten times its budget."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, ROOT, commands

import stickjax as sj
from stickjax.fit import sweep as S
from stickjax.fit.param_paths import Subject, set_values
from stickjax.fit.random_params import random_samples
from stickjax.io.job_files import load_sweep_job
from stickjax.solve.settings import default_stiff_solver

# 0.5 s with a budget of 2000 steps: the calibrated system needs about 1600 Tsit5 steps, the random
# set below (a corner of the sampling ranges, of `make random-params`) more than 16 000 a second.
# One setting for every test here, so that the Kvaerno5 sweep compiles once (about 10 s).
RUN = sj.RunSettings(t_end_ms=500.0, transient_ms=100.0, max_steps=2000)


@pytest.fixture(scope="module")
def two_sets(fe_model):
    """The stiff random set (index 1 of the campaign's seed 0) and the calibrated values."""
    samples, _ = random_samples(fe_model, 1000, seed=0, corner_fraction=0.1)
    base = S.get_values(Subject(fe_model, commands(*FORWARD)), list(samples))
    return {k: np.stack([v[1], np.asarray(base[k]).reshape(v[1].shape)]) for k, v in samples.items()}


#: a fast-spiking random set (index 941 of the campaign, its MNs at 213 Hz): not stiff, so Kvaerno5
#: cannot finish it in 2000 steps either, but Tsit5 does in about 8400 (studies/remaining_failures.py)
FAST = 941
#: a steep-gate random set (index 415 of the campaign): Kvaerno5's chord stages fail on it within
#: the budget, its Newton stages finish it in about 280 steps
STEEP = 415


@pytest.fixture(scope="module")
def swept(fe_model, two_sets):
    """The two sets, a third whose first swept value is NaN, the fast-spiking set and the
    steep-gate set, with and without the fallback."""
    samples, _ = random_samples(fe_model, 1000, seed=0, corner_fraction=0.1)
    four = {k: np.concatenate([v, v[1:], samples[k][[FAST, STEEP]]]) for k, v in two_sets.items()}
    four[next(iter(four))][2] = np.nan
    options = S.SweepOptions(run=RUN, chunk_size=8, stiff_solver="kvaerno5")  # CVODE's pass: test_cvode.py
    with_fallback = S.sweep(fe_model, commands(*FORWARD), four, options=options, progress=False)
    explicit_only = S.sweep(
        fe_model, commands(*FORWARD), four, options=S.SweepOptions(run=RUN, chunk_size=8, stiff_fallback=False),
        progress=False,
    )  # fmt: skip
    return with_fallback, explicit_only


def test_the_explicit_solver_gives_up_on_the_stiff_set_and_kvaerno5_finishes_it(swept):
    fb, explicit = swept
    assert list(explicit.metrics["ok"]) == [False, True, False, False, False]
    assert [S.FAILURES[int(i)] for i in explicit.metrics["failure"][[0, 3, 4]]] == ["step budget"] * 3
    assert list(fb.metrics["ok"]) == [True, True, False, True, True]
    assert list(fb.metrics["solver"]) == ["kvaerno5", "tsit5", "tsit5", "tsit5", "kvaerno5_newton"]
    assert fb.metrics["num_steps"][0] < RUN.max_steps and fb.metrics["num_steps"][4] < RUN.max_steps
    # the fast set: Kvaerno5 gave up on it too (both stage solvers), and Tsit5 finished it with
    # more than its budget; the steep-gate set: the chord stages gave up, Newton's finished it
    assert RUN.max_steps < fb.metrics["num_steps"][3] <= 10 * RUN.max_steps
    # the NaN set fails too, but its vector field is NaN at the start: no stiff problem, not tried
    assert fb.fallback == {
        "solver": "kvaerno5", "rtol": RUN.rtol, "atol": RUN.atol, "max_steps": RUN.max_steps, "tried": 3, "finished": 1,
        "wall_time_s": fb.fallback["wall_time_s"],
        "not_tried_non_finite_start": 1,
        "newton_retry": {
            "solver": "kvaerno5_newton", "tried": 2, "finished": 1,
            "wall_time_s": fb.fallback["newton_retry"]["wall_time_s"],
        },
        "long_retry": {  # on the backend the sweep ran on: auto is numba on this CPU
            "solver": "tsit5", "backend": "numba", "max_steps": 10 * RUN.max_steps, "tried": 1, "finished": 1,
            "wall_time_s": fb.fallback["long_retry"]["wall_time_s"],
        },
    }  # fmt: skip
    assert fb.solver_counts() == {"kvaerno5": 1, "kvaerno5_newton": 1, "tsit5": 2}  # finished samples per solver
    # only the failed sample was run again: the other keeps its explicit result
    assert np.isfinite(fb.metrics["fti_min_deg"][1])
    for k in ("fti_min_deg", "fti_max_deg", "num_steps"):  # no whole cycle in 0.4 s: no period
        assert fb.metrics[k][1] == explicit.metrics[k][1], k
    assert list(explicit.metrics["solver"]) == ["tsit5"] * 5 and explicit.fallback is None
    off = S.SweepOptions(run=RUN, newton_retry=False, stiff_solver="kvaerno5")
    assert off.newton_options().run.solver == "kvaerno5_newton" and off.stiff_options().run.solver == "kvaerno5"


def test_the_table_names_the_solver_of_each_row(swept, tmp_path):
    fb, _ = swept
    fb.write_csv(tmp_path / "sweep.csv")
    header, *rows = (tmp_path / "sweep.csv").read_text().splitlines()
    col = header.split(",").index("solver")
    assert [r.split(",")[col] for r in rows] == ["kvaerno5", "tsit5", "tsit5", "tsit5", "kvaerno5_newton"]


def test_simulate_auto_falls_back_where_the_explicit_run_gives_up(fe_model, two_sets):
    subject = Subject(fe_model, commands(*FORWARD))
    stiff = set_values(subject, {k: jnp.asarray(v[0]) for k, v in two_sets.items()})
    # on the diffrax backend "auto" falls back to Kvaerno5 (CVODE's BDF, on auto and numba: below)
    kw = dict(t1_ms=RUN.t_end_ms, max_steps=RUN.max_steps, backend="diffrax")
    explicit = sj.simulate(stiff.model, stiff.effective_commands(), **kw)
    assert not bool(explicit.ok) and explicit.solver == "tsit5"
    auto = sj.simulate(stiff.model, stiff.effective_commands(), solver="auto", **kw)
    assert bool(auto.ok) and auto.solver == "kvaerno5"
    cpu = sj.simulate(stiff.model, stiff.effective_commands(), solver="auto", **{**kw, "backend": "auto"})
    assert bool(cpu.ok) and cpu.solver == default_stiff_solver()  # cvode_bdf where this CPU has it
    # against a tight reference (CVODE's BDF at 1e-9, within 0.0004 ms and 0.00003 deg of Tsit5
    # at 1e-9 on random sets, stiff_fallback_accuracy_cvode.json; Tsit5 would need far more steps)
    tight = sj.simulate(
        stiff.model, stiff.effective_commands(), solver="cvode_bdf", rtol=1e-9, atol=1e-9, t1_ms=RUN.t_end_ms,
        max_steps=200_000,
    )  # fmt: skip
    assert bool(tight.ok)
    np.testing.assert_allclose(np.asarray(auto.fti_deg), np.asarray(tight.fti_deg), atol=0.05)
    np.testing.assert_allclose(np.asarray(cpu.fti_deg), np.asarray(tight.fti_deg), atol=0.05)
    # the steep-gate set: the chord stages give up too (auto tries Newton's only then; the sweep
    # test above shows the chord stages failing on it), the Newton stages finish it
    samples, _ = random_samples(fe_model, 1000, seed=0, corner_fraction=0.1)
    steep = set_values(subject, {k: jnp.asarray(v[STEEP]) for k, v in samples.items()})
    newton = sj.simulate(steep.model, steep.effective_commands(), solver="auto", **kw)
    assert bool(newton.ok) and newton.solver == "kvaerno5_newton"
    calm = sj.simulate(fe_model, commands(*FORWARD), solver="auto", **kw)
    assert bool(calm.ok) and calm.solver == "tsit5"
    with pytest.raises(ValueError, match="concrete values"):
        jax.jit(lambda m: sj.simulate(m, commands(*FORWARD), solver="auto", t1_ms=10.0).ys)(fe_model)
    with pytest.raises(TypeError, match="'auto'"):
        sj.simulate(fe_model, commands(*FORWARD), solver="kvaerno5", t1_ms=10.0)


def test_the_sweep_table_of_a_job_file_switches_the_fallback():
    cfg = f"{ROOT}/configs/sweep_gapp.toml"
    assert load_sweep_job(cfg).options.stiff_fallback is True
    on = load_sweep_job(cfg).options
    assert on.long_retry_options().run.max_steps == on.long_retry_factor * on.run.max_steps
    assert on.long_retry_options().backend == "vmap"
    fast = load_sweep_job(cfg, ['sweep.backend="numba"', 'sweep.stiff_solver="kvaerno5"']).options
    assert fast.long_retry_options().backend == "numba" and fast.stiff_options().backend == "vmap"  # Kvaerno5 not
    # "auto" (the file's): CVODE on the numba field where this CPU has numba and scikit-sundae,
    # with 10x the explicit budget (a CVODE run waits for no other), else Kvaerno5 through vmap
    auto = on.stiff_options()
    assert on.stiff_solver == "auto" and auto.run.solver == on.resolved_stiff_solver()
    if auto.run.solver == "cvode_bdf":
        assert auto.backend == "numba" and auto.run.max_steps == on.long_retry_factor * on.run.max_steps
    else:
        assert auto.run.solver == "kvaerno5" and auto.backend == "vmap" and auto.run.max_steps == on.run.max_steps
    off = load_sweep_job(
        cfg, ["sweep.stiff_fallback=false", "sweep.stiff_max_steps=2000", 'sweep.stiff_solver="kvaerno5"']
    ).options
    assert off.stiff_fallback is False and off.stiff_options().run.max_steps == 2000
    assert (off.stiff_options().run.rtol, off.stiff_options().run.atol) == (on.run.rtol, on.run.atol)
    tight = load_sweep_job(cfg, ["sweep.stiff_tolerance_factor=0.01"]).options.stiff_options().run
    assert tight.rtol == pytest.approx(0.01 * on.run.rtol) and tight.atol == pytest.approx(0.01 * on.run.atol)
    with pytest.raises(Exception, match="stiff_tolerance_factor"):
        load_sweep_job(cfg, ["sweep.stiff_tolerance_factor=2"])
    short = load_sweep_job(cfg, ["sweep.long_retry=false"]).options
    with pytest.raises(ValueError, match="no long explicit pass"):
        short.long_retry_options()
    with pytest.raises(Exception, match="long_retry_factor"):
        load_sweep_job(cfg, ["sweep.long_retry_factor=1"])
    assert off.stiff_options().run.solver == "kvaerno5" and off.stiff_options().backend == "vmap"
    with pytest.raises(Exception, match="stiff_solver"):
        load_sweep_job(cfg, ["sweep.stiff_solver=tsit5"])


def test_the_kernel_marks_its_failed_lanes_and_the_fallback_reruns_them_through_vmap(fe_model, two_sets):
    """The per-lane kernel (interpret mode here) reports the stiff lane's step budget like the
    vmap path, and the fallback reruns that lane alone with Kvaerno5 through vmap."""
    with pytest.warns(RuntimeWarning, match="interpret mode"):
        res = S.sweep(
            fe_model, commands(*FORWARD), two_sets, progress=False,
            options=S.SweepOptions(run=RUN, chunk_size=8, backend="kernel", stiff_solver="kvaerno5"),
        )  # fmt: skip
    assert res.backend == "kernel"
    assert res.fallback["tried"] == 1 and res.fallback["finished"] == 1
    assert list(res.metrics["solver"]) == ["kvaerno5", "tsit5"] and bool(np.all(res.metrics["ok"]))


def test_the_cli_names_each_pass_of_the_fallback(swept):
    from stickjax.app.cli_batch import fallback_lines

    fb, explicit = swept
    lines = fallback_lines(fb.fallback)
    assert len(lines) == 4, lines
    assert "gave up on 3 samples; kvaerno5 finished 1 of them" in lines[0]
    assert "kvaerno5_newton finished 1 of the 2 left" in lines[1]
    assert f"tsit5 with {10 * RUN.max_steps} steps finished 1 of the 1 left" in lines[2]
    assert lines[3].startswith("stickjax: 1 failed samples have a vector field that is not finite")
    assert fallback_lines(explicit.fallback) == []
