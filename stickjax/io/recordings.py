"""Recorded femur–tibia kinematics: loading and checking (step segmentation is in
:mod:`stickjax.analysis.steps`).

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

Missing values (empty cells or ``NaN``) follow one rule, :func:`fill_nan_gaps`: a run of at
most :data:`MAX_NAN_GAP` frames inside a column is filled by linear interpolation; a longer run,
or one at either end, raises :class:`DataError`.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from stickjax.io.errors import DataError

ENV_VAR = "STICKJAX_DATA"
DEFAULT_ROOT = Path(__file__).resolve().parents[3] / "shared" / "data"  # <repo>/../shared/data
DATASET = "carausius-durr"
LEGS = ("LF", "LM", "LH", "RF", "RM", "RH")
SAMPLE_RATE_HZ = 200.0


#: The longest run of missing frames (NaN) that is filled by interpolation (frames, 5 ms each).
MAX_NAN_GAP = 2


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


def read_columns(path: Path) -> tuple[list[str], list[list[str]]]:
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
    for i, row in enumerate(body):
        if row and len(row) != len(header):  # (an empty line in a one-column file is a missing value)
            cut = " (the file looks cut mid-row)" if i == len(body) - 1 and len(row) < len(header) else ""
            raise DataError(f"{path}: row {i + 2} has {len(row)} fields, the header has {len(header)}{cut}")
    return header, body


def column(path: Path, header: list[str], body: list[list[str]], name: str) -> np.ndarray:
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


def fill_nan_gaps(x: np.ndarray, path: str | os.PathLike, column_name: str, max_gap: int = MAX_NAN_GAP) -> np.ndarray:
    """The one missing-value rule of every recording loader.

    NaN runs of at most ``max_gap`` frames inside the column are filled by linear
    interpolation; a longer run, or any run at the start or the end, raises
    :class:`DataError` naming the file, the column and the rows.
    """
    start, run = _longest_nan_run(x)
    if not run:
        return x
    if run > max_gap or np.isnan(x[0]) or np.isnan(x[-1]):
        raise DataError(
            f"{path}: column '{column_name}' has a run of {run} NaN samples at rows {start + 2}–{start + run + 1} "
            f"(at most {max_gap} inside the trial can be interpolated)"
        )
    good = ~np.isnan(x)
    idx = np.arange(x.size)
    return np.interp(idx, idx[good], x[good])


def load_trial(
    trial: str | os.PathLike,
    leg: str = "LM",
    *,
    root: str | os.PathLike | None = None,
    sample_rate_hz: float = SAMPLE_RATE_HZ,
    max_nan_gap: int = MAX_NAN_GAP,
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
    header, body = read_columns(path)
    column_name = f"{leg}_FTi"
    fti = column(path, header, body, column_name)
    if fti.size < min_samples:
        raise DataError(f"{path}: column '{column_name}' has {fti.size} samples, need at least {min_samples}")
    if "time_s" in header:
        t_s = column(path, header, body, "time_s")
        dt = np.diff(t_s)
        expected = 1.0 / sample_rate_hz
        if np.any(~np.isfinite(dt)) or np.max(np.abs(dt - expected)) > 1e-3 * expected:
            raise DataError(
                f"{path}: column 'time_s' is not sampled at {sample_rate_hz:g} Hz "
                f"(spacing {np.nanmin(dt):.6g}–{np.nanmax(dt):.6g} s, expected {expected:.6g} s)"
            )
    fti = fill_nan_gaps(fti, path, column_name, max_nan_gap)
    if np.any((fti < 0.0) | (fti > 180.0)):
        i = int(np.argmax((fti < 0.0) | (fti > 180.0)))
        raise DataError(
            f"{path}: column '{column_name}', row {i + 2}: {fti[i]:g}° is outside the joint range [0°, 180°]"
        )

    sources = [str(path)]
    stance = None
    gait_path = path.with_name(f"{path.stem}_gait.csv")
    if gait_path.is_file():
        g_header, g_body = read_columns(gait_path)
        flags = column(gait_path, g_header, g_body, leg)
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


def synthetic_trial(
    t_ms: np.ndarray,
    gamma_deg: np.ndarray,
    *,
    name: str = "synthetic",
    leg: str = "model",
    noise_deg: float = 0.0,
    seed: int = 0,
    sample_rate_hz: float = SAMPLE_RATE_HZ,
    lowpass_hz: float | None = 20.0,
    stance: np.ndarray | None = None,
) -> RecordedTrial:
    """A model-generated stand-in for a recorded trial, labelled ``synthetic`` in every record
    that uses it.

    Mirrors the recording pipeline of the Dürr-lab data: resampled at ``sample_rate_hz``,
    Gaussian measurement noise of ``noise_deg``, then a zero-phase 4th-order Butterworth
    low-pass at ``lowpass_hz`` (the recordings were filtered at 20 Hz; None = unfiltered).
    ``stance``: flags on the samples ``t_ms`` (the leg's stance,
    :func:`stickjax.fit.heldout.model_stance`), taken at the nearest earlier sample. ``leg``
    is the leg the stand-in is for (its label is ``<name>:<leg> (synthetic)``), so that a fit
    with per-leg values gives each leg its own.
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
    flags = None
    if stance is not None:
        flags = np.asarray(stance, bool)[np.clip(np.searchsorted(t, ts + t[0], side="right") - 1, 0, t.size - 1)]
    return RecordedTrial(name, leg, ts, g, flags, float(sample_rate_hz), ("model-generated",), synthetic=True)


def load_trials(
    trials: Sequence[str], leg: str = "LM", root: str | os.PathLike | None = None, **kwargs
) -> list[RecordedTrial]:
    """:func:`load_trial` for several trials of one leg."""
    return [load_trial(t, leg, root=root, **kwargs) for t in trials]


__all__ = [
    "DataError",
    "MAX_NAN_GAP",
    "RecordedTrial",
    "column",
    "data_root",
    "fill_nan_gaps",
    "load_trial",
    "load_trials",
    "read_columns",
    "synthetic_trial",
    "trial_path",
]
