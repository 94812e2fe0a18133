"""Write ``configs/params/leg_initial.toml``: the starting values of the three-joint leg.

The PR and LD systems start as copies of the calibrated FE network (the paper: the three
systems have the same structure and differ in their parameters), with the published femur
inertia I_FT and no own-angle (fCO-like) pathway; the FE system is the calibrated one. Coupling,
switching and angle maps get hand-chosen starting values. Every value keeps or gets a
provenance; nothing here is presented as the paper's unless the paper states it.

Run: ``python studies/make_leg_initial.py`` (the leg calibration job starts from the result).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.io.params import params_to_toml  # noqa: E402
from stickjax.model.joints import effective_femur_inertia_g_mm2  # noqa: E402
from stickjax.model.leg import DEFAULTS, Leg, LegDrives, SensoryCoupling, SwitchNetwork  # noqa: E402
from stickjax.model.neurons import Interneuron  # noqa: E402
from stickjax.model.synapses import GradedSynapse  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "configs/params/leg_initial.toml"
START = "reconstructed: hand-chosen start for the leg calibration (studies/make_leg_initial.py), chosen by hand"


def main() -> int:
    fe, fe_prov = sj.load_params(ROOT / "configs/params/fe.toml")
    # eq. 3 with gamma_min = 45 deg, gamma_max = 1.92 rad as the paper gives them: 0.73103 g mm^2
    i_ft = float(effective_femur_inertia_g_mm2(0.006, 12.0, 0.002, 12.0, jnp.pi / 4, 1.92))
    f = lambda x: jnp.asarray(x, float)  # noqa: E731
    # Scaling the spring constants and the viscosity with the inertia (I_FT / I_T) keeps the
    # FTi-form dynamics unchanged; with the FE values alone the heavier femur overshoots far
    # beyond the joint's range.
    scale = i_ft / float(fe.joint.inertia_tibia_g_mm2)
    sp = fe.springs
    lever = eqx.tree_at(
        lambda m: (
            m.joint.inertia_tibia_g_mm2,
            m.synapses.fco_to_in12_ns,
            m.joint.viscosity_b_v_g_per_s,
            m.springs.k_extensor_extension,
            m.springs.k_flexor_extension,
            m.springs.k_extensor_flexion,
            m.springs.k_flexor_flexion,
        ),
        fe,
        (
            f(i_ft),
            f(0.0),
            f(fe.joint.viscosity_b_v_g_per_s * scale),
            f(sp.k_extensor_extension * scale),
            f(sp.k_flexor_extension * scale),
            f(sp.k_extensor_flexion * scale),
            f(sp.k_flexor_flexion * scale),
        ),
    )
    prov: dict[str, str] = {}
    for name in ("pr", "ld"):
        for k, v in fe_prov.items():
            prov[f"{name}.{k}"] = f"analogue: FE system value ({v})"
        prov[f"{name}.joint.inertia_tibia_g_mm2"] = (  # I_FT of eq. 3, the joint inertia
            "derived: eq. 3 I_FT from Table 2 masses and lengths (femur 0.006 g, tibia 0.002 g, 12 mm each)"
        )
        prov[f"{name}.synapses.fco_to_in12_ns"] = "reconstructed: no own-angle pathway in PR/LD (none published)"
        for k in (
            "joint.viscosity_b_v_g_per_s",
            "springs.k_extensor_extension",
            "springs.k_flexor_extension",
            "springs.k_extensor_flexion",
            "springs.k_flexor_flexion",
        ):
            prov[f"{name}.{k}"] = "derived: FE value x I_FT/I_T (FTi-form dynamics with the femur inertia), start"
    prov.update({f"fe.{k}": v for k, v in fe_prov.items()})
    switching = SwitchNetwork(
        neurons=Interneuron(f(0.5), f(0.225), f(-60.0)),
        mutual_ns=f([0.5, 0.5]),
        synapse=GradedSynapse(f(-40.0), f(2.0)),
        cross_ns=f([0.5, 0.5]),
        e_excitatory_mv=f(-10.0),
        e_inhibitory_mv=f(-75.0),
    )
    for k in ("neurons.capacitance_pf", "neurons.g_leak_ns", "neurons.e_leak_mv"):
        prov[f"switching.{k}"] = "analogue: the FE interneurons (Danner et al. 2017, scaled 1/20)"
    for k in ("mutual_ns", "synapse.v_half_mv", "synapse.slope_mv", "cross_ns"):
        prov[f"switching.{k}"] = START
    prov["switching.e_excitatory_mv"] = prov["switching.e_inhibitory_mv"] = "analogue: Danner et al. 2017 eLife"
    coupling = SensoryCoupling(
        beta_to_fe_ns=f(1.0),
        beta_threshold_fe_deg=f(50.0),
        beta_to_pr_ns=f(1.0),
        beta_threshold_pr_deg=f(50.0),
        gate_width_deg=f(1.5),
        cs_drive_ns=f(0.0),
        alpha_gain=f(1.0),
        alpha_offset_deg=f(15.0),
        beta_gain=f(-1.0),
        beta_offset_deg=f(140.0),
    )
    for field in (
        "beta_to_fe_ns",
        "beta_to_pr_ns",
        "beta_threshold_pr_deg",
        "cs_drive_ns",
        "alpha_offset_deg",
        "beta_offset_deg",
    ):
        prov[f"coupling.{field}"] = START
    prov["coupling.beta_threshold_fe_deg"] = "published: Knops et al. 2013 section 2.2 (beta_thrFE)"
    prov["coupling.gate_width_deg"] = "reconstructed: smooth stand-in for the paper's threshold (MODEL.md: 1-2 deg)"
    prov["coupling.fe_pathway_in_swing"] = DEFAULTS[("SensoryCoupling", "fe_pathway_in_swing")][1]  # 0: the stance
    prov["coupling.alpha_gain"] = (
        START + " (sign: alpha grows with retraction, the slot convention of stickjax.model.leg)"
    )
    prov["coupling.beta_gain"] = (
        START + " (sign: depressor activity lowers beta, the slot convention of stickjax.model.leg)"
    )
    drives = LegDrives(g_app_pr_ns=f([0.2095, 0.1000]), g_app_ld_ns=f([0.2095, 0.1000]))
    prov["drives.g_app_pr_ns"] = prov["drives.g_app_ld_ns"] = START + " (the FE forward drives)"
    leg = Leg(pr=lever, ld=lever, fe=fe, switching=switching, coupling=coupling, drives=drives)
    header = (
        "Three-joint middle leg: STARTING values of the calibration job studies/calibrate_leg.py.\n"
        "Written by studies/make_leg_initial.py; do not edit by hand. Slot order: see stickjax/model/leg.py.\n"
        "Provenance: the closed vocabulary of docs/model.md (published, derived, analogue, reconstructed, calibrated, fitted, measured, override)."
    )
    OUT.write_text(params_to_toml(leg, prov, header))
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
