"""Muscle activation and the MN-driven switching of spring-constant sets (reconstructed).

The paper switches between two sets of spring constants (Table 1: one during extension, one
during flexion) but defers how (Tóth et al. 2012). stickjax makes it smooth and differentiable:

* each muscle has a first-order activation driven by its MN's spikes,
  ``da/dt = (σ((V_MN − V½)/k) − a) / τ_a`` — σ is ≈ 1 only during a spike, so ``a`` follows
  the MN's firing rate;
* a switch variable ``w ∈ [0, 1]`` (0 = extension set, 1 = flexion set) moves towards the set
  of the muscle that is active, ``dw/dt = r (a_flexor (1 − w) − a_extensor w)``, and is *held*
  when neither MN fires, as MODEL.md section 2 asks;
* ``k = k_extension + (k_flexion − k_extension) · w`` for each muscle.

These add three ODE states per joint (two activations, one switch) to the paper's 72: the
stickjax FE system has 19 states, 16 without them (see docs/model.md).
"""

from __future__ import annotations

import equinox as eqx
from jaxtyping import Array, ArrayLike

from stickjax.model.numerics import gate


class MuscleActivation(eqx.Module):
    """First-order activation of a muscle by its MN's spikes.

    Attributes:
        tau_ms: activation time constant (ms).
        spike_v_half_mv, spike_slope_mv: sigmoid that detects a spike in the MN voltage (mV).
    """

    tau_ms: Array
    spike_v_half_mv: Array
    spike_slope_mv: Array

    def derivative(self, activation: Array, v_mn_mv: ArrayLike) -> Array:
        """``da/dt`` in 1/ms."""
        return (gate(v_mn_mv, self.spike_v_half_mv, self.spike_slope_mv) - activation) / self.tau_ms


class SpringSwitch(eqx.Module):
    """Spring-constant sets of an antagonistic pair and the switch between them.

    Attributes (spring constants in g/(mm·s²), i.e. the tables' "mN/mm²" as printed):
        k_extensor_extension, k_flexor_extension: the set acting during extension.
        k_extensor_flexion, k_flexor_flexion: the set acting during flexion.
        rate_per_ms: switching rate r (1/ms per unit activation).
    """

    k_extensor_extension: Array
    k_flexor_extension: Array
    k_extensor_flexion: Array
    k_flexor_flexion: Array
    rate_per_ms: Array

    def derivative(self, w: Array, a_extensor: ArrayLike, a_flexor: ArrayLike) -> Array:
        """``dw/dt`` in 1/ms."""
        return self.rate_per_ms * (a_flexor * (1.0 - w) - a_extensor * w)

    def constants(self, w: ArrayLike) -> tuple[Array, Array]:
        """``(k_extensor, k_flexor)`` for switch state ``w``."""
        k_e = self.k_extensor_extension + (self.k_extensor_flexion - self.k_extensor_extension) * w
        k_f = self.k_flexor_extension + (self.k_flexor_flexion - self.k_flexor_extension) * w
        return k_e, k_f
