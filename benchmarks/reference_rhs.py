"""A NumPy/numba reference implementation of the full-leg vector field, for benchmarks against
CVODE and SciPy (issue 6). Not part of the library.

It computes exactly what ``stickjax.model.leg.Leg.__call__`` computes, written out by hand over flat
arrays: the state in the order of ``jax.flatten_util.ravel_pytree(LegState)`` (59 values:
three FE-shaped blocks of 19 for PR, LD, FE, then SF and SB), the parameters packed by
:func:`pack` into one float64 vector (one block per joint system plus the switch and
coupling values), the commands as 5 constants ``[g_sf, g_sb, g_freeze, g_app5, g_app6]`` (nS).
``tests/test_reference_rhs.py`` checks it against the JAX vector field at random states.

Use::

    p = pack(leg)                   # once per parameter set
    dy = np.empty(59); rhs(t_ms, y, p, commands, dy)
"""

from __future__ import annotations

import numpy as np
from numba import njit

# --- parameter layout of one joint system (FESystem): (name, length) in packing order -------
_SYSTEM_FIELDS = [
    ("cpg.capacitance_pf", 2), ("cpg.g_nap_ns", 2), ("cpg.g_leak_ns", 2), ("cpg.e_na_mv", 2),
    ("cpg.e_leak_mv", 2), ("cpg.e_app_mv", 2), ("cpg.m_v_half_mv", 2), ("cpg.m_slope_mv", 2),
    ("cpg.h_v_half_mv", 2), ("cpg.h_slope_mv", 2), ("cpg.tau_h_max_ms", 2), ("cpg.tau_h_v_half_mv", 2),
    ("cpg.tau_h_k_mv", 2),
    ("interneurons.capacitance_pf", 4), ("interneurons.g_leak_ns", 4), ("interneurons.e_leak_mv", 4),
    ("motoneurons.capacitance_pf", 2), ("motoneurons.g_na_ns", 2), ("motoneurons.g_k_ns", 2),
    ("motoneurons.g_leak_ns", 2), ("motoneurons.e_na_mv", 2), ("motoneurons.e_k_mv", 2),
    ("motoneurons.e_leak_mv", 2), ("motoneurons.m_v_half_mv", 2), ("motoneurons.m_slope_mv", 2),
    ("motoneurons.h_v_half_mv", 2), ("motoneurons.h_slope_mv", 2), ("motoneurons.n_v_half_mv", 2),
    ("motoneurons.n_slope_mv", 2), ("motoneurons.tau_h_max_ms", 2), ("motoneurons.tau_n_max_ms", 2),
    ("synapses.cpg_mutual_ns", 2), ("synapses.cpg_to_premotor_ns", 2), ("synapses.premotor_to_mn_ns", 2),
    ("synapses.g_d_ns", 2), ("synapses.g_mn_ns", 2), ("synapses.in12_to_c6_ns", 1),
    ("synapses.in12_to_in11_ns", 1), ("synapses.in11_to_c5_ns", 1), ("synapses.fco_to_in12_ns", 1),
    ("synapses.e_excitatory_mv", 1), ("synapses.e_inhibitory_mv", 1), ("synapses.gamma_threshold_deg", 1),
    ("synapses.gate_width_deg", 1), ("synapses.cpg_synapse.v_half_mv", 2), ("synapses.cpg_synapse.slope_mv", 2),
    ("synapses.interneuron_synapse.v_half_mv", 4), ("synapses.interneuron_synapse.slope_mv", 4),
    ("muscles.tau_ms", 2), ("muscles.spike_v_half_mv", 2), ("muscles.spike_slope_mv", 2),
    ("springs.k_extensor_extension", 1), ("springs.k_flexor_extension", 1), ("springs.k_extensor_flexion", 1),
    ("springs.k_flexor_flexion", 1), ("springs.rate_per_ms", 1),
    ("joint.lever_d_mm", 1), ("joint.inertia_tibia_g_mm2", 1), ("joint.viscosity_b_v_g_per_s", 1),
    ("joint.extensor_l_min_mm", 1), ("joint.extensor_l0_mm", 1), ("joint.extensor_h_mm", 1),
    ("joint.flexor_l_min_mm", 1), ("joint.flexor_l0_mm", 1), ("joint.flexor_h_mm", 1),
]  # fmt: skip
_LEG_FIELDS = [
    ("switching.neurons.capacitance_pf", 2), ("switching.neurons.g_leak_ns", 2), ("switching.neurons.e_leak_mv", 2),
    ("switching.mutual_ns", 2), ("switching.synapse.v_half_mv", 2), ("switching.synapse.slope_mv", 2),
    ("switching.cross_ns", 2), ("switching.e_excitatory_mv", 1), ("switching.e_inhibitory_mv", 1),
    ("coupling.beta_to_fe_ns", 1), ("coupling.beta_threshold_fe_deg", 1), ("coupling.beta_to_pr_ns", 1),
    ("coupling.beta_threshold_pr_deg", 1), ("coupling.gate_width_deg", 1), ("coupling.cs_drive_ns", 1),
    ("coupling.beta_gain", 1), ("coupling.beta_offset_deg", 1),
    ("drives.g_app_pr_ns", 2), ("drives.g_app_ld_ns", 2),
]  # fmt: skip


def _offsets(fields):
    out, k = {}, 0
    for name, n in fields:
        out[name] = k
        k += n
    return out, k


_S, SYSTEM_SIZE = _offsets(_SYSTEM_FIELDS)
_L, _LEG_SIZE = _offsets(_LEG_FIELDS)
PARAM_SIZE = 3 * SYSTEM_SIZE + _LEG_SIZE
STATE_SIZE = 3 * 19 + 2
LEG_BASE = 3 * SYSTEM_SIZE


def _get(module, dotted: str):
    obj = module
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return np.asarray(obj, dtype=float)


def pack(leg) -> np.ndarray:
    """The parameters of a :class:`stickjax.model.leg.Leg` as one float64 vector (scalars broadcast to
    the cell count of their field)."""
    p = np.empty(PARAM_SIZE)
    for k, system in enumerate((leg.pr, leg.ld, leg.fe)):
        for name, n in _SYSTEM_FIELDS:
            p[k * SYSTEM_SIZE + _S[name] : k * SYSTEM_SIZE + _S[name] + n] = np.broadcast_to(_get(system, name), (n,))
    for name, n in _LEG_FIELDS:
        p[LEG_BASE + _L[name] : LEG_BASE + _L[name] + n] = np.broadcast_to(_get(leg, name), (n,))
    return p


# Offsets as plain integers: numba freezes module globals as compile-time constants.
(C_PF, G_NAP, G_LC, E_NA, E_LC, E_APP, M_VH, M_S, H_VH, H_S, TAU_MAX, TAU_VH, TAU_K) = (
    _S[n] for n in [f for f, _ in _SYSTEM_FIELDS[:13]]
)
(IN_C, IN_GL, IN_EL) = (_S["interneurons.capacitance_pf"], _S["interneurons.g_leak_ns"], _S["interneurons.e_leak_mv"])
(MN_C, MN_GNA, MN_GK, MN_GL, MN_ENA, MN_EK, MN_EL, MN_MVH, MN_MS, MN_HVH, MN_HS, MN_NVH, MN_NS, MN_TH, MN_TN) = (
    _S[n] for n in [f for f, _ in _SYSTEM_FIELDS[16:31]]
)
(SY_MUT, SY_PRE, SY_MN, SY_GD, SY_GMN, SY_12C6, SY_12IN11, SY_11C5, SY_FCO, SY_EEX, SY_EIN, SY_GTHR, SY_GW) = (
    _S[n] for n in [f for f, _ in _SYSTEM_FIELDS[31:44]]
)
(SY_CVH, SY_CS, SY_IVH, SY_IS) = (_S[n] for n in [f for f, _ in _SYSTEM_FIELDS[44:48]])
(MU_TAU, MU_VH, MU_S) = (_S["muscles.tau_ms"], _S["muscles.spike_v_half_mv"], _S["muscles.spike_slope_mv"])
(K_EE, K_FE, K_EF, K_FF, K_RATE) = (_S[n] for n in [f for f, _ in _SYSTEM_FIELDS[51:56]])
(J_D, J_I, J_BV, J_ELMIN, J_EL0, J_EH, J_FLMIN, J_FL0, J_FH) = (_S[n] for n in [f for f, _ in _SYSTEM_FIELDS[56:65]])
(SW_C, SW_GL, SW_EL, SW_MUT, SW_VH, SW_S, SW_CROSS, SW_EEX, SW_EIN) = (
    LEG_BASE + _L[n] for n in [f for f, _ in _LEG_FIELDS[:9]]
)
(CP_BFE, CP_TFE, CP_BPR, CP_TPR, CP_W, CP_CS, CP_BG, CP_BO, DR_PR, DR_LD) = (
    LEG_BASE + _L[n] for n in [f for f, _ in _LEG_FIELDS[9:19]]
)


@njit(cache=True, fastmath=False)
def _sig(x):
    return 1.0 / (1.0 + np.exp(-x))


@njit(cache=True)
def _fibre(l0, h, s):
    c = 1.0 - (h / l0) ** 2
    c = min(max(c, 1e-12), 1.0)
    cos_phi0 = np.sqrt(c)
    r = l0 * l0 + s * s - 2.0 * l0 * s * cos_phi0
    return np.sqrt(max(r, 1e-12))


@njit(cache=True)
def _cospen(h, length):
    c = 1.0 - (h / length) ** 2
    return np.sqrt(min(max(c, 1e-12), 1.0))


@njit(cache=True)
def _tau(v, tmax, vh, k):
    x = (v - vh) / k
    x = min(max(x, -60.0), 60.0)
    return tmax / np.cosh(x)


@njit(cache=True)
def _system(y, o, p, b, g0, g1, beta_drive, parallel_gate, cross0, cross1, dy):
    """One FE-shaped system: state block at ``y[o:o+19]``, parameter block at ``p[b:]``."""
    e_exc = p[b + SY_EEX]
    e_inh = p[b + SY_EIN]
    vc0, vc1 = y[o + 0], y[o + 1]
    s_c0 = _sig((vc0 - p[b + SY_CVH]) / p[b + SY_CS])
    s_c1 = _sig((vc1 - p[b + SY_CVH + 1]) / p[b + SY_CS + 1])
    s_in = np.empty(4)
    for j in range(4):
        s_in[j] = _sig((y[o + 4 + j] - p[b + SY_IVH + j]) / p[b + SY_IS + j])
    # CPG
    i_c0 = p[b + SY_MUT] * s_c1 * (vc0 - e_inh) + p[b + SY_11C5] * s_in[2] * (vc0 - e_inh)
    i_c1 = p[b + SY_MUT + 1] * s_c0 * (vc1 - e_inh) + p[b + SY_12C6] * s_in[3] * (vc1 - e_exc)
    g_app = (g0, g1)
    i_cpg = (i_c0, i_c1)
    for j in range(2):
        v, h = y[o + j], y[o + 2 + j]
        m_inf = _sig(-(v - p[b + M_VH + j]) / p[b + M_S + j])
        i_nap = p[b + G_NAP + j] * m_inf * h * (v - p[b + E_NA + j])
        i_leak = p[b + G_LC + j] * (v - p[b + E_LC + j])
        i_app = g_app[j] * (v - p[b + E_APP + j])
        dy[o + j] = -(i_nap + i_leak + i_app + i_cpg[j]) / p[b + C_PF + j]
        h_inf = _sig(-(v - p[b + H_VH + j]) / p[b + H_S + j])
        dy[o + 2 + j] = (h_inf - h) / _tau(v, p[b + TAU_MAX + j], p[b + TAU_VH + j], p[b + TAU_K + j])
    # interneurons
    gamma = y[o + 17]
    fco = _sig((np.rad2deg(gamma) - p[b + SY_GTHR]) / p[b + SY_GW])
    s_c = (s_c0, s_c1)
    crosses = (cross0, cross1)
    i_in = np.empty(4)
    for j in range(2):
        v = y[o + 4 + j]
        i_in[j] = (
            p[b + SY_PRE + j] * parallel_gate * s_c[j] * (v - e_exc)
            + crosses[j] * s_c[1 - j] * (v - e_exc)
            + p[b + SY_GD + j] * (v - e_inh)
        )
    i_in[2] = p[b + SY_12IN11] * s_in[3] * (y[o + 6] - e_exc)
    i_in[3] = p[b + SY_FCO] * fco * (y[o + 7] - e_inh) + beta_drive * (y[o + 7] - e_exc)
    for j in range(4):
        v = y[o + 4 + j]
        dy[o + 4 + j] = -(p[b + IN_GL + j] * (v - p[b + IN_EL + j]) + i_in[j]) / p[b + IN_C + j]
    # motoneurons
    for j in range(2):
        v, h, n = y[o + 8 + j], y[o + 10 + j], y[o + 12 + j]
        i_syn = p[b + SY_MN + j] * s_in[j] * (v - e_inh) + p[b + SY_GMN + j] * (v - e_exc)
        m_inf = _sig(-(v - p[b + MN_MVH + j]) / p[b + MN_MS + j])
        i_na = p[b + MN_GNA + j] * m_inf**3 * h * (v - p[b + MN_ENA + j])
        i_k = p[b + MN_GK + j] * n**4 * (v - p[b + MN_EK + j])
        i_l = p[b + MN_GL + j] * (v - p[b + MN_EL + j])
        dy[o + 8 + j] = -(i_na + i_k + i_l + i_syn) / p[b + MN_C + j]
        hs, ns = p[b + MN_HS + j], p[b + MN_NS + j]
        h_inf = _sig(-(v - p[b + MN_HVH + j]) / hs)
        n_inf = _sig(-(v - p[b + MN_NVH + j]) / ns)
        dy[o + 10 + j] = (h_inf - h) / _tau(v, p[b + MN_TH + j], p[b + MN_HVH + j], 2.0 * abs(hs))
        dy[o + 12 + j] = (n_inf - n) / _tau(v, p[b + MN_TN + j], p[b + MN_NVH + j], 2.0 * abs(ns))
    # muscles, spring switch, joint
    a0, a1, w = y[o + 14], y[o + 15], y[o + 16]
    for j in range(2):
        spike = _sig((y[o + 8 + j] - p[b + MU_VH + j]) / p[b + MU_S + j])
        dy[o + 14 + j] = (spike - y[o + 14 + j]) / p[b + MU_TAU + j]
    dy[o + 16] = p[b + K_RATE] * (a0 * (1.0 - w) - a1 * w)
    k_e = p[b + K_EE] + (p[b + K_EF] - p[b + K_EE]) * w
    k_f = p[b + K_FE] + (p[b + K_FF] - p[b + K_FE]) * w
    d = p[b + J_D]
    omega = y[o + 18]
    l_e = _fibre(p[b + J_EL0], p[b + J_EH], d * np.cos(gamma))
    l_f = _fibre(p[b + J_FL0], p[b + J_FH], -2.0 * d * np.cos(gamma))
    f_e = k_e * (l_e - p[b + J_ELMIN]) ** 2 * _cospen(p[b + J_EH], l_e)
    f_f = k_f * (l_f - p[b + J_FLMIN]) ** 2 * _cospen(p[b + J_FH], l_f)
    torque = (2.0 * f_f - f_e) * np.sin(gamma) - 5.0 * p[b + J_BV] * d * omega
    dy[o + 17] = omega / 1000.0
    dy[o + 18] = d / p[b + J_I] * torque / 1000.0


@njit(cache=True)
def rhs(t_ms, y, p, commands, dy):
    """dy/dt (per ms) of the whole leg into ``dy`` (59 values) for constant ``commands``."""
    beta = p[CP_BG] * np.rad2deg(y[19 + 17]) + p[CP_BO]
    width = p[CP_W]
    below_fe = _sig((-beta + p[CP_TFE]) / width)
    below_pr = _sig((-beta + p[CP_TPR]) / width)
    v_sf, v_sb = y[57], y[58]
    p_sf = _sig((v_sf - p[SW_VH]) / p[SW_S])
    p_sb = _sig((v_sb - p[SW_VH + 1]) / p[SW_S + 1])
    parallel = 1.0 - p_sb
    _system(y, 0, p, 0, p[DR_PR], p[DR_PR + 1], p[CP_BPR] * below_pr, parallel,
            p[SW_CROSS] * (1.0 - p_sf), p[SW_CROSS + 1] * (1.0 - p_sf), dy)  # fmt: skip
    _system(y, 19, p, SYSTEM_SIZE, p[DR_LD], p[DR_LD + 1], p[CP_CS], 1.0, 0.0, 0.0, dy)
    _system(y, 38, p, 2 * SYSTEM_SIZE, commands[3], commands[4], p[CP_BFE] * below_fe, 1.0, 0.0, 0.0, dy)
    e_inh, e_exc = p[SW_EIN], p[SW_EEX]
    p_sw = (p_sf, p_sb)
    for j in range(2):
        v = y[57 + j]
        i = p[SW_MUT + j] * p_sw[1 - j] * (v - e_inh) + commands[j] * (v - e_exc) + commands[2] * (v - e_inh)
        dy[57 + j] = -(p[SW_GL + j] * (v - p[SW_EL + j]) + i) / p[SW_C + j]


def rhs_numpy(t_ms: float, y: np.ndarray, p: np.ndarray, commands: np.ndarray) -> np.ndarray:
    """Allocating wrapper (``solve_ivp`` style)."""
    dy = np.empty(STATE_SIZE)
    rhs(t_ms, y, p, commands, dy)
    return dy


__all__ = ["PARAM_SIZE", "STATE_SIZE", "pack", "rhs", "rhs_numpy"]


def pack_system(system) -> np.ndarray:
    """The parameters of one :class:`stickjax.FESystem` (the isolated FE system) as a vector."""
    p = np.empty(SYSTEM_SIZE)
    for name, n in _SYSTEM_FIELDS:
        p[_S[name] : _S[name] + n] = np.broadcast_to(_get(system, name), (n,))
    return p


#: offsets of the FE parameters a T9-style gradient takes, inside :func:`pack_system`'s vector
FE_OFFSETS = {
    "springs.k_extensor_extension": K_EE,
    "springs.k_flexor_flexion": K_FF,
    "joint.viscosity_b_v_g_per_s": J_BV,
}


@njit(cache=True)
def rhs_fe(t_ms, y, p, g_app5, g_app6, dy):
    """dy/dt (per ms) of the isolated FE system (19 states, FEState order), constant drives."""
    _system(y, 0, p, 0, g_app5, g_app6, 0.0, 1.0, 0.0, 0.0, dy)
