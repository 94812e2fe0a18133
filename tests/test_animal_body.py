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
