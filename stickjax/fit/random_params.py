"""Random parameter sets across the sampling ranges of every parameter of a system, for fault
campaigns and robustness sweeps (``studies/random_parameters.py``, ``tests/test_faults.py``).

Each parameter of the parameter file gets a sampling range around its value, by what it is:

* a potential (``*_mv``, not a slope): value ± 30 mV, uniform;
* an angle (``*_deg``, not a width): value ± 30°, uniform;
* a slope, width or any other non-zero value: value × [1/3, 3], log-uniform (the sign kept);
* a value that is zero (e.g. ``g_d_ns``): [0, 1] in its unit, uniform.

A share of the samples (``corner_fraction``) sits at corners: every parameter at one end of its
range (ends drawn at random). The ranges are a project choice for stress tests, not a prior.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import equinox as eqx
import numpy as np

MV_SPAN = 30.0  # mV either side of a potential
DEG_SPAN = 30.0  # degrees either side of an angle
FACTOR = 3.0  # × and ÷ for a scale


@dataclasses.dataclass(frozen=True)
class Range:
    """How one parameter (one element of it) is drawn: ``kind`` is "additive", "log" or
    "zero"; ``low``/``high`` are the range's ends in the parameter's unit."""

    kind: str
    low: float
    high: float

    def draw(self, u: np.ndarray) -> np.ndarray:
        """Values at uniform coordinates ``u`` in [0, 1] (0 = ``low``, 1 = ``high``)."""
        if self.kind == "log":
            sign = np.sign(self.low)
            return sign * np.exp(np.log(abs(self.low)) + u * (np.log(abs(self.high)) - np.log(abs(self.low))))
        return self.low + u * (self.high - self.low)


def parameter_leaves(model: eqx.Module, prefix: str = "") -> Iterator[tuple[str, np.ndarray]]:
    """Every parameter of ``model`` as ``(dotted path, value)``, in parameter-file order."""
    for f in dataclasses.fields(model):
        value = getattr(model, f.name)
        if isinstance(value, eqx.Module):
            yield from parameter_leaves(value, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", np.asarray(value, float)


def range_of(path: str, value: float) -> Range:
    """The sampling range of one parameter element (module docstring)."""
    name = path.rsplit(".", 1)[-1]
    scale_like = "slope" in name or name.endswith("_k_mv") or "width" in name
    if value == 0.0:
        return Range("zero", 0.0, 1.0)
    if name.endswith("_mv") and not scale_like:
        return Range("additive", value - MV_SPAN, value + MV_SPAN)
    if name.endswith("_deg") and not scale_like:
        return Range("additive", value - DEG_SPAN, value + DEG_SPAN)
    low, high = sorted((value / FACTOR, value * FACTOR), key=abs)
    return Range("log", low, high)


def sampling_ranges(model: eqx.Module) -> dict[str, list[Range]]:
    """Path → one :class:`Range` per element (a scalar parameter has one)."""
    return {p: [range_of(p, float(x)) for x in v.reshape(-1)] for p, v in parameter_leaves(model)}


def random_samples(
    model: eqx.Module, n: int, *, seed: int = 0, corner_fraction: float = 0.1
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``n`` random parameter sets: path → values ``(n, *shape)``, and path → the uniform
    coordinates they were drawn at (``(n, *shape)`` in [0, 1]; 0 or 1 at corners). The first
    ``round(corner_fraction · n)`` samples are corners."""
    if n < 1:
        raise ValueError(f"n must be ≥ 1, got {n}")
    rng = np.random.default_rng(seed)
    n_corner = int(round(corner_fraction * n))
    samples, coords = {}, {}
    for path, value in parameter_leaves(model):
        ranges = [range_of(path, float(x)) for x in value.reshape(-1)]
        u = rng.uniform(size=(n, len(ranges)))
        u[:n_corner] = rng.integers(0, 2, size=(n_corner, len(ranges)))
        vals = np.stack([r.draw(u[:, j]) for j, r in enumerate(ranges)], axis=1)
        samples[path] = vals.reshape((n, *value.shape))
        coords[path] = u.reshape((n, *value.shape))
    return samples, coords


def failure_by_region(coords: dict[str, np.ndarray], failed: np.ndarray, n_corner: int) -> dict[str, Any]:
    """Failure rates: overall, at the corners and inside, and per parameter element in the low
    and the high half of its range (sorted by the difference between the halves)."""
    failed = np.asarray(failed, bool)
    n = failed.size
    per = []
    for path, u in coords.items():
        flat = u.reshape(n, -1)
        for j in range(flat.shape[1]):
            name = path if flat.shape[1] == 1 else f"{path}[{j}]"
            low = flat[:, j] < 0.5
            rate_low = float(failed[low].mean()) if low.any() else None
            rate_high = float(failed[~low].mean()) if (~low).any() else None
            per.append({"parameter": name, "failure_rate_low_half": rate_low, "failure_rate_high_half": rate_high})
    per.sort(key=lambda r: -abs((r["failure_rate_high_half"] or 0.0) - (r["failure_rate_low_half"] or 0.0)))
    return {
        "n": n,
        "failure_rate": float(failed.mean()),
        "failure_rate_corners": float(failed[:n_corner].mean()) if n_corner else None,
        "failure_rate_interior": float(failed[n_corner:].mean()) if n_corner < n else None,
        "per_parameter": per,
    }


__all__ = ["Range", "failure_by_region", "parameter_leaves", "random_samples", "range_of", "sampling_ranges"]
