"""``sweep``: many parameter sets of one system under ``vmap``, sharded over all local devices.

Every sample sets some leaves of ``(model, commands)`` (dotted paths, see
:mod:`stickjax.fit.param_paths`). Samples run in chunks of ``chunk_size``; each chunk is split over the
devices of a one-axis mesh with :func:`jax.shard_map` (each device runs its share as one
``vmap``-ed solve), so the memory in use is bounded by the chunk, whatever the sweep's size.
Only per-sample scalars leave the devices: the gait metrics are reduced on the device
(:mod:`stickjax.fit.sweep_samples`, which also holds the per-lane kernel backend).

A sample whose solve fails or whose state stops being finite is kept in the table with
``ok = False`` and NaN metrics, and counted in :attr:`SweepResult.n_failed`.

Several processes (hosts or GPUs, under ``jax.distributed``; :mod:`stickjax.app.cluster` starts
them): the chunks go round-robin to the processes, each runs its own on its local devices, and
the metrics are gathered on every process after each round; only process 0 writes. A chunk
store (``checkpoint_dir``) keeps finished chunks, so a killed sweep resumes from them. Tested
with 1 and 2 local CPU processes and on 1 and 4 forced CPU devices (``tests/test_cluster.py``,
``tests/test_sweep.py``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from stickjax.fit import processes
from stickjax.fit.param_paths import Subject, get_values, set_values
from stickjax.fit.sweep_result import SweepResult
from stickjax.fit.sweep_samples import (
    FAILURES,
    LEG_METRICS,
    METRICS,
    STIFF_RETRIED,
    SweepBackend,
    SweepOptions,
    failure_code,
    kernel_chunk,
    metric_names,
    one_sample,
    resolve_sweep_backend,
)
from stickjax.fit.sweep_store import ChunkStore

LANES = processes.LANES  # samples per device are padded to a multiple of this (the widest float64 vector)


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
        return jax.vmap(lambda v: one_sample(v, subj, static.options))(rows)

    if static.mesh.devices.size == 1:
        # one device: no shard_map, inside which lineax (the implicit solvers' Newton steps)
        # refuses the field's output (replicated and per-sample values meet in one state)
        return per_device(batch, subject)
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
    checkpoint_dir: str | Path | None = None,
    resume: bool = False,
) -> SweepResult:
    """Run every sample (path → values with a leading sample axis) and reduce gait metrics.

    Args:
        model: the base system (the FE system, or the three-joint leg, whose metrics are
            those of its FTi joint); each sample replaces the leaves at its paths.
        commands: its command schedules (``FECommands`` or ``LegCommands``).
        samples: e.g. :func:`grid` output, or any columns of equal length.
        options: :class:`SweepOptions`.
        devices: devices to shard over (default ``jax.local_devices()``); ``chunk_size`` is
            rounded up to a multiple of :data:`LANES` × their number (padded rows repeat the
            last sample and are dropped), so that no result depends on the chunk size.
        progress: tqdm bar over chunks (on process 0).
        checkpoint_dir: a folder that keeps every finished chunk (:class:`ChunkStore`);
            with ``resume`` the chunks already there are not run again (a store of another
            sweep is refused). Without ``resume`` the folder is started afresh.

    Several processes (``jax.distributed``): every process calls ``sweep`` with the same
    arguments; chunks go round-robin to the processes, each runs its own on its local devices,
    and after every round all results are gathered on every process
    (:mod:`stickjax.fit.processes`). Process 0 alone writes the chunk store.

    Raises:
        ValueError: empty or ragged samples, unknown paths, a chunk store of another sweep.
        stickjax.fit.processes.PeerLost: another process stopped mid-sweep.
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
    backend = resolve_sweep_backend(options, len(devs))
    kernel = backend in ("kernel", "cuda")
    names = metric_names(model)
    n_dev = len(devs)
    # Whole vector widths per device: a lane's arithmetic then never depends on where it sits in
    # the batch (XLA's CPU code treats a partial vector differently and rounds differently), so
    # the result does not depend on the chunk size.
    unit = n_dev * LANES
    chunk = int(math.ceil(options.chunk_for(backend) / unit) * unit)
    chunk = min(chunk, int(math.ceil(n / unit) * unit))
    mesh = jax.sharding.Mesh(np.asarray(devs), ("batch",))
    # the numba backend is the vmap path with every run on the numba loop (a host callback that
    # runs the chunk's samples on a thread per core)
    numba_run = dataclasses.replace(options.run, backend="numba")
    static = _ChunkStatic(dataclasses.replace(options, run=numba_run) if backend == "numba" else options, mesh)
    sharding = jax.sharding.NamedSharding(mesh, P("batch"))
    n_chunks = math.ceil(n / chunk)
    n_proc, me = processes.count(), processes.index()
    if n_proc > 1:
        same = processes.gather_json([n_dev, chunk], "the device counts")
        if any(x != same[0] for x in same):
            raise ValueError(
                f"every process needs the same number of devices (devices, chunk per process: {same}); "
                "give each process the same devices"
            )

    store = None
    done: dict[int, dict[str, np.ndarray]] = {}
    if checkpoint_dir is not None:
        store = ChunkStore(Path(checkpoint_dir), _fingerprint(subject, cols, options, chunk, n))
        done = _resumed(store, n_chunks, chunk, resume, names)
    todo = [c for c in range(n_chunks) if c not in done]

    bar = None
    if progress and me == 0:
        from tqdm.auto import tqdm

        where = f"{n_dev} device{'s' * (n_dev > 1)}" + (f" × {n_proc} processes" if n_proc > 1 else "")
        bar = tqdm(total=n, initial=sum(_rows(c, chunk, n) for c in done), desc=f"sweep ({where})", unit="sim")
    t0 = time.perf_counter()
    first_chunk_s = 0.0
    chunk_times = []
    for r in range(0, len(todo), n_proc):
        batch_chunks = todo[r : r + n_proc]  # one chunk per process this round
        mine = batch_chunks[me] if me < len(batch_chunks) else None
        tc = time.perf_counter()
        if mine is None:  # this process has nothing left: it only joins the gather
            res = {k: np.zeros(chunk, _dtype(k)) for k in names}
        else:
            idx = np.minimum(np.arange(mine * chunk, (mine + 1) * chunk), n - 1)  # pad: repeat the last sample
            if kernel:
                batch = {k: jax.device_put(jnp.asarray(v[idx], float), devs[0]) for k, v in cols.items()}
                out = kernel_chunk(batch, subject, options)
            else:
                batch = {k: jax.device_put(jnp.asarray(v[idx], float), sharding) for k, v in cols.items()}
                out = _run_chunk(batch, subject, static)
            res = {k: np.asarray(v, _dtype(k)) for k, v in jax.device_get(out).items()}
        chunk_times.append(time.perf_counter() - tc)
        for c, got in zip(batch_chunks, processes.gather_arrays(res, f"sweep chunk {batch_chunks}")):
            done[c] = got
            if store is not None and me == 0:
                store.save(c, got)
            if bar is not None:
                bar.update(_rows(c, chunk, n))
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    if len(chunk_times) > 1:
        first_chunk_s = max(chunk_times[0] - float(np.median(chunk_times[1:])), 0.0)
    metrics = {k: np.concatenate([done[c][k][: _rows(c, chunk, n)] for c in range(n_chunks)]) for k in names}
    metrics["solver"] = np.full(n, options.run.solver_name)
    result = SweepResult(
        samples=cols,
        metrics=metrics,
        n_devices=n_dev * n_proc,
        chunk_size=chunk,
        wall_time_s=wall,
        compile_time_s=first_chunk_s,
        n_processes=n_proc,
        resumed_chunks=n_chunks - len(todo),
        backend=backend,
    )
    if options.stiff_fallback:  # with the backend that ran (auto resolved): the long pass runs there too
        result = _stiff_fallback(result, model, commands, dataclasses.replace(options, backend=backend), devs, progress)
    return result


def _stiff_fallback(
    result: SweepResult, model: Any, commands: Any, options: SweepOptions, devices: list, progress: bool
) -> SweepResult:
    """Run the samples the explicit solver gave up on again with the stiff one, those it gives up
    on too with Kvaerno5's Newton stages (``newton_retry``), and those that leaves with the
    explicit solver at ``long_retry_factor`` times its budget (each a sweep of those samples
    alone, on the first device), and put their rows in the table."""
    failed = np.isin(result.metrics["failure"], STIFF_RETRIED)
    # a sample whose vector field is not finite at its start (a NaN parameter, say) is no stiff
    # problem: Kvaerno5 would only spend its whole budget on it
    retry = failed & _finite_start(model, commands, result.samples, failed)
    stiff = options.stiff_options()
    result.fallback = {
        "solver": stiff.run.solver, "rtol": stiff.run.rtol, "atol": stiff.run.atol, "max_steps": stiff.run.max_steps,
        "tried": int(retry.sum()),
        "finished": 0, "wall_time_s": 0.0, "not_tried_non_finite_start": int(np.sum(failed & ~retry)),
    }  # fmt: skip
    if options.long_retry:
        long = options.long_retry_options()
        result.fallback["long_retry"] = {
            "solver": long.run.solver_name, "backend": long.backend, "max_steps": long.run.max_steps, "tried": 0,
            "finished": 0, "wall_time_s": 0.0,
        }  # fmt: skip
    # on the first local device only: the implicit solvers do not run inside shard_map (_run_chunk)
    finished, wall = _rerun(result, retry, model, commands, stiff, devices[:1], progress)
    result.fallback.update(finished=finished, wall_time_s=wall)
    newton = options.newton_options()
    if options.newton_retry and stiff.run.solver not in (newton.run.solver, "cvode_bdf"):
        retry = retry & np.isin(result.metrics["failure"], STIFF_RETRIED)
        finished, wall = _rerun(result, retry, model, commands, newton, devices[:1], progress)
        result.fallback["newton_retry"] = {
            "solver": newton.run.solver, "tried": int(retry.sum()), "finished": finished, "wall_time_s": wall,
        }  # fmt: skip
    if options.long_retry:
        retry = retry & np.isin(result.metrics["failure"], STIFF_RETRIED)
        finished, wall = _rerun(result, retry, model, commands, long, devices[:1], progress)
        result.fallback["long_retry"].update(tried=int(retry.sum()), finished=finished, wall_time_s=wall)
    return result


def _rerun(
    result: SweepResult, which: np.ndarray, model: Any, commands: Any, options: SweepOptions, devices: list,
    progress: bool,
) -> tuple[int, float]:  # fmt: skip
    """Sweep the samples ``which`` of ``result`` again with ``options`` and put their rows in its
    table (and the time in its ``wall_time_s``). Returns how many finished, and the time (s)."""
    if not which.any():
        return 0, 0.0
    again = sweep(
        model, commands, {k: v[which] for k, v in result.samples.items()}, options=options, devices=devices,
        progress=progress,
    )  # fmt: skip
    for k, v in again.metrics.items():
        column = result.metrics[k]
        if column.dtype.kind == "U" and v.dtype.itemsize > column.dtype.itemsize:
            column = result.metrics[k] = column.astype(v.dtype)
        column[which] = v
    result.wall_time_s += again.wall_time_s
    return int(again.metrics["ok"].sum()), again.wall_time_s


def _finite_start(model: Any, commands: Any, samples: Mapping[str, np.ndarray], which: np.ndarray) -> np.ndarray:
    """Per sample, whether its vector field is finite at its initial state (checked for the
    samples in ``which``; the others count as finite)."""
    out = np.ones(which.shape, bool)
    if not which.any():
        return out
    subject = Subject(model, commands)

    def finite(values):
        s = set_values(subject, values)
        dy = s.model(0.0, s.model.initial_state(), s.effective_commands())
        return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(dy)]))

    picked = {k: jnp.asarray(v[which]) for k, v in samples.items()}
    out[which] = np.asarray(eqx.filter_jit(jax.vmap(finite))(picked))
    return out


def _dtype(name: str) -> Any:
    """The NumPy type of a metric column."""
    return bool if name in ("ok", "oscillating") else np.int64 if name in ("num_steps", "failure") else np.float64


def _rows(c: int, chunk: int, n: int) -> int:
    """How many real (not padding) samples chunk ``c`` holds."""
    return min(chunk, n - c * chunk)


def _fingerprint(subject: Subject, cols: Mapping[str, np.ndarray], options: SweepOptions, chunk: int, n: int) -> str:
    """The name of a sweep: its base system, samples, settings and chunking (a chunk store of
    another sweep is refused)."""
    h = hashlib.sha256()
    h.update(repr((options, chunk, n, sorted(cols))).encode())
    for v in cols.values():
        h.update(np.ascontiguousarray(v).tobytes())
    for leaf in jax.tree.leaves(eqx.filter(subject, eqx.is_array)):
        h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return h.hexdigest()[:16]


def _resumed(
    store: ChunkStore, n_chunks: int, chunk: int, resume: bool, names: tuple[str, ...]
) -> dict[int, dict[str, np.ndarray]]:
    """The finished chunks of an earlier run (process 0 reads them and hands them to all)."""
    if processes.index() == 0:
        if resume:
            found = store.load()
        else:
            store.create()
            found = {}
    else:
        found = {}
    mask = np.zeros(n_chunks, bool)
    table = {k: np.zeros((n_chunks, chunk), _dtype(k)) for k in names}
    for c, got in found.items():
        if c < n_chunks:
            mask[c] = True
            for k in names:
                table[k][c] = got[k]
    shared = processes.from_first({"mask": mask, **table}, "the finished chunks")
    return {int(c): {k: shared[k][c] for k in names} for c in np.nonzero(shared["mask"])[0]}


__all__ = [
    "FAILURES",
    "LEG_METRICS",
    "METRICS",
    "SweepBackend",
    "SweepOptions",
    "SweepResult",
    "failure_code",
    "grid",
    "metric_names",
    "resolve_sweep_backend",
    "sweep",
]
