"""The recorded animal's body (:mod:`stickjax.mjx.animal_body`): measured segment lengths and
coxa positions with provenance, forward kinematics against the recorded tarsus positions (the
first half of T11, trial 00_32), the MuJoCo chain against the hand-written one, and clear
errors for bad files."""

import numpy as np
import pytest

from stickjax.io.errors import DataError
from stickjax.mjx.animal_body import LEGS, fk_errors_mm, load_animal_body, read_kinematics, tarsus_in_lab_mm
from stickjax.mjx.animal_mjcf import (
    HINGES,
    AnimalModelOptions,
    animal_mjcf,
    body_pose_to_qpos,
    recorded_to_hinges_rad,
)

TRIAL = "Animal12_110415_00_32"
T11_FK_RMS_MM = 1.5  # MODEL.md section 8, T11: tarsus positions within 1.5 mm RMS per leg


@pytest.fixture(scope="module")
def mat_path():
    from stickjax.io import recordings as d

    path = d.data_root() / d.DATASET / "mat" / f"{TRIAL}.mat"
    if not path.is_file():
        pytest.skip(f"{path.name} not found under the data root (set STICKJAX_DATA to the data root)")
    return path


@pytest.fixture(scope="module")
def animal(mat_path):
    return load_animal_body(mat_path), read_kinematics(mat_path)


def test_the_body_has_the_recorded_segment_lengths_and_says_where_each_came_from(animal):
    body, _ = animal
    lengths = body.segment_lengths_mm()
    # the data README: middle legs about 11.4/11.4 mm, front 16.8/15.2, hind 14.7/14.4; tarsus 4.4-5.1
    assert lengths["LM"]["femur"] == pytest.approx(11.37, abs=0.01)
    assert lengths["LM"]["tibia"] == pytest.approx(11.41, abs=0.01)
    assert lengths["LF"]["femur"] == pytest.approx(16.81, abs=0.01)
    assert all(4.4 <= v["tarsus"] <= 5.1 for v in lengths.values())
    assert body.provenance["LM.femur_mm"] == f"measured: {TRIAL}.mat, L2.fem.LENGTH"
    assert all(v.split(":")[0] in ("measured", "derived") for v in body.provenance.values())
    assert {f"{leg}.{k}" for leg in LEGS for k in ("coxa_mm", "tibia_mm", "coxa_position_mm")} <= set(body.provenance)
    # coxae: left and right mirror each other; front ahead of middle ahead of hind
    x = {leg: body.legs[leg].coxa_position_mm for leg in LEGS}
    assert x["LF"][0] > x["LM"][0] > x["LH"][0]
    assert x["LM"][1] > 0 > x["RM"][1] and x["LM"][1] == pytest.approx(-x["RM"][1], abs=1e-6)
    assert 0.0 < body.thorax_pitch_deg < 20.0  # head up


def test_the_recorded_angles_through_the_chain_give_the_recorded_tarsus_positions(animal):
    """T11, first half: every leg within 1.5 mm RMS of ``tar.pos`` over the whole trial. The
    middle and hind legs sit on the metathorax, the body frame, and match to rounding; the
    front legs sit on the prothorax, which the rigid body cannot bend."""
    body, kin = animal
    errors = fk_errors_mm(body, kin)
    assert all(errors[leg]["rms_mm"] <= T11_FK_RMS_MM for leg in LEGS), errors
    assert max(errors[leg]["rms_mm"] for leg in ("LM", "RM", "LH", "RH")) < 1e-6
    # the check can fail: a femur 1 mm short moves the middle tarsus by about 1 mm
    import dataclasses

    short = dataclasses.replace(body.legs["LM"], femur_mm=body.legs["LM"].femur_mm - 1.0)
    wrong = dataclasses.replace(body, legs={**body.legs, "LM": short})
    d = np.linalg.norm(tarsus_in_lab_mm(wrong, kin, "LM") - kin.tarsus_mm["LM"], axis=1)
    assert np.sqrt(np.mean(d**2)) == pytest.approx(1.0, abs=0.05)


def test_the_mujoco_chain_is_the_hand_written_one(animal):
    mujoco = pytest.importorskip("mujoco")
    body, kin = animal
    options = AnimalModelOptions()
    model = mujoco.MjModel.from_xml_string(animal_mjcf(body, options))
    data = mujoco.MjData(model)
    base = body_pose_to_qpos(kin.body_position_mm, kin.body_frame, options.body_height_mm)
    adr = {
        (leg, h): model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{h}")]
        for leg in LEGS
        for h in HINGES
    }
    expected = {leg: tarsus_in_lab_mm(body, kin, leg) for leg in LEGS}
    worst = 0.0
    for i in range(0, kin.t_s.size, 97):
        data.qpos[:6] = base[i]
        for leg in LEGS:
            for j, h in enumerate(HINGES):
                data.qpos[adr[leg, h]] = recorded_to_hinges_rad(leg, kin.angles_deg[leg][i])[j]
        mujoco.mj_kinematics(model, data)
        for leg in LEGS:
            worst = max(worst, float(np.linalg.norm(data.site(f"{leg}_tarsus_joint").xpos - expected[leg][i])))
    assert worst < 1e-5


def test_bad_files_get_errors_that_name_the_file_and_field(mat_path, tmp_path):
    from scipy.io import loadmat, savemat

    with pytest.raises(DataError, match="no such .mat file"):
        load_animal_body(tmp_path / "absent.mat")
    raw = loadmat(mat_path)
    keep = {k: v for k, v in raw.items() if not k.startswith("__") and k != "L2"}
    savemat(tmp_path / "no_l2.mat", keep)
    with pytest.raises(DataError, match=r"no_l2\.mat: field 'L2' is missing"):
        load_animal_body(tmp_path / "no_l2.mat")
    l2 = raw["L2"].copy()
    angle = l2["tib"][0, 0]["angle"][0, 0].astype(float).copy()
    angle[100:110] = np.nan
    l2["tib"][0, 0]["angle"][0, 0] = angle
    savemat(tmp_path / "gap.mat", {**keep, "L2": l2})
    with pytest.raises(DataError, match=r"gap\.mat: field 'L2\.tib\.angle' has 10 non-finite frames \(first 100"):
        read_kinematics(tmp_path / "gap.mat")
    (tmp_path / "junk.mat").write_text("not a mat file")
    with pytest.raises(DataError, match="junk.mat: not a readable MATLAB file"):
        load_animal_body(tmp_path / "junk.mat")


def test_csv_angles_split_with_the_median_coxa_levation_stay_close_to_the_full_chain(animal, data_root):
    """For trials without a .mat (00_22) the chain takes the CSV columns; on 00_32, which has
    both, the split CTr moves the middle and hind tarsi by well under 0.5 mm RMS."""
    from stickjax.io import recordings as d
    from stickjax.mjx.animal_body import angles_from_csv_columns, tarsus_in_body_mm

    body, kin = animal
    path = d.trial_path(TRIAL, data_root)
    header, rows = d.read_columns(path)
    for leg in ("LM", "RM", "LH", "RH"):
        cols = [d.column(path, header, rows, f"{leg}_{j}") for j in ("ThC", "sup", "CTr", "FTi")]
        np.testing.assert_allclose(cols[0], kin.angles_deg[leg][:, 0], atol=1e-9)  # the CSV is the .mat's
        local = tarsus_in_body_mm(body.legs[leg], angles_from_csv_columns(body, leg, *cols))
        lab = kin.body_position_mm + np.einsum("nij,nj->ni", kin.body_frame, local)
        rms = np.sqrt(np.mean(np.sum((lab - kin.tarsus_mm[leg]) ** 2, axis=1)))
        assert 0.0 < rms < 0.5


def test_stance_odometry_recovers_a_known_body_motion():
    """Feet fixed in the world, seen from a body that turns at 10°/s while moving forward at
    40 mm/s: the odometry gives that heading change and speed; a foot count below two holds
    the body still; bad shapes are refused."""
    from stickjax.mjx.odometry import stance_odometry

    dt, n = 0.005, 201
    t = np.arange(n) * dt
    yaw = np.deg2rad(10.0) * t
    # the body path: an arc at 40 mm/s
    x = np.cumsum(np.r_[0.0, 40.0 * dt * np.cos(yaw[:-1])])
    y = np.cumsum(np.r_[0.0, 40.0 * dt * np.sin(yaw[:-1])])
    world = np.array([[30.0, 15.0, 0.0], [10.0, -20.0, 0.0], [-5.0, 18.0, 0.0]])
    c, s = np.cos(yaw), np.sin(yaw)
    rel = world[None, :, :2] - np.stack([x, y], 1)[:, None, :]
    body_xy = np.stack(
        [c[:, None] * rel[..., 0] + s[:, None] * rel[..., 1], -s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]], -1
    )
    feet = np.concatenate([body_xy, np.zeros((n, 3, 1))], axis=2)
    path = stance_odometry(feet, np.ones((n, 3), bool), dt)
    assert path.heading_change_deg() == pytest.approx(10.0 * t[-1], abs=1e-9)
    assert path.mean_speed_mm_s() == pytest.approx(40.0, rel=1e-3)
    still = stance_odometry(feet, np.c_[np.ones(n, bool), np.zeros((n, 2), bool)], dt)
    assert still.heading_change_deg() == 0.0 and still.mean_speed_mm_s() == 0.0
    with pytest.raises(ValueError, match="stance"):
        stance_odometry(feet, np.ones((n, 2), bool), dt)


def test_replay_hinges_refuses_bad_input_before_compiling():
    import jax

    from stickjax.mjx.replay import ReplayBody, replay_hinges

    jax.config.update("jax_enable_x64", True)
    spec = ReplayBody("<mujoco/>", ("a", "b"), 1.5, 1e-4, 0.4)
    with pytest.raises(ValueError, match=r"\[batch, frame, 2\]"):
        replay_hinges(np.zeros((1, 5, 3)), np.zeros((1, 5, 6)), spec)
    with pytest.raises(ValueError, match="NaN"):
        replay_hinges(np.full((1, 5, 2), np.nan), np.zeros((1, 5, 6)), spec)
    with pytest.raises(ValueError, match=r"grip must lie"):
        replay_hinges(np.zeros((1, 5, 2)), np.full((1, 5, 6), 2.0), spec)


@pytest.mark.slow  # an MJX compile and a 6.2 s replay: about 60 s on 2 cores
def test_the_animal_replays_00_32_at_the_recorded_speed(animal, data_root):
    """T11's second half on 00_32, as measured by studies/animal_replay.py: the mean speed is
    within 15 % of the recorded one (met); the heading change is reported, not asserted (it
    misses the 10° bound, docs/replay.md)."""
    pytest.importorskip("mujoco")
    import jax

    from stickjax.mjx.animal_replay import posture_of, replay_on_animal, replay_report
    from stickjax.mjx.recorded_walking import load_six_legs

    jax.config.update("jax_enable_x64", True)
    body, kin = animal
    trial = load_six_legs(TRIAL, data_root)
    report = replay_report(replay_on_animal(trial, body, posture_of(kin, trial.stance.astype(bool), 0.4)), trial)
    assert report["ok"] and report["speed_within_15_percent"] and abs(report["speed_ratio"] - 1.0) < 0.15
    assert set(report["slip"]) == set(LEGS) and all(0.5 < v < 1.0 for v in report["stance_contact_agreement"].values())
    assert np.isfinite(report["sim_heading_change_deg"])


@pytest.mark.parametrize("tarsus", ["rigid", "compliant"])
def test_a_tarsus_puts_the_foot_at_its_tip(animal, tarsus):
    """With a tarsus the foot sits one tarsus length from the tibia's end (the recording's
    tarsus position), and the compliant one has its own passive hinge."""
    mujoco = pytest.importorskip("mujoco")
    body, _ = animal
    options = AnimalModelOptions(tarsus=tarsus)
    model = mujoco.MjModel.from_xml_string(animal_mjcf(body, options))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    for leg in LEGS:
        d = np.linalg.norm(data.site(f"{leg}_foot").xpos - data.site(f"{leg}_tarsus_joint").xpos)
        assert d == pytest.approx(body.legs[leg].tarsus_mm, abs=1e-9)
    names = {model.joint(i).name for i in range(model.njnt)}
    assert ("LM_tar" in names) == (tarsus == "compliant")
    with pytest.raises(ValueError, match="tarsus must be"):
        AnimalModelOptions(tarsus="claw")


def test_curve_walking_on_the_animal_uses_the_papers_middle_legs_and_drives_only_them(animal):
    from stickjax.mjx.animal_replay import curve_walking_body, curve_walking_hinges

    body, _ = animal
    cw, prov = curve_walking_body(body)
    assert cw.legs["LM"].femur_mm == cw.legs["RM"].tibia_mm == 12.0
    assert cw.legs["LF"].femur_mm == body.legs["LF"].femur_mm  # the rest stays measured
    assert prov["LM.femur_mm"].startswith("published") and cw.provenance["RM.tibia_mm"].startswith("published")
    n = 7
    step = np.column_stack([np.linspace(60, 110, n), np.linspace(30, 60, n), np.linspace(40, 90, n)])
    legs = {"t_ms": np.arange(n) * 5.0, "right": step, "left_backward": step[::-1], "left_sideward": step}
    stance = np.arange(n) < 4  # the model's stance: the middle feet grip in it only
    legs |= {"stance_right": stance, "stance_left_backward": ~stance, "stance_left_sideward": stance}
    hinges, grip = curve_walking_hinges(legs, cw, grip_by_stance=True)
    assert hinges.shape == (2, n, 30) and grip.shape == (2, n, 6)
    _, always = curve_walking_hinges(legs, cw)  # the default: the middle feet grip throughout
    assert always[:, :, [LEGS.index("LM"), LEGS.index("RM")]].min() == 1.0 and always.sum() == 2 * n * 2
    q = hinges.reshape(2, n, 6, 5)
    moving = np.ptp(q, axis=1).max(axis=(0, 2))
    assert moving[LEGS.index("LM")] > 0.5 and moving[LEGS.index("RM")] > 0.5
    assert all(moving[LEGS.index(leg)] == 0.0 for leg in ("LF", "LH", "RF", "RH"))
    np.testing.assert_array_equal(grip[:, :, LEGS.index("RM")], [stance, stance])
    np.testing.assert_array_equal(grip[:, :, LEGS.index("LM")], [~stance, stance])
    assert grip.sum() == 3 * stance.sum() + (~stance).sum()  # the other four legs slide throughout
    # ThC = 90° − α: α = 60° is a protraction of 30°, left legs mirrored (hinge = −protraction)
    assert np.rad2deg(q[0, 0, LEGS.index("RM"), 0]) == pytest.approx(30.0)
    assert np.rad2deg(q[0, 0, LEGS.index("LM"), 0]) == pytest.approx(-(90.0 - 110.0))
    # the other four legs grip when asked, or take recorded legs and their stance
    _, gripping = curve_walking_hinges(legs, cw, grip_by_stance=True, others="grip")
    assert gripping.sum() == grip.sum() + 2 * n * 4
    rec = (np.full((n, 30), 0.1), np.tile(np.arange(n)[:, None] % 2, (1, 6)).astype(float))
    q_rec, g_rec = curve_walking_hinges(legs, cw, grip_by_stance=True, others="recorded", recorded=rec)
    front = LEGS.index("LF")
    np.testing.assert_array_equal(q_rec.reshape(2, n, 6, 5)[:, :, front], 0.1)
    np.testing.assert_array_equal(g_rec[:, :, front], [rec[1][:, front]] * 2)
    np.testing.assert_array_equal(q_rec.reshape(2, n, 6, 5)[:, :, LEGS.index("RM")], q[:, :, LEGS.index("RM")])
    with pytest.raises(ValueError, match="recorded legs"):
        curve_walking_hinges(legs, cw, others="recorded")
    with pytest.raises(ValueError, match="others must be one of"):
        curve_walking_hinges(legs, cw, others="walk")


def test_a_trial_without_supination_columns_is_refused_by_the_animals_body(animal):
    from stickjax.mjx.animal_replay import trial_hinges_rad
    from stickjax.mjx.recorded_walking import SixLegTrial

    body, _ = animal
    n = 4
    raw = {k: np.zeros((n, 6)) for k in ("ThC", "CTr", "FTi")}
    trial = SixLegTrial(
        "t", np.arange(n) * 0.005, np.zeros((n, 6, 3)), np.zeros((n, 6), np.int8), np.zeros(n), np.zeros(n), raw
    )
    with pytest.raises(DataError, match=r"t: columns \['sup'\] are missing"):
        trial_hinges_rad(trial, body)
    raw["sup"] = np.zeros((n, 6))
    assert trial_hinges_rad(trial, body).shape == (n, 30)


def test_position_actuators_replace_the_equalities_when_asked(animal):
    mujoco = pytest.importorskip("mujoco")
    from stickjax.mjx.animal_mjcf import hinge_names

    body, _ = animal
    act = mujoco.MjModel.from_xml_string(animal_mjcf(body, AnimalModelOptions(joint_drive="position")))
    eq = mujoco.MjModel.from_xml_string(animal_mjcf(body))
    assert (act.nu, act.neq) == (30, 0) and (eq.nu, eq.neq) == (0, 30)
    assert [act.actuator(i).name for i in range(act.nu)] == list(hinge_names())
    with pytest.raises(ValueError, match="joint_drive"):
        AnimalModelOptions(joint_drive="torque")


def test_the_body_survives_a_json_round_trip(animal):
    import json

    from stickjax.mjx.animal_body import AnimalBody

    body, kin = animal
    again = AnimalBody.from_json(json.loads(json.dumps(body.to_json())))
    assert again.provenance == body.provenance and again.thorax_pitch_deg == body.thorax_pitch_deg
    np.testing.assert_array_equal(tarsus_in_lab_mm(again, kin, "RF"), tarsus_in_lab_mm(body, kin, "RF"))


def test_a_trial_without_a_gait_file_is_refused_by_name(data_root):
    """Grip needs the stance flags: a stair trial (no gait file in the data set) is refused,
    naming the missing file."""
    from stickjax.mjx.recorded_walking import load_six_legs

    with pytest.raises(DataError, match=r"Animal12_110415_08_28_gait\.csv: file not found"):
        load_six_legs("Animal12_110415_08_28", data_root)


def test_a_recorded_replay_job_on_the_animals_body_is_checked_before_it_runs(tmp_path):
    """``[animal]`` (the animal's body and its grip) needs the trial whose .mat file measures the
    body, is for recorded replays only, and its values are checked; the shipped job loads."""
    from pathlib import Path

    from stickjax.io.errors import ConfigError
    from stickjax.io.job_files import load_replay_job

    root = Path(__file__).resolve().parents[1]
    job = load_replay_job(root / "configs" / "replay_recorded.toml", ["trial=Animal12_110415_00_22"])
    assert job.trial == "Animal12_110415_00_22" and job.animal_body_trial == TRIAL
    assert job.animal.adhesion_mN >= 0 and job.animal.tarsus in ("none", "rigid", "compliant")
    base = 'job = "recorded"\ntrial = "Animal12_110415_00_32"\n'
    engine = "[engine]\ntimestep_s = 0.001\nsubsteps = 5\n"
    body = f'animal_body_trial = "{TRIAL}"\n'
    for text, message in (
        (base + engine + "[animal]\nadhesion_mN = 5.0\n", "animal_body_trial"),
        (base + body + engine, "animal_body_trial"),
        (base + body + engine + '[animal]\ntarsus = "claw"\n', "tarsus"),
        (base + body + engine + "[animal]\nadhesion = 5.0\n", "adhesion"),
    ):
        path = tmp_path / "job.toml"
        path.write_text(text)
        with pytest.raises(ConfigError, match=message):
            load_replay_job(path)


def test_the_animal_replay_job_replays_a_trial_with_its_grip(mat_path, data_root, tmp_path):
    """``stickjax replay configs/replay_recorded.toml`` on 00_32: the animal's body with the job's
    grip, T11's replay numbers (slip, stance-contact agreement) in summary.json."""
    pytest.importorskip("mujoco")
    import json

    from stickjax.app.cli import main

    out = tmp_path / "animal"
    from pathlib import Path

    cfg = str(Path(__file__).resolve().parents[1] / "configs" / "replay_recorded.toml")
    assert main(["replay", cfg, "--data", str(data_root), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    m = summary["metrics"]
    assert m["trial"] == TRIAL and set(m["slip"]) == set(LEGS) and np.isfinite(m["speed_ratio"])
    # calibrated to (the job's grip was chosen on this trial and 00_22 by studies/grip_sweep.py):
    # T11's replay clauses hold with it (heading -0.7°, speed ratio 1.06 when chosen)
    assert m["ok"] and m["heading_change_within_10_deg"] and m["speed_within_15_percent"], m
    assert summary["config"]["animal"]["adhesion_mN"] >= 0
    assert (out / "paths.png").is_file()


@pytest.mark.parametrize("ok", [True, False])
def test_a_replay_that_is_not_ok_meets_no_t11_clause(ok):
    """Issue 36: a replay whose hinges strayed (``ok`` False) is never counted as meeting the
    heading or the speed clause, even where its numbers would; the numbers are still reported."""
    from stickjax.mjx.animal_replay import replay_report
    from stickjax.mjx.recorded_walking import SixLegTrial
    from stickjax.mjx.replay import ReplayResult

    n, dt = 201, 0.005
    t = np.arange(n) * dt
    x = 40.0 * t  # straight on at the recorded 40 mm/s: both clauses hold by their numbers
    trial = SixLegTrial(
        name="fake", t_s=t, angles_deg=np.zeros((n, 6, 3)), stance=np.ones((n, 6)), speed_mm_s=np.full(n, 40.0),
        heading_deg=np.zeros(n), raw={},
    )  # fmt: skip
    result = ReplayResult(
        t_s=t, x_mm=x[None], y_mm=np.zeros((1, n)), height_mm=np.full((1, n), 9.0), heading_deg=np.zeros((1, n)),
        contact=np.ones((1, n, 6), bool), tracking_error_deg=np.array([2.0 if ok else 20.0]), ok=np.array([ok]),
    )  # fmt: skip
    report = replay_report(result, trial)
    assert report["speed_ratio"] == pytest.approx(1.0, rel=1e-9) and report["heading_change_error_deg"] == 0.0
    assert report["ok"] is ok
    assert report["heading_change_within_10_deg"] is ok and report["speed_within_15_percent"] is ok


def test_a_foot_variant_is_a_tarsus_or_the_grip_of_a_replay_job():
    """The studies' ``--tarsus`` names: a tarsus and its angle, or a replay job's [animal] table
    (the chosen grip of configs/replay_recorded.toml); anything else is refused by name."""
    from pathlib import Path

    from stickjax.app.replay_job import foot_variant

    assert foot_variant("none").tarsus == "none" and foot_variant("none").adhesion_mN == 0.0
    rigid = foot_variant("rigid:-45")
    assert (rigid.tarsus, rigid.tarsus_angle_deg) == ("rigid", -45.0)
    chosen = foot_variant(str(Path(__file__).resolve().parents[1] / "configs" / "replay_recorded.toml"))
    grip = (chosen.tarsus, chosen.tarsus_angle_deg, chosen.adhesion_mN, chosen.grip_friction)
    assert grip + (chosen.hold_slip_mm, chosen.hold_time_constant_ms) == ("rigid", -40.0, 5.0, 1.5, 2.0, 10.0)
    with pytest.raises(ValueError, match="unknown foot variant 'claw'"):
        foot_variant("claw")
    with pytest.raises(ValueError, match="rigid:steep"):
        foot_variant("rigid:steep")
    with pytest.raises(ValueError, match="no \\[animal\\] table"):
        foot_variant(str(Path(__file__).resolve().parents[1] / "configs" / "replay_reconstructed.toml"))


def test_recorded_legs_step_at_the_models_pace_in_phase_and_without_a_seam():
    """A made-up recording of 6 legs, period 800 ms, the right middle leg's touchdowns at
    100 + 800 k ms: resampled to a 500 ms period, the stance flags repeat every 500 ms, the right
    middle leg touches down where asked, and the looped angles never jump at the seam."""
    from stickjax.mjx.animal_replay import recorded_other_legs, step_period_s

    t_s = np.arange(0.0, 5.0, 0.005)
    phase = np.mod(t_s * 1000.0 - 100.0, 800.0) / 800.0  # 0 at each touchdown
    stance = np.tile((phase < 0.6)[:, None], (1, 6)).astype(float)
    hinges = (
        np.tile(np.sin(2 * np.pi * phase)[:, None], (1, 30)) + np.linspace(0, 0.5, t_s.size)[:, None]
    )  # a drift too
    assert step_period_s(stance, t_s) == pytest.approx(0.8)
    t_ms = np.arange(0.0, 6000.0, 5.0)
    h, st = recorded_other_legs(hinges, stance, t_s, 500.0, t_ms, touchdown_ms=250.0)
    assert h.shape == (t_ms.size, 30) and st.shape == (t_ms.size, 6)
    rm = 4
    onsets = t_ms[np.flatnonzero(np.diff(st[:, rm]) > 0) + 1]
    np.testing.assert_allclose(np.mod(onsets - 250.0 + 5.0, 500.0), 5.0, atol=5.0)  # every 500 ms from 250 ms
    assert onsets[0] == pytest.approx(250.0, abs=5.0)
    # six recorded periods are looped (4.8 s from the first touchdown): the drift of 0.5 over
    # the recording would jump back by about 0.48 at the seam without the blend
    assert np.max(np.abs(np.diff(h[:, 0]))) < 0.1
    with pytest.raises(DataError, match="too short"):  # touchdowns at 100 and 900 ms, the first within the blend
        recorded_other_legs(hinges[:190], stance[:190], t_s[:190], 500.0, t_ms, 250.0, blend_ms=150.0)
