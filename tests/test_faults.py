"""Faults and bad input, tried as a campaign: corrupt inputs, output folders that cannot take
results, full disks, killed fits, random parameters, determinism and the numerical edge.

Each fault must give a clear error that names the file (or a masked, reported failure), and no
result may be lost or half-written. The README's "What happens when" table lists them.
"""

import errno
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SMALL_FIT

from stickjax.app.cli import checkpoint_path, main

SIM_CFG = Path(ROOT) / "configs" / "fti_forward.toml"
FIT_CFG = Path(ROOT) / "configs" / "fit_fti.toml"
PARAMS = Path(ROOT) / "configs" / "params" / "fe.toml"
SHORT = ["--set", "simulation.t_end_ms=300.0", "--set", "simulation.transient_ms=100.0", "--no-figure", "--no-progress"]


def _no_staging_left(folder: Path) -> bool:
    return not [p.name for p in folder.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


# --------------------------------------------------------------------------------------------
# Corrupt inputs: a clear error naming the file; nothing written.


def _trial_csv(path: Path, rows: int = 400) -> Path:
    t = np.arange(rows) / 200.0
    fti = 180.0 - (80.0 + 30.0 * np.sin(2 * np.pi * t / 0.8))
    path.write_text("RM_FTi,RM_CTr\n" + "".join(f"{float(a)!r},40.0\n" for a in fti))
    return path


@pytest.mark.parametrize(
    "case",
    ["truncated", "foreign"],
)
def test_a_corrupt_checkpoint_is_refused_before_any_compute(tmp_path, capsys, case):
    out = tmp_path / "fit"
    ck = checkpoint_path(out)
    if case == "truncated":
        from stickjax.fit.descent import save_checkpoint

        save_checkpoint(ck, {"x": np.zeros(100)}, {"fingerprint": "f", "history": [], "failed": {}})
        ck.write_bytes(ck.read_bytes()[:200])
    else:
        np.savez(ck, weights=np.ones(3))
    argv = ["fit", str(FIT_CFG), "--synthetic-if-missing", "--resume", "--out", str(out), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"{ck}: not a readable stickjax checkpoint" in err
    assert not out.exists() and ck.exists()  # the user's file is neither used nor deleted


def test_a_parameter_file_with_nan_or_infinity_names_file_and_key(tmp_path, capsys):
    text = PARAMS.read_text()
    for bad in ("nan", "inf"):
        p = tmp_path / f"{bad}.toml"
        p.write_text(re.sub(r"(tau_h_max_ms = \{ value = )[^,]+", rf"\g<1>{bad}", text, count=1))
        # The scenario points at the broken file through a path override.
        cfg = tmp_path / f"scenario_{bad}.job"
        cfg.write_text(SIM_CFG.read_text().replace('params = "params/fe.toml"', f'params = "{p}"'))
        out = tmp_path / f"o_{bad}"
        assert main(["simulate", str(cfg), "--out", str(out)] + SHORT) == 2
        err = capsys.readouterr().err
        assert f"{p}: 'tau_h_max_ms' must be finite, got {bad}" in err, err
        assert not out.exists()


def test_a_csv_cut_mid_row_names_the_file_and_row(tmp_path, capsys):
    csv = _trial_csv(tmp_path / "trial.csv")
    text = csv.read_text()
    csv.write_text(text[: text.rindex(",") - 3])  # the last row loses its second field
    out = tmp_path / "ev"
    assert main(["evaluate", str(PARAMS), "--trial", str(csv), "--leg", "RM", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "trial.csv: row" in err and "cut mid-row" in err
    assert not out.exists()


def test_a_gait_file_of_the_wrong_length_names_the_gait_file(tmp_path, capsys):
    csv = _trial_csv(tmp_path / "trial.csv")
    (tmp_path / "trial_gait.csv").write_text("RM\n" + "1\n" * 399)
    out = tmp_path / "ev"
    assert main(["evaluate", str(PARAMS), "--trial", str(csv), "--leg", "RM", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "trial_gait.csv: column 'RM' has 399 rows but trial.csv has 400" in err
    assert not out.exists()


def test_a_file_that_is_not_toml_names_the_file(tmp_path, capsys):
    bad = tmp_path / "job.toml"
    bad.write_text('job = "fit"\n[fit\nsteps = 3\n')
    out = tmp_path / "o"
    assert main(["fit", str(bad), "--out", str(out)]) == 2
    assert "job.toml: not valid TOML" in capsys.readouterr().err
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# Output folders, permissions, a full disk.


def test_a_non_empty_output_folder_is_refused_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "sim"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["simulate", str(SIM_CFG), "--out", str(out)] + SHORT) == 2
    assert "exists and is not empty; pass --overwrite" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine"
    assert main(["simulate", str(SIM_CFG), "--out", str(out), "--overwrite"] + SHORT) == 0
    assert (out / "summary.json").is_file() and not (out / "notes.txt").exists()  # replaced whole
    assert _no_staging_left(tmp_path)
    (tmp_path / "file").write_text("x")
    assert main(["simulate", str(SIM_CFG), "--out", str(tmp_path / "file")] + SHORT) == 2
    assert "exists and is not a folder" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere: permissions cannot be tested as root")
def test_an_output_folder_that_cannot_be_written_is_refused_before_compute(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        assert main(["simulate", str(SIM_CFG), "--out", str(locked / "sim")] + SHORT) == 2
        assert "cannot write under" in capsys.readouterr().err
    finally:
        locked.chmod(0o700)


def test_the_write_check_refuses_a_read_only_place(tmp_path, monkeypatch):
    """The same check, for any user (root included): the probe write fails."""
    from stickjax.app import outputs

    def no_space(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(outputs.tempfile, "mkdtemp", no_space)
    assert "cannot write under" in outputs.check_out(tmp_path / "sim", overwrite=False)


def test_a_full_disk_while_writing_leaves_no_partial_folder(tmp_path, capsys, monkeypatch):
    """Text writes into the staging folder fail half-way with ENOSPC, as on a full disk."""
    real = Path.write_text

    def full(self, data, *a, **k):
        if ".tmp-" in self.parent.name:
            real(self, data[: len(data) // 2], *a, **k)
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real(self, data, *a, **k)

    monkeypatch.setattr(Path, "write_text", full)
    out = tmp_path / "sim"
    assert main(["simulate", str(SIM_CFG), "--out", str(out)] + SHORT) == 1
    err = capsys.readouterr().err
    assert "No space left on device" in err and "nothing was written" in err
    assert not out.exists() and _no_staging_left(tmp_path)


# --------------------------------------------------------------------------------------------
# Numerical edge.


def test_a_fit_in_float32_is_refused_with_the_reason():
    code = (
        "import stickjax as sj\n"
        "from stickjax.fit.joint import joint_fit, JointSpec\n"
        "try:\n"
        "    joint_fit(None, [], JointSpec(shared={}))\n"
        "except RuntimeError as e:\n"
        "    print(e)\n"
    )
    env = {**os.environ, "JAX_ENABLE_X64": "0", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert "joint_fit needs float64 (JAX is in float32)" in out.stdout, out.stderr
    assert "jax_enable_x64" in out.stdout


# --------------------------------------------------------------------------------------------
# Random parameters across the whole sampling ranges: no crash; failures masked with a reason.


def test_failure_codes_name_the_reason():
    import diffrax as dfx
    import jax.numpy as jnp

    from stickjax.fit.sweep import FAILURES, failure_code

    ok, budget = dfx.RESULTS.successful._value, dfx.RESULTS.max_steps_reached._value
    other = dfx.RESULTS.internal_error._value
    codes = [
        int(failure_code(jnp.asarray(c), jnp.asarray(f)))
        for c, f in ((ok, True), (budget, True), (ok, False), (other, True))
    ]
    assert [FAILURES[c] for c in codes] == ["none", "step budget", "non-finite state", "solver failure"]


def test_sixty_four_random_fe_parameter_sets_run_and_every_failure_has_a_reason(fe_model):
    """64 sets (6 at corners) over every parameter of fe.toml, through ``sweep``: it does not
    crash; a failed sample has NaN metrics and a reason; a step-budget failure used its whole
    budget; the failure rates per region are reported. (1000 sets: studies/random_parameters.py.)"""
    from conftest import FORWARD, commands

    import stickjax as sj
    from stickjax.fit import sweep as S
    from stickjax.fit.random_params import failure_by_region, random_samples, sampling_ranges

    samples, coords = random_samples(fe_model, 64, seed=0, corner_fraction=0.1)
    assert set(samples) == set(sampling_ranges(fe_model)) and len(samples) > 60  # every parameter
    run = sj.RunSettings(t_end_ms=1000.0, transient_ms=400.0, max_steps=4000)
    res = S.sweep(
        fe_model,
        commands(*FORWARD),
        samples,
        options=S.SweepOptions(chunk_size=32, run=run, stiff_fallback=False),
        progress=False,
    )
    ok, code = res.metrics["ok"], res.metrics["failure"]
    assert res.n == 64 and np.array_equal(ok, code == 0)
    assert 0 < res.n_failed < 64  # the campaign reaches both kinds of region
    assert np.all(np.isnan(res.metrics["period_ms"][~ok]))
    assert np.all(res.metrics["num_steps"][code == 1] == 4000)
    assert sum(res.failure_counts().values()) == res.n_failed
    report = failure_by_region(coords, ~ok, n_corner=6)
    assert report["failure_rate"] == pytest.approx(res.n_failed / 64)
    assert len(report["per_parameter"]) == sum(np.asarray(v[0]).size for v in samples.values())


# --------------------------------------------------------------------------------------------
# Inputs at the numerical edge: a finite vector field and gradient.


def _edge_state(y, volts_mv: float, angle_deg: float):
    import jax
    import jax.numpy as jnp

    def edge(path, x):
        name = jax.tree_util.keystr(path)
        if name.endswith("_mv"):
            return jnp.full_like(x, volts_mv)
        if name.endswith("_rad") and "omega" not in name:
            return jnp.full_like(x, np.deg2rad(angle_deg))
        return x

    return jax.tree_util.tree_map_with_path(edge, y)


@pytest.mark.parametrize("system", ["fe", "leg"])
def test_start_states_at_the_numerical_edge_give_a_finite_field_and_gradient(system):
    """Every membrane potential at ±10⁴ mV and every joint angle at −30° or 250°: the vector
    field, its gradient with respect to the parameters and to the state are finite."""
    import jax
    import jax.numpy as jnp

    import stickjax as sj

    const = sj.Schedule.constant
    if system == "fe":
        model, _ = sj.load_params(PARAMS)
        cmd = sj.FECommands(const(0.2095), const(0.1))
    else:
        from stickjax.model.leg import LegCommands

        model, _ = sj.load_params(Path(ROOT) / "configs" / "params" / "leg.toml", system="leg")
        cmd = LegCommands(const(0.3), const(0.0), const(0.0), const(0.2095), const(0.1))
    y0 = model.initial_state()

    def total(m, y):
        return sum(jnp.sum(x) for x in jax.tree.leaves(m(0.0, y, cmd)))

    finite = lambda tree: all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))  # noqa: E731
    field = jax.jit(lambda m, y: m(0.0, y, cmd))  # compiled once for the four edge states
    grad = jax.jit(jax.grad(total, argnums=(0, 1)))
    for volts in (1e4, -1e4):
        for angle in (-30.0, 250.0):
            y = _edge_state(y0, volts, angle)
            assert finite(field(model, y)), (volts, angle)
            g_model, g_state = grad(model, y)
            assert finite(g_model) and finite(g_state), (volts, angle)


# --------------------------------------------------------------------------------------------
# Determinism.


@pytest.mark.default_codegen  # bit-level agreement across batch sizes (XLA's older CPU generator: 1.8e-8)
def test_a_sweep_does_not_depend_on_its_chunk_size(fe_model):
    from conftest import FORWARD, commands

    import stickjax as sj
    from stickjax.fit import sweep as S

    samples = S.grid({"commands.g_app5_ns": np.linspace(0.18, 0.23, 5), "joint.viscosity_b_v_g_per_s": [10.0, 14.0]})
    run = sj.RunSettings(t_end_ms=1800.0, transient_ms=800.0)
    cols = [
        S.sweep(
            fe_model,
            commands(*FORWARD),
            samples,
            options=S.SweepOptions(chunk_size=c, run=run, stiff_fallback=False),
            progress=False,
        )
        for c in (1, 5, 16)
    ]
    assert [r.chunk_size for r in cols] == [8, 8, 16]  # chunk 16 holds all 10 samples, 1 and 5 need two chunks
    for r in cols[1:]:
        for k in ("period_ms", "fti_min_deg", "fti_max_deg", "flexion_time_fraction", "num_steps"):
            np.testing.assert_allclose(r.metrics[k], cols[0].metrics[k], rtol=1e-12, atol=0, err_msg=k)


def _without_times(record):
    if isinstance(record, dict):
        return {k: _without_times(v) for k, v in record.items() if "wall" not in k and "time_s" not in k}
    if isinstance(record, list):
        return [_without_times(v) for v in record]
    return record


def test_two_runs_of_a_job_give_identical_outputs(tmp_path):
    """simulate and sweep twice on the CPU: summary.json (wall times aside) and sweep.csv are
    bitwise identical."""
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        assert main(["simulate", str(SIM_CFG), "--out", str(out / "sim")] + SHORT) == 0
        sets = ['grid."commands.g_app5_ns"=[0.2, 0.22]', 'grid."commands.g_app6_ns"=[0.1]']
        sets += ["simulation.t_end_ms=1500.0", "simulation.transient_ms=500.0"]
        argv = ["sweep", str(Path(ROOT) / "configs" / "sweep_gapp.toml"), "--out", str(out / "sweep"), "--no-figure"]
        assert main(argv + ["--no-progress"] + [x for s in sets for x in ("--set", s)]) == 0
    one = json.loads((a / "sim" / "summary.json").read_text())
    two = json.loads((b / "sim" / "summary.json").read_text())
    assert _without_times(one) == _without_times(two)
    assert (a / "sweep" / "sweep.csv").read_bytes() == (b / "sweep" / "sweep.csv").read_bytes()


# --------------------------------------------------------------------------------------------
# A killed fit.

KILL_SETS = [
    'data.fit=["Animal12_110415_00_32:RM", "Animal12_110415_00_32:LM"]',
    "fit.steps=6",
    "fit.n_starts=2",
    "fit.patience=50",
    "fit.checkpoint_every=1",
    "synthetic.duration_ms=4500.0",
    *SMALL_FIT,
]


def _fit_argv(out: Path, nowhere: Path) -> list[str]:
    sets = [x for s in KILL_SETS for x in ("--set", s)]
    return [
        "fit",
        str(FIT_CFG),
        "--data",
        str(nowhere),
        "--synthetic-if-missing",
        "--out",
        str(out),
        "--no-figure",
    ] + sets


@pytest.mark.slow  # three short fits in subprocesses (about 3 minutes on 2 cores)
def test_a_fit_killed_after_a_checkpoint_resumes_to_the_uninterrupted_result(tmp_path):
    """``kill -9`` after the second checkpoint: no partial output folder, and ``--resume``
    finishes with the uninterrupted fit's values (to 1e-9), losing at most one interval."""
    import signal
    import time

    from stickjax.fit.descent import check_checkpoint

    nowhere = tmp_path / "nowhere"
    whole = tmp_path / "whole"
    assert main(_fit_argv(whole, nowhere) + ["--no-progress"]) == 0
    out = tmp_path / "killed"
    ck = checkpoint_path(out)
    cmd = [sys.executable, "-m", "stickjax.app.cli"] + _fit_argv(out, nowhere) + ["--no-progress"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 600
    steps_done = 0
    while time.monotonic() < deadline and proc.poll() is None:
        if ck.exists():
            try:
                steps_done = len(check_checkpoint(ck)["history"])
            except ValueError:
                steps_done = 0  # caught mid-replace: try again
            if steps_done >= 2:
                break
        time.sleep(0.2)
    assert proc.poll() is None, "the fit ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()  # absent, never partial
    assert ck.exists() and steps_done >= 2
    assert main(_fit_argv(out, nowhere) + ["--resume", "--no-progress"]) == 0
    assert not ck.exists()
    a = json.loads((whole / "fit.json").read_text())
    b = json.loads((out / "fit.json").read_text())
    for p in a["shared"]:
        assert b["shared"][p] == pytest.approx(a["shared"][p], rel=1e-9, abs=1e-12), p
    np.testing.assert_allclose(b["per_trial"]["drive.level_ns"], a["per_trial"]["drive.level_ns"], rtol=1e-9)
    assert b["best_loss"] == pytest.approx(a["best_loss"], rel=1e-9)
    assert b["steps_run"] == a["steps_run"] == 6
    # Determinism: the resumed run's record is the uninterrupted one's, bit for bit (wall times aside).
    assert _without_times(b) == _without_times(a)


# --------------------------------------------------------------------------------------------
# Committed records are what the code makes.


@pytest.mark.slow  # the `make fit` job without its profiles: about 20 minutes on 2 cores
@pytest.mark.default_codegen  # `make fit`'s arithmetic: under the suite's code generator 3 of 4 starts end elsewhere
def test_make_fit_reproduces_the_committed_fit_record(tmp_path):
    from stickjax.app.fit_job import data_available

    committed = Path(ROOT) / "studies" / "results" / "fit_fti" / "fit.json"
    if not data_available(None):
        pytest.skip("recorded data absent (set STICKJAX_DATA or put ../shared/data beside the repository)")
    out = tmp_path / "fit_fti"
    # the profiles run after the fit and do not change its values (29 minutes more): left out
    argv = ["fit", str(FIT_CFG), "--out", str(out), "--no-progress", "--no-figure", "--set", "fit.profile=[]"]
    assert main(argv) == 0
    a, b = json.loads(committed.read_text()), json.loads((out / "fit.json").read_text())
    for p in a["shared"]:
        assert b["shared"][p] == pytest.approx(a["shared"][p], rel=1e-6), p
    np.testing.assert_allclose(b["per_trial"]["drive.level_ns"], a["per_trial"]["drive.level_ns"], rtol=1e-6)
    np.testing.assert_allclose(b["best_loss"], a["best_loss"], rtol=1e-6)
    assert b["steps_run"] == a["steps_run"]


def test_sixteen_random_leg_parameter_sets_run_through_the_sweep():
    """The leg (216 parameter values) through ``sweep``: no crash; failures have reasons."""
    import stickjax as sj
    from stickjax.fit import sweep as S
    from stickjax.fit.random_params import random_samples
    from stickjax.model.leg import LegCommands

    model, _ = sj.load_params(Path(ROOT) / "configs" / "params" / "leg.toml", system="leg")
    c = sj.Schedule.constant
    samples, _ = random_samples(model, 16, seed=1)
    run = sj.RunSettings(t_end_ms=600.0, transient_ms=200.0, max_steps=3000)
    cmd = LegCommands(c(0.3), c(0.0), c(0.0), c(0.2095), c(0.1))
    res = S.sweep(
        model, cmd, samples, options=S.SweepOptions(chunk_size=16, run=run, stiff_fallback=False), progress=False
    )
    assert res.n == 16 and np.array_equal(res.metrics["ok"], res.metrics["failure"] == 0)
    assert 0 < res.n_failed < 16 and sum(res.failure_counts().values()) == res.n_failed
    assert np.all(np.isnan(res.metrics["fti_min_deg"][~res.metrics["ok"]]))
    assert np.all(np.isfinite(res.metrics["fti_min_deg"][res.metrics["ok"]]))
    # the leg's sweep also reports the α and β ranges (their values against a plain run: a slow test in test_kernel)
    ok = res.metrics["ok"]
    for lo, hi in (("thc_min_deg", "thc_max_deg"), ("ctr_min_deg", "ctr_max_deg")):
        assert np.all(res.metrics[lo][ok] <= res.metrics[hi][ok]) and np.all(np.isnan(res.metrics[lo][~ok]))
