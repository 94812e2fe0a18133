"""Joint mechanics: the FTi (femur–tibia, γ) joint of Knops et al. 2013 and the effective
femur inertia used by the ThC (α) and CTr (β) joints.

Joint ↔ neuro-mechanical system ↔ angle, used everywhere in stickjax:

* ``thc`` — thorax–coxa joint, protractor–retractor (PR) system, angle α (grows with retraction)
* ``ctr`` — coxa–trochanter joint, levator–depressor (LD) system, angle β (levation; small = down)
* ``fti`` — femur–tibia joint, flexor–extensor (FE) system, angle γ (0 = outstretched, grows
  with flexion)

Units. The numbers of the paper's Tables 1–2 are used as printed in a g–mm–s system (force in
g·mm/s², torque in g·mm²/s², viscosity in g/s). The neural part runs in ms; the conversion is
done once, in :meth:`FTiJoint.vector_field`: ``dγ/dt[1/ms] = ω[rad/s] / 1000`` and
``dω/dt[rad/s per ms] = γ̈[rad/s²] / 1000``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

MS_PER_S = 1000.0


def _fibre_length_mm(l0_mm: ArrayLike, h_mm: ArrayLike, shift_mm: ArrayLike) -> Array:
    """Fibre length by the cosine theorem (eqs. 11–12).

    ``l = sqrt(l0² + s² − 2 l0 s cos φ0)`` with ``cos φ0 = sqrt(1 − (h/l0)²)``. The radicand is
    ``(l0 − s cos φ0)² + s² sin² φ0 ≥ 0``, so it is clamped only against round-off.
    """
    cos_phi0 = jnp.sqrt(jnp.clip(1.0 - (h_mm / l0_mm) ** 2, 1e-12, 1.0))
    radicand = l0_mm**2 + shift_mm**2 - 2.0 * l0_mm * shift_mm * cos_phi0
    return jnp.sqrt(jnp.clip(radicand, 1e-12, None))


def _cos_pennation(h_mm: ArrayLike, length_mm: ArrayLike) -> Array:
    """``cos φ = sqrt(1 − (h/l)²)`` (h constant during contraction, paper section 2.2.3)."""
    return jnp.sqrt(jnp.clip(1.0 - (h_mm / length_mm) ** 2, 1e-12, 1.0))


class FTiJoint(eqx.Module):
    """FTi joint mechanics, eqs. 4–12 of Knops et al. 2013 (all values published, Tables 1–2).

    Equation of motion (eq. 6)::

        γ̈ = (d / I_T) [ (2 F_pF − F_pE) sin γ − 5 b_v d γ̇ ]
        F_pX = k_X (l_X − l_X,min)² cos φ_X                      (eqs. 7–10)
        s_F(γ) = −2 d cos γ,   s_E(γ) = d cos γ

    The printed text has ``s = ∓ d sin γ``; stickjax uses the cosine (see MODEL.md section 2:
    with the sine, l(90°) ≠ l0 and eq. 13 gives a_F = 0.0043 instead of 0.5808).

    Attributes (all float arrays, so new values never recompile):
        lever_d_mm: extensor lever arm d (mm); the flexor's is 2d.
        inertia_tibia_g_mm2: I_T = m_T l_T² / 3 (g·mm²).
        viscosity_b_v_g_per_s: b_v (g/s), the same for both muscles.
        extensor_l_min_mm, extensor_l0_mm, extensor_h_mm: extensor fibre geometry (mm).
        flexor_l_min_mm, flexor_l0_mm, flexor_h_mm: flexor fibre geometry (mm).
    """

    lever_d_mm: Array
    inertia_tibia_g_mm2: Array
    viscosity_b_v_g_per_s: Array
    extensor_l_min_mm: Array
    extensor_l0_mm: Array
    extensor_h_mm: Array
    flexor_l_min_mm: Array
    flexor_l0_mm: Array
    flexor_h_mm: Array

    def fibre_lengths_mm(self, gamma_rad: ArrayLike) -> tuple[Array, Array]:
        """Extensor and flexor fibre lengths ``(l_E, l_F)`` in mm at FTi angle γ (rad)."""
        d = self.lever_d_mm
        l_e = _fibre_length_mm(self.extensor_l0_mm, self.extensor_h_mm, d * jnp.cos(gamma_rad))
        l_f = _fibre_length_mm(self.flexor_l0_mm, self.flexor_h_mm, -2.0 * d * jnp.cos(gamma_rad))
        return l_e, l_f

    def parallel_forces(self, gamma_rad: ArrayLike, k_extensor: ArrayLike, k_flexor: ArrayLike) -> tuple[Array, Array]:
        """Tendon-parallel muscle forces ``(F_pE, F_pF)`` in g·mm/s² (eqs. 7–10)."""
        l_e, l_f = self.fibre_lengths_mm(gamma_rad)
        f_e = k_extensor * (l_e - self.extensor_l_min_mm) ** 2 * _cos_pennation(self.extensor_h_mm, l_e)
        f_f = k_flexor * (l_f - self.flexor_l_min_mm) ** 2 * _cos_pennation(self.flexor_h_mm, l_f)
        return f_e, f_f

    def angular_acceleration_rad_s2(
        self,
        gamma_rad: ArrayLike,
        omega_rad_s: ArrayLike,
        k_extensor: ArrayLike,
        k_flexor: ArrayLike,
    ) -> Array:
        """γ̈ in rad/s² (eq. 6) for spring constants ``k_extensor``, ``k_flexor`` (g/(mm·s²))."""
        f_e, f_f = self.parallel_forces(gamma_rad, k_extensor, k_flexor)
        d = self.lever_d_mm
        torque = (2.0 * f_f - f_e) * jnp.sin(gamma_rad) - 5.0 * self.viscosity_b_v_g_per_s * d * omega_rad_s
        return d / self.inertia_tibia_g_mm2 * torque

    def vector_field(
        self, gamma_rad: Array, omega_rad_s: Array, k_extensor: ArrayLike, k_flexor: ArrayLike
    ) -> tuple[Array, Array]:
        """``(dγ/dt, dω/dt)`` per **ms**: γ in rad, ω in rad/s (the ms conversion of section 1)."""
        acc = self.angular_acceleration_rad_s2(gamma_rad, omega_rad_s, k_extensor, k_flexor)
        return omega_rad_s / MS_PER_S, acc / MS_PER_S

    def spring_ratio(self, gamma_rad: ArrayLike) -> Array:
        """Eq. 13: ``a = k_F / k_E`` for which γ̇ = γ̈ = 0 at angle γ (rad).

        ``a = (1/2) (l_E − l_E,min)² cos φ_E / ((l_F − l_F,min)² cos φ_F)``.
        """
        f_e, f_f = self.parallel_forces(gamma_rad, 1.0, 1.0)
        return 0.5 * f_e / f_f


def effective_femur_inertia_g_mm2(
    femur_mass_g: ArrayLike,
    femur_length_mm: ArrayLike,
    tibia_mass_g: ArrayLike,
    tibia_length_mm: ArrayLike,
    gamma_min_rad: ArrayLike,
    gamma_max_rad: ArrayLike,
) -> Array:
    """Effective femur–tibia inertia for the ThC and CTr joints, eq. 3 of Knops et al. 2013.

    ``I_FT = I_F + I_T + m_T l_F² + m_T l_T l_F (sin γ_max − sin γ_min)/(γ_max − γ_min)``, the
    mean over γ ∈ [γ_min, γ_max] of eq. 1, with ``I_F = m_F l_F²/3`` and ``I_T = m_T l_T²/3``.
    With Table 2 (m_F = 0.006 g, l_F = l_T = 12 mm, m_T = 0.002 g, γ 45°–110°) it is
    0.73103 g·mm².
    """
    i_f = femur_mass_g * femur_length_mm**2 / 3.0
    i_t = tibia_mass_g * tibia_length_mm**2 / 3.0
    mean_cos = (jnp.sin(gamma_max_rad) - jnp.sin(gamma_min_rad)) / (gamma_max_rad - gamma_min_rad)
    return i_f + i_t + tibia_mass_g * femur_length_mm**2 + tibia_mass_g * tibia_length_mm * femur_length_mm * mean_cos
