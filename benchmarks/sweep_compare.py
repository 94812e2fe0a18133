"""Two runs of the same sweep job, side by side: their wall and compile times and how far their
per-sample metrics agree.

Reads each output folder's ``sweep.json`` and ``sweep.npz`` (what ``stickjax sweep`` writes)
and writes one JSON record: both runs' backends, times and commits (``git_commit``: the commit
both sweeps name, None where they differ), and per metric the largest
and median relative difference over the samples both call ok, how many differ by more than
1e-4 relative, and whether the ok, failure and oscillating flags agree sample for sample.

    stickjax sweep configs/sweep_100k.toml --out A --set 'sweep.backend="vmap"'
    stickjax sweep configs/sweep_100k.toml --out B --set 'sweep.backend="cuda"'
    python benchmarks/sweep_compare.py A B --out benchmarks/results/sweep_100k_gpu_<card>_cuda_vs_vmap.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: the sweep's per-sample metrics compared, and the flags compared sample for sample
METRICS = ("period_ms", "fti_min_deg", "fti_max_deg", "flexion_time_fraction")
FLAGS = ("ok", "failure", "oscillating")
#: what each run's record contributes, as written by the sweep job
RUN_KEYS = ("backend", "n_samples", "n_failed", "n_oscillating", "chunk_size", "wall_time_s", "compile_time_s")
RUN_KEYS += ("git_commit", "git_dirty", "git_source")


def compare(a: dict, b: dict) -> dict:
    """Agreement of the metrics of two sweeps' ``sweep.npz`` arrays, ``b`` against ``a``."""
    if a["period_ms"].shape != b["period_ms"].shape:
        raise ValueError(f"the sweeps have {a['period_ms'].size} and {b['period_ms'].size} samples")
    both = a["ok"] & b["ok"]
    out: dict = {"n_both_ok": int(both.sum())}
    for k in FLAGS:
        out[f"{k}_agree"] = int(np.sum(a[k] == b[k]))
    for k in METRICS:
        x, y = a[k][both], b[k][both]
        finite = np.isfinite(x) & np.isfinite(y)
        rel = np.abs(y[finite] - x[finite]) / np.maximum(np.abs(x[finite]), np.finfo(float).tiny)
        out[k] = {
            "n_finite_both": int(finite.sum()),
            "finite_agree": int(np.sum(np.isfinite(x) == np.isfinite(y))),
            "max_rel": float(rel.max()) if rel.size else None,
            "median_rel": float(np.median(rel)) if rel.size else None,
            "n_rel_above_1e-4": int(np.sum(rel > 1e-4)),
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("first", help="the baseline sweep's output folder")
    ap.add_argument("second", help="the other sweep's output folder")
    ap.add_argument("--machine", default="", help="where the sweeps ran, e.g. 'one NVIDIA H200'")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    from stickjax.app.records import git_state, versions, write_json

    runs, arrays = [], []
    for folder in (Path(args.first), Path(args.second)):
        record = json.loads((folder / "sweep.json").read_text())
        runs.append({"folder": folder.name, **{k: record.get(k) for k in RUN_KEYS}})
        with np.load(folder / "sweep.npz") as z:
            arrays.append({k: z[k] for k in (*METRICS, *FLAGS)})
    first, second = runs
    made_by = {(r["git_commit"], r["git_dirty"]) for r in runs}
    commit, dirty = made_by.pop() if len(made_by) == 1 else (None, None)  # the code that ran both sweeps
    result = {
        "benchmark": "sweep_compare",
        "machine": args.machine,
        "runs": runs,
        "wall_ratio": first["wall_time_s"] / second["wall_time_s"],
        "wall_ratio_without_compile": (first["wall_time_s"] - first["compile_time_s"])
        / (second["wall_time_s"] - second["compile_time_s"]),
        "agreement": compare(*arrays),
        "versions": versions(),
        "git_commit": commit,
        "git_dirty": dirty,
        **{f"compared_by_{k}": v for k, v in git_state(ROOT).items()},
    }
    write_json(Path(args.out), result)
    print(json.dumps({k: v for k, v in result.items() if k not in ("versions",)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
