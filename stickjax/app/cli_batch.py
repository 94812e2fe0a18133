"""The batch sub-commands of :mod:`stickjax.app.cli`: ``sweep`` (a parameter grid, over devices
and processes, resumable) and ``sensitivity`` (reverse-mode sensitivity maps)."""

from __future__ import annotations

import argparse
from pathlib import Path

from stickjax.app.cli_common import enable_x64, fail_job, format_value, is_writer, join_cluster, say
from stickjax.app.outputs import chunks_path, staging


def cmd_sweep(args: argparse.Namespace) -> int:
    enable_x64()
    import jax

    from stickjax.app.jobs import run_sweep
    from stickjax.io.errors import ConfigError
    from stickjax.io.job_files import load_sweep_job

    if not args.local_processes:  # join before anything touches a device (JAX requires it)
        failed = join_cluster(args)
        if failed is not None:
            return failed
    try:
        job = load_sweep_job(args.config, args.set)
    except ConfigError as err:
        return fail_job(str(err))
    out = Path(args.out)
    store = chunks_path(out)
    if store.exists() and not args.resume:
        return fail_job(
            f"{store} holds the finished chunks of an earlier run: pass --resume to continue it, or remove it"
        )
    if args.local_processes:
        from stickjax.app.cluster import child_argv, launch_local

        return launch_local(child_argv(args.argv), args.local_processes, say)
    n = 1
    for axis in job.axes.values():
        n *= len(axis)
    where = f"{jax.local_device_count()} device(s)" + (
        f" in each of {jax.process_count()} processes" if jax.process_count() > 1 else ""
    )
    if is_writer():
        say(f"stickjax: sweep {job.name}: {n} simulations on {where}")
    try:
        record = run_sweep(job, progress=not args.no_progress, checkpoint_dir=store, resume=args.resume)
    except ValueError as err:  # e.g. the chunk store of another sweep
        return fail_job(str(err))
    if not is_writer():
        return 0
    if record.result.resumed_chunks:
        say(f"stickjax: {record.result.resumed_chunks} finished chunks were taken from {store}")
    with staging(out) as tmp:
        record.write(tmp, figures=not args.no_figure)
    import shutil

    shutil.rmtree(store, ignore_errors=True)
    result = record.result
    for line in fallback_lines(result.fallback):
        say(line)
    if result.n_failed:
        say(f"stickjax: {result.n_failed} of {result.n} samples failed (ok = 0 in sweep.csv; listed in sweep.json)")
    say(f"stickjax: sweep done in {result.wall_time_s:.1f} s → {args.out}/sweep.csv")
    return 0


def fallback_lines(fb: dict | None) -> list[str]:
    """What the CLI says of a sweep's stiff fallback (``SweepResult.fallback``): each pass that
    was tried, with how many it finished, and the failed samples it did not try."""
    lines = []
    if fb and fb["tried"]:
        lines.append(
            f"stickjax: the explicit solver gave up on {fb['tried']} samples; {fb['solver']} finished "
            f"{fb['finished']} of them ({fb['wall_time_s']:.1f} s; the solver column of sweep.csv)"
        )
    for key in ("newton_retry", "long_retry"):
        p = (fb or {}).get(key)
        if p and p["tried"]:
            budget = f" with {p['max_steps']} steps" if "max_steps" in p else ""
            lines.append(
                f"stickjax: {p['solver']}{budget} finished {p['finished']} of the {p['tried']} left "
                f"({p['wall_time_s']:.1f} s)"
            )
    if fb and fb.get("not_tried_non_finite_start"):
        lines.append(
            f"stickjax: {fb['not_tried_non_finite_start']} failed samples have a vector field that is not finite "
            "at their start (a NaN or out-of-range parameter): not run again"
        )
    return lines


def cmd_sensitivity(args: argparse.Namespace) -> int:
    enable_x64()
    from stickjax.app.sensitivity_job import run_sensitivity
    from stickjax.io.errors import ConfigError
    from stickjax.io.job_files import load_scenario

    if args.check < 0:
        return fail_job("--check must be ≥ 0")
    if not args.tolerance > 0:
        return fail_job("--tolerance must be > 0")
    try:  # the scenario's own settings, then the gradient's tolerance (unless the scenario's is tighter)
        scenario = load_scenario(args.config, args.set)
        t = min(args.tolerance, scenario.run.rtol), min(args.tolerance, scenario.run.atol)
        scenario = load_scenario(args.config, [*args.set, f"solver.rtol={t[0]!r}", f"solver.atol={t[1]!r}"])
    except ConfigError as err:
        return fail_job(str(err))
    say(f"stickjax: sensitivity of {scenario.name} ({scenario.system}, {Path(scenario.params_path).name})")
    try:
        record = run_sensitivity(scenario, check=args.check, log=say)
    except RuntimeError as err:
        return fail_job(str(err), code=1)
    with staging(Path(args.out)) as tmp:
        record.write(tmp, figures=not args.no_figure)
    cd = record.summary["central_difference_check"]
    worst = cd["max_relative_error"]
    say(
        f"stickjax: {record.summary['n_parameters']} parameters; {len(cd['entries'])} entries checked against central "
        f"differences, largest relative difference {format_value(worst, 4)} → {args.out}/sensitivity.json"
    )
    return 0
