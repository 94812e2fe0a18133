"""``SweepResult``: the table of a sweep, one row per sample (:func:`stickjax.fit.sweep.sweep`
makes it), and its CSV and NPZ files."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from stickjax.fit.sweep_samples import FAILURES


@dataclasses.dataclass
class SweepResult:
    """Per-sample inputs and metrics (one row per sample).

    Attributes:
        samples: path → values, shape ``(n, ...)``.
        metrics: ``period_ms`` (mean cycle of γ after the transient, NaN if it does not
            oscillate), ``flexion_time_fraction`` (share of the samples after the transient with γ̇ > 0, :func:`~stickjax.analysis.observables.flexion_time_fraction`), ``fti_min_deg``,
            ``fti_max_deg``, ``oscillating``, ``num_steps``, ``ok`` (solve succeeded and
            finite), ``failure`` (why not: an index into :data:`FAILURES`); for the leg also
            ``thc_min_deg``, ``thc_max_deg``, ``ctr_min_deg``, ``ctr_max_deg`` (the α and β
            ranges after the transient, :data:`LEG_METRICS`).
        n_devices: devices the chunks were split over (all processes'); ``n_processes``
            how many processes ran them; ``resumed_chunks`` how many chunks came from a
            chunk store instead of being run.
        wall_time_s: time of the whole sweep including compilation; ``compile_time_s`` is the
            first chunk's extra time (the first chunk traces and compiles).
        backend: how the chunks ran, ``"vmap"``, ``"kernel"``, ``"numba"`` or ``"cuda"`` (:class:`SweepOptions`).
        fallback: the stiff fallback's ``solver``, how many samples it ``tried`` and
            ``finished``, and its ``wall_time_s`` (included in ``wall_time_s``); how many
            failed samples it did not try because their vector field is not finite at the
            start (``not_tried_non_finite_start``: a NaN parameter, say); under ``long_retry`` the
            same for the last pass, the explicit solver at ``max_steps`` (a longer budget) on
            the samples the stiff solver did not finish either, on the sweep's own backend
            (``backend``: ``"numba"`` where the sweep ran there, else ``"vmap"``); ``None`` when the fallback was
            off. ``metrics["solver"]`` names the solver of each row's result.
    """

    samples: dict[str, np.ndarray]
    metrics: dict[str, np.ndarray]
    n_devices: int
    chunk_size: int
    wall_time_s: float
    compile_time_s: float
    n_processes: int = 1
    resumed_chunks: int = 0
    backend: str = "vmap"
    fallback: dict[str, Any] | None = None

    def solver_counts(self) -> dict[str, int]:
        """Finished samples per solver (the ``solver`` column where ``ok``)."""
        names, counts = np.unique(np.asarray(self.metrics["solver"])[self.metrics["ok"]], return_counts=True)
        return {str(k): int(c) for k, c in zip(names, counts)}

    @property
    def n(self) -> int:
        return int(self.metrics["ok"].size)

    @property
    def n_failed(self) -> int:
        return int(np.sum(~self.metrics["ok"]))

    def failure_counts(self) -> dict[str, int]:
        """Failed samples per reason (:data:`FAILURES`, without "none")."""
        codes = np.asarray(self.metrics["failure"])
        return {name: int(np.sum(codes == i)) for i, name in enumerate(FAILURES) if i}

    def columns(self) -> dict[str, np.ndarray]:
        """All columns of the table (multi-valued parameters split as ``path[i]``)."""
        cols: dict[str, np.ndarray] = {}
        for k, v in self.samples.items():
            v = np.asarray(v)
            if v.ndim == 1:
                cols[k] = v
            else:
                for i in range(v.reshape(v.shape[0], -1).shape[1]):
                    cols[f"{k}[{i}]"] = v.reshape(v.shape[0], -1)[:, i]
        cols.update({k: np.asarray(v) for k, v in self.metrics.items()})
        return cols

    def write_csv(self, path: str | Path) -> None:
        cols = self.columns()
        names = list(cols)
        lines = [",".join(names)]
        for i in range(self.n):
            row = []
            for k in names:
                x = cols[k][i]
                if cols[k].dtype.kind == "U":
                    row.append(str(x))
                elif cols[k].dtype == bool or np.issubdtype(cols[k].dtype, np.integer):
                    row.append(str(int(x)))
                else:
                    row.append(repr(float(x)))
            lines.append(",".join(row))
        Path(path).write_text("\n".join(lines) + "\n")

    def write_npz(self, path: str | Path) -> None:
        np.savez(path, **{k.replace("[", "_").replace("]", ""): v for k, v in self.columns().items()})


__all__ = ["SweepResult"]
