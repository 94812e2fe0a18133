"""Leg measures: the named arrays of a three-joint leg run (:func:`leg_arrays`), its exact
metrics (:func:`leg_metrics`, ``summary.json``), burst phases, freeze times and the exact
measures of targets T5–T7 (MODEL.md section 8).

All functions take NumPy arrays sampled on a uniform grid (``t_ms``) and return plain numbers,
so tests, the calibration job and ``summary.json`` share one definition of each measure.

Definitions (the paper states the targets in words; these are stickjax's readings):

* **stance** is β below β_thrFE (50°, leg down);
* a joint's **stance muscle set** is engaged when its spring switch ``w`` is above 0.5 — the
  retraction set for PR, the depression set for LD, the flexion set for FE (slot 0 of each
  system, see :mod:`stickjax.model.leg`);
* **extension → flexion** is a minimum of γ (dγ/dt crossing zero upwards);
* the three **freeze times** of T7, in the first protractor burst that ends after ``after_ms``
  and the retractor burst that follows it: the protractor's last spike ("end of protractor
  burst"), the retractor's first spike + ``delay_ms`` (20 ms, "just after retractor onset"),
  and the retractor's last spike ("end of retractor burst").
"""

from __future__ import annotations

import numpy as np

from stickjax.analysis import observables as ob
from stickjax.model.leg import Leg
from stickjax.model.numerics import finite_or_none
from stickjax.solve.trajectory import Trajectory

FREEZE_PHASES = ("end_of_protractor_burst", "after_retractor_onset", "end_of_retractor_burst")
RETRACTOR_ONSET_DELAY_MS = 20.0


def bursts_ms(t_ms: np.ndarray, v_mv: np.ndarray, max_gap_ms: float = 50.0) -> tuple[np.ndarray, np.ndarray]:
    """``(first spike, last spike)`` of each burst of a spiking neuron (ms)."""
    spikes = ob.spike_times_ms(t_ms, v_mv)
    if spikes.size == 0:
        return spikes, spikes
    gap = np.diff(spikes) > max_gap_ms
    return spikes[np.concatenate([[True], gap])], spikes[np.concatenate([gap, [True]])]


def freeze_times_ms(arrays: dict, after_ms: float, delay_ms: float = RETRACTOR_ONSET_DELAY_MS) -> dict[str, float]:
    """The three T7 command times (see the module docstring) of a forward run.

    Raises:
        ValueError: the run has no complete protractor burst after ``after_ms`` followed by a
            retractor burst (not stepping, or too short).
    """
    t = arrays["t_ms"]
    p_start, p_end = bursts_ms(t, arrays["protractor_mn_v_mv"])
    r_start, r_end = bursts_ms(t, arrays["retractor_mn_v_mv"])
    # A burst still running at the end of the record is not complete.
    complete = p_end < t[-1] - 100.0
    ends = p_end[(p_start > after_ms) & complete]
    for te in ends:
        later = r_start > te
        if later.any():
            i = int(np.argmax(later))
            if r_end[i] < t[-1] - 100.0:
                return {
                    "end_of_protractor_burst": float(te),
                    "after_retractor_onset": float(r_start[i] + delay_ms),
                    "end_of_retractor_burst": float(r_end[i]),
                }
    raise ValueError(f"no complete protractor → retractor burst pair after {after_ms} ms: is the leg stepping?")


def stance_coordination(arrays: dict, transient_ms: float) -> dict[str, float]:
    """T5 "stance = retraction + depression + flexion": for each joint, the share of stance
    time with its stance muscle set engaged (``<set>_set_in_stance``, 1 = all of stance) and
    the share of swing time with it engaged (``<set>_set_in_swing``), plus the kinematic
    shares of stance with α rising (retraction) and γ rising (flexion)."""
    t = arrays["t_ms"]
    k = t >= transient_ms
    stance = arrays["stance"].astype(bool) & k
    swing = ~arrays["stance"].astype(bool) & k
    out = {}
    for name, key in (
        ("retraction", "pr_spring_switch"),
        ("depression", "ld_spring_switch"),
        ("flexion", "fe_spring_switch"),
    ):
        engaged = arrays[key] > 0.5
        out[f"{name}_set_in_stance"] = float(engaged[stance].mean())
        out[f"{name}_set_in_swing"] = float(engaged[swing].mean())
    out["stance_alpha_rising_fraction"] = float(np.mean(np.gradient(arrays["thc_deg"], t)[stance] > 0))
    out["stance_gamma_rising_fraction"] = float(np.mean(np.gradient(arrays["fti_deg"], t)[stance] > 0))
    return out


def flexion_onset_lags_ms(arrays: dict, transient_ms: float, beta_threshold_deg: float = 50.0) -> np.ndarray:
    """For each downward crossing of ``beta_threshold_deg`` by β (touchdown) after the
    transient, the time (ms) from it to the nearest extension → flexion turn of γ (a γ
    minimum); negative when flexion starts first."""
    t, beta, gamma = arrays["t_ms"], arrays["ctr_deg"], arrays["fti_deg"]
    k = t >= transient_ms
    down = ob._crossings_up(t[k], -beta[k], -beta_threshold_deg)
    turns = ob._crossings_up(t[k], np.gradient(gamma, t)[k], 0.0)
    if down.size == 0 or turns.size == 0:
        return np.zeros(0)
    nearest = turns[np.abs(turns[None, :] - down[:, None]).argmin(axis=1)]
    return nearest - down


def joint_periods_ms(arrays: dict, transient_ms: float) -> dict[str, float]:
    """Step period (ms) of each joint angle after the transient (upward midpoint crossings)."""
    t = arrays["t_ms"]
    k = t >= transient_ms
    return {name: ob.step_period_ms(t[k], arrays[f"{name}_deg"][k]) for name in ("thc", "ctr", "fti")}


def settle_time_ms(arrays: dict, command_ms: float, tolerance_deg: float = 2.0) -> float:
    """Time after ``command_ms`` from which α stays within ``tolerance_deg`` of its final mean
    (the last 500 ms); inf when it never does."""
    t, alpha = arrays["t_ms"], arrays["thc_deg"]
    final = alpha[t >= t[-1] - 500.0].mean()
    after = t > command_ms
    outside = after & (np.abs(alpha - final) > tolerance_deg)
    if not outside.any():
        return 0.0
    last_out = t[outside][-1]
    return float(last_out - command_ms) if last_out < t[-1] else float("inf")


__all__ = [
    "FREEZE_PHASES",
    "bursts_ms",
    "flexion_onset_lags_ms",
    "freeze_times_ms",
    "joint_periods_ms",
    "settle_time_ms",
    "stance_coordination",
]


# ---------------------------------------------------------------------------------------------
# Reporting: named arrays and exact metrics of a leg run.

PR_RETRACTOR, PR_PROTRACTOR = 0, 1  # PR slot order (see the module docstring)


def leg_arrays(model: Leg, trajectory: Trajectory) -> dict:
    """Named NumPy arrays of a leg run (angles in deg, voltages in mV, stance as 0/1)."""
    ys = trajectory.ys
    beta = np.asarray(model.beta_deg(ys))
    return {
        "t_ms": np.asarray(trajectory.ts_ms),
        "thc_deg": np.asarray(model.alpha_deg(ys)),
        "ctr_deg": beta,
        "fti_deg": np.rad2deg(np.asarray(ys.fe.gamma_rad)),
        "fti_velocity_deg_s": np.rad2deg(np.asarray(ys.fe.omega_rad_s)),
        "stance": (beta < float(model.coupling.beta_threshold_fe_deg)).astype(np.int8),
        "protractor_mn_v_mv": np.asarray(ys.pr.mn_v_mv[:, PR_PROTRACTOR]),
        "retractor_mn_v_mv": np.asarray(ys.pr.mn_v_mv[:, PR_RETRACTOR]),
        "pr_cpg_v_mv": np.asarray(ys.pr.cpg_v_mv),
        "pr_premotor_v_mv": np.asarray(ys.pr.in_v_mv[:, :2]),
        "switch_v_mv": np.asarray(ys.switch_v_mv),
        "pr_spring_switch": np.asarray(ys.pr.spring_switch),
        "ld_spring_switch": np.asarray(ys.ld.spring_switch),
        "fe_spring_switch": np.asarray(ys.fe.spring_switch),
        "ld_cpg_v_mv": np.asarray(ys.ld.cpg_v_mv),
        "fe_cpg_v_mv": np.asarray(ys.fe.cpg_v_mv),
    }


def leg_metrics(arrays: dict, transient_ms: float, freeze_ms: float | None = None) -> dict:
    """Exact metrics of a leg run after ``transient_ms`` (``summary.json``).

    Stance is β below β_thrFE (leg down). ``protractor_stance_fraction`` is the share of the
    protractor MN's spikes that fall in stance (near 0 in forward walking, where the protractor
    drives the swing), likewise for the retractor. With ``freeze_ms`` (time of the freeze
    command) also ``thc_stationary_deg`` (mean α over the last 500 ms) and
    ``thc_drift_deg_per_step`` (|Δα| over the last step period).
    """
    t = arrays["t_ms"]
    k = t >= transient_ms
    stance = arrays["stance"].astype(bool)

    def spikes_in_stance(v):
        spikes = ob.spike_times_ms(t[k], v[k])
        if spikes.size == 0:
            return None
        return float(np.mean(stance[np.searchsorted(t, spikes).clip(0, t.size - 1)]))

    gamma = arrays["fti_deg"]
    period = ob.step_period_ms(t[k], gamma[k])
    out = {
        "step_period_ms": finite_or_none(period),
        "thc_min_deg": float(arrays["thc_deg"][k].min()),
        "thc_max_deg": float(arrays["thc_deg"][k].max()),
        "ctr_min_deg": float(arrays["ctr_deg"][k].min()),
        "ctr_max_deg": float(arrays["ctr_deg"][k].max()),
        "fti_min_deg": float(gamma[k].min()),
        "fti_max_deg": float(gamma[k].max()),
        "fti_flexion_fraction": finite_or_none(ob.flexion_fraction(t[k], gamma[k], arrays["fti_velocity_deg_s"][k])),
        "stance_fraction": float(np.mean(stance[k])),
        "protractor_stance_fraction": spikes_in_stance(arrays["protractor_mn_v_mv"]),
        "retractor_stance_fraction": spikes_in_stance(arrays["retractor_mn_v_mv"]),
    }
    if freeze_ms is not None:
        last = t >= t[-1] - 500.0
        step = np.isfinite(period) and period or 500.0
        window = t >= t[-1] - step
        alpha = arrays["thc_deg"]
        out["thc_stationary_deg"] = float(np.mean(alpha[last]))
        out["thc_drift_deg_per_step"] = float(np.ptp(alpha[window]))
    return out
