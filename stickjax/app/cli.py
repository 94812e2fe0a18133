"""Command line: one sub-command per job, each a thin shell over :mod:`stickjax.app.jobs`.

* ``stickjax simulate CONFIG [--set key=value ...] --out DIR``
* ``stickjax fit CONFIG [--data PATH] [--set ...] --out DIR [--resume] [--synthetic-if-missing]``
* ``stickjax evaluate FIT_JSON --trial TRIAL_CSV --leg LM --refit drive --out DIR``
* ``stickjax sweep CONFIG [--set ...] --out DIR [--resume] [--local-processes N]``
* ``stickjax sensitivity CONFIG [--set ...] --out DIR [--check N]``
* ``stickjax replay CONFIG [--data PATH] [--set ...] --out DIR``

This module only parses the arguments, stages the output folder and prints. Bad input (a
missing file, unknown keys, a negative conductance, NaN, an unknown solver) exits with status 2
and every problem of the file, one ``file: dotted.key: message`` line each; a failed run exits
with status 1. Results are written into a temporary folder and moved into ``DIR`` only when
complete, so nothing is ever half-written.

``DIR`` is checked before any compute: a folder that exists and is not empty is refused unless
``--overwrite`` is given, and one that cannot be written is refused. A fit's checkpoint lives
beside ``DIR`` (``.DIR.checkpoint.npz``), so a killed fit leaves no partial ``DIR`` behind.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from stickjax.app.cli_batch import cmd_sensitivity, cmd_sweep
from stickjax.app.cli_common import enable_x64, fail_job, format_value, is_writer, join_cluster, say
from stickjax.app.cluster import add_arguments as add_cluster_arguments
from stickjax.app.outputs import check_out, checkpoint_path, chunks_path, staging


def cmd_simulate(args: argparse.Namespace) -> int:
    enable_x64()
    from stickjax.app.jobs import run_simulate
    from stickjax.io.errors import ConfigError
    from stickjax.io.job_files import load_scenario

    try:
        scenario = load_scenario(args.config, args.set)
    except ConfigError as err:
        return fail_job(str(err))
    run = scenario.run
    say(f"stickjax: simulating {scenario.name}: {run.t_end_ms:.0f} ms with {scenario.resolved['solver']['name']}")
    record = run_simulate(scenario, progress=run.t_end_ms >= 2000.0 and not args.no_progress)
    if not record.ok:
        s = record.summary["solver"]
        return fail_job(
            f"the solver did not finish {scenario.name} (result code {s['result_code']}, {s['num_steps']} steps); "
            "nothing was written. Try tighter tolerances or another solver.",
            code=1,
        )
    out = Path(args.out)
    with staging(out) as tmp:
        record.write(tmp, figures=not args.no_figure)
    m = record.summary["metrics"]
    say(
        f"stickjax: {scenario.name}: period {format_value(m['step_period_ms'], 1, ' ms')}, flexion fraction "
        f"{format_value(m['fti_flexion_fraction'])}, γ {format_value(m['fti_min_deg'], 1)}–{format_value(m['fti_max_deg'], 1, '°')} "
        f"→ {out}/summary.json"
    )
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    enable_x64()
    from stickjax.app.jobs import run_fit
    from stickjax.io.errors import ConfigError, DataError
    from stickjax.io.job_files import load_fit_job

    if args.cv and (args.local_processes or args.distributed or args.coordinator):
        return fail_job("--cv runs its folds in --workers processes of its own; it does not join a cluster")
    if not args.local_processes:  # join before anything touches a device (JAX requires it)
        failed = join_cluster(args)
        if failed is not None:
            return failed
    try:
        job = load_fit_job(args.config, args.set)
    except ConfigError as err:
        return fail_job(str(err))
    out = Path(args.out)
    if args.cv:
        if args.start_from:
            return fail_job("--start-from applies to a fit, not to --cv (each fold starts from the parameter file)")
        return _run_cv(job, args, out)
    if args.local_processes:
        from stickjax.app.cluster import child_argv, launch_local

        return launch_local(child_argv(args.argv), args.local_processes, say)
    from stickjax.fit.processes import per_process_path

    checkpoint = checkpoint_path(out)
    mine = per_process_path(checkpoint)  # one checkpoint file per process
    if mine.exists() and not args.resume:
        return fail_job(f"{mine} exists from an earlier run: pass --resume to continue it, or remove it")
    had_checkpoint = mine.exists()
    if had_checkpoint:
        from stickjax.fit.descent import check_checkpoint

        try:
            check_checkpoint(mine)
        except ValueError as err:
            return fail_job(str(err))

    def undo():  # a failed fit leaves no checkpoint behind that it made (a resumed one keeps its own)
        if not had_checkpoint:
            mine.unlink(missing_ok=True)

    try:
        record = run_fit(
            job,
            data=args.data,
            synthetic_if_missing=args.synthetic_if_missing,
            checkpoint=checkpoint,
            resume=args.resume,
            start_from=args.start_from,
            progress=not args.no_progress,
            log=say,
        )
    except (DataError, ValueError) as err:
        undo()
        return fail_job(str(err))
    except RuntimeError as err:
        undo()
        return fail_job(str(err), code=1)
    if is_writer():
        with staging(out) as tmp:
            record.write(tmp, figures=not args.no_figure)
    mine.unlink(missing_ok=True)
    if not is_writer():
        return 0
    result, tag = record.result, " [SYNTHETIC]" if record.record["synthetic"] else ""
    say(
        f"stickjax: fit done{tag}: best loss {result.best_loss[result.best_start]:.4g} after {result.steps_run} "
        f"steps → {out}/fit.json"
    )
    lsq = record.record.get("least_squares") or record.record.get("cmaes")
    if lsq:
        counts = {f: lsq["exit_flags"].count(f) for f in dict.fromkeys(lsq["exit_flags"])}
        name = "least squares" if lsq["method"] == "lm" else "CMA-ES"
        say(
            f"stickjax: {name}: {lsq['starts_converged_fraction']:.0%} of {len(lsq['exit_flags'])} starts "
            f"converged ({', '.join(f'{n} {f}' for f, n in counts.items())}); the best loss was found by "
            f"{lsq['best_found_by']} (within {lsq['best_found_within']:g})"
        )
    for name, m in record.record["metrics"].items():
        met = m.get("t10_met", {})
        say(
            f"stickjax: {name}{tag}: γ range error {format_value(m['fti_range_error_deg'], 2, '°')}, flexing fraction error "
            f"{format_value(m['flexing_fraction_error'])}, waveform RMSE {format_value(m['waveform_rmse_deg'], 2, '°')}"
            + (f"; T10 met: {met['all']}" if "all" in met else "")
        )
    return 0


def _run_cv(job, args: argparse.Namespace, out: Path) -> int:
    from stickjax.app.cv_job import run_cv
    from stickjax.io.errors import DataError

    try:
        with staging(out) as tmp:
            record = run_cv(
                job,
                tmp,
                data=args.data,
                workers=args.workers,
                figures=not args.no_figure,
                progress=not args.no_progress,
                log=say,
            )
            record.write(tmp, figures=not args.no_figure)
    except (DataError, ValueError) as err:
        return fail_job(str(err))
    except RuntimeError as err:
        return fail_job(str(err), code=1)
    met = sum(bool(r["t10_met"]) for r in record.rows)
    say(f"stickjax: cross-validation: T10 met on {met} of {len(record.rows)} held-out trial-legs → {out}/cv.md")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    enable_x64()
    from stickjax.app.jobs import run_evaluate
    from stickjax.io.errors import ConfigError, DataError

    if args.trial is None:
        return fail_job(
            "evaluate: name the trial with --trial TRIAL (a CSV path or a trial name); --data is the data root, "
            "as in the other jobs (it named the trial before 2026-12-17)"
        )
    try:
        record = run_evaluate(
            args.params,
            args.trial,
            args.leg,
            data_root=args.data_root,
            refit=args.refit,
            g_app5=args.g_app5,
            g_app6=args.g_app6,
            transient_ms=args.transient_ms,
        )
    except (ConfigError, DataError, ValueError) as err:
        return fail_job(str(err))
    except RuntimeError as err:
        return fail_job(str(err), code=1)
    with staging(Path(args.out)) as tmp:
        record.write(tmp)
    m = record.metrics
    say(
        f"stickjax: {m['trial']}: γ range error {format_value(m['fti_range_error_deg'], 2, '°')}, period error "
        f"{format_value(m['period_error_frac'])}, flexing fraction error {format_value(m['flexing_fraction_error'])}"
        + (
            f", waveform RMSE {format_value(m['waveform_rmse_deg'], 2, '°')} (null {format_value(m['null_waveform_rmse_deg'], 2, '°')})"
            f"; T10 met: {m['t10_met']['all']}"
            if "null_waveform_rmse_deg" in m
            else ""
        )
        + f" → {args.out}/metrics.json"
    )
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    enable_x64()
    from stickjax.app.jobs import run_replay
    from stickjax.io.errors import ConfigError, DataError
    from stickjax.io.job_files import load_replay_job

    try:
        job = load_replay_job(args.config, args.set)
        record = run_replay(job, data=args.data, log=say)
    except (ConfigError, DataError, ImportError) as err:
        return fail_job(str(err))
    with staging(Path(args.out)) as tmp:
        record.write(tmp, figures=not args.no_figure, log=say)
    m = record.summary["metrics"]
    if job.kind == "curve_walking":
        a, b, t8 = m["backward"], m["sideward"], m["T8"]
        say(
            f"stickjax: heading change backward {a['heading_change_deg']:.1f}°, sideward "
            f"{b['heading_change_deg']:.1f}° (ratio {t8['heading_ratio_backward_over_sideward']:.2f}); "
            f"stride path (phase mean) {a['stride_path_phase_mean_mm']:.1f} / {b['stride_path_phase_mean_mm']:.1f} mm "
            f"(ratio {t8['distance_ratio_sideward_over_backward']:.2f}), "
            f"arc {a['path_length_mm']:.1f} / {b['path_length_mm']:.1f} mm; T8 met: {t8['met']} → {args.out}/summary.json"
        )
    else:
        say(
            f"stickjax: speed ratio {m['speed_ratio']:.2f}, heading change error {m['heading_change_error_deg']:.1f}° "
            f"→ {args.out}/summary.json"
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stickjax", description="Stick insect middle-leg neuro-mechanics in JAX.")
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p, set_help: str):
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=set_help)
        p.add_argument("--out", required=True, help="output folder")
        p.add_argument("--overwrite", action="store_true", help="replace the results in a non-empty --out folder")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.add_argument("--no-figure", action="store_true", help="skip the PNG figures")

    sim = sub.add_parser("simulate", help="run one scenario and write summary.json, trajectory.npz, figure.png")
    sim.add_argument("config", help="scenario TOML file, e.g. configs/fti_forward.toml")
    common(sim, "override a scenario key (commands.g_app5_ns=0.2) or a parameter (params.cpg.g_leak_ns=[0.3,0.2])")
    sim.set_defaults(func=cmd_simulate)

    fit = sub.add_parser(
        "fit", help="fit parameters to recorded FTi data; writes fit.json, params.fitted.toml, figures"
    )
    fit.add_argument("config", help="fit job TOML, e.g. configs/fit_fti.toml")
    fit.add_argument(
        "--data", default=None, help="data root (default: config data.root, $STICKJAX_DATA, ../shared/data)"
    )
    fit.add_argument(
        "--resume", action="store_true", help="continue from the checkpoint beside OUT (.OUT.checkpoint.npz)"
    )
    fit.add_argument(
        "--start-from",
        default=None,
        metavar="FIT_JSON",
        help="start the shared values from an earlier fit.json (priors stay on the parameter file)",
    )
    fit.add_argument(
        "--cv", action="store_true", help="leave-one-trial-out cross-validation over data.fit; writes cv.json/.csv/.md"
    )
    fit.add_argument("--workers", type=int, default=1, help="with --cv: folds run in this many processes")
    fit.add_argument(
        "--synthetic-if-missing",
        action="store_true",
        help="without the recorded data, fit a model-generated reference (labelled synthetic)",
    )
    common(fit, "override a job key (fit.steps=20)")
    add_cluster_arguments(fit)
    fit.set_defaults(func=cmd_fit)

    ev = sub.add_parser("evaluate", help="compare a parameter set with a recorded trial; writes metrics.json")
    ev.add_argument("params", help="fit.json of a fit, or a parameter TOML file")
    ev.add_argument("--trial", default=None, help="trial CSV path, or a trial name looked up under --data")
    ev.add_argument(
        "--data",
        "--data-root",
        dest="data_root",
        default=None,
        help="data root for trial names, as in the other jobs (default $STICKJAX_DATA or ../shared/data)",
    )
    ev.add_argument("--leg", default="LM", help="leg prefix: LF LM LH RF RM RH (default LM)")
    ev.add_argument(
        "--refit",
        choices=["drive"],
        default=None,
        help="with a joint fit.json: refit only the trial-leg's drive level, to its period (T10 protocol)",
    )
    ev.add_argument("--g-app5", type=float, default=None, help="override g_app5 (nS); default from fit.json or 0.2095")
    ev.add_argument("--g-app6", type=float, default=None, help="override g_app6 (nS); default from fit.json or 0.1")
    ev.add_argument("--transient-ms", type=float, default=2000.0, help="model transient to skip (ms)")
    ev.add_argument("--out", required=True, help="output folder")
    ev.add_argument("--overwrite", action="store_true", help="replace the results in a non-empty --out folder")
    ev.set_defaults(func=cmd_evaluate)

    sw = sub.add_parser(
        "sweep", help="run a parameter grid, sharded over local devices; writes sweep.csv/.npz, heatmap"
    )
    sw.add_argument("config", help="sweep job TOML, e.g. configs/sweep_gapp.toml")
    common(sw, "override a job key (sweep.chunk_size=32)")
    sw.add_argument(
        "--resume", action="store_true", help="continue a killed sweep from its finished chunks (kept beside --out)"
    )
    add_cluster_arguments(sw)
    sw.set_defaults(func=cmd_sweep)

    se = sub.add_parser(
        "sensitivity",
        help="∂(gait metric)/∂ln(parameter) for every parameter of a scenario, by reverse mode; "
        "writes sensitivity.json, sensitivity.png",
    )
    se.add_argument("config", help="scenario TOML, e.g. configs/fti_forward.toml or configs/leg_forward.toml")
    se.add_argument(
        "--check", type=int, default=10, help="entries (the largest) checked against central differences (default 10)"
    )
    se.add_argument(
        "--tolerance",
        type=float,
        default=1e-8,
        help="rtol = atol of the runs (default 1e-8; the scenario's, where tighter): at the scenarios' 1e-6 the "
        "reverse-mode derivative of the solver's discretisation strays from the model's (docs/fitting.md)",
    )
    common(se, "override a scenario key (simulation.t_end_ms=6000)")
    se.set_defaults(func=cmd_sensitivity)

    rp = sub.add_parser(
        "replay", help="six-legged MJX replay: curve walking (T8) or recorded kinematics; writes summary.json, figures"
    )
    rp.add_argument("config", help="replay job TOML, e.g. configs/curve_walking.toml")
    rp.add_argument(
        "--data", default=None, help="data root for recorded trials (default: $STICKJAX_DATA or ../shared/data)"
    )
    common(rp, "override a job key (body.grip_friction=1.0)")
    rp.set_defaults(func=cmd_replay)
    return parser


def main(argv: list[str] | None = None) -> int:
    from stickjax.fit.processes import PeerLost

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    problem = check_out(Path(args.out), args.overwrite)
    if problem:
        return fail_job(problem)
    try:
        return args.func(args)
    except PeerLost as err:
        from stickjax.app.cluster import abandon

        kept = ""
        if args.command == "sweep" and chunks_path(Path(args.out)).exists():
            kept = f"; the finished chunks are kept in {chunks_path(Path(args.out))}: rerun with --resume"
        abandon(f"stickjax: error: {err}; nothing was written to {args.out}{kept}", say)
        return 1
    except OSError as err:  # e.g. a full disk while writing: the staging folder is already gone
        where = f" ({err.filename})" if getattr(err, "filename", None) else ""
        return fail_job(
            f"could not write the results{where}: {err.strerror or err}; nothing was written to {args.out}", code=1
        )


if __name__ == "__main__":
    sys.exit(main())
