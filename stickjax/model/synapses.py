"""Graded synapses between non-spiking cells, presynaptic inhibition and sensory gates.

All reconstructed (the paper defers them to Daun-Gruhn 2011 and Tóth et al. 2012):

* graded synapse: ``I_post = g · s(V_pre) · (V_post − E_syn)`` (pA), with a smooth sigmoid
  ``s(V) = 1 / (1 + exp(−(V − V½)/k))``, ≈ 0 at the CPG trough and ≈ 1 on its plateau;
* presynaptic inhibition (switching network, MODEL.md section 3): a multiplicative gate
  ``g · s(V_pre) · (1 − p(V_X))`` on the conductance;
* sensory gate: a steep sigmoid of a joint angle around a threshold, with a width (deg); the
  Heaviside of the paper is the limit of zero width.
"""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, ArrayLike

from stickjax.model.numerics import gate


class GradedSynapse(eqx.Module):
    """Presynaptic activation ``s(V_pre)`` of a graded (non-spiking) synapse.

    Attributes:
        v_half_mv: half-activation voltage V½ (mV).
        slope_mv: steepness k (mV), > 0.
    """

    v_half_mv: Array
    slope_mv: Array

    def activation(self, v_pre_mv: ArrayLike) -> Array:
        """``s(V_pre)`` in [0, 1]."""
        return gate(v_pre_mv, self.v_half_mv, self.slope_mv)


def synaptic_current_pa(g_ns: ArrayLike, activation: ArrayLike, v_post_mv: ArrayLike, e_syn_mv: ArrayLike) -> Array:
    """``I = g · s · (V_post − E_syn)`` in pA (positive = outward, hyperpolarising)."""
    return g_ns * activation * (v_post_mv - e_syn_mv)


def angle_gate(angle_deg: ArrayLike, threshold_deg: ArrayLike, width_deg: ArrayLike) -> Array:
    """Smooth indicator of ``angle > threshold`` (use ``-angle, -threshold`` for ``<``)."""
    return gate(angle_deg, threshold_deg, width_deg)
