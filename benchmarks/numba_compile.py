"""The numba backend's first compile (an empty numba cache), with the Tsit5 loop's array copies
written as element loops (as shipped) against the same loop with slice assignments, side by
side in one run, on this CPU.

A slice assignment (``y[:] = y_i``) makes numba type and compile its generic array-setting
helpers for every generated module: seconds of each cold compile, for the same machine code's
results. Each variant runs in fresh processes, alternating, each with its own empty cache:
the first ``simulate(backend="numba")`` of the FE system (3 s) and then of the leg (3 s), both
timed whole (generation, numba compile, run), and the two trajectories, which must agree bit
for bit between the variants.

Run: ``python benchmarks/numba_compile.py --out benchmarks/results/numba_compile_cpu.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from solvers import machine_info, write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: the shipped loop's element-loop copies, and the slice assignments they replaced
SLICES = {
    "        for m in range(n):\n            saved[i_save, m] = y0[m]\n": "        saved[i_save, :] = y0\n",
    "            for m in range(n):  # element loops: a slice assignment costs numba seconds to compile\n"
    "                y[m] = y_i[m]\n                ks[0, m] = ks[6, m]\n": "            y[:] = y_i\n            ks[0, :] = ks[6]\n",
}

CHILD = r"""
import inspect, json, sys, time
import numpy as np
import jax
jax.config.update("jax_enable_x64", True)
import stickjax as sj
from stickjax.model.leg import LegCommands
from stickjax.solve import numba_loop

variant, out = sys.argv[1], sys.argv[2]
if variant == "slice assignments":
    swaps = json.loads(sys.argv[3])
    shipped = inspect.getsource(numba_loop.tsit5_loop)
    source = shipped
    for a, b in swaps.items():
        assert a in source, "the shipped loop changed: update SLICES"
        source = source.replace(a, b)
    real = inspect.getsource
    numba_loop.inspect = type("I", (), {"getsource": staticmethod(lambda f: source if f is numba_loop.tsit5_loop else real(f))})
times = {}
fe, _ = sj.load_params("configs/params/fe.toml")
fc = sj.FECommands(sj.Schedule.constant(0.2095), sj.Schedule.constant(0.1))
t = time.perf_counter(); a = sj.simulate(fe, fc, t1_ms=3000.0, backend="numba"); times["fe_first_run_s"] = time.perf_counter() - t
leg, _ = sj.load_params("configs/params/leg.toml", "leg")
t = time.perf_counter(); b = sj.simulate(leg, LegCommands.forward(), t1_ms=3000.0, backend="numba"); times["leg_first_run_s"] = time.perf_counter() - t
np.save(out + "_fe.npy", np.asarray(a.fti_deg)); np.save(out + "_leg.npy", np.asarray(b.fti_deg))
print(json.dumps(times))
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per variant")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/numba_compile_cpu.json"))
    a = ap.parse_args(argv)
    variants = ("element loops", "slice assignments")
    runs: dict[str, list[dict[str, float]]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeats):
            for v in variants:
                cache = Path(tmp) / f"cache_{r}_{v[0]}"
                env = {**os.environ, "STICKJAX_NUMBA_CACHE": str(cache)}
                stem = str(Path(tmp) / f"{v[0]}_{r}")
                cmd = [sys.executable, "-c", CHILD, v, stem, json.dumps(SLICES)]
                done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=True)
                runs[v].append(json.loads(done.stdout.strip().splitlines()[-1]))
                print(v, runs[v][-1], flush=True)
        same = all(
            np.array_equal(np.load(f"{tmp}/e_{r}_{s}.npy"), np.load(f"{tmp}/s_{r}_{s}.npy"))
            for r in range(a.repeats)
            for s in ("fe", "leg")
        )
    median = {v: {k: float(np.median([x[k] for x in runs[v]])) for k in runs[v][0]} for v in variants}
    record = {
        "benchmark": "benchmarks/numba_compile.py",
        "what": "first simulate(backend='numba') in a fresh process with an empty numba cache: generation, compile, 3 s run",
        "machine": machine_info(),
        "runs": runs,
        "median": median,
        "ratio_slices_to_element_loops": {
            k: median["slice assignments"][k] / median["element loops"][k] for k in median["element loops"]
        },
        "trajectories_bit_identical": bool(same),
    }
    write_json(a.out, record)
    print(json.dumps(record["median"]), record["ratio_slices_to_element_loops"], "identical:", same)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
