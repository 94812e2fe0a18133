"""Neuron families of the leg network (reconstructed; Rybak/Daun lineage).

Units: V in mV, conductances in nS, capacitance in pF, currents in pA, time in ms
(nS·mV = pA, pA/pF = mV/ms).

The seed paper does not publish its neuron parameters; every value used comes from a parameter
file in ``configs/params`` with its provenance. Each class is a pure function of its parameters
(array leaves, possibly of shape ``(n,)`` for ``n`` cells of the same family) and the state.

* :class:`NaPNeuron` — non-spiking CPG neuron with a persistent sodium current (``V, h``).
* :class:`Interneuron` — non-spiking passive interneuron (``V``).
* :class:`Motoneuron` — spiking Hodgkin–Huxley motoneuron after Butera et al. 1999 (``V, h, n``).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from stickjax.model.numerics import boltzmann, tau_cosh


class NaPNeuron(eqx.Module):
    """Non-spiking CPG neuron with a slowly inactivating persistent Na current.

    ``C dV/dt = −g_NaP m∞(V) h (V − E_Na) − g_L (V − E_L) − g_app (V − E_app) − I_syn``
    ``dh/dt = (h∞(V) − h) / τ_h(V)``, ``τ_h = τ_max / cosh((V − V_τ)/k_τ)``,
    Boltzmann ``m∞`` (``V½ = m_v_half_mv``, slope ``m_slope_mv < 0``) and ``h∞``.
    """

    capacitance_pf: Array
    g_nap_ns: Array
    g_leak_ns: Array
    e_na_mv: Array
    e_leak_mv: Array
    e_app_mv: Array
    m_v_half_mv: Array
    m_slope_mv: Array
    h_v_half_mv: Array
    h_slope_mv: Array
    tau_h_max_ms: Array
    tau_h_v_half_mv: Array
    tau_h_k_mv: Array

    def derivatives(self, v_mv: Array, h: Array, g_app_ns: ArrayLike, i_syn_pa: ArrayLike) -> tuple[Array, Array]:
        """``(dV/dt [mV/ms], dh/dt [1/ms])`` for drive ``g_app_ns`` and synaptic current ``i_syn_pa``."""
        m_inf = boltzmann(v_mv, self.m_v_half_mv, self.m_slope_mv)
        i_nap = self.g_nap_ns * m_inf * h * (v_mv - self.e_na_mv)
        i_leak = self.g_leak_ns * (v_mv - self.e_leak_mv)
        i_app = g_app_ns * (v_mv - self.e_app_mv)
        dv = -(i_nap + i_leak + i_app + i_syn_pa) / self.capacitance_pf
        h_inf = boltzmann(v_mv, self.h_v_half_mv, self.h_slope_mv)
        tau_h = tau_cosh(v_mv, self.tau_h_max_ms, self.tau_h_v_half_mv, self.tau_h_k_mv)
        return dv, (h_inf - h) / tau_h


class Interneuron(eqx.Module):
    """Non-spiking interneuron: ``C dV/dt = −g_L (V − E_L) − I_syn``."""

    capacitance_pf: Array
    g_leak_ns: Array
    e_leak_mv: Array

    def derivative(self, v_mv: Array, i_syn_pa: ArrayLike) -> Array:
        """``dV/dt`` in mV/ms."""
        return -(self.g_leak_ns * (v_mv - self.e_leak_mv) + i_syn_pa) / self.capacitance_pf


class Motoneuron(eqx.Module):
    """Spiking HH motoneuron (fast Na, delayed-rectifier K, leak), after Butera et al. 1999.

    ``C dV/dt = −g_Na m∞³ h (V − E_Na) − g_K n⁴ (V − E_K) − g_L (V − E_L) − I_syn``,
    ``dx/dt = (x∞ − x)/τ_x`` for ``x = h, n`` with ``τ_x = τ_max / cosh((V − V½)/(2 |slope|))``.
    """

    capacitance_pf: Array
    g_na_ns: Array
    g_k_ns: Array
    g_leak_ns: Array
    e_na_mv: Array
    e_k_mv: Array
    e_leak_mv: Array
    m_v_half_mv: Array
    m_slope_mv: Array
    h_v_half_mv: Array
    h_slope_mv: Array
    n_v_half_mv: Array
    n_slope_mv: Array
    tau_h_max_ms: Array
    tau_n_max_ms: Array

    def derivatives(self, v_mv: Array, h: Array, n: Array, i_syn_pa: ArrayLike) -> tuple[Array, Array, Array]:
        """``(dV/dt, dh/dt, dn/dt)`` per ms."""
        m_inf = boltzmann(v_mv, self.m_v_half_mv, self.m_slope_mv)
        i_na = self.g_na_ns * m_inf**3 * h * (v_mv - self.e_na_mv)
        i_k = self.g_k_ns * n**4 * (v_mv - self.e_k_mv)
        i_leak = self.g_leak_ns * (v_mv - self.e_leak_mv)
        dv = -(i_na + i_k + i_leak + i_syn_pa) / self.capacitance_pf
        h_inf = boltzmann(v_mv, self.h_v_half_mv, self.h_slope_mv)
        n_inf = boltzmann(v_mv, self.n_v_half_mv, self.n_slope_mv)
        tau_h = tau_cosh(v_mv, self.tau_h_max_ms, self.h_v_half_mv, 2.0 * jnp.abs(self.h_slope_mv))
        tau_n = tau_cosh(v_mv, self.tau_n_max_ms, self.n_v_half_mv, 2.0 * jnp.abs(self.n_slope_mv))
        return dv, (h_inf - h) / tau_h, (n_inf - n) / tau_n
