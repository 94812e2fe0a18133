"""sweep(): agreement with single runs, masking of failures, and sharding over forced CPU
devices (the same results on 4 devices as on 1)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import FORWARD, ROOT, commands

import stickjax as sj
from stickjax.analysis import observables as ob
from stickjax.fit import sweep as S

OPTS = dict(run=sj.RunSettings(t_end_ms=3500.0, transient_ms=1500.0))
AXES = {"commands.g_app5_ns": [0.15, 0.21, 0.27], "commands.g_app6_ns": [0.04, 0.10]}


def test_grid_order_and_errors():
    g = S.grid({"a": [1, 2], "b": [10, 20, 30]})
    assert g["a"].tolist() == [1, 1, 1, 2, 2, 2] and g["b"].tolist() == [10, 20, 30, 10, 20, 30]
    with pytest.raises(ValueError, match="empty"):
        S.grid({"a": []})


def test_sweep_matches_single_runs_and_reports_non_oscillating(fe_model):
    res = S.sweep(
        fe_model, commands(*FORWARD), S.grid(AXES), options=S.SweepOptions(chunk_size=4, **OPTS), progress=False
    )
    assert res.n == 6 and res.n_failed == 0 and res.chunk_size == S.LANES  # rounded up to whole lanes; two padded
    for i in range(res.n):
        g5, g6 = res.samples["commands.g_app5_ns"][i], res.samples["commands.g_app6_ns"][i]
        tr = sj.simulate(fe_model, commands(g5, g6), t1_ms=OPTS["run"].t_end_ms)
        t = np.asarray(tr.ts_ms)
        k = t >= OPTS["run"].transient_ms
        gamma = np.asarray(tr.fti_deg)[k]
        period = ob.step_period_ms(t[k], gamma) if np.ptp(gamma) >= 5.0 else np.nan
        np.testing.assert_allclose(res.metrics["period_ms"][i], period, rtol=1e-9, equal_nan=True)
        np.testing.assert_allclose(res.metrics["fti_min_deg"][i], gamma.min(), rtol=1e-9)
        assert res.metrics["oscillating"][i] == np.isfinite(period)
    # (0.21, 0.04) and (0.27, 0.04) hold the leg still (see the sweep heatmap): no period.
    assert not res.metrics["oscillating"][[2, 4]].any() and np.isnan(res.metrics["period_ms"][[2, 4]]).all()


def test_diverging_sample_is_masked(fe_model):
    # About 7.8k solver steps for the normal sample, 9.8k for the stiff one (measured).
    samples = {
        "springs.k_extensor_extension": [2700.0, 2700.0 * 3e3],
        "springs.k_flexor_flexion": [197.47, 197.47 * 3e3],
    }
    res = S.sweep(
        fe_model,
        commands(*FORWARD),
        samples,
        options=S.SweepOptions(
            run=sj.RunSettings(t_end_ms=3500.0, transient_ms=1500.0, max_steps=8_800, rtol=1e-5, atol=1e-5),
            stiff_fallback=False,  # the explicit solver's failure itself (tests/test_stiff_fallback.py)
        ),
        progress=False,
    )
    assert res.metrics["ok"].tolist() == [True, False] and res.n_failed == 1
    assert np.isnan(res.metrics["period_ms"][1]) and np.isfinite(res.metrics["period_ms"][0])
    # The reason is reported: the stiff sample ran out of its step budget.
    assert [S.FAILURES[int(c)] for c in res.metrics["failure"]] == ["none", "step budget"]
    assert res.failure_counts() == {"step budget": 1, "non-finite state": 0, "solver failure": 0}


def test_sweep_input_errors(fe_model):
    with pytest.raises(ValueError, match="equal length"):
        S.sweep(
            fe_model,
            commands(*FORWARD),
            {"commands.g_app5_ns": [0.1, 0.2], "commands.g_app6_ns": [0.1]},
            progress=False,
        )
    with pytest.raises(ValueError, match="unknown parameter path"):
        S.sweep(fe_model, commands(*FORWARD), {"springs.nope": [1.0]}, progress=False)
    with pytest.raises(ValueError, match="shape"):
        S.sweep(fe_model, commands(*FORWARD), {"cpg.g_leak_ns": [0.1, 0.2]}, progress=False)


FORCED = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
import stickjax as sj
from stickjax.fit import sweep as S
model, _ = sj.load_params(sys.argv[1])
cmd = sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1))
axes = json.loads(sys.argv[2])
res = S.sweep(model, cmd, S.grid(axes), options=S.SweepOptions(chunk_size=4, run=sj.RunSettings(t_end_ms=3500.0, transient_ms=1500.0)), progress=False)
print(json.dumps({"n_devices": res.n_devices, "jax_devices": jax.local_device_count(),
                  **{k: [None if v != v else float(v) for v in res.metrics[k]] for k in ("period_ms", "fti_min_deg", "fti_max_deg", "flexion_time_fraction")}}))
"""


def test_sharded_over_four_forced_cpu_devices_equals_one(fe_model):
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=4"  # the suite's flags too
    env = {**os.environ, "XLA_FLAGS": flags.strip(), "JAX_PLATFORMS": "cpu"}
    params = os.path.join(ROOT, "configs", "params", "fe.toml")
    proc = subprocess.run(
        [sys.executable, "-c", FORCED, params, json.dumps(AXES)], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    four = json.loads(proc.stdout.strip().splitlines()[-1])
    assert four["n_devices"] == 4 and four["jax_devices"] == 4
    one = S.sweep(
        fe_model, commands(*FORWARD), S.grid(AXES), options=S.SweepOptions(chunk_size=4, **OPTS), progress=False
    )
    assert one.n_devices == 1
    for k in ("period_ms", "fti_min_deg", "fti_max_deg", "flexion_time_fraction"):
        np.testing.assert_allclose(np.asarray(four[k], float), one.metrics[k], rtol=1e-6, equal_nan=True)


def test_an_unset_chunk_size_is_small_on_vmap_and_large_on_the_gpu_kernels(fe_model):
    # one GPU thread per run is latency-bound: a chunk of 64 would leave the card idle
    options = S.SweepOptions()
    assert options.chunk_size is None
    assert (options.chunk_for("vmap"), options.chunk_for("numba")) == (64, 64)
    assert options.chunk_for("cuda") == options.chunk_for("kernel") == 16384
    assert S.SweepOptions(chunk_size=24).chunk_for("cuda") == 24
    run = sj.RunSettings(t_end_ms=200.0, transient_ms=50.0)
    res = S.sweep(fe_model, commands(*FORWARD), {"commands.g_app5_ns": [0.2, 0.21]}, options=S.SweepOptions(run=run))
    assert res.chunk_size == 8  # 64, cut to the samples' whole vectors of 8


def test_cuda_warps_is_a_sweep_setting_of_job_files_and_is_validated():
    """[sweep] cuda_warps reaches SweepOptions (None: the field's default, 8 for the leg and 4 for
    the FE system, stickjax.solve.cuda_warps.default_warps); a count below 1 is refused."""
    from stickjax.io.job_files import load_sweep_job

    job = load_sweep_job(f"{ROOT}/configs/sweep_gapp.toml", ["sweep.cuda_warps=8"])
    assert job.options.cuda_warps == 8 and S.SweepOptions().cuda_warps is None
    with pytest.raises(ValueError, match="cuda_warps"):
        load_sweep_job(f"{ROOT}/configs/sweep_gapp.toml", ["sweep.cuda_warps=0"])
