"""Output folders of the jobs: checked before any compute, written whole or not at all.

* :func:`check_out` — why results cannot go to a folder (not empty without ``--overwrite``, a
  file in its place, no write permission);
* :func:`staging` — a temporary folder beside the output whose contents replace it, whole, on
  success, and which is deleted on failure (a full disk included);
* :func:`checkpoint_path` — where a fit keeps its checkpoint: beside the output, never inside
  (with several processes, one file each: :func:`stickjax.fit.processes.per_process_path`);
* :func:`chunks_path` — where a sweep keeps its finished chunks, likewise.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path


def _publish(tmp: Path, out: Path) -> None:
    """Put the complete folder ``tmp`` in the place of ``out``: an earlier ``out`` (allowed
    only with ``--overwrite``) is moved aside first and deleted after, so ``out`` is always
    either the old results or the new ones, whole."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o777 & ~mask)  # mkdtemp made it private; a result folder is an ordinary one
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def staging(out: Path):
    """A temporary folder next to ``out`` whose files are moved into ``out`` on success and
    deleted on failure, so a result folder is never half-written."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        yield tmp
        _publish(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def checkpoint_path(out: Path) -> Path:
    """Where a fit into ``out`` keeps its checkpoint: beside it, hidden, never inside."""
    return out.parent / f".{out.name}.checkpoint.npz"


def chunks_path(out: Path) -> Path:
    """Where a sweep into ``out`` keeps its finished chunks: beside it, hidden, never inside."""
    return out.parent / f".{out.name}.chunks"


def check_out(out: Path, overwrite: bool) -> str | None:
    """Why results cannot go to ``out`` (None when they can): a file in its place, a folder
    that is not empty (without ``overwrite``), or no write permission where it would go."""
    if out.exists() and not out.is_dir():
        return f"--out {out}: exists and is not a folder"
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        return (
            f"--out {out}: exists and is not empty; pass --overwrite to replace its results, or choose another folder"
        )
    # Results are staged beside ``out`` and renamed into its place: its parent must take them.
    anchor = next((p for p in (out.parent, *out.parent.parents) if p.exists()), Path("."))
    try:
        probe = tempfile.mkdtemp(prefix=".stickjax-write-test-", dir=anchor)
    except OSError as err:
        return f"--out {out}: cannot write under {anchor} ({err.strerror or err})"
    os.rmdir(probe)
    return None


__all__ = ["check_out", "checkpoint_path", "chunks_path", "staging"]
