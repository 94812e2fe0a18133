"""``sweep``: many parameter sets of one system under ``vmap``, sharded over all local devices.

Every sample sets some leaves of ``(model, commands)`` (dotted paths, see
:mod:`stickjax.fit.param_paths`). Samples run in chunks of ``chunk_size``; each chunk is split over the
devices of a one-axis mesh with :func:`jax.shard_map` (each device runs its share as one
``vmap``-ed solve), so the memory in use is bounded by the chunk, whatever the sweep's size.
Only per-sample scalars leave the devices: the gait metrics are reduced on the device.

A sample whose solve fails or whose state stops being finite is kept in the table with
``ok = False`` and NaN metrics, and counted in :attr:`SweepResult.n_failed`.

Several hosts: start every process with :func:`jax.distributed.initialize` (coordinator
address, process count and id), pass ``devices=jax.devices()`` (all hosts' devices) so the mesh
spans the hosts, and give each process the same sample table. Each process feeds and computes
the chunk rows of its own devices, and the metrics are gathered on every process with
:func:`jax.experimental.multihost_utils.process_allgather` (let only process 0 write files).
That path is written but untested here (the project has one host); the single-host path is
tested on 1 and 4 (forced CPU) devices.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P
from pydantic import Field
from pydantic.dataclasses import dataclass

from stickjax.analysis.observables import crossing_period_ms
from stickjax.fit.param_paths import Subject, get_values, set_values
from stickjax.solve.settings import STRICT, RunSettings

METRICS = (
    "period_ms",
    "flexion_fraction",
    "fti_min_deg",
    "fti_max_deg",
    "oscillating",
    "num_steps",
    "ok",
    "failure",
)
LANES = 8  # samples per device are padded to a multiple of this (the widest float64 vector)
FAILURES = ("none", "step budget", "non-finite state", "solver failure")  # the ``failure`` codes


def failure_code(result_code: jax.Array, finite: jax.Array) -> jax.Array:
    """Why a run failed, as an index into :data:`FAILURES`: 0 it did not; 1 the step budget
    (``max_steps``) ran out; 2 the solver finished but a state is not finite; 3 any other solver
    failure (e.g. a step size that underflowed at a non-finite vector field)."""
    budget = result_code == dfx.RESULTS.max_steps_reached._value
    success = result_code == dfx.RESULTS.successful._value
    return jnp.where(success, jnp.where(finite, 0, 2), jnp.where(budget, 1, 3)).astype(jnp.int32)


@dataclass(frozen=True, config=STRICT)
class SweepOptions:
    """Settings of :func:`sweep`: the run of every sample (``run``), how many samples one
    compiled chunk holds, and the γ range below which a sample counts as not oscillating."""

    run: RunSettings = RunSettings()
    chunk_size: Annotated[int, Field(ge=1)] = 64
    min_amplitude_deg: Annotated[float, Field(gt=0)] = 5.0


def grid(axes: Mapping[str, Sequence[float]]) -> dict[str, np.ndarray]:
    """The Cartesian product of ``axes`` (path → values) as flat sample columns, first axis
    slowest (``np.meshgrid(..., indexing="ij")`` order)."""
    if not axes:
        raise ValueError("a grid needs at least one axis")
    for k, v in axes.items():
        if len(v) == 0:
            raise ValueError(f"grid axis '{k}' is empty")
    combos = np.asarray(list(itertools.product(*[np.asarray(v, float) for v in axes.values()])))
    return {k: combos[:, i] for i, k in enumerate(axes)}


@dataclasses.dataclass
class SweepResult:
    """Per-sample inputs and metrics (one row per sample).

    Attributes:
        samples: path → values, shape ``(n, ...)``.
        metrics: ``period_ms`` (mean cycle of γ after the transient, NaN if it does not
            oscillate), ``flexion_fraction`` (share of samples with γ̇ > 0), ``fti_min_deg``,
            ``fti_max_deg``, ``oscillating``, ``num_steps``, ``ok`` (solve succeeded and
            finite), ``failure`` (why not: an index into :data:`FAILURES`).
        n_devices: devices the chunks were split over.
        wall_time_s: time of the whole sweep including compilation; ``compile_time_s`` is the
            first chunk's extra time (the first chunk traces and compiles).
    """

    samples: dict[str, np.ndarray]
    metrics: dict[str, np.ndarray]
    n_devices: int
    chunk_size: int
    wall_time_s: float
    compile_time_s: float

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
                row.append(
                    str(int(x)) if cols[k].dtype == bool or np.issubdtype(cols[k].dtype, np.integer) else repr(float(x))
                )
            lines.append(",".join(row))
        Path(path).write_text("\n".join(lines) + "\n")

    def write_npz(self, path: str | Path) -> None:
        np.savez(path, **{k.replace("[", "_").replace("]", ""): v for k, v in self.columns().items()})


def _gait_scalars(ts_ms, gamma_deg, omega_deg_s, transient_ms: float, min_amplitude_deg: float):
    """On-device exact metrics of one run: the definitions of
    :func:`stickjax.analysis.observables.step_period_ms` and :func:`~stickjax.analysis.observables.flexion_fraction`
    (the latter over the whole window rather than whole cycles)."""
    keep = ts_ms >= transient_ms
    lo = jnp.min(jnp.where(keep, gamma_deg, jnp.inf))
    hi = jnp.max(jnp.where(keep, gamma_deg, -jnp.inf))
    period = crossing_period_ms(ts_ms, gamma_deg, keep.astype(gamma_deg.dtype), min_amplitude_deg)
    oscillating = jnp.isfinite(period)
    flex = jnp.sum(keep & (omega_deg_s > 0)) / jnp.sum(keep)
    return period, jnp.where(oscillating, flex, jnp.nan), lo, hi, oscillating


def _one_sample(values: dict[str, jax.Array], subject: Subject, options: SweepOptions) -> dict[str, jax.Array]:
    """Simulate one sample and reduce it to the sweep's metrics (on the device)."""
    traj = set_values(subject, values).run(options.run)
    fe = traj.ys.fe if hasattr(traj.ys, "fe") else traj.ys  # the leg's FE system, or the FE system
    period, flex, lo, hi, osc = _gait_scalars(
        traj.ts_ms,
        jnp.rad2deg(fe.gamma_rad),
        jnp.rad2deg(fe.omega_rad_s),
        options.run.transient_ms,
        options.min_amplitude_deg,
    )
    ok = traj.ok
    nan = jnp.nan
    return {
        "period_ms": jnp.where(ok, period, nan),
        "flexion_fraction": jnp.where(ok, flex, nan),
        "fti_min_deg": jnp.where(ok, lo, nan),
        "fti_max_deg": jnp.where(ok, hi, nan),
        "oscillating": ok & osc,
        "num_steps": traj.num_steps,
        "ok": ok,
        "failure": failure_code(traj.result_code, traj.finite),
    }


@dataclasses.dataclass(frozen=True)
class _ChunkStatic:
    """What fixes the compiled chunk (hashable: a later sweep with the same settings, mesh and
    chunk shape reuses the compiled program)."""

    options: SweepOptions
    mesh: jax.sharding.Mesh


@eqx.filter_jit
def _run_chunk(batch: dict[str, jax.Array], subject: Subject, static: _ChunkStatic) -> dict[str, jax.Array]:
    """One chunk: rows split over the mesh's devices, each device a vmapped solve; the base
    system is replicated."""

    def per_device(rows, subj):
        return jax.vmap(lambda v: _one_sample(v, subj, static.options))(rows)

    return jax.shard_map(
        per_device, mesh=static.mesh, in_specs=(P("batch"), P()), out_specs=P("batch"), check_vma=False
    )(batch, subject)


def sweep(
    model: eqx.Module,
    commands: eqx.Module,
    samples: Mapping[str, Any],
    *,
    options: SweepOptions | None = None,
    devices: Sequence[Any] | None = None,
    progress: bool = True,
) -> SweepResult:
    """Run every sample (path → values with a leading sample axis) and reduce gait metrics.

    Args:
        model, commands: the base system (the FE system, or the three-joint leg with
            ``LegCommands``, whose metrics are those of its FTi joint); each sample replaces
            the leaves at its paths.
        samples: e.g. :func:`grid` output, or any columns of equal length.
        options: :class:`SweepOptions`.
        devices: devices to shard over (default ``jax.local_devices()``); ``chunk_size`` is
            rounded up to a multiple of :data:`LANES` × their number (padded rows repeat the
            last sample and are dropped), so that no result depends on the chunk size.
        progress: tqdm bar over chunks.

    Raises:
        ValueError: empty or ragged samples, unknown paths.
    """
    options = options or SweepOptions()
    if not samples:
        raise ValueError("sweep needs at least one parameter column")
    subject = Subject(model, commands)
    base = get_values(subject, list(samples))  # also checks the paths
    cols = {}
    for k, v in samples.items():
        v = np.asarray(v, float)
        want = base[k].shape
        if v.shape[1:] != want and not (v.ndim == 1 and want == (1,)):
            raise ValueError(f"sample column '{k}' has shape {v.shape}, expected (n, {', '.join(map(str, want))})")
        cols[k] = v
    lengths = {v.shape[0] for v in cols.values()}
    if len(lengths) != 1 or 0 in lengths:
        raise ValueError(f"sample columns must be non-empty and of equal length, got {sorted(lengths)}")
    n = lengths.pop()

    devs = list(devices) if devices is not None else jax.local_devices()
    n_dev = len(devs)
    # Whole vector widths per device: a lane's arithmetic then never depends on where it sits in
    # the batch (XLA's CPU code treats a partial vector differently and rounds differently), so
    # the result does not depend on the chunk size.
    unit = n_dev * LANES
    chunk = int(math.ceil(options.chunk_size / unit) * unit)
    chunk = min(chunk, int(math.ceil(n / unit) * unit))
    mesh = jax.sharding.Mesh(np.asarray(devs), ("batch",))

    static = _ChunkStatic(options, mesh)
    sharding = jax.sharding.NamedSharding(mesh, P("batch"))

    out: dict[str, list[np.ndarray]] = {k: [] for k in METRICS}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=f"sweep ({n_dev} device{'s' * (n_dev > 1)})", unit="sim")
    t0 = time.perf_counter()
    first_chunk_s = 0.0
    chunk_times = []
    for start in range(0, n, chunk):
        stop = min(start + chunk, n)
        idx = np.minimum(np.arange(start, start + chunk), n - 1)  # pad by repeating the last sample
        batch = {k: jax.device_put(jnp.asarray(v[idx], float), sharding) for k, v in cols.items()}
        tc = time.perf_counter()
        res = _run_chunk(batch, subject, static)
        if jax.process_count() > 1:  # several hosts: every process gathers all rows
            from jax.experimental import multihost_utils

            res = multihost_utils.process_allgather(res, tiled=True)
        res = jax.device_get(res)
        chunk_times.append(time.perf_counter() - tc)
        for k in METRICS:
            out[k].append(np.asarray(res[k])[: stop - start])
        if bar is not None:
            bar.update(stop - start)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    if len(chunk_times) > 1:
        first_chunk_s = max(chunk_times[0] - float(np.median(chunk_times[1:])), 0.0)
    metrics = {k: np.concatenate(v) for k, v in out.items()}
    metrics["ok"] = metrics["ok"].astype(bool)
    metrics["oscillating"] = metrics["oscillating"].astype(bool)
    return SweepResult(
        samples=cols, metrics=metrics, n_devices=n_dev, chunk_size=chunk, wall_time_s=wall, compile_time_s=first_chunk_s
    )


__all__ = ["METRICS", "SweepOptions", "SweepResult", "grid", "sweep"]
