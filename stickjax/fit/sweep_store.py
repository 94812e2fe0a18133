"""The chunk store of a sweep: each finished chunk's metrics in a file of its own, so that a
killed sweep resumes from its finished chunks (``stickjax sweep … --resume``).

The store is a folder with ``store.json`` (the sweep's fingerprint) and ``chunk_00012.npz`` per
finished chunk. Every file is written to a temporary name and renamed into place, so a store
never holds half a chunk; a chunk file that cannot be read is run again, not trusted.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np


class ChunkStore:
    """Finished chunks of one sweep (named by ``fingerprint``) in ``folder``."""

    def __init__(self, folder: Path, fingerprint: str):
        self.folder = Path(folder)
        self.fingerprint = fingerprint

    def _chunk(self, c: int) -> Path:
        return self.folder / f"chunk_{c:05d}.npz"

    def create(self) -> None:
        """Start an empty store (an earlier one at the same place is removed)."""
        if self.folder.exists():
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True)
        _atomic_write(self.folder / "store.json", json.dumps({"fingerprint": self.fingerprint}).encode())

    def load(self) -> dict[int, dict[str, np.ndarray]]:
        """The finished chunks, by chunk number; an absent store is created empty.

        Raises:
            ValueError: the store belongs to another sweep (other samples, settings, chunking
                or base parameters), or its ``store.json`` is unreadable.
        """
        meta = self.folder / "store.json"
        if not meta.exists():
            self.create()
            return {}
        try:
            found = json.loads(meta.read_text())["fingerprint"]
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(
                f"{meta}: not a stickjax chunk store ({err}); remove {self.folder} to start afresh"
            ) from err
        if found != self.fingerprint:
            raise ValueError(
                f"{self.folder}: the finished chunks belong to a different sweep (samples, settings, chunk "
                "size, device count or base parameters differ); remove it to start afresh"
            )
        out = {}
        for path in sorted(self.folder.glob("chunk_*.npz")):
            try:
                with np.load(path, allow_pickle=False) as z:
                    out[int(path.stem.split("_")[1])] = {k: z[k] for k in z.files}
            except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile):
                continue  # unreadable: the chunk runs again
        return out

    def save(self, c: int, metrics: dict[str, np.ndarray]) -> None:
        """Keep chunk ``c`` (written whole or not at all)."""
        import io

        buf = io.BytesIO()
        np.savez(buf, **metrics)
        _atomic_write(self._chunk(c), buf.getvalue())

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


__all__ = ["ChunkStore"]
