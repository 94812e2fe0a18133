"""The isolated flexor–extensor (FE) system: FTi joint, its CPG, interneurons and motoneurons.

Network (Knops et al. 2013, Fig. 1, FE part; topology published, parameters reconstructed):

* C5 ↔ C6: half-centre CPG of two mutually inhibiting NaP neurons, driven by g_app5 / g_app6.
* C5 → IN9 ⊣ MN5 (flexor), C6 → IN10 ⊣ MN6 (extensor): the CPG silences MNs through inhibitory
  premotor INs, which also receive a tonic inhibitory drive g_d9 / g_d10. So **C5 active =
  extension, C6 active = flexion**.
* IN12 → C6, IN12 → IN11 ⊣ C5: sensory interneuron IN12 (excited when β < β_thrFE, inhibited
  by the fCO when γ > γ_thrFE) triggers flexion. In the isolated system there is no β signal, so
  IN12 only receives the fCO pathway; the full leg supplies β through ``beta_drive_ns``.
* MN5, MN6 receive the common excitatory drive g_MN and drive the flexor and extensor muscles,
  which switch the spring-constant sets of the FTi joint (:mod:`stickjax.model.muscles`).

Cell order inside the arrays: CPG ``[C5, C6]``, interneurons ``[IN9, IN10, IN11, IN12]``,
motoneurons and muscles ``[MN5 flexor, MN6 extensor]``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from stickjax.model.joints import FTiJoint
from stickjax.model.muscles import MuscleActivation, SpringSwitch
from stickjax.model.neurons import Interneuron, Motoneuron, NaPNeuron
from stickjax.model.schedules import Schedule
from stickjax.model.synapses import GradedSynapse, angle_gate, synaptic_current_pa

C5, C6 = 0, 1
IN9, IN10, IN11, IN12 = 0, 1, 2, 3
FLEXOR, EXTENSOR = 0, 1


class FEState(eqx.Module):
    """Named state of the FE system (19 ODE states).

    Attributes:
        cpg_v_mv, cpg_h: C5, C6 voltage (mV) and NaP inactivation, shape (2,).
        in_v_mv: IN9, IN10, IN11, IN12 voltage (mV), shape (4,).
        mn_v_mv, mn_h, mn_n: MN5 (flexor), MN6 (extensor) voltage (mV) and gates, shape (2,).
        muscle_activation: flexor, extensor activation in [0, 1], shape (2,).
        spring_switch: w in [0, 1] (0 = extension set, 1 = flexion set), shape ().
        gamma_rad: FTi angle γ (rad), shape ().
        omega_rad_s: FTi angular velocity dγ/dt (rad/s), shape ().
    """

    cpg_v_mv: Array
    cpg_h: Array
    in_v_mv: Array
    mn_v_mv: Array
    mn_h: Array
    mn_n: Array
    muscle_activation: Array
    spring_switch: Array
    gamma_rad: Array
    omega_rad_s: Array


class FESynapses(eqx.Module):
    """Synaptic weights (nS), reversal potentials (mV) and sensory thresholds of the FE network.

    Arrays of shape (2,) are ordered as documented in :mod:`stickjax.model.fe`.
    """

    cpg_mutual_ns: Array  # onto [C5 from C6, C6 from C5]
    cpg_to_premotor_ns: Array  # [C5→IN9, C6→IN10]
    premotor_to_mn_ns: Array  # [IN9⊣MN5, IN10⊣MN6]
    g_d_ns: Array  # tonic inhibition of [IN9, IN10] (g_d9, g_d10)
    g_mn_ns: Array  # common excitatory MN drive g_MN
    in12_to_c6_ns: Array
    in12_to_in11_ns: Array
    in11_to_c5_ns: Array
    fco_to_in12_ns: Array  # inhibition of IN12 when γ > γ_thrFE
    e_excitatory_mv: Array
    e_inhibitory_mv: Array
    gamma_threshold_deg: Array  # γ_thrFE
    gate_width_deg: Array
    cpg_synapse: GradedSynapse
    interneuron_synapse: GradedSynapse


class FECommands(eqx.Module):
    """Descending commands to the FE system (schedules in nS)."""

    g_app5_ns: Schedule
    g_app6_ns: Schedule

    def jump_times_ms(self) -> Array:
        """All switch times of all commands."""
        return jnp.concatenate([self.g_app5_ns.jump_times_ms(), self.g_app6_ns.jump_times_ms()])


class FESystem(eqx.Module):
    """The isolated FE system as a pure vector field ``(t, y: FEState, args: FECommands) -> dy``.

    All attributes are array leaves, so new parameter values never recompile.
    """

    cpg: NaPNeuron
    interneurons: Interneuron
    motoneurons: Motoneuron
    synapses: FESynapses
    muscles: MuscleActivation
    springs: SpringSwitch
    joint: FTiJoint

    def __call__(self, t_ms: ArrayLike, y: FEState, args: FECommands) -> FEState:
        g_app = jnp.stack([args.g_app5_ns(t_ms), args.g_app6_ns(t_ms)])
        return self.derivatives(y, g_app, beta_drive_ns=0.0)

    def derivatives(
        self,
        y: FEState,
        g_app_ns: Array,
        beta_drive_ns: ArrayLike,
        parallel_gate: ArrayLike = 1.0,
        cross_ns: ArrayLike = 0.0,
    ) -> FEState:
        """Time derivatives (per ms) for CPG drives ``g_app_ns = [g_app5, g_app6]``.

        ``beta_drive_ns`` is the conductance of the β → IN12 excitation already gated by the
        β threshold (0 in the isolated system); the three-joint leg supplies it.

        The three-joint leg reuses this network for its PR and LD systems (same structure,
        other parameters, Knops et al. 2013 section 2.2.2). For the PR system it adds the
        forward/backward switch: ``parallel_gate`` (shape () or (2,)) multiplies the parallel
        CPG → premotor connections (presynaptic inhibition by SB), and ``cross_ns`` (already
        gated by SF) is the conductance of the cross connections ``[Cb → INa, Ca → INb]``.
        The defaults leave the FE system as published.
        """
        syn = self.synapses
        e_exc, e_inh = syn.e_excitatory_mv, syn.e_inhibitory_mv
        s_cpg = syn.cpg_synapse.activation(y.cpg_v_mv)
        s_in = syn.interneuron_synapse.activation(y.in_v_mv)
        v_c, v_in = y.cpg_v_mv, y.in_v_mv

        # CPG: mutual inhibition, IN11 ⊣ C5, IN12 → C6.
        i_mutual = synaptic_current_pa(syn.cpg_mutual_ns, s_cpg[::-1], v_c, e_inh)
        i_c5 = synaptic_current_pa(syn.in11_to_c5_ns, s_in[IN11], v_c[C5], e_inh)
        i_c6 = synaptic_current_pa(syn.in12_to_c6_ns, s_in[IN12], v_c[C6], e_exc)
        i_cpg = i_mutual + jnp.stack([i_c5, i_c6])
        dv_c, dh_c = self.cpg.derivatives(v_c, y.cpg_h, g_app_ns, i_cpg)

        # Interneurons.
        gamma_deg = jnp.rad2deg(y.gamma_rad)
        fco = angle_gate(gamma_deg, syn.gamma_threshold_deg, syn.gate_width_deg)
        i_premotor = synaptic_current_pa(syn.cpg_to_premotor_ns * parallel_gate, s_cpg, v_in[:2], e_exc)
        i_premotor = i_premotor + synaptic_current_pa(cross_ns, s_cpg[::-1], v_in[:2], e_exc)
        i_premotor = i_premotor + syn.g_d_ns * (v_in[:2] - e_inh)
        i_in11 = synaptic_current_pa(syn.in12_to_in11_ns, s_in[IN12], v_in[IN11], e_exc)
        i_in12 = synaptic_current_pa(syn.fco_to_in12_ns, fco, v_in[IN12], e_inh)
        i_in12 = i_in12 + beta_drive_ns * (v_in[IN12] - e_exc)
        i_in = jnp.concatenate([i_premotor, jnp.stack([i_in11, i_in12])])
        dv_in = self.interneurons.derivative(v_in, i_in)

        # Motoneurons: common drive g_MN, inhibition by their premotor IN.
        v_mn = y.mn_v_mv
        i_mn = synaptic_current_pa(syn.premotor_to_mn_ns, s_in[:2], v_mn, e_inh)
        i_mn = i_mn + syn.g_mn_ns * (v_mn - e_exc)
        dv_mn, dh_mn, dn_mn = self.motoneurons.derivatives(v_mn, y.mn_h, y.mn_n, i_mn)

        # Muscles and joint.
        da = self.muscles.derivative(y.muscle_activation, v_mn)
        dw = self.springs.derivative(y.spring_switch, y.muscle_activation[EXTENSOR], y.muscle_activation[FLEXOR])
        k_e, k_f = self.springs.constants(y.spring_switch)
        dgamma, domega = self.joint.vector_field(y.gamma_rad, y.omega_rad_s, k_e, k_f)

        return FEState(
            cpg_v_mv=dv_c,
            cpg_h=dh_c,
            in_v_mv=dv_in,
            mn_v_mv=dv_mn,
            mn_h=dh_mn,
            mn_n=dn_mn,
            muscle_activation=da,
            spring_switch=dw,
            gamma_rad=dgamma,
            omega_rad_s=domega,
        )

    def initial_state(self, gamma_deg: float = 45.0) -> FEState:
        """A fixed asymmetric start (C5 depolarised, leg extended) so runs are reproducible."""
        f = jnp.asarray
        return FEState(
            cpg_v_mv=f([-35.0, -60.0]),
            cpg_h=f([0.4, 0.7]),
            in_v_mv=f([-50.0, -60.0, -60.0, -60.0]),
            mn_v_mv=f([-65.0, -65.0]),
            mn_h=f([0.9, 0.9]),
            mn_n=f([0.05, 0.05]),
            muscle_activation=f([0.0, 0.0]),
            spring_switch=f(0.0),
            gamma_rad=f(jnp.deg2rad(gamma_deg)),
            omega_rad_s=f(0.0),
        )
