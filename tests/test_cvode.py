"""CVODE's BDF method on the numba field (solver "cvode_bdf", stickjax.solve.cvode): one run, its
switch times and step budget, its errors, and the sweep's stiff pass through it."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, commands

import stickjax as sj
from stickjax.fit import sweep as S
from stickjax.fit.param_paths import Subject, set_values
from stickjax.fit.random_params import random_samples
from stickjax.solve import cvode
from stickjax.solve.lean import STEP_BUDGET

pytest.importorskip("numba", reason="solver cvode_bdf runs on the numba field (pip install 'stickjax[cpu]')")
pytest.importorskip("sksundae", reason="solver cvode_bdf needs scikit-sundae (pip install 'stickjax[cpu]')")

#: the stiff-fallback tests' short runs (tests/test_stiff_fallback.py): 0.5 s, 2000 steps
RUN = sj.RunSettings(t_end_ms=500.0, transient_ms=100.0, max_steps=2000)
#: a corner set of `make random-params` (seed 0) that Tsit5 cannot finish in 2000 steps, and the
#: steep-gate set on which Kvaerno5's chord stages fail (test_stiff_fallback.py)
STIFF, STEEP = 1, 415


@pytest.fixture(scope="module")
def tight(fe_model):
    """The calibrated FE system, 1 s with a step of g_app5 at 400 ms, Tsit5 at 1e-10."""
    cmds = sj.FECommands(sj.Schedule([0.2095, 0.16], [400.0]), sj.Schedule.constant(FORWARD[1]))
    ref = sj.simulate(fe_model, cmds, t1_ms=1000.0, rtol=1e-10, atol=1e-10, max_steps=10**6)
    return cmds, ref


def test_cvode_bdf_runs_the_fe_system_across_a_switch_time(fe_model, tight):
    cmds, ref = tight
    tr = sj.simulate(fe_model, cmds, t1_ms=1000.0, solver="cvode_bdf")
    assert bool(tr.ok) and (tr.solver, tr.backend) == ("cvode_bdf", "numba")
    assert int(tr.num_steps) > 100 and int(tr.num_rejected_steps) == 0
    np.testing.assert_array_equal(np.asarray(tr.ts_ms), np.asarray(ref.ts_ms))
    err = np.abs(np.asarray(tr.fti_deg) - np.asarray(ref.fti_deg))
    assert err.max() < 0.1, err.max()  # BDF at 1e-6: measured 0.045 deg over 3 s
    # the tighter tolerance is closer: CVODE's own error, not a fixed offset
    finer = sj.simulate(fe_model, cmds, t1_ms=1000.0, solver="cvode_bdf", rtol=1e-9, atol=1e-9)
    assert np.abs(np.asarray(finer.fti_deg) - np.asarray(ref.fti_deg)).max() < err.max() / 10
    # the same object through RunSettings, as job files name it
    run = sj.RunSettings(t_end_ms=1000.0, transient_ms=100.0, solver="cvode_bdf")
    assert run.solver_name == "cvode_bdf" and isinstance(run.make_solver(), cvode.CvodeBDF)


def test_cvode_bdf_reports_its_step_budget(fe_model, tight):
    cmds, _ = tight
    tr = sj.simulate(fe_model, cmds, t1_ms=1000.0, solver="cvode_bdf", max_steps=50)
    assert int(tr.result_code) == STEP_BUDGET and int(tr.num_steps) == 50 and not bool(tr.ok)
    assert np.isinf(np.asarray(tr.fti_deg)[-1])  # nothing saved past the last step


def test_cvode_bdf_refuses_what_it_cannot_do(fe_model):
    import diffrax

    cmds = commands(*FORWARD)
    with pytest.raises(ValueError, match="backend 'numba'"):
        sj.simulate(fe_model, cmds, t1_ms=10.0, solver="cvode_bdf", backend="diffrax")
    with pytest.raises(ValueError, match="own step control"):
        sj.simulate(
            fe_model, cmds, t1_ms=10.0, solver="cvode_bdf", stepsize_controller=diffrax.PIDController(1e-6, 1e-6)
        )
    with pytest.raises(TypeError, match="'cvode_bdf'"):
        sj.simulate(fe_model, cmds, t1_ms=10.0, solver="bdf")


def test_a_restart_finishes_a_run_that_cvode_gives_up_on_and_keeps_the_screen_clear(fe_model, capfd, monkeypatch):
    """The stiff corner set: CVODE gives up on its first step (from the run's first step of
    0.01 ms) and starts afresh, with its own first step; without fresh starts the run fails.
    SUNDIALS's messages about it stay off the screen."""
    samples, _ = random_samples(fe_model, 1000, seed=0, corner_fraction=0.1)
    s = set_values(Subject(fe_model, commands(*FORWARD)), {k: jnp.asarray(v[STIFF]) for k, v in samples.items()})
    kw = dict(t1_ms=RUN.t_end_ms, solver="cvode_bdf", max_steps=100_000)
    tr = sj.simulate(s.model, s.effective_commands(), **kw)
    assert bool(tr.ok)
    out = capfd.readouterr()
    assert "Error" not in out.out + out.err
    monkeypatch.setattr(cvode, "MAX_RESTARTS", -1)  # the first step CVODE gives up on ends the run
    assert not bool(sj.simulate(s.model, s.effective_commands(), **kw).ok)


def test_the_sweep_stiff_pass_through_cvode(fe_model):
    samples, _ = random_samples(fe_model, 1000, seed=0, corner_fraction=0.1)
    base = S.get_values(Subject(fe_model, commands(*FORWARD)), list(samples))
    sets = {k: np.stack([v[STIFF], np.asarray(base[k]).reshape(v[1].shape), v[STEEP]]) for k, v in samples.items()}
    options = S.SweepOptions(run=RUN, chunk_size=8, stiff_solver="cvode_bdf", stiff_max_steps=100_000)
    assert options.stiff_options().backend == "numba"
    res = S.sweep(fe_model, commands(*FORWARD), sets, options=options, progress=False)
    assert list(res.metrics["ok"]) == [True, True, True]
    assert list(res.metrics["solver"]) == ["cvode_bdf", "tsit5", "cvode_bdf"]
    assert res.fallback is not None and (res.fallback["solver"], res.fallback["tried"]) == ("cvode_bdf", 2)
    assert "newton_retry" not in res.fallback  # the Newton pass is Kvaerno5's
    # the stiff pass ran its two samples on worker processes; each took the steps of the same
    # run in this process
    assert cvode._POOL and cvode.pool_size() >= 1
    subject = Subject(fe_model, commands(*FORWARD))
    for i in (0, 2):
        s = set_values(subject, {k: jnp.asarray(v[i]) for k, v in sets.items()})
        kw = dict(t1_ms=RUN.t_end_ms, save_dt_ms=RUN.save_dt_ms, max_steps=options.stiff_max_steps)
        one = sj.simulate(s.model, s.effective_commands(), solver="cvode_bdf", **kw)
        g = np.asarray(one.fti_deg)[np.asarray(one.ts_ms) >= RUN.transient_ms]
        assert int(res.metrics["num_steps"][i]) == int(one.num_steps)
        np.testing.assert_allclose(
            [res.metrics["fti_min_deg"][i], res.metrics["fti_max_deg"][i]], [g.min(), g.max()], rtol=1e-12
        )
    with pytest.raises(ValueError, match="Tsitouras 5"):
        S.resolve_sweep_backend(S.SweepOptions(run=sj.RunSettings(solver="kvaerno5"), backend="numba"), 1)


def test_a_script_without_a_main_guard_is_not_run_again_by_the_workers(tmp_path):
    """The pool's workers are spawned: without ``__main__`` hidden meanwhile, each would run the
    user's script again (three times here) and the pool would break."""
    import subprocess
    import sys

    from conftest import ROOT

    script = tmp_path / "study.py"
    script.write_text(
        "import jax\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "import jax.numpy as jnp\n"
        "import stickjax as sj\n"
        "print('TOP-LEVEL RUN', flush=True)\n"
        f"model, _ = sj.load_params({ROOT + '/configs/params/fe.toml'!r})\n"
        "def run(g):\n"
        "    c = sj.FECommands(sj.Schedule.constant(g), sj.Schedule.constant(0.1))\n"
        "    return sj.simulate(model, c, t1_ms=200.0, solver='cvode_bdf', backend='numba').num_steps\n"
        "print('STEPS', jax.jit(jax.vmap(run))(jnp.array([0.2, 0.21, 0.22])).tolist(), flush=True)\n"
    )
    out = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=600,
        env={**__import__("os").environ, "STICKJAX_CVODE_PROCESSES": "2"},
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.count("TOP-LEVEL RUN") == 1, out.stdout
    assert "STEPS [" in out.stdout


def test_a_worker_that_dies_leaves_its_run_to_this_process(tmp_path, monkeypatch):
    import os

    from stickjax.solve.lean import SUCCESS

    monkeypatch.setattr(cvode, "_POOL", [])  # a pool of this test's own
    field = tmp_path / "dying_0.py"  # dy/dt = -y here; a worker process that runs it dies
    field.write_text(
        f"import os\n\ndef field(t, y, p, out):\n    if os.getpid() != {os.getpid()}:\n        os._exit(3)\n"
        "    out[0] = -y[0]\n"
    )
    args = (np.zeros(0), np.ones(1), 0.0, 1.0, np.array([0.0, 1.0]), np.zeros(0), 0.01, 1e-9, 1e-9, 10_000)
    with pytest.warns(RuntimeWarning, match="worker process died"):
        saved, steps, _, code = cvode.run_in_pool(str(field), *args)
    assert code == SUCCESS and steps > 10
    np.testing.assert_allclose(saved[:, 0], np.exp([0.0, -1.0]), rtol=1e-6)
    assert not cvode._POOL  # the broken pool is dropped; the next batch makes a new one


def test_a_switch_time_ends_a_segment():
    """dy/dt steps from 0 to 1 at t = 0.5: told the switch time, CVODE stops there and starts
    afresh, and y(1) = 0.5 to rounding; stepping through the step costs it more steps."""

    def field(t, y, p, out):
        out[0] = 1.0 if t >= 0.5 else 0.0

    args = (np.zeros(0), np.zeros(1), 0.0, 1.0, np.array([0.0, 0.5, 1.0]))
    told = cvode.cvode_solve(field, *args, np.array([0.5]), 0.01, 1e-9, 1e-9, 100_000)
    blind = cvode.cvode_solve(field, *args, np.zeros(0), 0.01, 1e-9, 1e-9, 100_000)
    assert told[3] == blind[3] == 0
    assert abs(told[0][-1, 0] - 0.5) < 1e-12 and told[0][1, 0] == 0.0
    assert blind[1] > told[1]


def test_the_default_stiff_solver_is_cvode_on_a_gpu_machine_too(monkeypatch):
    """CVODE on the host's cores finished the fallback on one H200 machine where Kvaerno5 under
    vmap on the card did not (studies/results/random_parameters_h200/), so "auto" no longer asks which
    JAX backend runs; without numba or scikit-sundae it is Kvaerno5."""
    from stickjax.solve import settings

    for platform in ("cpu", "gpu"):
        monkeypatch.setattr(settings.jax, "default_backend", lambda p=platform: p)
        assert settings.default_stiff_solver() == "cvode_bdf"
        assert S.SweepOptions(run=RUN).resolved_stiff_solver() == "cvode_bdf"
    monkeypatch.setattr(settings, "_cvode_missing", lambda: [("sksundae", "scikit-sundae>=1.2")])
    assert settings.default_stiff_solver() == "kvaerno5"


def test_sundials_warnings_stay_off_the_screen_and_nothing_else_is_lost(fe_model, capfd):
    """CVODE warns through SUNDIALS's logger, which writes to the process's standard output where
    Python's redirect_stdout does not reach ("t + h = t": a first step below the time's
    rounding). Those lines are dropped; anything else written to either descriptor meanwhile
    comes through."""
    import os

    cmds = commands(*FORWARD)
    tr = sj.simulate(fe_model, cmds, t0_ms=1e6, t1_ms=1e6 + 20.0, dt0_ms=1e-12, solver="cvode_bdf")
    assert bool(tr.ok)
    out = capfd.readouterr()
    assert "[WARNING]" not in out.out + out.err
    with cvode.sundials_log_off_screen():
        os.write(1, b"[WARNING][rank 0][cvode.c:1516][CVode] Internal t = 1 and h = 1e-16 ...\nkept on 1\n")
        os.write(2, b"kept on 2\n[ERROR][rank 0][cvode.c:1][CVode] planted\n")
    out = capfd.readouterr()
    assert (out.out, out.err) == ("kept on 1\n", "kept on 2\n")
