"""benchmarks/sweep_compare.py: two sweep folders compared sample for sample."""

import json
import sys

import numpy as np
from conftest import ROOT

sys.path.insert(0, f"{ROOT}/benchmarks")
from sweep_compare import main  # noqa: E402


def _sweep(folder, period, ok, backend, wall, compile_s, commit="abc1234"):
    folder.mkdir()
    n = period.size
    arrays = {
        "period_ms": period,
        "fti_min_deg": np.full(n, 20.0),
        "fti_max_deg": np.full(n, 90.0),
        "flexion_time_fraction": np.full(n, 0.5),
        "ok": ok,
        "failure": np.where(ok, 0, 2),
        "oscillating": np.isfinite(period),
    }
    np.savez(folder / "sweep.npz", **arrays)
    record = {"backend": backend, "n_samples": n, "wall_time_s": wall, "compile_time_s": compile_s}
    (folder / "sweep.json").write_text(json.dumps({**record, "git_commit": commit, "git_dirty": False}))


def test_two_sweeps_are_compared_on_the_samples_both_call_ok(tmp_path):
    ok = np.array([True, True, True, False])
    _sweep(tmp_path / "a", np.array([500.0, 600.0, np.nan, 1.0]), ok, "vmap", 60.0, 10.0)
    _sweep(tmp_path / "b", np.array([500.0, 600.3, np.nan, 9.0]), ok, "cuda", 40.0, 30.0)
    out = tmp_path / "cmp.json"
    assert main([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert [r["backend"] for r in rec["runs"]] == ["vmap", "cuda"] and rec["git_commit"] == "abc1234"
    assert rec["wall_ratio"] == 1.5 and rec["wall_ratio_without_compile"] == 5.0
    period = rec["agreement"]["period_ms"]
    # the failed fourth sample (9 against 1) is left out; the third is NaN in both
    assert period["n_finite_both"] == 2 and abs(period["max_rel"] - 0.3 / 600.0) < 1e-12
    assert period["n_rel_above_1e-4"] == 1 and rec["agreement"]["ok_agree"] == 4
    _sweep(tmp_path / "c", np.array([500.0, 600.0, np.nan, 1.0]), ok, "cuda", 40.0, 30.0, commit="other")
    assert main([str(tmp_path / "a"), str(tmp_path / "c"), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["git_commit"] is None  # two commits: none named as the maker
