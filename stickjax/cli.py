"""Command line: ``stickjax simulate CONFIG [--set key=value ...] --out DIR``.

Bad input (missing file, unknown key, negative conductance, NaN, unknown solver) exits with
status 2 and a message naming the problem; a failed run exits with status 1. Results are
written into a temporary folder and moved into ``DIR`` only when complete, so nothing is ever
half-written.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


def _fail(message: str, code: int = 2) -> int:
    print(f"stickjax: error: {message}", file=sys.stderr)
    return code


def _publish(tmp: Path, out: Path) -> None:
    """Move every file of ``tmp`` into ``out`` (created if needed), then remove ``tmp``."""
    out.mkdir(parents=True, exist_ok=True)
    for item in tmp.iterdir():
        os.replace(item, out / item.name)
    tmp.rmdir()


def cmd_simulate(args: argparse.Namespace) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)

    import numpy as np

    import stickjax as sj
    from stickjax.config import ConfigError, params_to_toml
    from stickjax.metrics import fe_metrics

    try:
        scenario = sj.load_scenario(args.config, args.set)
        model, provenance = scenario.load_model()
    except ConfigError as err:
        return _fail(str(err))
    commands = scenario.build_commands()
    long_run = scenario.t_end_ms >= 2000.0 and not args.no_progress
    print(
        f"stickjax: simulating {scenario.name}: {scenario.t_end_ms:.0f} ms with {scenario.solver.name}", file=sys.stderr
    )
    t0 = time.perf_counter()
    traj = sj.simulate(
        model,
        commands,
        t1_ms=scenario.t_end_ms,
        save_dt_ms=scenario.save_dt_ms,
        solver=scenario.solver.solver(),
        rtol=scenario.solver.rtol,
        atol=scenario.solver.atol,
        progress=long_run,
    )
    jax.block_until_ready(traj.ys)
    wall = time.perf_counter() - t0
    if not bool(traj.ok):
        return _fail(
            f"the solver did not finish {scenario.name} (result code {int(traj.result_code)}, "
            f"{int(traj.num_steps)} steps); nothing was written. Try tighter tolerances or another solver.",
            code=1,
        )
    summary = {
        "scenario": scenario.name,
        "config": {"path": args.config, **scenario.resolved},
        "stickjax_version": sj.__version__,
        "metrics": fe_metrics(traj, scenario.transient_ms),
        "solver": {
            "name": scenario.solver.name,
            "rtol": scenario.solver.rtol,
            "atol": scenario.solver.atol,
            "num_steps": int(traj.num_steps),
            "num_rejected_steps": int(traj.num_rejected_steps),
        },
        "wall_time_s": wall,
        "wall_time_includes_compile": True,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        arrays = traj.to_numpy()
        np.savez_compressed(tmp / "trajectory.npz", **arrays)
        (tmp / "params.resolved.toml").write_text(
            params_to_toml(model, provenance, f"Parameters used by scenario {scenario.name} (resolved)")
        )
        if not args.no_figure:
            from stickjax.plotting import fe_figure

            fe_figure(arrays, tmp / "figure.png", f"{scenario.name}: isolated FE system")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        _publish(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    m = summary["metrics"]
    print(
        f"stickjax: {scenario.name}: period {m['step_period_ms']} ms, flexion fraction "
        f"{m['fti_flexion_fraction']}, γ {m['fti_min_deg']}–{m['fti_max_deg']}° → {out}/summary.json",
        file=sys.stderr,
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stickjax", description="Stick insect middle-leg neuro-mechanics in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="run one scenario and write summary.json, trajectory.npz, figure.png")
    sim.add_argument("config", help="scenario TOML file, e.g. configs/fti_forward.toml")
    sim.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key (commands.g_app5_ns=0.2) or a parameter (params.cpg.g_leak_ns=[0.3,0.2])",
    )
    sim.add_argument("--out", required=True, help="output folder")
    sim.add_argument("--no-progress", action="store_true", help="no progress bar")
    sim.add_argument("--no-figure", action="store_true", help="skip the PNG figure")
    sim.set_defaults(func=cmd_simulate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
