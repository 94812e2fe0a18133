"""Stepping patterns of the three-joint leg: burst phases, freeze times and the exact measures
of targets T5–T7 (MODEL.md section 8), on the named arrays of :func:`stickjax.leg.leg_arrays`.

All functions take NumPy arrays sampled on a uniform grid (``t_ms``) and return plain numbers,
so tests, the calibration job and ``summary.json`` share one definition of each measure.

Definitions (the paper states the targets in words; these are stickjax's readings):

* **stance** is β below β_thrFE (50°, leg down);
* a joint's **stance muscle set** is engaged when its spring switch ``w`` is above 0.5 — the
  retraction set for PR, the depression set for LD, the flexion set for FE (slot 0 of each
  system, see :mod:`stickjax.leg`);
* **extension → flexion** is a minimum of γ (dγ/dt crossing zero upwards);
* the three **freeze times** of T7, in the first protractor burst that ends after ``after_ms``
  and the retractor burst that follows it: the protractor's last spike ("end of protractor
  burst"), the retractor's first spike + ``delay_ms`` (20 ms, "just after retractor onset"),
  and the retractor's last spike ("end of retractor burst").
"""

from __future__ import annotations

import numpy as np

from . import observables as ob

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
