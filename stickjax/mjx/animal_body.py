"""The recorded animal's body: segment lengths, coxa positions, joint order and thorax pitch
read from a Dürr-lab motion-capture file (Theunissen, Bekemeier & Dürr 2015), and the forward
kinematics of its legs.

A ``.mat`` file of the data set (``mat/Animal12_110415_00_32.mat``, read with
``scipy.io.loadmat``) holds, per leg ``L1 … R3`` (= LF … RH):

* ``<leg>.cox/fem/tib/tar.LENGTH``: coxa, femur, tibia and tarsus lengths (mm);
* ``<leg>.cox.pos``, ``<leg>.cox.cs``: the coxa's position and frame per frame (lab frame, mm);
* ``<leg>.cox.angle``: the coxa's three angles in the order ``ROTSEQ = ZXY``: protraction
  (about z), supination (about x) and levation (about y); ``fem.angle`` the trochanter–femur
  (CTr) angle and ``tib.angle`` the inner femur–tibia (FTi) angle (180° = straight), deg;
* ``<leg>.tar.pos``: the tibia–tarsus joint, the point the recording calls the tarsus position.

**The body frame is the metathorax's (``T3.cs``)**: its yaw is the heading of the data set's
``*_direction.csv``. The middle and hind coxae are fixed in it (their positions are
``<leg>.POS`` there). The front coxae sit on the prothorax, which moves against the
metathorax by 9–14°: the rigid body takes their median position and base frame in the T3
frame, so the front legs carry that articulation as a kinematic error (:func:`fk_errors_mm`).

Each leg's chain, from the body frame (each segment lies along its frame's x axis)::

    R_coxa  = B · Rz(s·protraction) · Rx(s·supination) · Ry(−levation)
    R_femur = R_coxa  · Ry(−CTr)
    R_tibia = R_femur · Ry(180° − FTi)
    tarsus  = c + R_coxa·x̂·coxa + R_femur·x̂·femur + R_tibia·x̂·tibia

with ``c`` the coxa position, ``B`` its base frame (both measured: the median over the trial)
and ``s = −1`` on the left, ``+1`` on the right. The tarsus itself (``tar.LENGTH``) hangs from
the tibia's end; its direction is not recorded.

Every value of :class:`AnimalBody` names its source in ``provenance``: ``measured: <file>,
<field>`` or ``derived: …`` (computed from measured values).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from stickjax.io.errors import DataError

#: The data set's leg names (Dürr's) and the project's.
DURR_LEGS = {"LF": "L1", "LM": "L2", "LH": "L3", "RF": "R1", "RM": "R2", "RH": "R3"}
LEGS = tuple(DURR_LEGS)
#: The five recorded joint angles of a leg, in the chain's order.
ANGLES = ("protraction", "supination", "levation", "ctr", "fti")


def rot_x(a: np.ndarray) -> np.ndarray:
    """Rotations about x by ``a`` (rad), shape ``(*a.shape, 3, 3)``."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: np.ndarray) -> np.ndarray:
    """Rotations about y by ``a`` (rad)."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: np.ndarray) -> np.ndarray:
    """Rotations about z by ``a`` (rad)."""
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _nearest_rotation(m: np.ndarray) -> np.ndarray:
    """The rotation closest to ``m`` (Frobenius norm): the chordal mean of a set of rotations."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


@dataclasses.dataclass(frozen=True)
class LegMorphology:
    """One leg of the recorded animal (mm; frames in the body frame)."""

    leg: str  # LF … RH
    coxa_position_mm: np.ndarray  # (3,)
    base_frame: np.ndarray  # (3, 3): the coxa's frame at zero angles
    coxa_mm: float
    femur_mm: float
    tibia_mm: float
    tarsus_mm: float
    coxa_levation_deg: float = 0.0  # median of the coxa's y angle (splits a CSV's CTr column)
    median_angles_deg: tuple[float, ...] = (0.0,) * 5  # the five angles' medians over the trial (ANGLES order)

    @property
    def side(self) -> float:
        """−1 on the left, +1 on the right (the sign of protraction and supination)."""
        return -1.0 if self.leg[0] == "L" else 1.0


@dataclasses.dataclass(frozen=True)
class AnimalBody:
    """The recorded animal's legs, its thorax pitch and where each value came from."""

    source: str  # the .mat file's name
    legs: dict[str, LegMorphology]
    thorax_pitch_deg: float  # head up, from the coxae's heights
    provenance: dict[str, str]

    def to_json(self) -> dict:
        """A plain record of the body (numbers and provenance), for :meth:`from_json`."""
        legs = {
            k: {f.name: np.asarray(getattr(v, f.name)).tolist() for f in dataclasses.fields(v)}
            for k, v in self.legs.items()
        }
        return {
            "source": self.source,
            "thorax_pitch_deg": self.thorax_pitch_deg,
            "legs": legs,
            "provenance": self.provenance,
        }

    @classmethod
    def from_json(cls, record: dict) -> AnimalBody:
        """The body of a :meth:`to_json` record."""
        legs = {}
        for k, v in record["legs"].items():
            v = dict(v)
            v["coxa_position_mm"] = np.asarray(v["coxa_position_mm"], float)
            v["base_frame"] = np.asarray(v["base_frame"], float)
            v["median_angles_deg"] = tuple(v["median_angles_deg"])
            legs[k] = LegMorphology(**v)
        return cls(record["source"], legs, float(record["thorax_pitch_deg"]), dict(record["provenance"]))

    def segment_lengths_mm(self) -> dict[str, dict[str, float]]:
        """Per leg: coxa, femur, tibia and tarsus lengths (mm)."""
        return {
            k: {"coxa": v.coxa_mm, "femur": v.femur_mm, "tibia": v.tibia_mm, "tarsus": v.tarsus_mm}
            for k, v in self.legs.items()
        }


@dataclasses.dataclass(frozen=True)
class RecordedKinematics:
    """A trial's body pose and joint angles from the .mat file (one row per frame, 200 Hz)."""

    source: str
    t_s: np.ndarray  # (n,)
    body_position_mm: np.ndarray  # (n, 3): T3 origin, lab frame
    body_frame: np.ndarray  # (n, 3, 3): T3 axes, lab frame
    angles_deg: dict[str, np.ndarray]  # leg → (n, 5), ANGLES order
    tarsus_mm: dict[str, np.ndarray]  # leg → (n, 3): recorded tar.pos


def _field(node, path: str, source: str, name: str):
    obj = node
    for part in path.split("."):
        if not hasattr(obj, part):
            raise DataError(f"{source}: field '{name}' is missing (needed for the animal's body)")
        obj = getattr(obj, part)
    return obj


def _read_mat(path: str | Path) -> tuple[dict, str]:
    from scipy.io import loadmat

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such .mat file (the Dürr-lab trials keep theirs in mat/)")
    try:
        mat = loadmat(path, squeeze_me=True, struct_as_record=False)
    except Exception as err:  # scipy raises several kinds for a bad file
        raise DataError(f"{path.name}: not a readable MATLAB file ({err})") from err
    return mat, path.name


def _array(mat: dict, source: str, leg_durr: str, field: str, shape_tail: tuple[int, ...]) -> np.ndarray:
    if leg_durr not in mat:
        raise DataError(f"{source}: field '{leg_durr}' is missing (needed for the animal's body)")
    x = np.asarray(_field(mat[leg_durr], field, source, f"{leg_durr}.{field}"), float)
    if x.ndim < 1 or x.shape[1:] != shape_tail:
        raise DataError(f"{source}: field '{leg_durr}.{field}' has shape {x.shape}, expected (frames, {shape_tail})")
    return x


def _check_finite(source: str, name: str, x: np.ndarray) -> None:
    """A clear error for a run of NaN frames in a recorded series."""
    bad = ~np.all(np.isfinite(x.reshape(x.shape[0], -1)), axis=1)
    if np.any(bad):
        idx = np.nonzero(bad)[0]
        raise DataError(
            f"{source}: field '{name}' has {idx.size} non-finite frames (first {idx[0]}, last {idx[-1]}); "
            "gap-fill or cut the trial before using it"
        )


def read_kinematics(path: str | Path) -> RecordedKinematics:
    """The body pose (T3) and the five joint angles of every leg of a Dürr-lab .mat file.

    Raises:
        DataError: naming the file and field for a missing field, a wrong shape or NaN frames.
    """
    mat, source = _read_mat(path)
    if "T3" not in mat:
        raise DataError(f"{source}: field 'T3' is missing (the metathorax is the body frame)")
    cs = np.asarray(_field(mat["T3"], "cs", source, "T3.cs"), float)
    pos = np.asarray(_field(mat["T3"], "pos", source, "T3.pos"), float)
    if cs.ndim != 3 or cs.shape[:2] != (4, 4) or pos.ndim != 2 or pos.shape[0] != cs.shape[2]:
        raise DataError(f"{source}: fields 'T3.cs' {cs.shape} and 'T3.pos' {pos.shape} do not match")
    n = pos.shape[0]
    frame = np.transpose(cs[:3, :3, :], (2, 0, 1))
    _check_finite(source, "T3.cs", frame)
    _check_finite(source, "T3.pos", pos[:, :3])
    angles, tarsus = {}, {}
    for leg, durr in DURR_LEGS.items():
        cox = _array(mat, source, durr, "cox.angle", (3,))
        fem = _array(mat, source, durr, "fem.angle", ())
        tib = _array(mat, source, durr, "tib.angle", ())
        tar = _array(mat, source, durr, "tar.pos", (4,))[:, :3]
        for name, x in ((f"{durr}.cox.angle", cox), (f"{durr}.fem.angle", fem), (f"{durr}.tib.angle", tib)):
            if x.shape[0] != n:
                raise DataError(f"{source}: field '{name}' has {x.shape[0]} frames, T3.pos {n}")
            _check_finite(source, name, x)
        angles[leg] = np.column_stack([cox, fem, tib])
        tarsus[leg] = tar
    rate = 200.0
    if "experiment" in mat and hasattr(mat["experiment"], "FREQUENCY"):
        rate = float(np.atleast_1d(mat["experiment"].FREQUENCY)[0])
    return RecordedKinematics(source, np.arange(n) / rate, pos[:, :3], frame, angles, tarsus)


def load_animal_body(path: str | Path) -> AnimalBody:
    """The body of the animal recorded in a Dürr-lab .mat file (module docstring).

    Coxa positions and base frames are medians over the trial in the T3 frame; segment lengths
    are the kinematic model's ``LENGTH`` fields; the thorax pitch is the slope of the line
    through the coxae's median heights above the ground, along the body.

    Raises:
        DataError: naming the file and field for a missing or malformed field.
    """
    mat, source = _read_mat(path)
    kin = read_kinematics(path)
    to_body = np.transpose(kin.body_frame, (0, 2, 1))  # lab → body
    legs, prov = {}, {}
    heights = []
    for leg, durr in DURR_LEGS.items():
        cox_pos = _array(mat, source, durr, "cox.pos", (4,))[:, :3]
        cox_cs = np.asarray(_field(mat[durr], "cox.cs", source, f"{durr}.cox.cs"), float)
        if cox_cs.ndim != 3 or cox_cs.shape[2] != cox_pos.shape[0]:
            raise DataError(f"{source}: field '{durr}.cox.cs' has shape {cox_cs.shape}, expected (4, 4, frames)")
        frames = np.transpose(cox_cs[:3, :3, :], (2, 0, 1))
        _check_finite(source, f"{durr}.cox.pos", cox_pos)
        rel = np.einsum("nij,nj->ni", to_body, cox_pos - kin.body_position_mm)
        side = -1.0 if leg[0] == "L" else 1.0
        a = np.deg2rad(kin.angles_deg[leg])
        joint = rot_z(side * a[:, 0]) @ rot_x(side * a[:, 1]) @ rot_y(-a[:, 2])
        base = _nearest_rotation(np.einsum("nij,njk,nlk->il", to_body, frames, joint))
        lengths = {
            part: float(_field(mat[durr], f"{part}.LENGTH", source, f"{durr}.{part}.LENGTH"))
            for part in ("cox", "fem", "tib", "tar")
        }
        legs[leg] = LegMorphology(
            leg,
            np.median(rel, axis=0),
            base,
            lengths["cox"],
            lengths["fem"],
            lengths["tib"],
            lengths["tar"],
            float(np.median(kin.angles_deg[leg][:, 2])),
            tuple(float(x) for x in np.median(kin.angles_deg[leg], axis=0)),
        )
        prov[f"{leg}.median_angles_deg"] = f"measured: {source}, {durr}.cox/fem/tib.angle (medians over frames)"
        prov[f"{leg}.coxa_levation_deg"] = f"measured: {source}, {durr}.cox.angle[:, 2] (median over frames)"
        for part, name in (("cox", "coxa"), ("fem", "femur"), ("tib", "tibia"), ("tar", "tarsus")):
            prov[f"{leg}.{name}_mm"] = f"measured: {source}, {durr}.{part}.LENGTH"
        prov[f"{leg}.coxa_position_mm"] = f"measured: {source}, {durr}.cox.pos in the T3 frame (median over frames)"
        prov[f"{leg}.base_frame"] = (
            f"measured: {source}, {durr}.cox.cs against T3.cs and {durr}.cox.angle (chordal mean over frames)"
        )
        heights.append((np.median(rel[:, 0]), np.median(cox_pos[:, 2])))
    x, z = np.asarray(heights).T
    pitch = float(np.rad2deg(np.arctan(np.polyfit(x, z, 1)[0])))
    prov["thorax_pitch_deg"] = (
        f"derived: slope of the coxae's median lab heights along the body ({source}, <leg>.cox.pos)"
    )
    return AnimalBody(source, legs, pitch, prov)


def angles_from_csv_columns(body: AnimalBody, leg: str, thc, sup, ctr, fti) -> np.ndarray:
    """A leg's five chain angles (deg, :data:`ANGLES` order) from a trial's CSV columns
    ``<leg>_ThC``, ``_sup``, ``_CTr``, ``_FTi``, for trials without a .mat file.

    The CSV's ``CTr`` is the coxa's levation plus the trochanter–femur angle (the data README),
    so it is split with the body's median coxa levation (:attr:`LegMorphology.coxa_levation_deg`);
    on 00_32 that split moves the middle and hind tarsi by 0.19–0.28 mm RMS
    (``tests/test_animal_body.py``).
    """
    lev = body.legs[leg].coxa_levation_deg
    thc, sup, ctr, fti = (np.asarray(x, float) for x in (thc, sup, ctr, fti))
    return np.stack([thc, sup, np.full_like(thc, lev), ctr - lev, fti], axis=-1)


def tarsus_in_body_mm(leg: LegMorphology, angles_deg: np.ndarray) -> np.ndarray:
    """Tibia–tarsus joint positions (mm, body frame) of ``leg`` at the joint angles
    ``angles_deg`` (``(..., 5)``, :data:`ANGLES` order, the recording's conventions)."""
    a = np.deg2rad(np.asarray(angles_deg, float))
    s = leg.side
    coxa = leg.base_frame @ rot_z(s * a[..., 0]) @ rot_x(s * a[..., 1]) @ rot_y(-a[..., 2])
    femur = coxa @ rot_y(-a[..., 3])
    tibia = femur @ rot_y(np.pi - a[..., 4])
    return (
        leg.coxa_position_mm
        + coxa[..., :, 0] * leg.coxa_mm
        + femur[..., :, 0] * leg.femur_mm
        + tibia[..., :, 0] * leg.tibia_mm
    )


def tarsus_in_lab_mm(body: AnimalBody, kin: RecordedKinematics, leg: str) -> np.ndarray:
    """The body's tarsus positions (mm, lab frame) along a recorded trial: the recorded joint
    angles through the leg's chain, placed by the recorded body pose."""
    local = tarsus_in_body_mm(body.legs[leg], kin.angles_deg[leg])
    return kin.body_position_mm + np.einsum("nij,nj->ni", kin.body_frame, local)


def fk_errors_mm(body: AnimalBody, kin: RecordedKinematics) -> dict[str, dict[str, float]]:
    """Per leg: RMS and maximum distance (mm) between the body's tarsus positions and the
    recorded ``tar.pos`` over the whole trial (the first half of target T11)."""
    out = {}
    for leg in LEGS:
        d = np.linalg.norm(tarsus_in_lab_mm(body, kin, leg) - kin.tarsus_mm[leg], axis=1)
        out[leg] = {"rms_mm": float(np.sqrt(np.mean(d**2))), "max_mm": float(d.max())}
    return out


__all__ = [
    "ANGLES",
    "DURR_LEGS",
    "LEGS",
    "AnimalBody",
    "LegMorphology",
    "RecordedKinematics",
    "angles_from_csv_columns",
    "fk_errors_mm",
    "load_animal_body",
    "read_kinematics",
    "tarsus_in_body_mm",
    "tarsus_in_lab_mm",
]
