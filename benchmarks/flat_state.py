"""The leg's state as a pytree of named leaves vs one flat array inside the solver.

With ``flat_state=True`` ``stickjax.solve.simulate`` hands diffrax one flat array (the model still
sees its named states): diffrax then does its stage sums, error norm and saving on one array
instead of one per state leaf. This benchmark times both forms side by side on the same
workload (``side_by_side.py``: N leg runs, Tsit5 at 1e-6, compiled ahead of time); its results
chose ``stickjax.solve.simulate.default_flat_state`` (flat on the CPU only).

Run: ``python benchmarks/flat_state.py --n 1 --t-ms 9000`` (CPU); on a GPU
``--n 10000 --t-ms 1000``.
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
    ap = side_by_side.parser(__doc__, "1", "benchmarks/results/flat_state_cpu.json")
    ap.add_argument(
        "--solver",
        choices=("tsit5", "unrolled"),
        default="tsit5",
        help="diffrax.Tsit5 or stickjax.solve.integrators.UnrolledTsit5",
    )
    args = ap.parse_args(argv)
    from stickjax.solve.integrators import UnrolledTsit5

    solver = dfx.Tsit5() if args.solver == "tsit5" else UnrolledTsit5()
    variants = [("pytree", solver, False), ("flat array", solver, True)]
    extra = {"solver": type(solver).__name__}
    return side_by_side.run(args, "flat_state", "state", variants, "speedup_vs_pytree", extra)


if __name__ == "__main__":
    sys.exit(main())
