"""Recorded femur–tibia kinematics: loading, checking and step segmentation.

The recorded data (Dürr lab, *Carausius morosus* free walking; see the data README in the
data root) are **never copied into this repository**. They are read from a data root, chosen
in this order:

1. an explicit ``root=`` argument (the CLI's ``--data``, or a config's ``data.root``);
2. the ``STICKJAX_DATA`` environment variable;
3. ``../shared/data`` relative to the repository (:data:`DEFAULT_ROOT`).

File format (``carausius-durr/csv``): ``<trial>.csv`` holds one column per joint angle in
degrees (``LM_FTi`` = femur–tibia inner angle of the left middle leg, 180° = fully extended),
one row per frame at 200 Hz (row *i* at t = i/200 s). ``<trial>_gait.csv`` (flat trials only)
holds 0/1 stance flags per leg. The model's FTi angle is ``γ = 180° − <leg>_FTi`` (γ grows with
flexion), and time is in ms.

A *step* here is one FTi cycle from a flexion onset (a γ minimum) to the next
(:func:`segment_steps`). Cycles are found with a hysteresis (zig-zag) detector, so the small
wiggles of a real recording do not count as steps; where stance flags exist, each step also
carries its stance share and touchdown phase. :func:`stance_steps` cuts touchdown-to-touchdown
steps from the stance flags instead.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

ENV_VAR = "STICKJAX_DATA"
DEFAULT_ROOT = Path(__file__).resolve().parents[1].parent / "shared" / "data"
DATASET = "carausius-durr"
LEGS = ("LF", "LM", "LH", "RF", "RM", "RH")
SAMPLE_RATE_HZ = 200.0


class DataError(ValueError):
    """Recorded data are missing or malformed; the message names the file and the column."""


def data_root(root: str | os.PathLike | None = None) -> Path:
    """The data root: ``root`` if given, else ``$STICKJAX_DATA``, else :data:`DEFAULT_ROOT`."""
    if root is not None:
        return Path(root)
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else DEFAULT_ROOT


def trial_path(trial: str | os.PathLike, root: str | os.PathLike | None = None) -> Path:
    """Resolve a trial given as a CSV path or as a name such as ``Animal12_110415_00_32``.

    Names are looked up in ``<root>/carausius-durr/csv/<name>.csv``.
    """
    p = Path(trial)
    if p.suffix == ".csv" or p.parent != Path("."):
        return p
    return data_root(root) / DATASET / "csv" / f"{p.name}.csv"


@dataclasses.dataclass(frozen=True)
class RecordedTrial:
    """One leg's FTi angle in one recorded trial, in model conventions.

    Attributes:
        name: trial name (file stem), e.g. ``Animal12_110415_00_32``.
        leg: leg prefix (``LM`` = left middle leg).
        t_ms: sample times (ms), uniform at ``sample_rate_hz``.
        gamma_deg: model FTi angle γ = 180° − recorded inner angle (deg).
        stance: stance flags (1 = tarsus on the ground) or ``None`` when no gait file exists.
        source: the files read (paths as given), for the record.
        synthetic: True for model-generated stand-ins (see :func:`synthetic_trial`).
    """

    name: str
    leg: str
    t_ms: np.ndarray
    gamma_deg: np.ndarray
    stance: np.ndarray | None
    sample_rate_hz: float
    source: tuple[str, ...]
    synthetic: bool = False

    @property
    def dt_ms(self) -> float:
        return 1000.0 / self.sample_rate_hz

    @property
    def label(self) -> str:
        """``<trial>:<leg>``, plus ``(synthetic)`` for model-generated data."""
        return f"{self.name}:{self.leg}" + (" (synthetic)" if self.synthetic else "")

    @property
    def velocity_deg_s(self) -> np.ndarray:
        """dγ/dt (deg/s) by central differences."""
        return np.gradient(self.gamma_deg, self.t_ms) * 1000.0


def _read_columns(path: Path) -> tuple[list[str], list[list[str]]]:
    if not path.is_file():
        raise DataError(f"{path}: file not found (data root: set {ENV_VAR} or pass --data)")
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or not any(cell.strip() for cell in rows[0]):
        raise DataError(f"{path}: empty file (no header row)")
    header = [h.strip() for h in rows[0]]
    body = rows[1:]
    while body and not any(cell.strip() for cell in body[-1]):  # trailing blank lines only:
        body.pop()  # an empty cell inside the file is a missing value (NaN), not a blank line
    if not body:
        raise DataError(f"{path}: no data rows after the header")
    return header, body


def _column(path: Path, header: list[str], body: list[list[str]], name: str) -> np.ndarray:
    if name not in header:
        raise DataError(f"{path}: missing column '{name}' (columns: {', '.join(header)})")
    j = header.index(name)
    out = np.empty(len(body))
    for i, row in enumerate(body):
        cell = row[j].strip() if j < len(row) else ""
        try:
            out[i] = float(cell) if cell not in ("", "NaN", "nan") else math.nan
        except ValueError:
            raise DataError(f"{path}: column '{name}', row {i + 2}: not a number: {cell!r}") from None
    return out


def _longest_nan_run(x: np.ndarray) -> tuple[int, int]:
    """(start index, length) of the longest run of NaNs; (0, 0) when there is none."""
    bad = np.concatenate([[0], np.isnan(x).astype(int), [0]])
    edges = np.diff(bad)
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    if starts.size == 0:
        return 0, 0
    k = int(np.argmax(ends - starts))
    return int(starts[k]), int(ends[k] - starts[k])


def load_trial(
    trial: str | os.PathLike,
    leg: str = "LM",
    *,
    root: str | os.PathLike | None = None,
    sample_rate_hz: float = SAMPLE_RATE_HZ,
    max_nan_gap: int = 2,
    min_samples: int = 200,
) -> RecordedTrial:
    """Load one leg's FTi angle (and stance flags, when the gait file exists) from a trial.

    Args:
        trial: a CSV path or a trial name (see :func:`trial_path`).
        leg: one of ``LF, LM, LH, RF, RM, RH``.
        root: data root (default: ``$STICKJAX_DATA`` or ``../shared/data``).
        sample_rate_hz: the recording's frame rate. If the file has a ``time_s`` column its
            spacing must match this rate.
        max_nan_gap: NaN runs up to this many frames are filled by linear interpolation; a
            longer run raises :class:`DataError` (the recording has a hole).
        min_samples: fewer frames than this raise :class:`DataError`.

    Raises:
        DataError: missing file, empty file, missing or non-numeric column, a long NaN run,
            angles outside [0°, 180°], a wrong sampling interval, or a gait file whose length or
            values do not match.
    """
    if leg not in LEGS:
        raise DataError(f"unknown leg '{leg}' (expected one of {', '.join(LEGS)})")
    if not sample_rate_hz > 0:
        raise DataError(f"sample_rate_hz must be > 0, got {sample_rate_hz}")
    path = trial_path(trial, root)
    header, body = _read_columns(path)
    column = f"{leg}_FTi"
    fti = _column(path, header, body, column)
    if fti.size < min_samples:
        raise DataError(f"{path}: column '{column}' has {fti.size} samples, need at least {min_samples}")
    if "time_s" in header:
        t_s = _column(path, header, body, "time_s")
        dt = np.diff(t_s)
        expected = 1.0 / sample_rate_hz
        if np.any(~np.isfinite(dt)) or np.max(np.abs(dt - expected)) > 1e-3 * expected:
            raise DataError(
                f"{path}: column 'time_s' is not sampled at {sample_rate_hz:g} Hz "
                f"(spacing {np.nanmin(dt):.6g}–{np.nanmax(dt):.6g} s, expected {expected:.6g} s)"
            )
    start, run = _longest_nan_run(fti)
    if run > max_nan_gap or (run and (start == 0 or start + run == fti.size)):
        raise DataError(
            f"{path}: column '{column}' has a run of {run} NaN samples at rows {start + 2}–{start + run + 1} "
            f"(at most {max_nan_gap} inside the trial can be interpolated)"
        )
    if run:
        good = ~np.isnan(fti)
        idx = np.arange(fti.size)
        fti = np.interp(idx, idx[good], fti[good])
    if np.any((fti < 0.0) | (fti > 180.0)):
        i = int(np.argmax((fti < 0.0) | (fti > 180.0)))
        raise DataError(f"{path}: column '{column}', row {i + 2}: {fti[i]:g}° is outside the joint range [0°, 180°]")

    sources = [str(path)]
    stance = None
    gait_path = path.with_name(f"{path.stem}_gait.csv")
    if gait_path.is_file():
        g_header, g_body = _read_columns(gait_path)
        flags = _column(gait_path, g_header, g_body, leg)
        if flags.size != fti.size:
            raise DataError(f"{gait_path}: column '{leg}' has {flags.size} rows but {path.name} has {fti.size}")
        if np.any(~np.isin(flags, (0.0, 1.0))):
            i = int(np.argmax(~np.isin(flags, (0.0, 1.0))))
            raise DataError(f"{gait_path}: column '{leg}', row {i + 2}: stance flag must be 0 or 1, got {flags[i]:g}")
        stance = flags.astype(bool)
        sources.append(str(gait_path))

    t_ms = np.arange(fti.size) * (1000.0 / sample_rate_hz)
    return RecordedTrial(
        name=path.stem,
        leg=leg,
        t_ms=t_ms,
        gamma_deg=180.0 - fti,
        stance=stance,
        sample_rate_hz=float(sample_rate_hz),
        source=tuple(sources),
    )


# ---------------------------------------------------------------------------------------------
# Step segmentation and exact gait metrics (shared by recorded and simulated traces).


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
    :func:`stickjax.observables.flexion_fraction`, as the paper does.) ``stance_fraction`` and ``touchdown_phase`` (phase of the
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
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in dataclasses.asdict(self).items()
        }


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


def synthetic_trial(
    t_ms: np.ndarray,
    gamma_deg: np.ndarray,
    *,
    name: str = "synthetic",
    noise_deg: float = 0.0,
    seed: int = 0,
    sample_rate_hz: float = SAMPLE_RATE_HZ,
    lowpass_hz: float | None = 20.0,
) -> RecordedTrial:
    """A model-generated stand-in for a recorded trial, labelled ``synthetic`` in every record
    that uses it.

    Mirrors the recording pipeline of the Dürr-lab data: resampled at ``sample_rate_hz``,
    Gaussian measurement noise of ``noise_deg``, then a zero-phase 4th-order Butterworth
    low-pass at ``lowpass_hz`` (the recordings were filtered at 20 Hz; None = unfiltered).
    """
    t = np.asarray(t_ms, float)
    dt = 1000.0 / sample_rate_hz
    ts = np.arange(t[0], t[-1] + 1e-9, dt) - t[0]
    g = np.interp(ts + t[0], t, np.asarray(gamma_deg, float))
    if noise_deg > 0:
        g = g + np.random.default_rng(seed).normal(0.0, noise_deg, g.shape)
    if lowpass_hz is not None:
        from scipy.signal import butter, filtfilt

        b, a = butter(4, lowpass_hz / (0.5 * sample_rate_hz), output="ba")  # type: ignore[misc]
        g = filtfilt(b, a, g)
    return RecordedTrial(name, "model", ts, g, None, float(sample_rate_hz), ("model-generated",), synthetic=True)


def load_trials(
    trials: Sequence[str], leg: str = "LM", root: str | os.PathLike | None = None, **kwargs
) -> list[RecordedTrial]:
    """:func:`load_trial` for several trials of one leg."""
    return [load_trial(t, leg, root=root, **kwargs) for t in trials]


__all__ = [
    "DataError",
    "GaitSummary",
    "RecordedTrial",
    "Steps",
    "data_root",
    "load_trial",
    "load_trials",
    "phase_average",
    "segment_steps",
    "stance_steps",
    "summarize_steps",
    "synthetic_trial",
    "trial_path",
    "trial_steps",
    "turning_points",
]
