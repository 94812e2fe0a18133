"""XLA's CPU compile flags against the default, side by side in one run, on this CPU.

The test suite is compile-bound, so what a flag does to the compile time (and what it costs at
run time) decides whether the suite sets it. Each flag setting runs in fresh processes, one
after the other, alternating (``XLA_FLAGS`` is read once, when JAX starts):

* **programs:** 9 s of the calibrated leg through diffrax (Tsit5, rtol = atol = 1e-6, saved
  every 1 ms): trace and lowering, XLA compile, and the median of 3 runs; the reverse-mode
  gradient of a γ loss over 3 s of the FE system: lowering and compile together, and the
  median of 2 runs. ``--repeats`` processes per setting; the record holds each and the medians.
* **suite** (``--suite-files``): those test files under pytest-xdist (``-n 2 --dist
  loadfile``), with an empty JAX cache each time, wall seconds.

Run: ``python benchmarks/xla_cpu_flags.py --out benchmarks/results/xla_cpu_flags.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from solvers import machine_info, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {"default": "", "fusion emitters off": "--xla_cpu_use_fusion_emitters=false"}

PROGRAMS = r"""
import json, time
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import equinox as eqx
import stickjax as sj
from stickjax.model.leg import LegCommands

leg, _ = sj.load_params("configs/params/leg.toml", "leg")
cmds = LegCommands.forward()
run = eqx.filter_jit(lambda m, c: sj.simulate(m, c, t1_ms=9000.0, save_dt_ms=1.0, backend="diffrax").fti_deg)
t0 = time.perf_counter(); low = run.lower(leg, cmds); t1 = time.perf_counter()
comp = low.compile(); t2 = time.perf_counter()
jax.block_until_ready(comp(leg, cmds))
runs = []
for _ in range(3):
    t = time.perf_counter(); jax.block_until_ready(comp(leg, cmds)); runs.append(time.perf_counter() - t)
fe, _ = sj.load_params("configs/params/fe.toml")
fc = sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1))
loss = lambda m: jnp.mean(sj.simulate(m, fc, t1_ms=3000.0, save_dt_ms=1.0, backend="diffrax").fti_deg ** 2)
grad = eqx.filter_jit(eqx.filter_grad(loss))
t3 = time.perf_counter(); cg = grad.lower(fe).compile(); t4 = time.perf_counter()
jax.block_until_ready(jax.tree.leaves(cg(fe)))
gruns = []
for _ in range(2):
    t = time.perf_counter(); jax.block_until_ready(jax.tree.leaves(cg(fe))); gruns.append(time.perf_counter() - t)
print(json.dumps({"leg_trace_lower_s": t1 - t0, "leg_compile_s": t2 - t1, "leg_run_9s_s": sorted(runs)[1],
                  "fe_grad_lower_compile_s": t4 - t3, "fe_grad_run_s": min(gruns)}))
"""


def _env(flags: str, cache: str | None = None) -> dict[str, str]:
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT)}
    if cache is not None:
        env["STICKJAX_TEST_JAX_CACHE"] = cache
    return env


def programs(flags: str) -> dict[str, float]:
    proc = subprocess.run([sys.executable, "-c", PROGRAMS], cwd=ROOT, env=_env(flags), capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(proc.stderr[-2000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def suite(flags: str, files: list[str]) -> float:
    """Wall seconds of ``pytest -n 2`` on ``files`` with an empty JAX cache. tests/conftest.py
    adds the suite's flag unless XLA_FLAGS names it already, so the default setting names the
    flag's default value."""
    flags = flags or "--xla_cpu_use_fusion_emitters=true"
    with tempfile.TemporaryDirectory() as cache:
        cmd = [sys.executable, "-m", "pytest", "-q", "-n", "2", "--dist", "loadfile", "-p", "no:cacheprovider", *files]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, env=_env(flags, cache), capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if proc.returncode:
        raise RuntimeError(proc.stdout[-2000:])
    return wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="processes per flag setting (programs)")
    ap.add_argument("--suite-files", default="", help="comma-separated test files to time under pytest")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/xla_cpu_flags.json"))
    args = ap.parse_args(argv)
    out: dict = {"benchmark": "xla_cpu_flags", "settings": SETTINGS, "machine": machine_info(), "programs": {}}
    runs: dict[str, list[dict]] = {name: [] for name in SETTINGS}
    for _ in range(args.repeats):
        for name, flags in SETTINGS.items():
            runs[name].append(programs(flags))
            print(name, json.dumps(runs[name][-1]), flush=True)
    for name, rows in runs.items():
        out["programs"][name] = {"runs": rows, "median": {k: float(np.median([r[k] for r in rows])) for k in rows[0]}}
    base, off = out["programs"]["default"]["median"], out["programs"]["fusion emitters off"]["median"]
    out["ratio_off_to_default"] = {k: off[k] / base[k] for k in base}
    files = [f for f in args.suite_files.split(",") if f]
    if files:
        out["suite"] = {"files": files, "wall_s": {name: suite(flags, files) for name, flags in SETTINGS.items()}}
        w = out["suite"]["wall_s"]
        out["suite"]["ratio_off_to_default"] = w["fusion emitters off"] / w["default"]
        print(json.dumps(out["suite"]), flush=True)
    write_json(args.out, out, announce=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
