"""Step segmentation and exact gait summaries, shared by recorded and simulated traces.

A *step* here is one FTi cycle from a flexion onset (a γ minimum) to the next
(:func:`segment_steps`). Cycles are found with a hysteresis (zig-zag) detector, so the small
wiggles of a real recording do not count as steps; where stance flags exist, each step also
carries its stance share and touchdown phase. :func:`stance_steps` cuts touchdown-to-touchdown
steps from the stance flags instead.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from stickjax.io.errors import DataError
from stickjax.io.recordings import RecordedTrial
from stickjax.model.numerics import finite_or_none


def turning_points(x: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Alternating extrema of ``x`` that differ by at least ``threshold`` (a zig-zag filter).

    Returns ``(indices, kinds)`` with kind −1 for a minimum and +1 for a maximum. Wiggles smaller
    than ``threshold`` never create a turning point, which makes step detection robust to the
    noise and small corrections of real recordings. Extrema at the ends of the trace are not
    reported (the signal beyond them is unknown).
    """
    x = np.asarray(x, float)
    idx: list[int] = []
    kinds: list[int] = []
    direction, lo_i, hi_i, cand = 0, 0, 0, 0
    for i in range(1, x.size):
        if direction == 0:  # no turning point yet: wait for the first move of `threshold`
            hi_i = i if x[i] > x[hi_i] else hi_i
            lo_i = i if x[i] < x[lo_i] else lo_i
            if x[hi_i] - x[lo_i] >= threshold:
                first, direction, cand = (lo_i, 1, hi_i) if lo_i < hi_i else (hi_i, -1, lo_i)
                idx.append(first)
                kinds.append(-direction)
        elif direction == 1:  # rising: `cand` is the running maximum
            if x[i] > x[cand]:
                cand = i
            elif x[cand] - x[i] >= threshold:
                idx.append(cand)
                kinds.append(1)
                direction, cand = -1, i
        else:  # falling: `cand` is the running minimum
            if x[i] < x[cand]:
                cand = i
            elif x[i] - x[cand] >= threshold:
                idx.append(cand)
                kinds.append(-1)
                direction, cand = 1, i
    # The first extremum is only the running min/max since the trace began (the trace may start
    # mid-movement), so it is not a turning point of the signal: drop it.
    return np.asarray(idx[1:], int), np.asarray(kinds[1:], int)


@dataclasses.dataclass(frozen=True)
class Steps:
    """FTi cycles of a trace, each from a flexion onset (γ minimum) to the next.

    Arrays have one entry per step. ``flexing_fraction`` (target T10) is the time the joint
    flexes (dγ/dt > ``hold_speed_deg_s``) over the time it moves at all (|dγ/dt| above the
    dead band): holds — the model's slow creep at a spring equilibrium, a recording's noise —
    count for neither phase. (The FE targets T3/T4 use the plain share of dγ/dt > 0,
    :func:`stickjax.analysis.observables.flexion_fraction`, as the paper does.) ``stance_fraction`` and ``touchdown_phase`` (phase of the
    first touchdown after the flexion onset, in [0, 1)) are NaN without stance flags.
    """

    start_ms: np.ndarray
    end_ms: np.ndarray
    peak_ms: np.ndarray  # end of flexion (γ maximum)
    min_deg: np.ndarray
    max_deg: np.ndarray
    flexing_fraction: np.ndarray  # flexing time / (flexing + extending time), holds excluded
    stance_fraction: np.ndarray
    touchdown_phase: np.ndarray

    @property
    def period_ms(self) -> np.ndarray:
        return self.end_ms - self.start_ms

    @property
    def peak_phase(self) -> np.ndarray:
        """Phase of the γ maximum (end of the main flexion) in each step."""
        return (self.peak_ms - self.start_ms) / self.period_ms

    def __len__(self) -> int:
        return int(self.start_ms.size)


def _smooth_derivative(t_ms: np.ndarray, x: np.ndarray, window_ms: float) -> np.ndarray:
    """dx/dt (per ms) by a Savitzky–Golay quadratic over ``window_ms`` (uniform samples)."""
    dt = float(t_ms[1] - t_ms[0]) if t_ms.size > 1 else 1.0
    n = int(round(window_ms / dt)) // 2 * 2 + 1
    if n < 5 or x.size < n:
        return np.gradient(x, t_ms)
    from scipy.signal import savgol_filter

    return savgol_filter(x, n, 2, deriv=1, delta=dt, mode="interp")


def _share_above(v: np.ndarray, level: float) -> np.ndarray:
    """For each interval between samples, the share of it in which the linearly interpolated
    ``v`` exceeds ``level``; shape ``(len(v) - 1,)``."""
    v0, v1 = v[:-1] - level, v[1:] - level
    both = (v0 > 0) & (v1 > 0)
    mixed = (v0 > 0) != (v1 > 0)
    share = np.where(mixed, np.maximum(v0, v1) / np.where(mixed, np.abs(v1 - v0), 1.0), 0.0)
    return np.where(both, 1.0, share)


def segment_steps(
    t_ms: np.ndarray,
    gamma_deg: np.ndarray,
    stance: np.ndarray | None = None,
    *,
    threshold_deg: float = 15.0,
    min_period_ms: float = 150.0,
    hold_speed_deg_s: float = 10.0,
    velocity_window_ms: float = 40.0,
) -> Steps:
    """Split a γ trace into flexion-onset-to-flexion-onset cycles.

    Args:
        threshold_deg: the hysteresis of :func:`turning_points`; a flexion must raise γ by at
            least this much to count.
        min_period_ms: shorter cycles (detector artefacts) are dropped.
        hold_speed_deg_s: dead band of the flexing fraction: slower movement counts as holding.
        velocity_window_ms: dγ/dt is a local quadratic (Savitzky–Golay) fit over this window,
            so measurement noise does not flip the sign of slow movements.
        stance: optional stance flags on the same samples.
    """
    t, x = np.asarray(t_ms, float), np.asarray(gamma_deg, float)
    idx, kinds = turning_points(x, threshold_deg)
    return _steps_between(t, x, idx[kinds == -1], stance, min_period_ms, hold_speed_deg_s, velocity_window_ms)


def stance_steps(
    t_ms: np.ndarray,
    gamma_deg: np.ndarray,
    stance: np.ndarray,
    *,
    min_period_ms: float = 150.0,
    hold_speed_deg_s: float = 10.0,
    velocity_window_ms: float = 40.0,
) -> Steps:
    """Split a trace into touchdown-to-touchdown steps by its stance flags (1 = stance).

    The fields mean what they mean in :func:`segment_steps`, except that a step starts at a
    touchdown (``touchdown_phase`` is 0) and ``min_deg`` is the step's lowest γ.
    """
    t, x = np.asarray(t_ms, float), np.asarray(gamma_deg, float)
    s = np.asarray(stance, bool)
    if s.shape != x.shape:
        raise DataError(f"stance flags have shape {s.shape}, the angle {x.shape}")
    touchdowns = np.nonzero(s[1:] & ~s[:-1])[0] + 1
    return _steps_between(t, x, touchdowns, s, min_period_ms, hold_speed_deg_s, velocity_window_ms, onset_is_min=False)


def _steps_between(
    t, x, bounds, stance, min_period_ms, hold_speed_deg_s, velocity_window_ms, onset_is_min: bool = True
) -> Steps:
    """Per-step fields between consecutive sample indices ``bounds`` (``onset_is_min``: each
    step starts at its γ minimum, the flexion onset)."""
    speed = _smooth_derivative(t, x, velocity_window_ms) * 1000.0  # deg/s
    # Share of each sample interval spent flexing / extending (velocity interpolated linearly,
    # so the result does not depend on where the 200 Hz samples happen to fall).
    flexing = _share_above(speed, hold_speed_deg_s)
    extending = _share_above(-speed, hold_speed_deg_s)
    fields: dict[str, list[float]] = {k: [] for k in ("start", "end", "peak", "lo", "hi", "rise", "stance", "td")}
    if stance is not None:
        stance = np.asarray(stance, bool)
        touchdowns = np.nonzero(stance[1:] & ~stance[:-1])[0] + 1  # first stance sample
    for a, b in zip(bounds[:-1], bounds[1:]):
        if t[b] - t[a] < min_period_ms:
            continue
        seg = slice(a, b)
        peak = a + int(np.argmax(x[seg]))
        fields["start"].append(t[a])
        fields["end"].append(t[b])
        fields["peak"].append(t[peak])
        fields["lo"].append(float(x[a] if onset_is_min else np.min(x[seg])))
        fields["hi"].append(x[peak])
        n_flex, n_ext = np.sum(flexing[a:b]), np.sum(extending[a:b])
        fields["rise"].append(float(n_flex / (n_flex + n_ext)) if n_flex + n_ext else math.nan)
        if stance is not None:
            fields["stance"].append(float(np.mean(stance[a:b])))
            touch = touchdowns[(touchdowns >= a) & (touchdowns < b)]
            fields["td"].append((t[touch[0]] - t[a]) / (t[b] - t[a]) if touch.size else math.nan)
        else:
            fields["stance"].append(math.nan)
            fields["td"].append(math.nan)
    f = {k: np.asarray(v, float) for k, v in fields.items()}
    return Steps(f["start"], f["end"], f["peak"], f["lo"], f["hi"], f["rise"], f["stance"], f["td"])


@dataclasses.dataclass(frozen=True)
class GaitSummary:
    """Medians over the steps of a trace (robust to the odd irregular step of a recording)."""

    n_steps: int
    period_ms: float
    flexing_fraction: float
    fti_min_deg: float
    fti_max_deg: float
    period_iqr_ms: float
    fti_min_iqr_deg: float
    fti_max_iqr_deg: float
    stance_fraction: float

    def as_dict(self) -> dict[str, float | int | None]:
        return {k: (finite_or_none(v) if isinstance(v, float) else v) for k, v in dataclasses.asdict(self).items()}


def _iqr(x: np.ndarray) -> float:
    return float(np.subtract(*np.percentile(x, [75, 25]))) if x.size else math.nan


def summarize_steps(steps: Steps) -> GaitSummary:
    """Median period, flexing fraction and per-step γ range, with interquartile ranges."""
    med = (lambda x: float(np.median(x))) if len(steps) else (lambda x: math.nan)
    stance = steps.stance_fraction[np.isfinite(steps.stance_fraction)]
    return GaitSummary(
        n_steps=len(steps),
        period_ms=med(steps.period_ms),
        flexing_fraction=float(np.nanmedian(steps.flexing_fraction)) if len(steps) else math.nan,
        fti_min_deg=med(steps.min_deg),
        fti_max_deg=med(steps.max_deg),
        period_iqr_ms=_iqr(steps.period_ms),
        fti_min_iqr_deg=_iqr(steps.min_deg),
        fti_max_iqr_deg=_iqr(steps.max_deg),
        stance_fraction=float(np.median(stance)) if stance.size else math.nan,
    )


def concat_steps(parts: list[Steps]) -> Steps:
    """The steps of several traces as one :class:`Steps` (for pooled summaries)."""
    return Steps(*[np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(Steps)])


def circular_mean_phase(phases: np.ndarray) -> float:
    """Mean of phases in cycles (``[0, 1)``, wrapping at 1), NaN where there is none."""
    p = np.asarray(phases, float)
    p = p[np.isfinite(p)]
    if not p.size:
        return math.nan
    z = np.mean(np.exp(2j * np.pi * p))
    return float(np.angle(z) / (2 * np.pi) % 1.0)


def phase_difference(a: float, b: float) -> float:
    """``|a − b|`` on the circle of phases (cycles, at most 0.5)."""
    d = abs(a - b) % 1.0
    return min(d, 1.0 - d)


def gait_phases(steps: Steps) -> dict[str, float]:
    """Target T10b's gait phases of a trace with stance flags (NaN without them).

    In the step cycle that starts at touchdown (touchdown = 0):

    * ``flexion_onset_phase``: where the FTi starts to flex (the γ minimum that starts each
      :class:`Steps` cycle), the circular mean over the steps;
    * ``extension_onset_phase``: where it starts to extend (the γ maximum);
    * ``duty_factor``: the share of the cycle in stance, the median over the steps.

    ``touchdown_phase`` is where touchdown falls in a flexion-onset cycle, so flexion onset
    falls at ``−touchdown_phase`` in a touchdown cycle, and extension onset at
    ``peak_phase − touchdown_phase``.
    """
    td = steps.touchdown_phase
    duty = steps.stance_fraction[np.isfinite(steps.stance_fraction)]
    return {
        "flexion_onset_phase": circular_mean_phase((-td) % 1.0),
        "extension_onset_phase": circular_mean_phase((steps.peak_phase - td) % 1.0),
        "duty_factor": float(np.median(duty)) if duty.size else math.nan,
        "n_steps_with_touchdown": int(np.sum(np.isfinite(td))),
    }


def trial_steps(trial: RecordedTrial, **kwargs) -> Steps:
    """:func:`segment_steps` of a recorded trial (with its stance flags)."""
    return segment_steps(trial.t_ms, trial.gamma_deg, trial.stance, **kwargs)


def phase_average(
    t_ms: np.ndarray, gamma_deg: np.ndarray, steps: Steps, n_bins: int = 50
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """γ resampled on ``n_bins`` phases of each step (phase 0 = flexion onset).

    Returns ``(phase, mean_deg, std_deg)`` over the steps; raises :class:`DataError` when
    there is no step.
    """
    if len(steps) == 0:
        raise DataError("no complete step to phase-average")
    phase = np.arange(n_bins) / n_bins
    cycles = np.stack([np.interp(a + phase * (b - a), t_ms, gamma_deg) for a, b in zip(steps.start_ms, steps.end_ms)])
    return phase, cycles.mean(axis=0), cycles.std(axis=0)


__all__ = [
    "GaitSummary",
    "Steps",
    "circular_mean_phase",
    "concat_steps",
    "gait_phases",
    "phase_difference",
    "phase_average",
    "segment_steps",
    "stance_steps",
    "summarize_steps",
    "trial_steps",
    "turning_points",
]
