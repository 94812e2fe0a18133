"""Exact (reporting) metrics of a run over its steady part, as written to ``summary.json``."""

from __future__ import annotations

import numpy as np

from stickjax.analysis import observables as ob
from stickjax.model.numerics import finite_or_none
from stickjax.solve.trajectory import Trajectory


def fe_metrics(trajectory: Trajectory, transient_ms: float) -> dict[str, float | int | None]:
    """FTi gait metrics after ``transient_ms``.

    Keys: ``step_period_ms``, ``fti_flexion_fraction``, ``fti_min_deg`` / ``fti_max_deg`` (mean
    per-cycle extremes), ``fti_min_spread_deg`` / ``fti_max_spread_deg`` (max − min over
    cycles), ``n_cycles``, ``flexor_burst_onsets``, ``flexor_lead_ms`` (median time from the
    flexor MN's burst onset to the start of flexion; > 0 means the MN fires first) and
    ``flexion_after_flexor_mn_fraction`` (share of flexions preceded, within 150 ms, by a
    flexor burst onset). A value that cannot be measured (no cycles) is ``None``.
    """
    t = np.asarray(trajectory.ts_ms)
    keep = t >= transient_ms
    t = t[keep]
    gamma = np.asarray(trajectory.fti_deg)[keep]
    omega = np.asarray(trajectory.fti_velocity_deg_s)[keep]
    mins, maxs = ob.cycle_extrema_deg(t, gamma)
    onsets = ob.cycle_onsets_ms(t, gamma)
    bursts = ob.burst_onsets_ms(t, np.asarray(trajectory.flexor_mn_v_mv)[keep])
    flexions = ob.movement_onsets_ms(t, omega)
    # Only flexions whose preceding 150 ms lie in the window can be checked.
    flexions = flexions[flexions >= t[0] + 150.0]
    leads = []
    for tf in flexions:
        prior = bursts[(bursts <= tf) & (bursts >= tf - 150.0)]
        leads.append(tf - prior[-1] if prior.size else np.nan)
    leads = np.asarray(leads)
    return {
        "step_period_ms": finite_or_none(ob.step_period_ms(t, gamma)),
        "fti_flexion_fraction": finite_or_none(ob.flexion_fraction(t, gamma, omega)),
        "fti_min_deg": finite_or_none(np.mean(mins)) if mins.size else None,
        "fti_max_deg": finite_or_none(np.mean(maxs)) if maxs.size else None,
        "fti_min_spread_deg": finite_or_none(np.ptp(mins)) if mins.size else None,
        "fti_max_spread_deg": finite_or_none(np.ptp(maxs)) if maxs.size else None,
        "n_cycles": int(max(onsets.size - 1, 0)),
        "flexor_burst_onsets": int(bursts.size),
        "flexor_lead_ms": finite_or_none(np.nanmedian(leads)) if np.any(np.isfinite(leads)) else None,
        "flexion_after_flexor_mn_fraction": finite_or_none(np.mean(np.isfinite(leads))) if leads.size else None,
    }
