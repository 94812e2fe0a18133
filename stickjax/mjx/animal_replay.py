"""Replay of a recorded flat trial on the recorded animal's body (target T11, second half), and
curve walking on it (T8 re-measured, :func:`animal_curve_walking`).

All six legs follow their five recorded joint angles (protraction, supination, levation, CTr,
FTi; the CSV columns through :func:`~stickjax.mjx.animal_body.angles_from_csv_columns`) at
200 Hz, every hinge held by its joint equality; a foot grips (friction
``AnimalModelOptions.grip_friction``) while the gait file marks it in stance and slides
otherwise. The body starts level in roll, pitched as the recorded metathorax is on average,
at the recorded body height; its drag is zero.

:func:`replay_on_animal` returns the body path and :func:`replay_report`: the heading change
and mean speed against the recorded ones, the mean absolute heading error over time, each
foot's slip per stance (mm, horizontal) and how often its stance flag agrees with contact.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, get_args

import numpy as np

from stickjax.io.errors import DataError
from stickjax.mjx.animal_body import LEGS, AnimalBody, RecordedKinematics, angles_from_csv_columns
from stickjax.mjx.animal_mjcf import AnimalModelOptions, animal_mjcf, hinge_names, recorded_to_hinges_rad
from stickjax.mjx.body import LEGS as BODY_LEGS
from stickjax.mjx.recorded_walking import FRAME_DT_S, SixLegTrial, compare_with_recording
from stickjax.mjx.replay import ReplayBody, ReplayOptions, ReplayResult, replay_hinges


@dataclasses.dataclass(frozen=True)
class Posture:
    """The recorded body's mean posture (measured on a trial with a .mat file)."""

    pitch_rad: float  # MuJoCo's pitch about y (positive = nose down), median of T3.cs
    height_mm: float  # T3 origin above the ground: median T3 height − median stance tarsus height + foot radius


def posture_of(kin: RecordedKinematics, stance: np.ndarray, foot_radius_mm: float) -> Posture:
    """The metathorax's median pitch and height above the ground (the ground: the median height
    of the tarsus joints in stance, where the foot spheres touch it)."""
    r = kin.body_frame
    pitch = float(np.median(np.arctan2(-r[:, 2, 0], np.hypot(r[:, 0, 0], r[:, 1, 0]))))
    z = np.stack([kin.tarsus_mm[leg][:, 2] for leg in LEGS], axis=1)
    st = np.asarray(stance, bool)
    if not np.any(st):
        raise DataError(f"{kin.source}: no stance frames, the ground height is unknown")
    ground = float(np.median(z[st])) - foot_radius_mm
    return Posture(pitch, float(np.median(kin.body_position_mm[:, 2])) - ground)


def measured_body(root, trial_name: str, foot_radius_mm: float = 0.4) -> tuple[AnimalBody, Posture]:
    """The animal's body measured on ``trial_name``'s .mat file under the data root ``root``, and
    its posture on that trial (the gait file's stance feet give the ground)."""
    from stickjax.io.recordings import DATASET, data_root
    from stickjax.mjx.animal_body import load_animal_body, read_kinematics
    from stickjax.mjx.recorded_walking import load_six_legs

    root = data_root(root)
    mat = root / DATASET / "mat" / f"{trial_name}.mat"
    body, kin = load_animal_body(mat), read_kinematics(mat)
    stance = load_six_legs(trial_name, root).stance[:, [BODY_LEGS.index(leg) for leg in LEGS]].astype(bool)
    return body, posture_of(kin, stance, foot_radius_mm)


def trial_hinges_rad(trial: SixLegTrial, body: AnimalBody) -> np.ndarray:
    """``[frame, 30]`` hinge angles of a recorded trial (hinge order of
    :func:`~stickjax.mjx.animal_mjcf.hinge_names`)."""
    missing = [k for k in ("ThC", "sup", "CTr", "FTi") if k not in trial.raw]
    if missing:
        raise DataError(f"{trial.name}: columns {missing} are missing; the animal's body needs all four per leg")
    cols = []
    for leg in LEGS:
        i = BODY_LEGS.index(leg)
        angles = angles_from_csv_columns(body, leg, *(trial.raw[k][:, i] for k in ("ThC", "sup", "CTr", "FTi")))
        cols.append(recorded_to_hinges_rad(leg, angles))
    return np.concatenate(cols, axis=1)


def replay_body(body: AnimalBody, posture: Posture, options: AnimalModelOptions = AnimalModelOptions()) -> ReplayBody:
    """The animal's body as a :class:`~stickjax.mjx.replay.ReplayBody`, started in ``posture``."""
    c, s = np.cos(posture.pitch_rad), np.sin(posture.pitch_rad)
    frame = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    o = dataclasses.replace(options, body_height_mm=posture.height_mm)
    return ReplayBody(
        animal_mjcf(body, o, frame),
        hinge_names(),
        o.grip_friction,
        o.slide_friction,
        o.foot_radius_mm,
        actuated=o.joint_drive == "position",
        adhesion_mN=o.adhesion_mN,
        hold_slip_mm=o.hold_slip_mm,
        hold_time_constant_ms=o.hold_time_constant_ms,
    )


def replay_on_animal(
    trial: SixLegTrial,
    body: AnimalBody,
    posture: Posture,
    options: AnimalModelOptions = AnimalModelOptions(),
    *,
    grip_friction: np.ndarray | None = None,
    adhesion_mN: np.ndarray | None = None,
    hold_slip_mm: np.ndarray | None = None,
    hold_time_constant_ms: np.ndarray | None = None,
    window_frames: int | None = None,
) -> ReplayResult:
    """Replay ``trial`` on ``body`` (module docstring), 1 ms engine steps, 5 per frame: once
    with ``options``' grip, or once per entry of the grip's arrays (``grip_friction``,
    ``adhesion_mN``, and optionally the hold's two; as many of each), all in one batch
    (:meth:`ReplayResult.scenario` picks one). ``window_frames`` is
    :attr:`ReplayOptions.window_frames` (frames per compiled call; a fixed window lets trials
    of other lengths share one compile on an accelerator too)."""
    run = ReplayOptions(timestep_s=options.timestep_s, substeps=int(round(FRAME_DT_S / options.timestep_s)))
    run = dataclasses.replace(run, record_feet=True, window_frames=window_frames)
    n = 1 if grip_friction is None else len(grip_friction)
    if (adhesion_mN is None) != (grip_friction is None) or (adhesion_mN is not None and len(adhesion_mN) != n):
        raise ValueError("give grip_friction and adhesion_mN together, one value of each per scenario")
    if any(v is not None and (grip_friction is None or len(v) != n) for v in (hold_slip_mm, hold_time_constant_ms)):
        raise ValueError("the hold's arrays need grip_friction and adhesion_mN, one value of each per scenario")
    hinges = np.repeat(trial_hinges_rad(trial, body)[None], n, axis=0)
    stance = np.repeat(trial.stance[None].astype(float), n, axis=0)
    return replay_hinges(
        hinges, stance, replay_body(body, posture, options), run, grip_friction=grip_friction, adhesion_mN=adhesion_mN,
        hold_slip_mm=hold_slip_mm, hold_time_constant_ms=hold_time_constant_ms,
    )  # fmt: skip


def _bouts(flags: np.ndarray) -> list[tuple[int, int]]:
    """``(first, last)`` frames of each run of True."""
    f = np.concatenate([[0], flags.astype(int), [0]])
    starts, ends = np.flatnonzero(np.diff(f) == 1), np.flatnonzero(np.diff(f) == -1) - 1
    return list(zip(starts, ends))


def replay_report(result: ReplayResult, trial: SixLegTrial) -> dict:
    """T11's replay numbers (module docstring) of a one-scenario result. A replay that is not
    ``ok`` (diverged, or a hinge strayed from its recorded angle) meets no clause: its heading
    and speed are kept for reading, but both verdicts are False."""
    out = compare_with_recording(result, trial)
    rec_change = out["recorded_heading_change_deg"]
    ok = bool(out["ok"])
    out["heading_change_within_10_deg"] = ok and bool(abs(out["sim_heading_change_deg"] - rec_change) <= 10.0)
    out["speed_within_15_percent"] = ok and bool(abs(out["speed_ratio"] - 1.0) <= 0.15)
    feet = result.feet_mm
    if feet is not None:
        slip, agree = {}, {}
        for i, leg in enumerate(BODY_LEGS):
            st = trial.stance[:, i].astype(bool)
            per = [float(np.hypot(*(feet[0, b, i, :2] - feet[0, a, i, :2]))) for a, b in _bouts(st) if b > a]
            slip[leg] = {"median_mm_per_stance": float(np.median(per)) if per else None, "n_stances": len(per)}
            agree[leg] = float(np.mean(result.contact[0, :, i] == st))
        out["slip"] = slip
        out["stance_contact_agreement"] = agree
    return out


def curve_walking_body(body: AnimalBody) -> tuple[AnimalBody, dict[str, str]]:
    """The animal's body with the paper's middle legs: femur and tibia 12 mm (published, Knops
    et al. 2013 Table 2) in place of the measured 11.4/11.4 and 11.5/11.0 mm; everything else
    measured. Returns the body and the provenance of the replaced values."""
    legs = dict(body.legs)
    prov = {}
    for leg in ("LM", "RM"):
        legs[leg] = dataclasses.replace(legs[leg], femur_mm=12.0, tibia_mm=12.0)
        for part in ("femur_mm", "tibia_mm"):
            prov[f"{leg}.{part}"] = "published: Knops et al. 2013 Table 2 (12 mm)"
    return dataclasses.replace(body, legs=legs, provenance={**body.provenance, **prov}), prov


#: What the four legs other than the middle ones do in curve walking on the animal's body:
#: hold their recorded median angles and slide (``"slide"``, the reconstructed body's scenario),
#: hold them and grip (``"grip"``), or step as recorded (``"recorded"``,
#: :func:`recorded_other_legs`), gripping in their recorded stance.
OtherLegs = Literal["slide", "grip", "recorded"]
OTHER_LEGS: tuple[str, ...] = get_args(OtherLegs)


def touchdown_frames(flags: np.ndarray) -> np.ndarray:
    """The frames where a leg's stance flags (``[frame]``) switch on."""
    f = np.asarray(flags, bool)
    return np.flatnonzero(~f[:-1] & f[1:]) + 1


def step_period_s(stance: np.ndarray, t_s: np.ndarray) -> float:
    """A recording's step period (s): the median interval between touchdowns (stance onsets)
    over all its legs (``stance [frame, leg]``)."""
    st = np.asarray(stance, bool)
    t_s = np.asarray(t_s, float)
    gaps = np.concatenate([np.diff(t_s[touchdown_frames(st[:, i])]) for i in range(st.shape[1])])
    if gaps.size == 0:
        raise DataError("no leg touches down twice in the gait flags, so there is no step period")
    return float(np.median(gaps))


def recorded_other_legs(
    hinges_rad: np.ndarray,
    stance: np.ndarray,
    t_s: np.ndarray,
    period_ms: float,
    t_ms: np.ndarray,
    touchdown_ms: float,
    blend_ms: float = 50.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Recorded legs stepping at the model's pace: a recording's ``hinges_rad [frame, 30]``
    (:func:`trial_hinges_rad`) and ``stance [frame, 6]`` at times ``t_s``, resampled at the
    frame times ``t_ms`` (ms).

    Time is scaled so that the recording's step period (:func:`step_period_s`) becomes
    ``period_ms``, and the recorded right middle leg's first touchdown (after ``blend_ms``)
    falls at ``touchdown_ms`` (the model's right middle leg's), so that every leg keeps its
    recorded phase to the middle legs. The recording is looped over a whole number of step
    periods, its angles blended linearly into the loop's start over the last ``blend_ms`` of
    recorded time, so that no hinge jumps at the seam. Stance flags are the nearest recorded
    frame's.
    """
    t_rec_ms = np.asarray(t_s, float) * 1000.0
    st = np.asarray(stance, bool)
    period_rec_ms = step_period_s(st, t_s) * 1000.0
    rm = BODY_LEGS.index("RM")
    onsets = t_rec_ms[touchdown_frames(st[:, rm])]
    onsets = onsets[onsets >= t_rec_ms[0] + blend_ms]
    n_loop = int((t_rec_ms[-1] - onsets[0]) // period_rec_ms) if onsets.size else 0
    if n_loop < 1:
        raise DataError("the recording is too short to loop one step of the right middle leg")
    s0, loop = float(onsets[0]), n_loop * period_rec_ms
    s = s0 + np.mod((np.asarray(t_ms, float) - touchdown_ms) * (period_rec_ms / period_ms), loop)
    at = lambda x: np.stack([np.interp(x, t_rec_ms, h) for h in np.asarray(hinges_rad).T], axis=1)  # noqa: E731
    lam = np.clip((s - (s0 + loop - blend_ms)) / blend_ms, 0.0, 1.0)[:, None]
    nearest = np.clip(np.searchsorted(t_rec_ms, s), 0, t_rec_ms.size - 1)
    return (1.0 - lam) * at(s) + lam * at(s - loop), st[nearest].astype(float)


def curve_walking_hinges(
    legs: dict,
    body: AnimalBody,
    grip_by_stance: bool = False,
    others: OtherLegs = "slide",
    recorded: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(hinges [2, frame, 30], grip [2, frame, 6])`` for turns A and B of
    :func:`stickjax.mjx.curve_walking.middle_leg_angles` on the animal's body.

    The middle legs take the model's (α, β, γ) through the recorded conventions (ThC = 90° − α,
    CTr = β − 40°, FTi = 180° − γ, :func:`stickjax.mjx.body.model_to_recorded`), with the
    supination held at the leg's recorded median and CTr split at the median coxa levation;
    they grip throughout, or with ``grip_by_stance`` only while the model puts them in stance
    (the grip, its adhesion and its hold then follow the model's stance, as the gait file's in
    a recorded replay; docs/replay.md compares both). The other four legs do what ``others``
    says (:data:`OTHER_LEGS`): hold their recorded median angles and slide, as in the
    reconstructed body's scenario, or grip; or take ``recorded`` (:func:`recorded_other_legs`)
    and grip in its stance.
    """
    if others not in OTHER_LEGS:
        raise ValueError(f"others must be one of {OTHER_LEGS}, got {others!r}")
    if (others == "recorded") != (recorded is not None):
        raise ValueError("others='recorded' takes the recorded legs (recorded_other_legs), and only it does")
    from stickjax.mjx.body import BodyGeometry, model_to_recorded
    from stickjax.mjx.curve_walking import TURNS

    n = legs["t_ms"].size
    hinges = np.zeros((len(TURNS), n, 6, 5))
    grip = np.zeros((len(TURNS), n, 6))
    for i, leg in enumerate(LEGS):
        if recorded is None:
            hinges[:, :, i] = recorded_to_hinges_rad(leg, np.asarray(body.legs[leg].median_angles_deg))
            grip[:, :, i] = float(others == "grip")
        else:
            hinges[:, :, i] = recorded[0][None, :, 5 * i : 5 * i + 5]
            grip[:, :, i] = recorded[1][None, :, i]
    for b, turn in enumerate(TURNS):
        for leg, key in (("LM", f"left_{turn}"), ("RM", "right")):
            a = legs[key]
            grip[b, :, LEGS.index(leg)] = np.asarray(legs[f"stance_{key}"], float) if grip_by_stance else 1.0
            thc, ctr, fti = model_to_recorded(a[:, 0], a[:, 1], a[:, 2], BodyGeometry())
            sup = np.full(n, body.legs[leg].median_angles_deg[1])
            angles = angles_from_csv_columns(body, leg, thc, sup, ctr, fti)
            hinges[b, :, LEGS.index(leg)] = recorded_to_hinges_rad(leg, angles)
    return hinges.reshape(len(TURNS), n, 30), grip


def animal_curve_walking(
    model,
    body: AnimalBody,
    posture: Posture,
    setup=None,
    options: AnimalModelOptions = AnimalModelOptions(),
    grip_by_stance: bool = False,
    others: OtherLegs = "slide",
    trial: SixLegTrial | None = None,
):
    """Curve walking (:mod:`stickjax.mjx.curve_walking`, T8) on the animal's body with the
    paper's middle legs (:func:`curve_walking_body`; their grip and the other legs as in
    :func:`curve_walking_hinges`; ``others="recorded"`` steps them as in ``trial``, at the
    model's pace: :func:`recorded_other_legs`); returns ``(result, legs, metrics)`` with
    :func:`stickjax.mjx.curve_walking.turn_metrics`."""
    from stickjax.mjx.curve_walking import CurveWalking, middle_leg_angles, turn_metrics

    setup = setup or CurveWalking()
    run = ReplayOptions(timestep_s=options.timestep_s, substeps=int(round(FRAME_DT_S / options.timestep_s)))
    legs = middle_leg_angles(model, setup, run.frame_dt_s * 1000.0)
    cw_body, _ = curve_walking_body(body)
    recorded = None
    if others == "recorded":
        if trial is None:
            raise ValueError("others='recorded' needs the recorded trial")
        onsets = touchdown_frames(legs["stance_right"])
        touchdown_ms = float(legs["t_ms"][onsets[0]]) if onsets.size else 0.0
        recorded = recorded_other_legs(
            trial_hinges_rad(trial, cw_body), trial.stance, trial.t_s, legs["period_ms"], legs["t_ms"], touchdown_ms
        )
    hinges, grip = curve_walking_hinges(legs, cw_body, grip_by_stance, others, recorded)
    result = replay_hinges(hinges, grip, replay_body(cw_body, posture, options), run)
    return result, legs, turn_metrics(result, legs)


__all__ = [
    "animal_curve_walking",
    "curve_walking_body",
    "curve_walking_hinges",
    "OTHER_LEGS",
    "OtherLegs",
    "recorded_other_legs",
    "step_period_s",
    "touchdown_frames",
    "measured_body",
    "Posture",
    "posture_of",
    "replay_body",
    "replay_on_animal",
    "replay_report",
    "trial_hinges_rad",
]
