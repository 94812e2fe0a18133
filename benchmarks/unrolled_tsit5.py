"""``diffrax.Tsit5`` (stages in a loop) against ``stickjax.solve.integrators.UnrolledTsit5`` (stages
written out), side by side on the same workload (``side_by_side.py``: N leg runs through
``stickjax.solve.simulate`` with the backend's default state layout, compiled ahead of time).

Run: ``python benchmarks/unrolled_tsit5.py`` (CPU, N = 1 and 16, part of ``make bench``); on a
GPU ``--n 1,10000``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax as dfx  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import side_by_side  # noqa: E402


def main(argv=None) -> int:
    args = side_by_side.parser(__doc__, "1,16", "benchmarks/results/unrolled_tsit5_cpu.json").parse_args(argv)
    from stickjax.solve.integrators import UnrolledTsit5

    variants = [("diffrax Tsit5", dfx.Tsit5(), None), ("UnrolledTsit5", UnrolledTsit5(), None)]
    return side_by_side.run(args, "unrolled_tsit5", "solver", variants, "speedup_vs_diffrax_tsit5")


if __name__ == "__main__":
    sys.exit(main())
