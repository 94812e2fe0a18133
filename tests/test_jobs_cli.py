"""Fit, evaluate and sweep jobs through their TOML files and the CLI."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import FORWARD, ROOT, commands
from test_config_cli import _edited_copy

import stickjax as sj
from stickjax.app.cli import main
from stickjax.io import recordings as d
from stickjax.io.errors import ConfigError
from stickjax.io.job_files import load_fit_job, load_sweep_job

FIT_CFG = Path(ROOT) / "configs" / "fit_fti.toml"
SWEEP_CFG = Path(ROOT) / "configs" / "sweep_gapp.toml"
PARAMS = Path(ROOT) / "configs" / "params" / "fe.toml"
# A fast fit: 2 starts × 2 steps on short runs.
QUICK = [
    "fit.method=adam",  # the job's plumbing, not its optimiser (tests/test_least_squares.py)
    "fit.profile=[]",  # nor its profiles (tests/test_profile_likelihood.py, the LM job of test_joint_fit)
    "fit.steps=2",
    "fit.n_starts=2",
    "fit.level_grid=6",
    "likelihood.n_boot=100",
    "solver.rtol=1e-5",
    "solver.atol=1e-5",
]


def test_fit_job_loads_with_typed_objects():
    job = load_fit_job(FIT_CFG)
    assert job.fit[0] == ("Animal12_110415_00_32", "RM") and len(job.fit) == 4
    assert type(job.spec.per_trial["drive.level_ns"]).__name__ == "Bounded"
    assert type(job.spec.shared["springs.k_flexor_flexion"]).__name__ == "Positive"
    assert job.spec.priors["springs.k_flexor_flexion"] == 0.25
    assert type(job.options.run.make_solver()).__name__ == "Tsit5"
    assert job.options.n_starts == 4 and job.options.likelihood.n_boot == 1000
    assert job.options.method == "lm" and job.options.screen_points == 256


@pytest.mark.parametrize(
    "old, new, message",
    [
        ('"Animal12_110415_00_32:RM", "Animal12_110415_00_32:LM"', '"Animal12_110415_00_32:XM"', "unknown leg 'XM'"),
        ("[fit]\n", "[fit]\nbogus = 1\n", "fit.bogus: unknown key"),
        (
            '"Animal12_110415_00_32:RM", "Animal12_110415_00_32:LM"',
            '"Animal12_110415_00_32:RM", "Animal12_110415_00_32:RM"',
            "data: data.fit names Animal12_110415_00_32:RM twice",
        ),
        (
            'per_trial = ["drive.level_ns"]',
            'per_trial = ["drive.level_ns", "cpg.tau_h_max_ms"]',
            "cpg.tau_h_max_ms: both shared and per trial",
        ),
        ("evaluate = []", 'evaluate = ["Animal12_110415_00_22:LM"]', "in both data.fit and data.evaluate"),
        (
            'priors = { "springs.k_extensor_extension" = 0.25, ',
            "priors = { ",
            "fit.priors: springs.k_extensor_extension is published",
        ),
        (
            'bounds = { "drive.angle_deg"',
            'bounds = { "cpg.g_leak_ns" = [0, 1], "drive.angle_deg"',
            "fit.bounds names ['cpg.g_leak_ns'], which are not trained",
        ),
        (
            '"cpg.tau_h_max_ms",\n  "drive',
            '"cpg.tau_h_max_ms", "springs.nope",\n  "drive',
            "unknown parameter path 'springs.nope'",
        ),
        ("steps = 40", "steps = 0", "fit.steps: Input should be greater than or equal to 1"),
        ('name = "tsit5"', 'name = "euler"', "solver.name: Input should be 'auto', 'tsit5'"),
        ("n_boot = 1000", "n_boot = 10", "likelihood.n_boot: Input should be greater than or equal to 50"),
        ("steps = 40", "steps = 40.0", "fit.steps: Input should be a valid integer"),
        ("learning_rate = 0.2 ", 'learning_rate = "0.2" ', "fit.learning_rate: Input should be a valid number"),
    ],
)
def test_bad_fit_jobs_name_the_key(tmp_path, old, new, message):
    bad = _edited_copy(FIT_CFG.read_text(), tmp_path / "fit.toml", old, new)
    (tmp_path / "params").mkdir()
    (tmp_path / "params" / "fe.toml").write_text(PARAMS.read_text())
    with pytest.raises(ConfigError) as err:
        load_fit_job(bad)
    assert any(line.startswith(f"{bad}: ") and message in line for line in err.value.errors), err.value.errors


def test_a_bad_fit_job_reports_every_error_at_once(tmp_path, capsys):
    """Four problems in four tables: all four lines, each ``file: key: message``; exit 2,
    nothing written."""
    text = FIT_CFG.read_text()
    for old, new in [
        ('"Animal12_110415_00_32:RM", "Animal12_110415_00_32:LM"', '"Animal12_110415_00_32:XM"'),
        ("steps = 40", "steps = 0"),
        ('name = "tsit5"', 'name = "euler"'),
        ("t_end_ms = 6500.0", "t_end_ms = 6500.0\nbogus = 1"),
    ]:
        assert old in text, old
        text = text.replace(old, new, 1)
    bad = tmp_path / "fit.toml"
    bad.write_text(text.replace('params = "params/fe.toml"', f'params = "{PARAMS}"'))
    with pytest.raises(ConfigError) as err:
        load_fit_job(bad)
    keys = sorted(line.split(": ")[1].split(".")[0] for line in err.value.errors)
    assert keys == ["data", "fit", "simulation", "solver"], err.value.errors
    assert all(line.startswith(f"{bad}: ") for line in err.value.errors)
    out = tmp_path / "out"
    assert main(["fit", str(bad), "--out", str(out)]) == 2
    printed = capsys.readouterr().err
    assert "4 problems" in printed and all(line in printed for line in err.value.errors)
    assert not out.exists()


def test_fit_without_data_says_so(tmp_path, capsys):
    code = main(
        ["fit", str(FIT_CFG), "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "out"), "--no-progress"]
    )
    assert code == 2
    assert "recorded data not found" in capsys.readouterr().err
    assert not (tmp_path / "out" / "fit.json").exists()


@pytest.mark.slow  # 66 s; `make demo` runs this path, and the `fitted` fixture of test_joint_fit the CLI fit
def test_fit_synthetic_fallback_end_to_end(tmp_path, capsys):
    """The demo's path: without the data, a labelled synthetic reference for each trial-leg."""
    out = tmp_path / "fit"
    args = ["fit", str(FIT_CFG), "--data", str(tmp_path / "nowhere"), "--synthetic-if-missing", "--out", str(out)]
    sets = QUICK + [
        'data.fit=["Animal12_110415_00_32:RM", "Animal12_110415_00_32:LM"]',
        "simulation.t_end_ms=5000.0",
        "simulation.transient_ms=1500.0",
        "synthetic.duration_ms=4500.0",
    ]
    assert main(args + ["--no-progress"] + [x for s in sets for x in ("--set", s)]) == 0
    assert "SYNTHETIC" in capsys.readouterr().err
    rec = json.loads((out / "fit.json").read_text())
    assert rec["synthetic"] is True and rec["data_source"].startswith("synthetic")
    assert all("(synthetic)" in t for t in rec["fit_trials"])
    assert len(rec["loss_history"]) == 2 and len(rec["loss_history"][0]) == 2
    assert set(rec["shared"]) == set(load_fit_job(FIT_CFG).spec.shared)
    assert len(rec["per_trial"]["drive.level_ns"]) == 2
    assert set(rec["recovery_error_frac"]) | set(rec["recovery_error_abs"]) == set(rec["shared"]) | {"drive.level_ns"}
    figures = ["cycle.png", "gamma_time.png", "identifiability.png", "loss.png", "posterior.png"]
    assert sorted(rec["figures"]) == figures and all((out / f).stat().st_size > 10_000 for f in figures)
    # The Laplace step ([fit] uncertainty = true): every trained value has an SE and an interval
    # around it, a correlation matrix and a spectrum; the file's comments carry the intervals.
    unc = rec["uncertainty"]
    n_values = len(rec["shared"]) + 2 + sum(len(v) for v in (rec.get("per_leg") or {}).values())  # levels, legs'
    assert len(unc["names"]) == n_values and np.asarray(unc["correlation"]).shape == (n_values, n_values)
    for p, v in rec["shared"].items():
        lo, hi = unc["values"][p]["interval_90"]
        assert lo <= v <= hi and unc["values"][p]["se"] > 0, p
    assert len(unc["identifiability"]["spectrum"]) == n_values and set(unc["published_values"]) == set(rec["priors"])
    assert (
        not (out / "checkpoint.npz").exists() and not (tmp_path / ".fit.checkpoint.npz").exists()
    )  # removed once published
    model, prov = sj.load_params(out / "params.fitted.toml")
    assert prov["springs.k_flexor_flexion"].startswith("fitted: joint fit to synthetic_")
    assert "90 % interval" in prov["springs.k_flexor_flexion"]
    assert float(model.springs.k_flexor_flexion) == pytest.approx(rec["shared"]["springs.k_flexor_flexion"])
    assert prov["cpg.g_nap_ns"].startswith("calibrated")  # untouched values keep theirs


def test_fit_refuses_to_overwrite_a_checkpoint(tmp_path, capsys):
    out = tmp_path / "fit"
    (tmp_path / ".fit.checkpoint.npz").write_bytes(b"x")
    assert main(["fit", str(FIT_CFG), "--synthetic-if-missing", "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err


def _model_csv(path, model, g5, g6, t_end_ms=7000.0):
    """A trial CSV (RM_FTi column, 200 Hz) made from a model run, after a 2 s transient."""
    tr = sj.simulate(model, commands(g5, g6), t1_ms=t_end_ms, save_dt_ms=5.0)
    t = np.asarray(tr.ts_ms)
    fti = 180.0 - np.asarray(tr.fti_deg)[t >= 2000.0]
    path.write_text("RM_FTi\n" + "\n".join(repr(float(x)) for x in fti) + "\n")
    return path


def test_evaluate_cli(tmp_path, fe_model):
    csv = _model_csv(tmp_path / "trial.csv", fe_model, *FORWARD)
    out = tmp_path / "ev"
    assert main(["evaluate", str(PARAMS), "--trial", str(csv), "--leg", "RM", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    # The same model and drives as the "recording": errors at the sampling resolution.
    assert m["fti_range_error_deg"] < 0.5
    assert m["period_error_frac"] < 0.02
    assert m["flexing_fraction_error"] < 0.02
    assert m["summary_met"] == {"fti_range": True, "period": True, "flexing_fraction": True}
    assert "t10_met" not in m  # T10's verdict is that of held-out trial-legs (evaluate --refit drive)
    # Other drives: a measurable difference.
    assert (
        main(
            [
                "evaluate",
                str(PARAMS),
                "--trial",
                str(csv),
                "--leg",
                "RM",
                "--g-app6",
                "0.14",
                "--out",
                str(out),
                "--overwrite",
            ]
        )
        == 0
    )
    m2 = json.loads((out / "metrics.json").read_text())
    assert m2["flexing_fraction_error"] > 0.05
    assert main(["evaluate", str(PARAMS), "--trial", str(csv), "--leg", "LM", "--out", str(out), "--overwrite"]) == 2


def test_sweep_cli(tmp_path):
    out = tmp_path / "sw"
    sets = [
        'grid."commands.g_app5_ns"=[0.15, 0.21]',
        'grid."commands.g_app6_ns"=[0.04, 0.1]',
        "simulation.t_end_ms=3500.0",
    ]
    assert (
        main(["sweep", str(SWEEP_CFG), "--out", str(out), "--no-progress"] + [x for s in sets for x in ("--set", s)])
        == 0
    )
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["n_samples"] == 4 and summary["n_failed"] == 0 and summary["n_devices"] >= 1
    rows = (out / "sweep.csv").read_text().splitlines()
    assert rows[0].startswith("commands.g_app5_ns,commands.g_app6_ns,period_ms") and len(rows) == 5
    assert (out / "heatmap.png").stat().st_size > 10_000
    z = np.load(out / "sweep.npz")
    assert z["ok"].all() and z["period_ms"].shape == (4,)


def test_bad_sweep_job(tmp_path):
    bad = _edited_copy(SWEEP_CFG.read_text(), tmp_path / "s.toml", '"commands.g_app5_ns" = {', '"springs.nope" = {')
    (tmp_path / "params").mkdir()
    (tmp_path / "params" / "fe.toml").write_text(PARAMS.read_text())
    with pytest.raises(ConfigError, match="unknown parameter path 'springs.nope'"):
        load_sweep_job(bad)
    assert main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 2


def test_synthetic_trial_is_labelled():
    t = np.arange(0, 3000.0, 1.0)
    tr = d.synthetic_trial(t, 60 + 30 * np.sin(2 * np.pi * t / 500), noise_deg=0.5)
    assert tr.synthetic and "(synthetic)" in tr.label and tr.dt_ms == 5.0


def test_evaluate_names_its_trial_with_trial_and_says_so_when_it_is_missing(tmp_path, capsys):
    """``--data`` is the data root in every job; evaluate's trial is ``--trial``, and a call
    without one is told so, writing nothing."""
    out = tmp_path / "ev"
    assert main(["evaluate", str(PARAMS), "--data", str(tmp_path), "--leg", "RM", "--out", str(out)]) == 2
    assert "--trial" in capsys.readouterr().err and not out.exists()
