"""The outcome of :func:`stickjax.fit`: best values, spread across starts, loss history."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from stickjax.fit.param_paths import Subject
from stickjax.model.numerics import finite_or_none


@dataclasses.dataclass
class FitResult:
    """The outcome of :func:`fit`.

    Attributes:
        subject: model and commands with the best start's values.
        trained: the trained paths.
        best_start: index of the start with the lowest loss.
        values: per-path best values, shape ``(n_starts, *leaf_shape)``.
        best_loss: per-start best loss (NaN for a start that never produced a finite loss).
        loss_history: per step, the loss of every start (None where masked or not finite).
        failed: start index → reason, for starts that were masked.
        converged: per start, whether early stopping ended it.
        steps_run: optimiser steps taken.
        trials: labels of the target trials.
        provenance: path → ``fitted: <trials> ...`` for every trained value.
        wall_time_s: time of this call (a resumed fit counts only the resumed part).
    """

    subject: Subject
    trained: list[str]
    best_start: int
    values: dict[str, np.ndarray]
    best_loss: np.ndarray
    loss_history: list[list[float | None]]
    failed: dict[int, str]
    converged: np.ndarray
    steps_run: int
    trials: list[str]
    provenance: dict[str, str]
    wall_time_s: float

    @property
    def params(self) -> dict[str, Any]:
        """Best-start value of every trained path (scalars as floats)."""
        return {p: _jsonable(_squeeze_command(p, v[self.best_start])) for p, v in self.values.items()}

    def spread(self) -> dict[str, dict[str, Any]]:
        """Across the starts that did not fail: min, max and relative std of each value."""
        ok = [i for i in range(self.best_loss.size) if i not in self.failed]
        out = {}
        for p, v in self.values.items():
            v = v.reshape(v.shape[0]) if p.startswith("commands.") and v[0].size == 1 else v
            sel = v[ok] if ok else v[:0]
            out[p] = {
                "min": _jsonable(sel.min(axis=0)) if ok else None,
                "max": _jsonable(sel.max(axis=0)) if ok else None,
                "rel_std": _jsonable(sel.std(axis=0) / np.abs(sel.mean(axis=0))) if ok else None,
            }
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "params": self.params,
            "provenance": self.provenance,
            "trials": self.trials,
            "best_start": self.best_start,
            "best_loss": [finite_or_none(x) for x in self.best_loss],
            "spread_across_starts": self.spread(),
            "values_per_start": {
                p: _jsonable(v.reshape(v.shape[0], -1).squeeze(-1) if p.startswith("commands.") else v)
                for p, v in self.values.items()
            },
            "failed_starts": {str(k): v for k, v in self.failed.items()},
            "converged": self.converged.tolist(),
            "steps_run": self.steps_run,
            "loss_history": self.loss_history,
            "wall_time_s": self.wall_time_s,
        }


def _squeeze_command(path: str, x: np.ndarray) -> np.ndarray:
    """A constant command's value has shape (1,); report it as a scalar."""
    return np.asarray(x).reshape(()) if path.startswith("commands.") and np.size(x) == 1 else x


def _jsonable(x: np.ndarray) -> Any:
    x = np.asarray(x)
    return float(x) if x.ndim == 0 else x.tolist()


__all__ = ["FitResult"]
