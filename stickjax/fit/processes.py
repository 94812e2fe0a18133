"""Work shared among the processes of a ``jax.distributed`` cluster, and gathered again.

A sweep or a multi-start fit may run as several processes (one per host or GPU; see
:mod:`stickjax.app.cluster` for how they are started). Each process runs its **share** of
independent work items (sweep chunks, fit starts) on its own devices; the results are then
**gathered** so that every process holds all of them, and only process 0 writes files.

With one process every function here is the identity: the same code runs either way. A sweep's
table does not depend on how many processes ran it; a fit's per-start results agree up to
rounding that XLA's CPU code makes batch-dependent (docs/fitting.md; `tests/test_cluster.py`).

Gathers go through :func:`jax.experimental.multihost_utils.process_allgather` as raw bytes, so
they are exact whatever the dtype and whether or not float64 is enabled. A process that dies
makes the others' next gather fail; they raise :class:`PeerLost`, which names what was lost.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np


class PeerLost(Exception):
    """Another process of the cluster stopped answering (it died, or was stopped).

    Not a ``RuntimeError``: a job's handlers of failed runs must not catch it, because a
    process that lost a peer has to leave the cluster at once
    (:func:`stickjax.app.cluster.abandon`)."""


def count() -> int:
    """How many processes run this job (1 without ``jax.distributed``)."""
    return jax.process_count()


def index() -> int:
    """This process's number, 0 … :func:`count` − 1."""
    return jax.process_index()


LANES = 8
"""Items per block of work: shares are whole blocks, so a lane sits at the same place in a CPU
vector whether one process or several run it. XLA's CPU code rounds a lane in a partial or
scalar remainder differently from one in a full vector (measured: a width-1 batch and the third
lane of a width-3 batch differ from wider batches at 1e-8), and an adaptive solve can amplify
that; 8 is the widest float64 vector (AVX-512)."""


def share(n: int, process: int | None = None, processes: int | None = None, block: int = 1) -> tuple[int, int]:
    """The items ``[start, stop)`` of ``n`` that ``process`` runs: contiguous whole blocks of
    ``block`` items, as evenly as whole blocks allow (a process may get none)."""
    p = count() if processes is None else processes
    i = index() if process is None else process
    per = math.ceil(math.ceil(n / block) / p) * block
    return min(i * per, n), min((i + 1) * per, n)


def per_process_path(path: Path) -> Path:
    """``path`` itself with one process, else a name of its own per process
    (``x.npz`` → ``x.process-1-of-2.npz``), for files every process writes (checkpoints)."""
    if count() == 1:
        return path
    return path.with_name(f"{path.stem}.process-{index()}-of-{count()}{path.suffix}")


def _allgather_bytes(buffer: np.ndarray, what: str) -> np.ndarray:
    """Every process's ``uint8`` buffer of one common length, stacked ``(processes, length)``."""
    from jax.experimental import multihost_utils

    try:
        out = multihost_utils.process_allgather(buffer, tiled=False)
    except Exception as err:  # gloo / NCCL / coordination errors all mean a peer went away
        detail = (str(err).splitlines() or [repr(err)])[0]
        raise PeerLost(
            f"process {index()} of {count()}: gathering {what} failed: another process of the run has "
            f"stopped (died, killed, or lost its connection) [{detail}]"
        ) from err
    return np.asarray(out, np.uint8).reshape(count(), -1)


def gather_arrays(arrays: Mapping[str, np.ndarray], what: str = "results") -> list[dict[str, np.ndarray]]:
    """Every process's ``arrays`` (same names, shapes and dtypes on each), in process order."""
    arrays = {k: np.array(v, order="C") for k, v in arrays.items()}  # (ascontiguousarray makes 0-d 1-d)
    if count() == 1:
        return [dict(arrays)]
    layout = [(k, v.dtype, v.shape, v.nbytes) for k, v in arrays.items()]
    buffer = np.concatenate([v.reshape(-1).view(np.uint8) for v in arrays.values()] or [np.zeros(0, np.uint8)])
    rows = _allgather_bytes(buffer, what)
    out = []
    for row in rows:
        at, item = 0, {}
        for k, dtype, shape, nbytes in layout:
            item[k] = row[at : at + nbytes].copy().view(dtype).reshape(shape)
            at += nbytes
        out.append(item)
    return out


def gather_json(obj: Any, what: str = "results") -> list[Any]:
    """Every process's JSON-able ``obj``, in process order."""
    if count() == 1:
        return [obj]
    data = np.frombuffer(json.dumps(obj).encode(), np.uint8)
    sizes = gather_arrays({"n": np.asarray([data.size], np.int64)}, what)
    width = max(int(s["n"][0]) for s in sizes)
    padded = np.zeros(width, np.uint8)
    padded[: data.size] = data
    rows = _allgather_bytes(padded, what)
    return [json.loads(bytes(r[: int(s["n"][0])]).decode()) for r, s in zip(rows, sizes)]


def from_first(arrays: Mapping[str, np.ndarray], what: str = "state") -> dict[str, np.ndarray]:
    """Process 0's ``arrays`` on every process (the others pass arrays of the same shapes)."""
    return gather_arrays(arrays, what)[0]


__all__ = [
    "PeerLost",
    "count",
    "from_first",
    "gather_arrays",
    "gather_json",
    "index",
    "per_process_path",
    "LANES",
    "share",
]
