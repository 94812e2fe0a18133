"""The six-legged stick-insect body for the MuJoCo replay: geometry, joint-angle conventions and
the MJCF model (Knops et al. 2013 section 2.4, Figs. 9–10; MODEL.md section 6).

Units: mm, g, s (gravity 9810 mm/s²); angles in the model's degrees unless named ``_rad``.

Body frame: x forward, y to the left, z up. Each leg has three hinges:

* **ThC** about the body's vertical axis. The model's α (grows with retraction) is the angle
  between the body's forward axis and the leg's horizontal direction: α = 0° points forward,
  90° straight out to the side, 180° backward. Left leg direction ``(cos α, sin α, 0)``, right
  leg ``(cos α, −sin α, 0)``.
* **CTr** about the horizontal axis across the leg: the femur's elevation above the horizontal
  is ``β − ctr_horizontal_deg`` (β is the model's levation angle, small β = leg down).
* **FTi** about the same axis: γ = 0 continues the femur, γ > 0 bends the tibia down (flexion).

The recorded data (Theunissen, Bekemeier & Dürr 2015; ``../shared/data/carausius-durr``) use
``ThC`` = protraction from the lateral direction (positive forward, both sides), ``CTr`` =
levation of the femur, ``FTi`` = the inner femur–tibia angle (180° = straight). So
α = 90° − ThC, β = CTr + ctr_horizontal_deg, γ = 180° − FTi (:func:`recorded_to_model`). The
data's supination angle (``*_sup``) has no hinge here.

All numbers of :class:`BodyGeometry` are **reconstructed** (the paper gives only femur and
tibia, 12 mm, and their masses, Table 2); their sources are in the field comments and
``docs/replay.md``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

LEGS = ("LF", "LM", "LH", "RF", "RM", "RH")
MIDDLE_LEGS = ("LM", "RM")
JOINTS = ("thc", "ctr", "fti")


@dataclasses.dataclass(frozen=True)
class BodyGeometry:
    """Segment lengths (mm), masses (g), positions and the friction of the replay body."""

    # published (Knops et al. 2013 Table 2): femur and tibia of the middle leg
    femur_mm: float = 12.0
    tibia_mm: float = 12.0
    femur_mass_g: float = 0.006
    tibia_mass_g: float = 0.002
    # reconstructed: approximate Carausius morosus morphology (Cruse 1976; the recorded animal
    # of Theunissen et al. 2015 has an L2 femur of 11.37 mm and tibia of 11.41 mm)
    coxa_mm: float = 1.5
    thorax_length_mm: float = 40.0
    thorax_mass_g: float = 0.8
    # coxa positions (x forward, |y| lateral) of front, middle and hind legs, mm
    coxa_x_mm: tuple[float, float, float] = (20.0, 0.0, -10.0)
    coxa_y_mm: tuple[float, float, float] = (1.5, 2.0, 2.0)
    # the β at which the femur is horizontal (reconstructed): stance β ≈ 30° lowers it 10°
    ctr_horizontal_deg: float = 40.0
    foot_radius_mm: float = 0.4
    # friction of a gripping (driven, in stance) foot; passive feet and the ground slide with a
    # negligible, non-zero one (chosen when the contacts used pyramidal cones, which MJX divides
    # by the friction; kept with the elliptic cones used since, see docs/replay.md)
    grip_friction: float = 1.5
    slide_friction: float = 1e-4
    # MuJoCo friction cone: "elliptic" (default since pyramidal cones with the sliding feet's
    # near-zero friction threw hinges in 2 of 768 benchmark scenarios, docs/replay.md) or "pyramidal"
    friction_cone: str = "elliptic"
    # viscous drag on the body's horizontal motion and yaw (reconstructed): makes the replay
    # quasi-static, as the paper's engine only "visualised" the angles; without it the body,
    # free of friction except at one stance foot, keeps the spin of each turn for ever.
    # Yaw drag = drag × thorax_length² / 12, and both act at the thorax's centre, as on a
    # uniform rod (until 2026-12 they acted at the middle coxae, 5 mm behind the centre,
    # docs/replay.md); time constants ≈ 90 ms, and at
    # walking speed the drag (≈ 0.4 mN) stays far below what a gripping foot holds (≈ 2.5 mN).
    body_drag_g_per_s: float = 10.0
    # fixed angles (α, β, γ in deg) of the passive legs, front / middle / hind
    passive_pose_deg: tuple[tuple[float, float, float], ...] = (
        (40.0, 30.0, 50.0),
        (90.0, 30.0, 50.0),
        (130.0, 30.0, 50.0),
    )

    def __post_init__(self):
        if self.friction_cone not in ("elliptic", "pyramidal"):
            raise ValueError(f"friction_cone must be 'elliptic' or 'pyramidal', got {self.friction_cone!r}")

    def pose_index(self, leg: str) -> int:
        return "FMH".index(leg[1])

    def body_height_mm(self) -> float:
        """Height of the coxae above the ground at which a foot at (β, γ) = (30°, 50°) touches:
        the middle leg's early-stance posture (reconstructed, see the module docstring)."""
        return -float(self.foot_offset_mm(90.0, 30.0, 50.0)[2])

    def foot_offset_mm(self, alpha_deg, beta_deg, gamma_deg, left: bool = True) -> np.ndarray:
        """Foot (tarsus centre) relative to the coxa's ThC joint, in the body frame (mm):
        the forward kinematics of one leg, written out by hand."""
        a = np.deg2rad(np.asarray(alpha_deg, float))
        e = np.deg2rad(np.asarray(beta_deg, float) - self.ctr_horizontal_deg)
        g = np.deg2rad(np.asarray(gamma_deg, float))
        horizontal = self.coxa_mm + self.femur_mm * np.cos(e) + self.tibia_mm * np.cos(e - g)
        z = self.femur_mm * np.sin(e) + self.tibia_mm * np.sin(e - g)
        side = 1.0 if left else -1.0
        return np.stack([horizontal * np.cos(a), side * horizontal * np.sin(a), z], axis=-1)


def model_to_joint_rad(alpha_deg, beta_deg, gamma_deg, geometry: BodyGeometry) -> np.ndarray:
    """Hinge angles (rad, ``[..., (thc, ctr, fti)]``) of one leg from the model's α, β, γ."""
    return np.deg2rad(
        np.stack(
            [
                np.asarray(alpha_deg, float),
                np.asarray(beta_deg, float) - geometry.ctr_horizontal_deg,
                np.asarray(gamma_deg, float),
            ],
            axis=-1,
        )
    )


def recorded_to_model(thc_deg, ctr_deg, fti_deg, geometry: BodyGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's (α, β, γ) from the recorded ``ThC``, ``CTr``, ``FTi`` columns (deg)."""
    return (
        90.0 - np.asarray(thc_deg, float),
        np.asarray(ctr_deg, float) + geometry.ctr_horizontal_deg,
        180.0 - np.asarray(fti_deg, float),
    )


def model_to_recorded(
    alpha_deg, beta_deg, gamma_deg, geometry: BodyGeometry
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`recorded_to_model`."""
    return (
        90.0 - np.asarray(alpha_deg, float),
        np.asarray(beta_deg, float) - geometry.ctr_horizontal_deg,
        180.0 - np.asarray(gamma_deg, float),
    )


def mjcf(geometry: BodyGeometry = BodyGeometry(), timestep_s: float = 0.001) -> str:
    """The MJCF text of the six-legged body.

    Every hinge is held at a prescribed angle by a joint equality constraint (``polycoef[0]``
    is the target, changed every frame by :func:`stickjax.mjx.replay.replay`): the constraint
    solver treats it implicitly, so it stays stiff at a 1 ms step where a position actuator
    stiff enough to carry the body would need a far smaller one. Feet are spheres; the ground
    and all feet start (nearly) frictionless and the replay sets each foot's friction per frame.
    """
    g = geometry
    h = g.body_height_mm() + g.foot_radius_mm  # feet (spheres) start touching the ground
    half = g.thorax_length_mm / 2.0
    x_mid = 0.5 * (g.coxa_x_mm[0] + g.coxa_x_mm[2])
    parts = [
        '<mujoco model="stick_insect">',
        f'  <option timestep="{timestep_s}" gravity="0 0 -9810" integrator="implicitfast" cone="{g.friction_cone}"/>',
        f'  <default><geom contype="0" conaffinity="0" condim="3" friction="{g.slide_friction} 0 0" solref="{2 * timestep_s} 1" solimp="0.99 0.999 0.0001"/>',
        f'    <equality solref="{2 * timestep_s} 1" solimp="0.99 0.999 0.001"/></default>',
        # visual only (stickjax.mjx.render): a 10 mm checker ground, driven middle legs in red
        '  <asset><texture name="grid" type="2d" builtin="checker" rgb1="0.85 0.85 0.8" rgb2="0.7 0.7 0.65" width="64" height="64"/>',
        '    <material name="grid" texture="grid" texrepeat="50 50"/></asset>',
        "  <worldbody>",
        '    <light pos="0 0 300" dir="0 0 -1" directional="true"/>',
        '    <geom name="ground" type="plane" size="500 500 1" contype="1" conaffinity="1" material="grid"/>',
        f'    <body name="thorax" pos="{x_mid:.4f} 0 {h:.4f}">',
        # the thorax frame sits at its centre, midway between the front and hind coxae. x, y, z
        # slides in the world frame, then yaw, pitch and roll hinges about that centre: each
        # with its own drag (a free joint has one damping value for translation and rotation)
        f'      <joint name="body_x" type="slide" axis="1 0 0" damping="{g.body_drag_g_per_s}"/>',
        f'      <joint name="body_y" type="slide" axis="0 1 0" damping="{g.body_drag_g_per_s}"/>',
        '      <joint name="body_z" type="slide" axis="0 0 1"/>',
        f'      <joint name="body_yaw" type="hinge" axis="0 0 1" damping="{g.body_drag_g_per_s * g.thorax_length_mm**2 / 12.0}"/>',
        '      <joint name="body_pitch" type="hinge" axis="0 1 0"/>',
        '      <joint name="body_roll" type="hinge" axis="1 0 0"/>',
        '      <site name="thorax_centre" pos="0 0 0"/>',
        f'      <geom name="thorax" type="capsule" fromto="{half:.3f} 0 0 {-half:.3f} 0 0" size="1.2" mass="{g.thorax_mass_g}" rgba="0.45 0.35 0.2 1"/>',
    ]
    for leg in LEGS:
        i = g.pose_index(leg)
        left = leg[0] == "L"
        y = g.coxa_y_mm[i] * (1.0 if left else -1.0)
        thc_axis = "0 0 1" if left else "0 0 -1"
        rgba = "0.8 0.15 0.1 1" if leg[1] == "M" else "0.55 0.5 0.35 1"
        parts += [
            f'      <body name="{leg}_coxa" pos="{g.coxa_x_mm[i] - x_mid:.4f} {y} 0">',
            f'        <joint name="{leg}_thc" type="hinge" axis="{thc_axis}"/>',
            f'        <geom type="capsule" fromto="0 0 0 {g.coxa_mm} 0 0" size="0.3" mass="0.001" rgba="{rgba}"/>',
            f'        <body name="{leg}_femur" pos="{g.coxa_mm} 0 0">',
            f'          <joint name="{leg}_ctr" type="hinge" axis="0 -1 0"/>',
            f'          <geom type="capsule" fromto="0 0 0 {g.femur_mm} 0 0" size="0.3" mass="{g.femur_mass_g}" rgba="{rgba}"/>',
            f'          <body name="{leg}_tibia" pos="{g.femur_mm} 0 0">',
            f'            <joint name="{leg}_fti" type="hinge" axis="0 1 0"/>',
            f'            <geom type="capsule" fromto="0 0 0 {g.tibia_mm - g.foot_radius_mm} 0 0" size="0.2" mass="{g.tibia_mass_g}" rgba="{rgba}"/>',
            f'            <geom name="{leg}_foot" type="sphere" pos="{g.tibia_mm} 0 0" size="{g.foot_radius_mm}" mass="0.0005" contype="1" conaffinity="0"/>',
            f'            <site name="{leg}_foot" pos="{g.tibia_mm} 0 0"/>',
            "          </body>",
            "        </body>",
            "      </body>",
        ]
    parts += ["    </body>", "  </worldbody>", "  <equality>"]
    parts += [f'    <joint name="{leg}_{j}" joint1="{leg}_{j}" polycoef="0 0 0 0 0"/>' for leg in LEGS for j in JOINTS]
    parts += ["  </equality>", "</mujoco>"]
    return "\n".join(parts) + "\n"


__all__ = [
    "JOINTS",
    "LEGS",
    "MIDDLE_LEGS",
    "BodyGeometry",
    "mjcf",
    "model_to_joint_rad",
    "model_to_recorded",
    "recorded_to_model",
]
