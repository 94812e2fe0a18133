"""The MuJoCo model of the recorded animal's body (:mod:`stickjax.mjx.animal_body`).

Each leg has the recording's five hinges in its joint order: protraction, supination and
levation at the coxa (Dürr's ZXY), then CTr and FTi; its segments have the measured lengths
and its coxa the measured position and base frame. The thorax is one rigid body in the
metathorax's (T3) frame, moved by x, y, z slides and yaw, pitch, roll hinges; its drag is zero
(no source gives one). The site ``<leg>_tarsus_joint`` marks the tibia's end, the recording's
tarsus position; a foot sphere sits there.

The tarsus itself and the grip of the feet belong to the replay (issue: a replay body measured
from the recorded animal) and are not in this model yet.

Units: mm, g, s. Masses and radii are reconstructed (the paper gives only the middle leg's
femur and tibia masses, Table 2).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from stickjax.mjx.animal_body import LEGS, AnimalBody

#: Hinges of a leg, in chain order.
HINGES = ("pro", "sup", "lev", "ctr", "fti")


@dataclasses.dataclass(frozen=True)
class AnimalModelOptions:
    """Reconstructed parts of the MuJoCo body (masses in g, radii in mm)."""

    thorax_mass_g: float = 0.8  # reconstructed, as stickjax.mjx.body.BodyGeometry
    femur_mass_g: float = 0.006  # published for the middle leg (Knops et al. 2013 Table 2), all legs
    tibia_mass_g: float = 0.002  # published for the middle leg (Knops et al. 2013 Table 2), all legs
    coxa_mass_g: float = 0.001  # reconstructed
    foot_radius_mm: float = 0.4  # reconstructed
    thorax_radius_mm: float = 1.2  # reconstructed
    timestep_s: float = 0.001
    body_height_mm: float = 10.0  # start height of the T3 origin above the ground (the replay sets it)
    # friction of a gripping foot and of a sliding one, as stickjax.mjx.body.BodyGeometry (reconstructed)
    grip_friction: float = 1.5
    slide_friction: float = 1e-4
    # the tarsal pads' attachment: a gripping foot that touches the ground is pulled onto it by
    # this force (mN; reconstructed, 0 = off, as before it existed; stickjax.mjx.replay)
    adhesion_mN: float = 0.0
    # the pads' hold (reconstructed, 0 = off; stickjax.mjx.replay_engine.ReplayBody): a gripping
    # foot is held at its touchdown point, softly (time constant, ms); pulled farther than
    # hold_slip_mm along the ground it slips, lifted more than that it lets go
    hold_slip_mm: float = 0.0
    hold_time_constant_ms: float = 5.0
    # the tarsus (its length measured, the rest reconstructed): "none" puts the foot at the
    # tibia-tarsus joint; "rigid" adds one segment bent by tarsus_angle_deg about the FTi axis
    # (negative: against the tibia's flexion, towards the ground ahead of the foot); "compliant"
    # hangs that segment on a passive hinge with a spring to that angle (NeuroMechFly-like
    # passive tarsus, one segment instead of its chain)
    tarsus: str = "none"
    tarsus_angle_deg: float = -60.0
    tarsus_stiffness_nmm_per_rad: float = 0.05  # g·mm²/s² per rad (= nN·mm)
    tarsus_damping: float = 0.002
    # how the hinges follow the recorded angles: "equality" (implicit joint constraints, as the
    # reconstructed body) or "position" (position actuators, gain in g·mm²/s² per rad, damping
    # in g·mm²/s per rad; reconstructed)
    joint_drive: str = "equality"
    actuator_kp: float = 2e5
    actuator_kv: float = 200.0

    def __post_init__(self):
        for name in ("adhesion_mN", "hold_slip_mm", "hold_time_constant_ms"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.joint_drive not in ("equality", "position"):
            raise ValueError(f"joint_drive must be 'equality' or 'position', got {self.joint_drive!r}")
        if self.tarsus not in ("none", "rigid", "compliant"):
            raise ValueError(f"tarsus must be 'none', 'rigid' or 'compliant', got {self.tarsus!r}")


def _quat(frame: np.ndarray) -> str:
    """MuJoCo's ``w x y z`` quaternion of a rotation matrix."""
    m = np.asarray(frame, float)
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    if w > 1e-6:
        x, y, z = (m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w)
    else:  # a half turn: from the largest diagonal term
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        v = np.zeros(3)
        v[i] = np.sqrt(max(0.0, 1.0 + m[i, i] - m[j, j] - m[k, k])) / 2.0
        v[j] = (m[j, i] + m[i, j]) / (4 * v[i])
        v[k] = (m[k, i] + m[i, k]) / (4 * v[i])
        w = (m[k, j] - m[j, k]) / (4 * v[i])
        x, y, z = v
    return f"{w:.12g} {x:.12g} {y:.12g} {z:.12g}"


def recorded_to_hinges_rad(leg: str, angles_deg: np.ndarray) -> np.ndarray:
    """Hinge angles (rad, :data:`HINGES` order) of ``leg`` from its recorded angles (deg,
    :data:`~stickjax.mjx.animal_body.ANGLES` order): the chain of
    :func:`~stickjax.mjx.animal_body.tarsus_in_body_mm` as MuJoCo hinges."""
    a = np.deg2rad(np.asarray(angles_deg, float))
    side = -1.0 if leg[0] == "L" else 1.0
    return np.stack([side * a[..., 0], side * a[..., 1], a[..., 2], a[..., 3], np.pi - a[..., 4]], axis=-1)


def animal_mjcf(
    body: AnimalBody, options: AnimalModelOptions = AnimalModelOptions(), start_frame: np.ndarray | None = None
) -> str:
    """The MJCF text of the recorded animal's body (module docstring).

    The thorax starts ``options.body_height_mm`` above the ground with axes ``start_frame``
    (default level, heading +x); every hinge has a joint equality (named as the hinge) that
    :func:`stickjax.mjx.replay.replay_hinges` drives, and the feet the contact defaults of
    :func:`stickjax.mjx.body.mjcf`.
    """
    o = options
    xs = [leg.coxa_position_mm[0] for leg in body.legs.values()]
    front, back = max(xs) + 2.0, min(xs) - 2.0
    frame = np.eye(3) if start_frame is None else np.asarray(start_frame, float)
    dt = o.timestep_s
    parts = [
        f'<mujoco model="stick_insect_{body.source.removesuffix(".mat")}">',
        f'  <option timestep="{dt}" gravity="0 0 -9810" integrator="implicitfast" cone="elliptic"/>',
        f'  <default><geom contype="0" conaffinity="0" condim="3" friction="{o.slide_friction} 0 0" '
        f'solref="{2 * dt} 1" solimp="0.99 0.999 0.0001"/>',
        f'    <equality solref="{2 * dt} 1" solimp="0.99 0.999 0.001"/></default>',
        "  <worldbody>",
        '    <light pos="0 0 300" dir="0 0 -1" directional="true"/>',
        '    <geom name="ground" type="plane" size="500 500 1" contype="1" conaffinity="1"/>',
        f'    <body name="thorax" pos="0 0 {o.body_height_mm}" quat="{_quat(frame)}">',
        '      <site name="thorax_centre" pos="0 0 0"/>',
        '      <joint name="body_x" type="slide" axis="1 0 0"/>',
        '      <joint name="body_y" type="slide" axis="0 1 0"/>',
        '      <joint name="body_z" type="slide" axis="0 0 1"/>',
        '      <joint name="body_yaw" type="hinge" axis="0 0 1"/>',
        '      <joint name="body_pitch" type="hinge" axis="0 1 0"/>',
        '      <joint name="body_roll" type="hinge" axis="1 0 0"/>',
        f'      <geom name="thorax" type="capsule" fromto="{back:.3f} 0 0 {front:.3f} 0 0" '
        f'size="{o.thorax_radius_mm}" mass="{o.thorax_mass_g}"/>',
    ]
    for name in LEGS:
        leg = body.legs[name]
        c = leg.coxa_position_mm
        parts += [
            f'      <body name="{name}_coxa" pos="{c[0]:.6f} {c[1]:.6f} {c[2]:.6f}" quat="{_quat(leg.base_frame)}">',
            f'        <joint name="{name}_pro" type="hinge" axis="0 0 1"/>',
            f'        <joint name="{name}_sup" type="hinge" axis="1 0 0"/>',
            f'        <joint name="{name}_lev" type="hinge" axis="0 -1 0"/>',
            f'        <geom type="capsule" fromto="0 0 0 {leg.coxa_mm} 0 0" size="0.3" mass="{o.coxa_mass_g}"/>',
            f'        <body name="{name}_femur" pos="{leg.coxa_mm} 0 0">',
            f'          <joint name="{name}_ctr" type="hinge" axis="0 -1 0"/>',
            f'          <geom type="capsule" fromto="0 0 0 {leg.femur_mm} 0 0" size="0.3" mass="{o.femur_mass_g}"/>',
            f'          <body name="{name}_tibia" pos="{leg.femur_mm} 0 0">',
            f'            <joint name="{name}_fti" type="hinge" axis="0 1 0"/>',
            f'            <geom type="capsule" fromto="0 0 0 {leg.tibia_mm - o.foot_radius_mm} 0 0" size="0.2" mass="{o.tibia_mass_g}"/>',
            f'            <site name="{name}_tarsus_joint" pos="{leg.tibia_mm} 0 0"/>',
            *_foot(name, leg, o),
            "          </body>",
            "        </body>",
            "      </body>",
        ]
    parts += ["    </body>", "  </worldbody>"]
    if o.joint_drive == "position":
        parts += ["  <actuator>"]
        parts += [
            f'    <position name="{n}" joint="{n}" kp="{o.actuator_kp}" kv="{o.actuator_kv}" ctrllimited="false"/>'
            for n in hinge_names()
        ]
        parts += ["  </actuator>"]
    else:
        parts += ["  <equality>"]
        parts += [f'    <joint name="{n}" joint1="{n}" polycoef="0 0 0 0 0"/>' for n in hinge_names()]
        parts += ["  </equality>"]
    parts += ["</mujoco>"]
    return "\n".join(parts) + "\n"


def _foot(name: str, leg, o: AnimalModelOptions) -> list[str]:
    """The foot: a sphere at the tibia's end, or at the end of a tarsus segment."""
    sphere = f'size="{o.foot_radius_mm}" mass="0.0005" contype="1" conaffinity="0"'
    if o.tarsus == "none":
        return [
            f'            <geom name="{name}_foot" type="sphere" pos="{leg.tibia_mm} 0 0" {sphere}/>',
            f'            <site name="{name}_foot" pos="{leg.tibia_mm} 0 0"/>',
        ]
    a = np.deg2rad(o.tarsus_angle_deg)
    quat = f"{np.cos(a / 2):.9f} 0 {np.sin(a / 2):.9f} 0"
    joint = (
        f'              <joint name="{name}_tar" type="hinge" axis="0 1 0" stiffness="{o.tarsus_stiffness_nmm_per_rad}" '
        f'damping="{o.tarsus_damping}" range="-60 60"/>'
        if o.tarsus == "compliant"
        else None
    )
    return [
        f'            <body name="{name}_tarsus" pos="{leg.tibia_mm} 0 0" quat="{quat}">',
        *([joint] if joint else []),
        f'              <geom type="capsule" fromto="0 0 0 {leg.tarsus_mm - o.foot_radius_mm} 0 0" size="0.15" mass="0.0003"/>',
        f'              <geom name="{name}_foot" type="sphere" pos="{leg.tarsus_mm} 0 0" {sphere}/>',
        f'              <site name="{name}_foot" pos="{leg.tarsus_mm} 0 0"/>',
        "            </body>",
    ]


def hinge_names() -> tuple[str, ...]:
    """The body's leg hinges, legs in :data:`~stickjax.mjx.animal_body.LEGS` order, each in
    :data:`HINGES` order."""
    return tuple(f"{leg}_{h}" for leg in LEGS for h in HINGES)


def body_pose_to_qpos(position_mm: np.ndarray, frame: np.ndarray, height_mm: float) -> np.ndarray:
    """The thorax joints' values ``(x, y, z, yaw, pitch, roll)`` that put the body frame at
    ``position_mm`` with axes ``frame`` (``R = Rz(yaw) · Ry(pitch) · Rx(roll)``); ``height_mm``
    is the model's start height of the body."""
    r = np.asarray(frame, float)
    yaw = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    pitch = np.arctan2(-r[..., 2, 0], np.hypot(r[..., 0, 0], r[..., 1, 0]))
    roll = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    p = np.asarray(position_mm, float)
    return np.stack([p[..., 0], p[..., 1], p[..., 2] - height_mm, yaw, pitch, roll], axis=-1)


__all__ = ["HINGES", "AnimalModelOptions", "animal_mjcf", "body_pose_to_qpos", "hinge_names", "recorded_to_hinges_rad"]
