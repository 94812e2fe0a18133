"""What every job record carries: the versions its numbers depend on, and JSON writing."""

from __future__ import annotations

import json
from importlib.metadata import version
from pathlib import Path
from typing import Any


def versions() -> dict[str, str]:
    """Installed versions of stickjax and the libraries its numbers depend on."""
    out = {}
    for pkg in ("stickjax", "jax", "jaxlib", "diffrax", "equinox", "optax"):
        try:
            out[pkg] = version(pkg)
        except Exception:  # noqa: BLE001 - a missing distribution is reported, not fatal
            out[pkg] = "unknown"
    return out


def write_json(path: Path, record: dict[str, Any]) -> None:
    """``record`` as indented JSON (one trailing newline)."""
    path.write_text(json.dumps(record, indent=2) + "\n")
