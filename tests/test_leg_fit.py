"""The three-joint leg as a fit model (configs/fit_leg.toml): the job loads, its subject runs
the leg with the drive line's FE drives, the γ accessors read the leg's FE block, and (slow)
the fit job runs end to end on a synthetic reference."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SMALL_FIT

import stickjax as sj
from stickjax.app.cli import main
from stickjax.fit.param_paths import get_values, set_values
from stickjax.io.errors import ConfigError
from stickjax.io.job_files import load_fit_job

ROOT = Path(__file__).resolve().parents[1]
LEG_FIT = ROOT / "configs" / "fit_leg.toml"


def test_the_leg_fit_job_loads_with_the_fe_values_under_fe():
    job = load_fit_job(LEG_FIT)
    assert job.system == "leg"
    model, provenance = job.load_model()
    assert isinstance(model, sj.Leg)
    subject = job.subject(model)
    values = get_values(subject, list(job.spec.shared))
    assert float(values["fe.springs.k_extensor_extension"]) == float(model.fe.springs.k_extensor_extension)
    assert set(job.spec.priors) == {p for p in job.spec.shared if p.startswith(("fe.springs", "fe.joint"))}


def test_the_drive_line_sets_the_legs_fe_drives_and_nothing_else():
    job = load_fit_job(LEG_FIT)
    model, _ = job.load_model()
    subject = set_values(job.subject(model), {"drive.level_ns": 0.03})
    cmd = subject.effective_commands()
    assert isinstance(cmd, sj.LegCommands)
    g5, g6 = (float(s.values[0]) for s in (cmd.g_app5_ns, cmd.g_app6_ns))
    expected = subject.drive.commands()
    assert (g5, g6) == (float(expected.g_app5_ns.values[0]), float(expected.g_app6_ns.values[0]))
    assert g5 != 0.2095  # the level moved them
    forward = sj.LegCommands.forward()
    for name in ("g_sf_ns", "g_sb_ns", "g_freeze_ns"):
        assert float(getattr(cmd, name).values[0]) == float(getattr(forward, name).values[0])


def test_trajectory_gamma_of_a_leg_run_is_its_fe_blocks():
    leg, _ = sj.load_params(ROOT / "configs" / "params" / "leg.toml", "leg")
    traj = sj.simulate(leg, sj.LegCommands.forward(), t1_ms=100.0, save_dt_ms=10.0)
    np.testing.assert_array_equal(np.asarray(traj.fti_deg), np.rad2deg(np.asarray(traj.ys.fe.gamma_rad)))
    np.testing.assert_array_equal(np.asarray(traj.c5_v_mv), np.asarray(traj.ys.fe.cpg_v_mv[..., 0]))
    assert traj.fti_deg.shape == (11,)


def test_an_fe_path_without_its_prefix_is_refused_for_the_leg(tmp_path):
    cfg = tmp_path / "bad.toml"
    text = LEG_FIT.read_text().replace('"fe.joint.viscosity_b_v_g_per_s",', '"joint.viscosity_b_v_g_per_s",', 1)
    cfg.write_text(text.replace('params = "params/leg.toml"', f'params = "{ROOT}/configs/params/leg.toml"'))
    with pytest.raises(ConfigError, match="joint"):
        load_fit_job(cfg)


@pytest.mark.slow  # a 2-step joint fit of the leg on 4 synthetic trial-legs: about 100 s on 2 cores
def test_the_leg_fit_job_runs_end_to_end_and_its_record_predicts_a_recorded_trial(tmp_path, data_root):
    out = tmp_path / "fit"
    sets = [*SMALL_FIT, "fit.steps=2", "fit.n_starts=1", "synthetic.duration_ms=4500.0"]
    argv = ["fit", str(LEG_FIT), "--data", str(tmp_path / "none"), "--synthetic-if-missing"]
    argv += ["--no-figure", "--no-progress", "--out", str(out)] + [x for s in sets for x in ("--set", s)]
    assert main(argv) == 0
    record = json.loads((out / "fit.json").read_text())
    assert record["steps_run"] == 2
    assert record["best_loss"][0] < record["loss_history"][0][0]  # the descent made progress
    assert "fe.springs.k_extensor_extension" in record["shared"]
    assert np.all(np.isfinite(jnp.asarray(record["per_trial"]["drive.level_ns"])))
    assert record["heldout_protocol"]["system"] == "leg"
    # the T10 protocol on a recorded trial-leg (the fit saw only model-made stand-ins)
    ev = tmp_path / "ev"
    argv = ["evaluate", str(out / "fit.json"), "--trial", "Animal12_110415_00_22", "--leg", "RM"]
    assert main(argv + ["--data-root", str(data_root), "--refit", "drive", "--out", str(ev)]) == 0
    metrics = json.loads((ev / "metrics.json").read_text())
    assert np.isfinite(metrics["waveform_rmse_deg"]) and "t10_met" in metrics
