"""One recorded trial-leg, segmented and summarised once.

Every reader of a recording — the likelihood's targets and bootstrap scales
(:func:`stickjax.fit.likelihood.trial_likelihood_data`), the null prediction, the split-half
ceiling and the held-out metrics (:mod:`stickjax.fit.heldout`) — reads the same
:class:`TrialLegSummary`, built by :func:`summarize_trial_leg`. Before it, one held-out
evaluation segmented the same recording about eight times.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from stickjax.analysis.steps import GaitSummary, Steps, gait_phases, summarize_steps, trial_steps
from stickjax.io.recordings import RecordedTrial

#: The statistics the bootstrap draws, in this order (medians over the drawn steps).
STATISTICS = ("period_ms", "flexing_fraction", "fti_min_deg", "fti_max_deg")


def step_cycles(t_ms: np.ndarray, gamma_deg: np.ndarray, steps: Steps, n_bins: int) -> np.ndarray:
    """γ of each step resampled on ``n_bins`` phases (phase 0 = flexion onset), ``(n_steps, n_bins)``."""
    phase = np.arange(n_bins) / n_bins
    return np.stack([np.interp(a + phase * (b - a), t_ms, gamma_deg) for a, b in zip(steps.start_ms, steps.end_ms)])


def rise_aligned_cycle(cycle_deg: np.ndarray) -> np.ndarray:
    """Re-phase a periodic mean cycle so that phase 0 is its upward midpoint crossing (linear
    interpolation on the circle); raises ``ValueError`` if it has no crossing."""
    x = np.asarray(cycle_deg, float)
    n = x.size
    mid = 0.5 * (x.min() + x.max())
    nxt = np.roll(x, -1)
    idx = np.nonzero((x < mid) & (nxt >= mid))[0]
    if idx.size == 0:
        raise ValueError("the cycle has no upward midpoint crossing")
    i = idx[0]
    phase0 = (i + (mid - x[i]) / (nxt[i] - x[i])) / n
    grid = np.arange(n + 1) / n
    return np.interp((phase0 + np.arange(n) / n) % 1.0, grid, np.append(x, x[0]))


@dataclasses.dataclass(frozen=True)
class BootstrapScales:
    """The sampling error of a trial-leg's summaries: ``n_boot`` draws of its steps with
    replacement, each statistic recomputed per draw. Raw: no floors (the likelihood adds them).

    Attributes:
        scalars_sd: standard deviation of the :data:`STATISTICS` over the draws (their units).
        cycle_sd_deg: of each phase bin of the rise-aligned mean cycle (deg), ``(n_bins,)``.
        waveform_n_eff: independent bins of the cycle, ``n_bins² / ‖R‖²_F`` (R: the bins'
            correlation over the draws).
    """

    scalars_sd: np.ndarray
    cycle_sd_deg: np.ndarray
    waveform_n_eff: float


@dataclasses.dataclass(frozen=True, eq=False)
class TrialLegSummary:
    """A recorded trial-leg with its steps found once (:func:`summarize_trial_leg`).

    Attributes:
        trial: the recording.
        threshold_deg: the step segmentation's threshold (a flexion must raise γ this much).
        n_bins: phases of a cycle.
        steps: its steps (:func:`stickjax.analysis.steps.trial_steps`, with its stance flags).
        summary: their medians (:func:`stickjax.analysis.steps.summarize_steps`).
        cycles_deg: each step's γ on ``n_bins`` phases from its flexion onset, ``(n_steps, n_bins)``
            (empty without steps).
    """

    trial: RecordedTrial
    threshold_deg: float
    n_bins: int
    steps: Steps
    summary: GaitSummary
    cycles_deg: np.ndarray

    @property
    def label(self) -> str:
        return self.trial.label

    def matches(self, threshold_deg: float, n_bins: int) -> bool:
        """Whether this summary was made with these settings."""
        return self.threshold_deg == float(threshold_deg) and self.n_bins == int(n_bins)

    @functools.cached_property
    def gait_phases(self) -> dict[str, float] | None:
        """T10b's gait phases of the recording, ``None`` without stance flags."""
        return None if self.trial.stance is None else gait_phases(self.steps)

    @functools.cached_property
    def mean_cycle_deg(self) -> np.ndarray:
        """The rise-aligned mean cycle of all steps (deg, ``n_bins`` phases)."""
        return rise_aligned_cycle(self.cycles_deg.mean(axis=0))

    def mean_cycle_of(self, select: np.ndarray) -> np.ndarray:
        """The rise-aligned mean cycle of the selected steps (a boolean or index array)."""
        return rise_aligned_cycle(self.cycles_deg[select].mean(axis=0))

    @functools.cached_property
    def aligned_cycles_deg(self) -> np.ndarray:
        """Each step's cycle, rise-aligned on its own, ``(n_steps, n_bins)`` (the figures' band)."""
        return np.stack([rise_aligned_cycle(c) for c in self.cycles_deg])

    def statistics(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The :data:`STATISTICS` (medians) and the rise-aligned mean cycle of the steps ``idx``."""
        s = self.steps
        scalars = np.asarray(
            [
                np.median(s.period_ms[idx]),
                np.nanmedian(s.flexing_fraction[idx]),
                np.median(s.min_deg[idx]),
                np.median(s.max_deg[idx]),
            ]
        )
        return scalars, rise_aligned_cycle(self.cycles_deg[idx].mean(axis=0))

    def bootstrap(self, n_boot: int, seed: int) -> BootstrapScales:
        """:class:`BootstrapScales` of ``n_boot`` draws seeded by ``seed``, computed once per
        ``(n_boot, seed)``."""
        key = (int(n_boot), int(seed))
        cache = self.__dict__.setdefault("_bootstraps", {})
        if key not in cache:
            n = len(self.steps)
            rng = np.random.default_rng(seed)
            draws = [self.statistics(rng.integers(0, n, n)) for _ in range(n_boot)]
            cy = np.stack([d[1] for d in draws])
            with np.errstate(invalid="ignore", divide="ignore"):
                corr = np.nan_to_num(np.corrcoef(cy, rowvar=False))
            cache[key] = BootstrapScales(
                scalars_sd=np.std([d[0] for d in draws], axis=0, ddof=1),
                cycle_sd_deg=cy.std(axis=0, ddof=1),
                waveform_n_eff=self.n_bins**2 / float(np.sum(corr**2)),
            )
        return cache[key]


def summarize_trial_leg(trial: RecordedTrial, threshold_deg: float = 15.0, n_bins: int = 50) -> TrialLegSummary:
    """Segment a recorded trial-leg into steps and summarise it (:class:`TrialLegSummary`)."""
    steps = trial_steps(trial, threshold_deg=threshold_deg)
    cycles = step_cycles(trial.t_ms, trial.gamma_deg, steps, n_bins) if len(steps) else np.zeros((0, n_bins))
    return TrialLegSummary(trial, float(threshold_deg), int(n_bins), steps, summarize_steps(steps), cycles)


def as_summary(trial: RecordedTrial | TrialLegSummary, threshold_deg: float, n_bins: int) -> TrialLegSummary:
    """``trial`` as a summary made with these settings: itself where it is one already, else
    summarised (anew, from its recording, where a summary was made with other settings)."""
    if isinstance(trial, TrialLegSummary):
        return (
            trial if trial.matches(threshold_deg, n_bins) else summarize_trial_leg(trial.trial, threshold_deg, n_bins)
        )
    return summarize_trial_leg(trial, threshold_deg, n_bins)


__all__ = [
    "STATISTICS",
    "BootstrapScales",
    "TrialLegSummary",
    "as_summary",
    "rise_aligned_cycle",
    "step_cycles",
    "summarize_trial_leg",
]
