"""Sum a profiled test run (``STICKJAX_TEST_PROFILE=<folder> make test``, tests/conftest.py):
per file and for the slowest tests, the wall time and how much of it JAX spent tracing,
lowering and compiling.

Run: ``python tests/profile_summary.py <folder> [--top 25]``.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

KEYS = ("wall_s", "trace_s", "lower_s", "compile_s", "cache_read_s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--top", type=int, default=25)
    a = ap.parse_args(argv)
    rows: dict[str, dict[str, float]] = {}
    for f in sorted(a.folder.glob("*.json")):
        rows.update(json.loads(f.read_text()))
    if not rows:
        raise SystemExit(f"no profile records in {a.folder}")
    files: dict[str, dict[str, float]] = defaultdict(lambda: dict.fromkeys(KEYS, 0.0))
    for node, r in rows.items():
        for k in KEYS:
            files[node.split("::")[0]][k] += r.get(k, 0.0)
    total = {k: sum(r.get(k, 0.0) for r in rows.values()) for k in KEYS}
    head = f"{'':60s} " + " ".join(f"{k:>12s}" for k in KEYS)
    print(head)
    print(f"{'all tests (worker-seconds)':60s} " + " ".join(f"{total[k]:12.1f}" for k in KEYS))
    for name, r in sorted(files.items(), key=lambda kv: -kv[1]["wall_s"]):
        print(f"{name[:60]:60s} " + " ".join(f"{r[k]:12.1f}" for k in KEYS))
    print()
    for node, r in sorted(rows.items(), key=lambda kv: -kv[1]["wall_s"])[: a.top]:
        print(f"{node[-60:]:60s} " + " ".join(f"{r.get(k, 0.0):12.1f}" for k in KEYS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
