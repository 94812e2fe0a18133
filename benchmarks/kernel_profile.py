"""One launch of the per-lane kernel for a profiler: the leg, ``--n`` lanes × ``--t-ms``.

Under Nsight Compute (on the device machine)::

    ncu --kernel-name regex:kernel --launch-skip 1 --launch-count 1 \
        --section SpeedOfLight --section Occupancy --section LaunchStats --section ComputeWorkloadAnalysis \
        python benchmarks/kernel_profile.py --n 4096 --t-ms 1000

The first launch compiles and warms up; the second is the one profiled.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--t-ms", type=float, default=1000.0)
    ap.add_argument("--block", type=int, default=32)
    ap.add_argument("--system", choices=("leg", "fe"), default="leg")
    args = ap.parse_args(argv)
    import equinox as eqx
    import jax.numpy as jnp

    import stickjax as sj
    from stickjax.fit.sweep_samples import observed_states
    from stickjax.model.fe import FECommands
    from stickjax.model.leg import LegCommands
    from stickjax.solve.kernel import solve_lanes

    leg = args.system == "leg"
    model, _ = sj.load_params(ROOT / f"configs/params/{args.system}.toml", args.system)

    def build(g):
        if leg:
            return model, eqx.tree_at(lambda c: c.g_app5_ns, LegCommands.forward(), sj.Schedule.constant(g))
        return model, FECommands(sj.Schedule.constant(g), sj.Schedule.constant(0.1))

    models, cmds = jax.vmap(build)(jnp.linspace(0.19, 0.23, args.n))
    ts = np.arange(0.0, args.t_ms + 0.5, 1.0)
    for i in range(2):
        t0 = time.perf_counter()
        obs, res = solve_lanes(models, cmds, t1_ms=args.t_ms, save_ts_ms=ts, observe=observed_states, block=args.block)
        jax.block_until_ready(obs)
        print(f"launch {i}: {time.perf_counter() - t0:.3f} s, median steps {float(np.median(res.num_steps)):.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
