"""Joint fits (T10 machinery): the drive line, the bootstrap likelihood, the joint loss, and
the CLI protocol — fit, ``evaluate --refit drive``, ``--cv`` — on a model-made data root, so
that CI (which has no recorded data) runs the recorded-data code paths."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FORWARD, ROOT, SMALL_FIT, commands, model_trial

import stickjax as sj
from stickjax.app.cli import main
from stickjax.fit.constraints import Bounded, Positive
from stickjax.fit.drive import DriveLine, level_of
from stickjax.fit.joint import (
    JointOptions,
    JointSpec,
    joint_loss_function,
    joint_residual_function,
    joint_start_loss,
    joint_starts,
    pick_level,
)
from stickjax.fit.likelihood import LikelihoodSettings, trial_likelihood_data
from stickjax.fit.param_paths import Subject
from stickjax.io.errors import DataError
from stickjax.io.recordings import synthetic_trial
from stickjax.solve.settings import RunSettings

FIT_CFG = Path(ROOT) / "configs" / "fit_fti.toml"
FAST_RUN = RunSettings(t_end_ms=5000.0, transient_ms=1500.0, rtol=1e-5, atol=1e-5)
TINY = ["fit.steps=1", "fit.n_starts=1", *SMALL_FIT]
# The job tests below check the job's protocol and records, which do not depend on how many
# values are shared: two (one under a prior) instead of the config's eight. Each least-squares
# step runs 1 + 2 × (free values) solves per trial-leg: 9 with 4 free values instead of 21 with 10.
FEW_SHARED = [
    'fit.shared=["springs.k_extensor_extension", "drive.angle_deg"]',
    'fit.priors={"springs.k_extensor_extension" = 0.25}',
    'fit.bounds={"drive.angle_deg" = [-135.0, 45.0]}',
    'synthetic.truth_factors={"springs.k_extensor_extension" = 1.1}',
    "fit.profile=[]",  # the config's profiles name values these tests do not share
]


def test_drive_line_points_and_levels():
    line = DriveLine((0.2, 0.1), angle_deg=90.0, offset_ns=0.01, level_ns=0.02)
    # d = (0, 1), n = (-1, 0): the offset moves g_app5 down, the level moves g_app6 up.
    assert np.allclose(np.asarray(line.drives_ns()), [0.19, 0.12])
    assert level_of(DriveLine((0.2, 0.1), angle_deg=0.0), 0.25, 0.1) == pytest.approx(0.05)
    c = line.commands()
    assert float(c.g_app5_ns(0.0)) == pytest.approx(0.19) and float(c.g_app6_ns(0.0)) == pytest.approx(0.12)


def test_pick_level_interpolates_the_bracket_nearest_zero_and_falls_back():
    levels = np.asarray([-0.2, -0.1, 0.0, 0.1, 0.2])
    periods = np.asarray([900.0, 700.0, 500.0, 700.0, np.nan])
    assert pick_level(levels, periods, 600.0) in (pytest.approx(-0.05), pytest.approx(0.05))
    assert abs(pick_level(levels, periods, 600.0)) == pytest.approx(0.05)
    assert pick_level(levels, periods, 800.0) == pytest.approx(-0.15)  # the only bracket
    assert pick_level(levels, periods, 2000.0) == pytest.approx(-0.2)  # none: the closest period
    with pytest.raises(RuntimeError, match="no drive level"):
        pick_level(levels, np.full(5, np.nan), 600.0)


@pytest.fixture(scope="module")
def model_trials(fe_model):
    """Two model-made trial-legs at two drives (0.5° noise, 20 Hz low-pass like the recordings)."""
    out = []
    for i, g5 in enumerate((0.2095, 0.2295)):
        out.append(model_trial(fe_model, commands(g5, FORWARD[1]), 9000.0, f"model_{i}", i))
    return out


def test_bootstrap_scales_come_from_the_steps(model_trials):
    settings = LikelihoodSettings(n_boot=200)
    d = trial_likelihood_data(model_trials[0], settings)
    steps = sj.analysis.steps.trial_steps(model_trials[0], threshold_deg=15.0)
    summary = sj.analysis.steps.summarize_steps(steps)
    assert float(d.targets.period_ms) == pytest.approx(summary.period_ms)
    assert float(d.targets.fti_max_deg) == pytest.approx(summary.fti_max_deg)
    # A regular model gait: the medians are known to a few ms / tenths of a degree.
    assert 0 < float(d.noise.period_ms) < 20.0 and 0 < float(d.noise.fti_max_deg) < 1.0
    assert 1.0 <= float(d.noise.waveform_n_eff) <= settings.n_bins
    # The same trial with ten times the measurement noise has larger angle scales.
    noisy = synthetic_trial(
        model_trials[0].t_ms, model_trials[0].gamma_deg, name="noisy", noise_deg=5.0, lowpass_hz=None
    )
    assert float(trial_likelihood_data(noisy, settings).noise.fti_min_deg) > float(d.noise.fti_min_deg)


def test_a_trial_too_short_for_the_segmentation_is_refused(model_trials):
    tr = model_trials[0]
    short = synthetic_trial(tr.t_ms[:200], tr.gamma_deg[:200], name="short")
    with pytest.raises(DataError, match="too short for the step segmentation"):
        trial_likelihood_data(short)


def test_joint_loss_is_the_sum_over_trials_plus_the_priors(fe_model, model_trials):
    """One vmapped batch over trial-legs gives the sum of the trial-legs run alone; the prior is
    ½((ln x − ln x₀)/σ)² exactly; the gradient is finite."""
    options = JointOptions(run=FAST_RUN, likelihood=LikelihoodSettings(n_boot=100), n_starts=1)
    data = [trial_likelihood_data(t, options.likelihood) for t in model_trials]
    subject = Subject(fe_model, commands(*FORWARD), DriveLine(FORWARD, angle_deg=0.0))
    spec = JointSpec(
        shared={"springs.k_flexor_flexion": Positive(), "drive.angle_deg": Bounded(-90.0, 90.0)},
        per_trial={"drive.level_ns": Bounded(-0.1, 0.1)},
        priors={"springs.k_flexor_flexion": 0.25},
    )
    levels = np.asarray([0.0, 0.02])
    z = {p: v[0] for p, v in joint_starts(subject, spec, options, levels).items()}
    z["springs.k_flexor_flexion"] = z["springs.k_flexor_flexion"] + 0.1  # ln x moves by 0.1
    loss, args, static = joint_loss_function(subject, data, spec, options)
    step = jax.jit(joint_start_loss, static_argnums=2)  # one compile per shape, as the fit has
    total, aux = step(z, args, static)
    assert float(aux["prior"]) == pytest.approx(0.5 * (0.1 / 0.25) ** 2, rel=1e-9)
    alone = []
    for i in range(2):
        _, args_i, static_i = joint_loss_function(subject, [data[i]], spec, options)
        zi = {**z, "drive.level_ns": z["drive.level_ns"][i : i + 1]}
        alone.append(float(step(zi, args_i, static_i)[0]) - float(aux["prior"]))
    # Batched and single solves round differently, and an adaptive step can then be accepted in
    # one and rejected in the other: agreement to the solver's tolerance (1e-5), not to 1e-9.
    assert float(total) == pytest.approx(sum(alone) + float(aux["prior"]), rel=1e-4)
    assert float(total) != pytest.approx(np.mean(alone) + float(aux["prior"]), rel=1e-2)  # a sum, not a mean
    g = jax.jit(jax.grad(lambda q: loss(q)[0]))(z)  # one compiled program (unjitted, each inner solve compiles)
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in jax.tree.leaves(g))
    assert float(jnp.abs(g["drive.level_ns"][1])) > 0
    # the Gauss–Newton residuals of the Laplace step: ½ Σ r² is this loss (another compiled
    # program, so to the solver's tolerance as above: 3.5e-5 relative when this was written)
    r = jax.jit(joint_residual_function(subject, data, spec, options))(z)
    assert float(0.5 * jnp.sum(jnp.square(r))) == pytest.approx(float(total), rel=1e-4)
    assert r.shape[0] > len(data) + 1  # per-sample residuals, not per-trial totals


def test_a_bad_spec_is_refused():
    with pytest.raises(ValueError, match="both shared and per trial"):
        JointSpec(shared={"drive.level_ns": Positive()}).check()
    with pytest.raises(ValueError, match="drive line"):
        JointSpec(shared={"commands.g_app5_ns": Positive()}).check()
    with pytest.raises(ValueError, match="not trained"):
        JointSpec(shared={"springs.k_flexor_flexion": Positive()}, priors={"joint.viscosity_b_v_g_per_s": 0.2}).check()


# ------------------------------------------------------------------------------------------
# The CLI protocol on a model-made data root.


def _write_trial(path: Path, trials: dict[str, np.ndarray]):
    n = min(g.size for g in trials.values())
    rows = [",".join(trials)] + [",".join(repr(float(180.0 - trials[k][i])) for k in trials) for i in range(n)]
    path.write_text("\n".join(rows) + "\n")


@pytest.fixture(scope="module")
def model_root(tmp_path_factory, fe_model):
    """``carausius-durr/csv`` with two 'flat trials' (LM, RM) made by the model at four drives,
    and one trial too short to segment."""
    root = tmp_path_factory.mktemp("data")
    csv = root / "carausius-durr" / "csv"
    csv.mkdir(parents=True)
    line = DriveLine(FORWARD, angle_deg=-45.0)
    for name, levels in (("Animal12_110415_00_32", (0.0, 0.01)), ("Animal12_110415_00_22", (0.02, 0.03))):
        legs = {}
        for leg, level in zip(("LM_FTi", "RM_FTi"), levels):
            s = Subject(fe_model, commands(*FORWARD), DriveLine(FORWARD, -45.0, 0.0, level))
            tr = sj.simulate(s.model, s.effective_commands(), t1_ms=8500.0, save_dt_ms=1.0)
            t = np.asarray(tr.ts_ms)
            keep = t >= 1500.0
            legs[leg] = synthetic_trial(t[keep], np.asarray(tr.fti_deg)[keep], noise_deg=0.3).gamma_deg
        _write_trial(csv / f"{name}.csv", legs)
    del line
    tr = sj.simulate(fe_model, commands(*FORWARD), t1_ms=2600.0, save_dt_ms=5.0)
    g = np.asarray(tr.fti_deg)[-250:]
    _write_trial(csv / "Animal12_110415_08_99.csv", {"LM_FTi": g, "RM_FTi": g})
    return root


def _sets(extra):
    return [x for s in TINY + extra for x in ("--set", s)]


@pytest.fixture(scope="module")
def fitted(model_root, tmp_path_factory):
    """One least-squares fit job (two screened starts, two steps) on two trial-legs, one held out,
    whose Laplace step meets a planted flat direction: ``(folder, printed output)``. One job for
    the T10 protocol, the least-squares record and the flat-Laplace path (each job compiles its
    own solves: about 40 s each on 2 cores)."""
    import contextlib
    import io

    import stickjax.app.fit_job as fit_job
    import stickjax.app.fit_laplace as fit_laplace
    from stickjax.fit.uncertainty import FlatDirectionError

    def flat(*args, **kwargs):
        raise FlatDirectionError("planted: the direction +0.71 ln a − 0.71 ln b is flat", "+0.71 ln a − 0.71 ln b", 0.0)

    out = tmp_path_factory.mktemp("fit") / "fit"
    sets = _sets(
        [
            *FEW_SHARED,
            'data.fit=["Animal12_110415_00_32:LM", "Animal12_110415_00_32:RM"]',
            'data.evaluate=["Animal12_110415_00_22:RM"]',
            "fit.method=lm",
            "fit.steps=2",
            "fit.n_starts=2",
            "fit.screen_points=6",
            "fit.uncertainty=true",
            'fit.per_leg=["measurement.offset_deg"]',  # a measurement model: one γ offset per leg
            'fit.pooled=["springs.k_extensor_extension"]',  # and the legs' own extensor springs, pooled
            'fit.profile=["drive.angle_deg"]',  # a profile, standing in for the failed Laplace step
            "fit.profile_z=[-1.0, 1.0]",
            "fit.profile_steps=1",
        ]
    )
    printed = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
        mp.setattr(fit_laplace, "fit_uncertainty", flat)
        # the record names the commit checked out when the job started, not one made meanwhile
        states = iter([{"git_commit": "at-start", "git_dirty": False}])
        mp.setattr(fit_job, "git_state", lambda: next(states, {"git_commit": "later", "git_dirty": True}))
        code = main(["fit", str(FIT_CFG), "--data", str(model_root), "--out", str(out), "--no-progress"] + sets)
    assert code == 0, printed.getvalue()
    return out, printed.getvalue()


def test_fit_record_holds_the_t10_protocol(fitted):
    rec = json.loads((fitted[0] / "fit.json").read_text())
    assert rec["kind"] == "joint fit" and not rec["synthetic"]
    assert (rec["git_commit"], rec["git_dirty"]) == ("at-start", False)
    assert rec["fit_trials"] == ["Animal12_110415_00_32:LM", "Animal12_110415_00_32:RM"]
    assert set(rec["likelihood_scales"]) == set(rec["fit_trials"])
    assert all(s["period_ms"] > 0 and s["waveform_n_eff"] >= 1 for s in rec["likelihood_scales"].values())
    for prior in rec["priors"].values():
        assert prior["shift_sd"] == pytest.approx((np.log(prior["value"]) - np.log(prior["centre"])) / prior["sd_log"])
    held = rec["metrics"]["held out: Animal12_110415_00_22:RM"]
    for key in (
        "fti_range_error_deg",
        "fti_min_error_deg",
        "fti_max_error_deg",
        "flexing_fraction_error",
        "waveform_rmse_deg",
        "period_error_frac",
        "train_waveform_rmse_deg",
        "null_fti_range_error_deg",
        "null_flexing_fraction_error",
        "null_waveform_rmse_deg",
    ):
        assert held[key] is not None, key
    assert held["noise_ceiling"]["waveform_rmse_deg"] >= 0
    assert held["refit"]["target_period_ms"] > 0 and set(held["t10_met"]) >= {"all", "waveform_better_than_null"}
    # the refit is least squares on the period alone: it converges onto the recorded period
    assert held["refit"]["method"] == "lm" and held["refit"]["exit_flag"] == "converged", held["refit"]
    assert held["period_error_frac"] < 0.01
    # Only the drive level was refitted: the held-out prediction uses the fitted line.
    assert held["train_waveform_rmse_deg"] == pytest.approx(rec["train_waveform_rmse_deg"])
    # the measurement model: an offset per fitted leg, and the held-out RM is seen through RM's
    offsets = rec["per_leg"]["measurement.offset_deg"]
    assert set(offsets) == {"LM", "RM"} and all(-30.0 < v < 30.0 for v in offsets.values())
    assert held["measurement"] == {"offset_deg": pytest.approx(offsets["RM"], rel=1e-12), "gain": 1.0}
    # with per-leg values the null is the same leg's other trials; the all-legs null beside it
    assert held["null_trials"] == ["Animal12_110415_00_32:RM"]
    beside = held["all_legs_null"]
    assert beside["trials"] == rec["fit_trials"] and set(beside["t10_met"]) == set(held["t10_met"])
    assert beside["null_waveform_rmse_deg"] != held["null_waveform_rmse_deg"]
    assert set(rec["heldout_protocol"]["null_per_leg"]) == {"LM", "RM"}
    assert rec["heldout_protocol"]["null_per_leg"]["RM"]["trials"] == ["Animal12_110415_00_32:RM"]
    # pooled mechanics: each fitted leg has its own spring, and the held-out RM ran with RM's
    springs = rec["pooling"]["values"]["springs.k_extensor_extension"]
    assert set(springs) == {"LM", "RM"} and rec["pooling"]["sigma"] > 0
    assert held["pooled"] == {"springs.k_extensor_extension": pytest.approx(springs["RM"], rel=1e-12)}


@pytest.mark.slow  # about 35 s on 2 cores; the T10 protocol's record is checked by the tests above
def test_evaluate_refit_drive_reproduces_the_fit_jobs_prediction(fitted, model_root, tmp_path):
    out = tmp_path / "ev"
    args = ["evaluate", str(fitted[0] / "fit.json"), "--data", str(model_root), "--trial", "Animal12_110415_00_22"]
    assert main(args + ["--leg", "RM", "--refit", "drive", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    stored = json.loads((fitted[0] / "fit.json").read_text())["metrics"]["held out: Animal12_110415_00_22:RM"]
    for k in ("fti_range_error_deg", "waveform_rmse_deg", "null_waveform_rmse_deg", "flexing_fraction_error"):
        assert m[k] == pytest.approx(stored[k], rel=1e-6), k
    assert m["null_trials"] == stored["null_trials"] == ["Animal12_110415_00_32:RM"]  # the leg's own null
    assert m["pooled"] == stored["pooled"]  # RM's own pooled spring, read from the record
    # A fitted trial-leg is not a held-out one; a joint fit needs --refit drive.
    assert (
        main(args[:-1] + ["Animal12_110415_00_32", "--leg", "LM", "--refit", "drive", "--out", str(tmp_path / "x")])
        == 2
    )
    assert main(args + ["--leg", "RM", "--out", str(tmp_path / "y")]) == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_a_short_trial_and_an_unknown_leg_name_the_entry(model_root, tmp_path, capsys):
    out = tmp_path / "o"
    sets = _sets(['data.fit=["Animal12_110415_00_32:LM", "Animal12_110415_08_99:RM"]'])
    assert main(["fit", str(FIT_CFG), "--data", str(model_root), "--out", str(out), "--no-progress"] + sets) == 2
    err = capsys.readouterr().err
    assert "Animal12_110415_08_99:RM" in err and "too short for the step segmentation" in err
    assert not out.exists()
    sets = _sets(['data.fit=["Animal12_110415_00_32:QM"]'])
    assert main(["fit", str(FIT_CFG), "--data", str(model_root), "--out", str(out)] + sets) == 2
    assert "unknown leg 'QM'" in capsys.readouterr().err and not out.exists()
    # a measurement model per leg cannot see a held-out leg it never fitted: refused before the fit
    one_leg = ['data.fit=["Animal12_110415_00_32:LM"]', 'data.evaluate=["Animal12_110415_00_22:RM"]']
    sets = _sets([*one_leg, 'fit.per_leg=["measurement.offset_deg"]'])
    assert main(["fit", str(FIT_CFG), "--data", str(model_root), "--out", str(out)] + sets) == 2
    assert "no trial-leg of its leg is fitted" in capsys.readouterr().err and not out.exists()
    sets = _sets([*one_leg, 'fit.pooled=["springs.k_extensor_extension"]', *FEW_SHARED])  # pooled mechanics too
    assert main(["fit", str(FIT_CFG), "--data", str(model_root), "--out", str(out)] + sets) == 2
    assert "no trial-leg of its leg is fitted" in capsys.readouterr().err and not out.exists()
    sets = _sets(
        [*one_leg, 'fit.per_leg=["springs.k_flexor_flexion"]', 'fit.bounds={"drive.angle_deg" = [-135.0, 45.0]}']
    )
    assert main(["fit", str(FIT_CFG), "--data", str(model_root), "--out", str(out)] + sets) == 2
    assert "only the measurement model" in capsys.readouterr().err and not out.exists()


def test_start_from_an_earlier_fit_keeps_the_priors_on_the_parameter_file(fitted, model_root, tmp_path, capsys):
    """``--start-from`` starts the shared values (and, for the same trial-legs, the drive levels)
    from an earlier record (after one step the best iterate is the start), the priors stay
    centred on the parameter file; a record that is not a joint fit is refused before any
    compute, naming the file."""
    earlier = json.loads((fitted[0] / "fit.json").read_text())
    base = ["fit", str(FIT_CFG), "--data", str(model_root), "--no-progress", "--no-figure"]
    sets = _sets([*FEW_SHARED, 'data.fit=["Animal12_110415_00_32:LM", "Animal12_110415_00_32:RM"]'])
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(base + ["--out", str(tmp_path / "b"), "--start-from", str(bad)] + sets) == 2
    assert "bad.json: not a joint fit record" in capsys.readouterr().err and not (tmp_path / "b").exists()
    out = tmp_path / "w"
    assert main(base + ["--out", str(out), "--start-from", str(fitted[0] / "fit.json")] + sets) == 0
    rec = json.loads((out / "fit.json").read_text())
    assert rec["started_from"]["shared"] == earlier["shared"]
    for p, v in earlier["shared"].items():
        assert rec["shared"][p] == pytest.approx(v, rel=1e-9, abs=1e-12), p
    # The same trial-legs: their drive levels start where the earlier fit ended, too.
    np.testing.assert_allclose(rec["per_trial"]["drive.level_ns"], earlier["per_trial"]["drive.level_ns"], rtol=1e-9)
    for p, prior in rec["priors"].items():
        assert prior["centre"] == pytest.approx(earlier["priors"][p]["centre"], rel=1e-12)


@pytest.mark.slow  # two more fits (about a minute); the held-out protocol itself is tested above
def test_cross_validation_holds_out_each_trial_leg(model_root, tmp_path):
    out = tmp_path / "cv"
    # one trial-leg per leg: the published structure (a per-leg measurement model cannot see a
    # held-out leg it never fitted, and the job refuses that before the fit)
    published = ["fit.per_leg=[]", 'fit.bounds={"drive.angle_deg" = [-135.0, 45.0], "drive.offset_ns" = [-0.1, 0.1]}']
    sets = _sets(['data.fit=["Animal12_110415_00_32:LM", "Animal12_110415_00_32:RM"]', *published])
    assert (
        main(["fit", str(FIT_CFG), "--cv", "--data", str(model_root), "--out", str(out), "--no-progress"] + sets) == 0
    )
    rec = json.loads((out / "cv.json").read_text())
    assert [r["held_out"] for r in rec["rows"]] == ["Animal12_110415_00_32:LM", "Animal12_110415_00_32:RM"]
    for i, row in enumerate(rec["rows"]):
        fold = json.loads((out / f"fold_{i}" / "fit.json").read_text())
        assert fold["fit_trials"] == [r["held_out"] for r in rec["rows"] if r is not row]  # never fitted on itself
        assert fold["evaluate_trials"] == [row["held_out"]]
    assert (out / "cv.md").read_text().count("| Animal12_110415_00_32") == 2
    assert (out / "cv.png").stat().st_size > 10_000


def test_the_stairs_vs_flat_record_is_what_its_three_fit_records_give():
    """``studies/results/stairs_vs_flat.json`` recomputed from the committed flat-only,
    stairs-only and all-trials fit records; D checked by hand from the per-trial NLL terms."""
    import sys

    results = Path(ROOT) / "studies" / "results"
    sys.path.insert(0, str(Path(ROOT) / "studies"))
    from stairs_vs_flat import compare

    # the flat fit is the published structure's (fit_fti has held the default structure bd since
    # 2026-12-24), the structure the stairs-only and all-trials fits share
    names = ("fit_fti_published", "fit_fti_stairs", "fit_fti_all")
    recs = [json.loads((results / n / "fit.json").read_text()) for n in names]
    assert {r["started_from"]["fit_json"] for r in recs[1:]} == {"studies/results/fit_fti_published/fit.json"}
    committed = json.loads((results / "stairs_vs_flat.json").read_text())
    again = compare(*recs)
    for k in ("lr_statistic_data", "lr_statistic_penalised", "df", "p_value_data"):
        assert again[k] == pytest.approx(committed[k], rel=1e-12), k
    for c, row in committed["per_condition"].items():
        assert again["per_condition"][c] == pytest.approx(row, rel=1e-12), c
    nll = [sum(sum(t.values()) for t in r["nll_terms_per_trial"].values()) for r in recs]
    assert committed["lr_statistic_data"] == pytest.approx(2 * (nll[2] - nll[0] - nll[1]), rel=1e-12)
    assert set(recs[2]["fit_trials"]) == set(recs[0]["fit_trials"]) | set(recs[1]["fit_trials"])
    assert not set(recs[0]["fit_trials"]) & set(recs[1]["fit_trials"])


def test_batched_evaluation_runs_give_the_single_runs_metrics(fe_model, model_trials):
    """On a GPU the fit job evaluates its trial-legs in one batch (``evaluation_runs``): the
    metrics equal those of one run per trial-leg to the solver's tolerance (rtol 1e-5 here)."""
    from stickjax.fit.heldout import evaluation_runs, evaluation_t_end_ms, trial_metrics

    settings, run = LikelihoodSettings(n_boot=50), FAST_RUN
    cmds = [DriveLine(FORWARD, -45.0, 0.0, lv).commands() for lv in (0.0, 0.02)]
    gaits = evaluation_runs(fe_model, cmds, model_trials, settings, run)
    for c, trial, gait in zip(cmds, model_trials, gaits):
        one, _ = trial_metrics(fe_model, c, trial, settings, run)
        both, _ = trial_metrics(fe_model, c, trial, settings, run, gait=gait)
        for k in ("fti_range_error_deg", "flexing_fraction_error", "waveform_rmse_deg", "period_error_frac"):
            assert both[k] == pytest.approx(one[k], rel=1e-3, abs=1e-3), k
        t = gait[0]
        assert t[0] == pytest.approx(run.transient_ms) and t[-1] == pytest.approx(
            evaluation_t_end_ms(trial, settings, run)
        )


def test_a_least_squares_fit_records_its_starts_and_survives_a_flat_laplace(fitted):
    """``fit.method = "lm"``: the screen and the LM's exit flags are in fit.json, the CLI
    prints them, waterfall.png is drawn; and when the Laplace step finds a flat direction the
    fit's record and parameter file are written all the same, naming that direction."""
    out, printed = fitted
    rec = json.loads((out / "fit.json").read_text())
    lsq = rec["least_squares"]
    assert rec["method"] == "lm" and len(lsq["exit_flags"]) == 2
    assert lsq["backend"] == "numba"  # central differences run forward only: "auto" took numba on this CPU
    assert set(lsq["exit_flags"]) <= {"converged", "step budget", "non-finite"}
    assert lsq["screen"]["points"] == 6 and len(lsq["screen"]["picked"]) == 2
    assert lsq["steps_per_start"] and all(k <= 2 for k in lsq["steps_per_start"])
    assert 0.0 <= lsq["starts_converged_fraction"] <= 1.0 and lsq["best_found_by"] >= 1
    assert "waterfall.png" in rec["figures"] and (out / "waterfall.png").stat().st_size > 0
    assert rec["uncertainty"]["flat_direction"] == "+0.71 ln a − 0.71 ln b"
    assert (out / "params.fitted.toml").exists()
    assert "least squares:" in printed and "no Laplace intervals" in printed
    prof = rec["profile"]["values"]["drive.angle_deg"]  # no Laplace SE: stepped by the default
    assert prof["step_from"] == "default" and [r["z"] for r in prof["points"]] == [-1.0, 1.0]
    assert all(r["exit_flag"] in {"converged", "step budget"} and r["steps"] <= 1 for r in prof["points"])
    assert rec["profile"]["backend"] == "numba" and "profile.png" in rec["figures"]
    assert set(prof["interval_90"]) >= {"lower", "upper"}
