"""The three-joint middle leg: PR (ThC, α), LD (CTr, β) and FE (FTi, γ) systems coupled by
sensory signals, with the SF/SB forward/backward switch (Knops et al. 2013, Fig. 1 and 7).

Parameters: ``configs/params/leg.toml``, written by ``studies/calibrate_leg.py`` (gradient
calibration of the angle maps, β_thrPR and the PR set-switching rate against T5–T7) from the
starting values ``configs/params/leg_initial.toml`` (``studies/make_leg_initial.py``). The T5–T7
measures are in :mod:`stickjax.analysis.leg_measures`.

Structure (topology published, parameters reconstructed):

* The paper's three systems "all have the same structure, but differ in the values of their
  parameters" (section 2.2.2): each is an :class:`~stickjax.model.fe.FESystem` network — a
  CPG half-centre, two inhibitory premotor INs, two sensory INs, two spiking MNs, two muscles
  with MN-driven spring-set switching, and a lever joint of the FTi form with its own
  geometry and inertia (I_FT for PR and LD).
* Slot order inside each system (index 0, 1) follows the FE system, where slot-0 MN activity
  moves the joint angle θ up and the IN12 slot excites the slot-1 CPG neuron:

  ====  =====================  =====================  =========================  ==========
  sys   CPG [0, 1]             premotor IN [0, 1]     MN [0, 1]                  IN12 slot
  ====  =====================  =====================  =========================  ==========
  PR    [C2, C1]               [IN2, IN1]             [MN2 retractor, MN1 pro.]  IN4 (β)
  LD    [C3, C4]               [IN5, IN6]             [MN3 depressor, MN4 lev.]  INCS (CS)
  FE    [C5, C6]               [IN9, IN10]            [MN5 flexor, MN6 ext.]     IN12 (β, fCO)
  ====  =====================  =====================  =========================  ==========

  The anatomical angles are affine maps of θ: α = α_gain·θ + α_offset (grows with
  retraction), β = β_gain·θ + β_offset (levation; small β = leg down), γ = θ_FE.
* Coupling: β < β_thrFE (50°, published) excites IN12 of FE (extension → flexion at stance
  onset; ``fe_pathway_in_swing = 1`` moves it to the swing, issue 33's variant e); β < β_thrPR (calibrated) excites IN4 of PR (protraction → retraction); γ > γ_thrFE
  (90°) inhibits IN12 (fCO, inside :class:`FESystem`); INCS of LD gets the tonic
  campaniform-sensilla drive g_appCS.
* Switching: SF and SB, two mutually inhibiting non-spiking neurons driven by g_sf, g_sb and
  inhibited together by the freeze command. SF presynaptically inhibits the cross CPG → IN
  connections of PR, SB the parallel ones (``g s(V_C) (1 − p(V_X))``). The CPG never takes
  part in switching.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from stickjax.model.fe import FEState, FESystem
from stickjax.model.neurons import Interneuron
from stickjax.model.schedules import Schedule
from stickjax.model.synapses import GradedSynapse, angle_gate, synaptic_current_pa

SF, SB = 0, 1


class SwitchNetwork(eqx.Module):
    """SF and SB and their presynaptic gates on the PR premotor connections.

    Attributes:
        neurons: passive non-spiking neurons ``[SF, SB]``.
        mutual_ns: mutual inhibition onto ``[SF from SB, SB from SF]``.
        synapse: presynaptic activation ``p(V)`` of SF and SB (the gate strength).
        cross_ns: conductance of PR's cross connections ``[C1 → IN2, C2 → IN1]`` when open.
        e_excitatory_mv, e_inhibitory_mv: reversal potentials of drives and inhibition.
    """

    neurons: Interneuron
    mutual_ns: Array
    synapse: GradedSynapse
    cross_ns: Array
    e_excitatory_mv: Array
    e_inhibitory_mv: Array

    def derivative(self, v_mv: Array, drive_ns: Array, freeze_ns: ArrayLike) -> Array:
        """dV/dt (mV/ms) of ``[SF, SB]`` for drives ``[g_sf, g_sb]`` and the freeze command."""
        p = self.synapse.activation(v_mv)
        i = synaptic_current_pa(self.mutual_ns, p[::-1], v_mv, self.e_inhibitory_mv)
        i = i + drive_ns * (v_mv - self.e_excitatory_mv) + freeze_ns * (v_mv - self.e_inhibitory_mv)
        return self.neurons.derivative(v_mv, i)

    def gates(self, v_mv: Array) -> tuple[Array, Array]:
        """``(parallel gate, cross conductance)`` for PR: SB closes the parallel connections,
        SF the cross ones."""
        p = self.synapse.activation(v_mv)
        return 1.0 - p[SB], self.cross_ns * (1.0 - p[SF])


class SensoryCoupling(eqx.Module):
    """Inter-joint sensory pathways and the angle maps (all in degrees and nS).

    ``fe_pathway_in_swing`` (0–1) sets which phase of the leg the LD → FE pathway (β → IN12)
    signals: 0 = stance (β below β_thrFE), the published structure, in which the FTi switches
    from extension to flexion at touchdown (the treadmill pattern); 1 = swing (β above it), so
    the FTi flexes in swing and extends in stance, the pattern of freely walking middle legs
    (issue 33's variant e, reconstructed); values between mix the two gates. Parameter files
    without it get 0 (:data:`DEFAULTS`).
    """

    beta_to_fe_ns: Array
    beta_threshold_fe_deg: Array  # β_thrFE
    beta_to_pr_ns: Array
    beta_threshold_pr_deg: Array  # β_thrPR (not published)
    gate_width_deg: Array
    cs_drive_ns: Array  # g_appCS onto INCS
    alpha_gain: Array
    alpha_offset_deg: Array
    beta_gain: Array
    beta_offset_deg: Array
    fe_pathway_in_swing: Array = eqx.field(default_factory=lambda: jnp.asarray(0.0))


#: Values of fields that parameter files may leave out (files written before the field
#: existed), with their provenance: ``(class, field) → (value, provenance)``.
DEFAULTS = {
    ("SensoryCoupling", "fe_pathway_in_swing"): (
        0.0,
        "published: Knops et al. 2013 Fig. 1 (beta below beta_thrFE, the stance, excites IN12 of FE)",
    ),
}


class LegDrives(eqx.Module):
    """Constant central drives of the PR and LD CPGs (nS), in slot order."""

    g_app_pr_ns: Array  # [g_app2 (C2), g_app1 (C1)]
    g_app_ld_ns: Array  # [g_app3 (C3), g_app4 (C4)]


#: The paper's FE CPG drives ``(g_app5, g_app6)`` in nS for forward and sideward stepping (published).
FORWARD_FE_NS = (0.2095, 0.1000)
SIDEWARD_FE_NS = (0.1895, 0.1200)


def _window(on_ms, off_ms, during, outside) -> Schedule:
    """A schedule that holds ``during`` from ``on_ms`` (to ``off_ms`` if given), else ``outside``;
    the times may be traced (under ``vmap``)."""
    if off_ms is None:
        return Schedule(jnp.asarray([outside, during]), jnp.reshape(jnp.asarray(on_ms, float), (1,)))
    times = jnp.stack([jnp.asarray(on_ms, float), jnp.asarray(off_ms, float)])
    return Schedule(jnp.asarray([outside, during, outside]), times)


class LegCommands(eqx.Module):
    """Descending commands (schedules, nS): SF and SB drives, the freeze command onto both,
    and the FE CPG drives."""

    g_sf_ns: Schedule
    g_sb_ns: Schedule
    g_freeze_ns: Schedule
    g_app5_ns: Schedule
    g_app6_ns: Schedule

    def jump_times_ms(self) -> Array:
        return jnp.concatenate(
            [s.jump_times_ms() for s in (self.g_sf_ns, self.g_sb_ns, self.g_freeze_ns, self.g_app5_ns, self.g_app6_ns)]
        )

    @classmethod
    def forward(
        cls, g_app5_ns: float = FORWARD_FE_NS[0], g_app6_ns: float = FORWARD_FE_NS[1], g_sf_ns: float = 1.0
    ) -> LegCommands:
        """Constant forward stepping: SF driven, SB not, no freeze."""
        c = Schedule.constant
        return cls(c(g_sf_ns), c(0.0), c(0.0), c(g_app5_ns), c(g_app6_ns))

    @classmethod
    def backward(cls, on_ms, off_ms=None) -> LegCommands:
        """Forward stepping, then SB instead of SF from ``on_ms`` (until ``off_ms``)."""
        c = Schedule.constant
        sf, sb = _window(on_ms, off_ms, 0.0, 1.0), _window(on_ms, off_ms, 1.0, 0.0)
        return cls(sf, sb, c(0.0), c(FORWARD_FE_NS[0]), c(FORWARD_FE_NS[1]))

    @classmethod
    def sideward(cls, on_ms, off_ms=None, freeze_ns: float = 2.0) -> LegCommands:
        """Forward stepping, then from ``on_ms`` (until ``off_ms``) the freeze command onto SF and
        SB with the sideward FE drives (Knops et al. 2013 section 3.3)."""
        c = Schedule.constant
        return cls(
            c(1.0),
            c(0.0),
            _window(on_ms, off_ms, freeze_ns, 0.0),
            _window(on_ms, off_ms, SIDEWARD_FE_NS[0], FORWARD_FE_NS[0]),
            _window(on_ms, off_ms, SIDEWARD_FE_NS[1], FORWARD_FE_NS[1]),
        )


class LegState(eqx.Module):
    """Named state of the leg: one :class:`FEState`-shaped block per joint system, and the
    SF/SB voltages (59 ODE states: 3 × 19 + 2)."""

    pr: FEState
    ld: FEState
    fe: FEState
    switch_v_mv: Array


class Leg(eqx.Module):
    """The three-joint leg as a pure vector field ``(t, y: LegState, args: LegCommands) -> dy``."""

    pr: FESystem
    ld: FESystem
    fe: FESystem
    switching: SwitchNetwork
    coupling: SensoryCoupling
    drives: LegDrives

    def alpha_deg(self, y: LegState) -> Array:
        """ThC angle α (deg), grows with retraction."""
        c = self.coupling
        return c.alpha_gain * jnp.rad2deg(y.pr.gamma_rad) + c.alpha_offset_deg

    def beta_deg(self, y: LegState) -> Array:
        """CTr angle β (deg), levation; small β = leg down."""
        c = self.coupling
        return c.beta_gain * jnp.rad2deg(y.ld.gamma_rad) + c.beta_offset_deg

    def __call__(self, t_ms: ArrayLike, y: LegState, args: LegCommands) -> LegState:
        c = self.coupling
        beta = self.beta_deg(y)
        below_fe = angle_gate(-beta, -c.beta_threshold_fe_deg, c.gate_width_deg)
        below_pr = angle_gate(-beta, -c.beta_threshold_pr_deg, c.gate_width_deg)
        parallel_gate, cross_ns = self.switching.gates(y.switch_v_mv)
        d_pr = self.pr.derivatives(
            y.pr, self.drives.g_app_pr_ns, c.beta_to_pr_ns * below_pr, parallel_gate=parallel_gate, cross_ns=cross_ns
        )
        d_ld = self.ld.derivatives(y.ld, self.drives.g_app_ld_ns, c.cs_drive_ns)
        g_fe = jnp.stack([args.g_app5_ns(t_ms), args.g_app6_ns(t_ms)])
        w = c.fe_pathway_in_swing  # 0: the stance gate (published), 1: the swing gate
        d_fe = self.fe.derivatives(y.fe, g_fe, c.beta_to_fe_ns * ((1.0 - w) * below_fe + w * (1.0 - below_fe)))
        drive = jnp.stack([args.g_sf_ns(t_ms), args.g_sb_ns(t_ms)])
        d_switch = self.switching.derivative(y.switch_v_mv, drive, args.g_freeze_ns(t_ms))
        return LegState(pr=d_pr, ld=d_ld, fe=d_fe, switch_v_mv=d_switch)

    def initial_state(self) -> LegState:
        """A fixed start (SF depolarised: forward) so runs are reproducible."""
        return LegState(
            pr=self.pr.initial_state(gamma_deg=60.0),
            ld=self.ld.initial_state(gamma_deg=60.0),
            fe=self.fe.initial_state(gamma_deg=45.0),
            switch_v_mv=jnp.asarray([-30.0, -60.0]),
        )


__all__ = [
    "DEFAULTS",
    "FORWARD_FE_NS",
    "SIDEWARD_FE_NS",
    "Leg",
    "LegCommands",
    "LegDrives",
    "LegState",
    "SensoryCoupling",
    "SwitchNetwork",
]
