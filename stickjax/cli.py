"""Command line: one sub-command per job.

* ``stickjax simulate CONFIG [--set key=value ...] --out DIR``
* ``stickjax fit CONFIG [--data PATH] [--set ...] --out DIR [--resume] [--synthetic-if-missing]``
* ``stickjax evaluate PARAMS --data TRIAL_CSV --leg LM --out DIR``
* ``stickjax sweep CONFIG [--set ...] --out DIR``

Bad input (missing file, unknown key, negative conductance, NaN, unknown solver) exits with
status 2 and a message naming the problem; a failed run exits with status 1. Results are
written into a temporary folder and moved into ``DIR`` only when complete, so nothing is ever
half-written.
"""

from __future__ import annotations

import argparse
import contextlib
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


@contextlib.contextmanager
def _staging(out: Path):
    """A temporary folder next to ``out`` whose files are moved into ``out`` on success and
    deleted on failure, so a result folder is never half-written."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        yield tmp
        _publish(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _x64():
    import jax

    jax.config.update("jax_enable_x64", True)
    return jax


def _versions() -> dict[str, str]:
    from importlib.metadata import version

    out = {}
    for pkg in ("stickjax", "jax", "jaxlib", "diffrax", "equinox", "optax"):
        try:
            out[pkg] = version(pkg)
        except Exception:  # noqa: BLE001 - a missing distribution is reported, not fatal
            out[pkg] = "unknown"
    return out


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
    if scenario.system == "leg":
        from stickjax.leg import leg_arrays, leg_metrics

        arrays = leg_arrays(model, traj)
        freeze = scenario.commands["g_freeze_ns"]["times_ms"]
        metrics = leg_metrics(arrays, scenario.transient_ms, freeze[0] if freeze else None)
    else:
        arrays = traj.to_numpy()
        metrics = fe_metrics(traj, scenario.transient_ms)
    summary = {
        "scenario": scenario.name,
        "config": {"path": args.config, **scenario.resolved},
        "stickjax_version": sj.__version__,
        "metrics": metrics,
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
    with _staging(out) as tmp:
        np.savez_compressed(tmp / "trajectory.npz", **arrays)
        (tmp / "params.resolved.toml").write_text(
            params_to_toml(model, provenance, f"Parameters used by scenario {scenario.name} (resolved)")
        )
        if not args.no_figure:
            from stickjax.plotting import fe_figure, freeze_figure, leg_figure

            if scenario.system == "leg":
                label = f"{scenario.name}: three-joint leg ({Path(scenario.params_path).name})"
                leg_figure(arrays, tmp / "figure.png", label)
                if freeze:
                    freeze_figure(arrays, tmp / "freeze.png", label, freeze[0])
            else:
                fe_figure(arrays, tmp / "figure.png", f"{scenario.name}: isolated FE system")
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    m = summary["metrics"]
    print(
        f"stickjax: {scenario.name}: period {m['step_period_ms']} ms, flexion fraction "
        f"{m['fti_flexion_fraction']}, γ {m['fti_min_deg']}–{m['fti_max_deg']}° → {out}/summary.json",
        file=sys.stderr,
    )
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    _x64()
    from stickjax.config import ConfigError, params_to_toml
    from stickjax.data import DataError
    from stickjax.job_configs import load_fit_job
    from stickjax.jobs import run_fit_job, t10_summary

    try:
        job = load_fit_job(args.config, args.set)
    except ConfigError as err:
        return _fail(str(err))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / "checkpoint.npz"
    if checkpoint.exists() and not args.resume:
        return _fail(f"{checkpoint} exists from an earlier run: pass --resume to continue it, or remove it")
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    try:
        record, result, evaluations, provenance = run_fit_job(
            job,
            data=args.data,
            synthetic_if_missing=args.synthetic_if_missing,
            checkpoint=checkpoint,
            resume=args.resume,
            progress=not args.no_progress,
            log=log,
        )
    except (DataError, ValueError) as err:
        return _fail(str(err))
    except RuntimeError as err:
        return _fail(str(err), code=1)
    record["versions"] = _versions()
    with _staging(out) as tmp:
        header = (
            f"FE parameters fitted by `stickjax fit {args.config}` to {', '.join(record['fit_trials'])}"
            + (" (SYNTHETIC reference)" if record["synthetic"] else "")
            + f".\nCommands (not part of this file): {record['commands']}"
        )
        (tmp / "params.fitted.toml").write_text(params_to_toml(result.subject.model, provenance, header))
        if not args.no_figure:
            from stickjax.plotting import fit_figures

            record["figures"] = fit_figures(tmp, evaluations, result.loss_history, result.best_start)
        (tmp / "fit.json").write_text(json.dumps(record, indent=2) + "\n")
    checkpoint.unlink(missing_ok=True)
    worst = t10_summary(record)
    tag = " [SYNTHETIC]" if record["synthetic"] else ""
    log(
        f"stickjax: fit done{tag}: best loss {result.best_loss[result.best_start]:.4g} after {result.steps_run} steps → {out}/fit.json"
    )
    if worst:
        log(
            f"stickjax: held-out{tag}: γ range error {worst['fti_range_error_deg']:.2f}°, period error "
            f"{100 * worst['period_error_frac']:.1f} %, flexing fraction error {worst['flexing_fraction_error']:.3f}"
        )
    return 0


def _model_from_params(path: Path, g_app5: float | None, g_app6: float | None):
    """(model, commands, description) from a fit.json or a parameter TOML file."""
    import stickjax as sj
    from stickjax.job_configs import build_commands

    if path.suffix == ".json":
        try:
            record = json.loads(path.read_text())
            params_file = path.parent / record["params_file"]
            commands = dict(record["commands"])
        except (OSError, ValueError, KeyError) as err:
            raise sj.ConfigError(f"{path}: not a stickjax fit.json ({err})") from err
    else:
        params_file = path
        commands = {"g_app5_ns": 0.2095, "g_app6_ns": 0.1000}  # published forward drives
    if g_app5 is not None:
        commands["g_app5_ns"] = g_app5
    if g_app6 is not None:
        commands["g_app6_ns"] = g_app6
    model, _ = sj.load_params(params_file)
    return model, build_commands(commands), {"params_file": str(params_file), "commands": commands}


def cmd_evaluate(args: argparse.Namespace) -> int:
    _x64()
    from stickjax.config import ConfigError
    from stickjax.data import DataError, load_trial
    from stickjax.evaluation import evaluate_trial

    try:
        model, commands, desc = _model_from_params(Path(args.params), args.g_app5, args.g_app6)
        trial = load_trial(args.data, args.leg, root=args.data_root)
        metrics, _ = evaluate_trial(model, commands, trial, transient_ms=args.transient_ms)
    except (ConfigError, DataError, ValueError) as err:
        return _fail(str(err))
    except RuntimeError as err:
        return _fail(str(err), code=1)
    record = {"params": args.params, **desc, **metrics, "versions": _versions()}
    with _staging(Path(args.out)) as tmp:
        (tmp / "metrics.json").write_text(json.dumps(record, indent=2) + "\n")
    print(
        f"stickjax: {trial.label}: γ range error {metrics['fti_range_error_deg']}°, period error "
        f"{metrics['period_error_frac']}, flexing fraction error {metrics['flexing_fraction_error']} → {args.out}/metrics.json",
        file=sys.stderr,
    )
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    jax = _x64()
    from stickjax.config import ConfigError
    from stickjax.job_configs import load_sweep_job
    from stickjax.sweeps import grid, sweep

    try:
        job = load_sweep_job(args.config, args.set)
    except ConfigError as err:
        return _fail(str(err))
    model, _ = job.load_model()
    samples = grid(job.axes)
    n = len(next(iter(samples.values())))
    print(f"stickjax: sweep {job.name}: {n} simulations on {jax.local_device_count()} device(s)", file=sys.stderr)
    result = sweep(model, job.build_commands(), samples, options=job.options, progress=not args.no_progress)
    failed = [i for i, ok in enumerate(result.metrics["ok"]) if not ok]
    summary = {
        "job": job.name,
        "config": {"path": args.config, **job.resolved},
        "n_samples": result.n,
        "n_failed": result.n_failed,
        "failed_samples": [{k: float(v[i]) for k, v in result.samples.items()} for i in failed],
        "n_oscillating": int(result.metrics["oscillating"].sum()),
        "n_devices": result.n_devices,
        "devices": [str(d) for d in jax.local_devices()],
        "chunk_size": result.chunk_size,
        "wall_time_s": result.wall_time_s,
        "compile_time_s": result.compile_time_s,
        "versions": _versions(),
    }
    with _staging(Path(args.out)) as tmp:
        result.write_csv(tmp / "sweep.csv")
        result.write_npz(tmp / "sweep.npz")
        axes = list(job.axes)
        if len(axes) == 2 and not args.no_figure:
            from stickjax.plotting import sweep_heatmap

            sweep_heatmap(
                tmp / "heatmap.png", result.samples[axes[0]], result.samples[axes[1]], result.metrics, axes[0], axes[1]
            )
        (tmp / "sweep.json").write_text(json.dumps(summary, indent=2) + "\n")
    if result.n_failed:
        print(
            f"stickjax: {result.n_failed} of {result.n} samples failed (ok = 0 in sweep.csv; listed in sweep.json)",
            file=sys.stderr,
        )
    print(f"stickjax: sweep done in {result.wall_time_s:.1f} s → {args.out}/sweep.csv", file=sys.stderr)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    _x64()
    import numpy as np

    from stickjax.config import ConfigError, load_params
    from stickjax.data import DataError
    from stickjax.job_configs import load_replay_job

    try:
        job = load_replay_job(args.config, args.set)
    except ConfigError as err:
        return _fail(str(err))
    try:
        from stickjax.replay import _mujoco

        _mujoco()
    except ImportError as err:
        return _fail(str(err))
    t0 = time.perf_counter()
    summary: dict = {"job": job.name, "kind": job.kind, "config": {"path": args.config, **job.resolved}}
    if job.kind == "curve_walking":
        from stickjax.curve_walking import run_curve_walking

        model, _ = load_params(job.params_path, "leg")
        print(f"stickjax: {job.name}: simulating both middle legs, then replaying turns A and B", file=sys.stderr)
        result, legs, metrics = run_curve_walking(model, job.walking, job.geometry, job.options)
        summary["metrics"] = metrics
        summary["period_ms"] = legs["period_ms"]
        summary["turn_commands_ms_after_transient"] = legs["commands_ms"]
        if not result.ok.all():
            print(
                f"stickjax: replay diverged for scenario(s) {result.failed} (ok = false in summary.json)",
                file=sys.stderr,
            )
    else:
        from stickjax.recorded_walking import load_six_legs, replay_recorded

        try:
            trial = load_six_legs(job.trial, args.data or job.data_root, job.geometry)
        except DataError as err:
            return _fail(str(err))
        print(f"stickjax: {job.name}: replaying {trial.name} ({trial.t_s[-1]:.1f} s, six legs)", file=sys.stderr)
        result, metrics = replay_recorded(trial, job.geometry)
        summary["metrics"] = metrics
    summary["wall_time_s"] = time.perf_counter() - t0
    summary["versions"] = _versions()
    with _staging(Path(args.out)) as tmp:
        np.savez_compressed(
            tmp / "replay.npz",
            t_s=result.t_s,
            x_mm=result.x_mm,
            y_mm=result.y_mm,
            height_mm=result.height_mm,
            heading_deg=result.heading_deg,
            contact=result.contact,
        )
        if not args.no_figure:
            from stickjax.plotting import body_paths_figure, frame_strip_figure, replay_animation

            if job.kind == "curve_walking":
                from stickjax.curve_walking import TURNS, curve_walking_inputs

                angles, _ = curve_walking_inputs(legs, job.geometry)
                labels = [f"turn {'AB'[i]}: inner leg {t}" for i, t in enumerate(TURNS)]
                body_paths_figure(
                    result,
                    labels,
                    tmp / "paths.png",
                    "Curve walking (cf. Knops et al. 2013 Fig. 10)",
                    step_period_s=legs["period_ms"] / 1000.0,
                )
                summary["frames_renderer"] = frame_strip_figure(
                    result, angles, job.geometry, labels, tmp / "frames.png"
                )
                if summary["frames_renderer"] == "matplotlib":
                    print("stickjax: frames.png drawn with matplotlib (no OpenGL context for MuJoCo)", file=sys.stderr)
                replay_animation(result, angles, job.geometry, labels, tmp / "turns.gif")
            else:
                body_paths_figure(
                    result,
                    [f"replay of {trial.name}"],
                    tmp / "paths.png",
                    f"Recorded kinematics replayed: {trial.name}",
                )
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    m = summary["metrics"]
    if job.kind == "curve_walking":
        print(
            f"stickjax: heading change backward {m['backward']['heading_change_deg']:.1f}°, sideward "
            f"{m['sideward']['heading_change_deg']:.1f}° (ratio {m['T8']['heading_ratio_backward_over_sideward']:.2f}); "
            f"stride path {m['backward']['stride_path_mm']:.1f} / {m['sideward']['stride_path_mm']:.1f} mm, "
            f"arc {m['backward']['path_length_mm']:.1f} / {m['sideward']['path_length_mm']:.1f} mm; "
            f"T8 met: {m['T8']['met']} → {args.out}/summary.json",
            file=sys.stderr,
        )
    else:
        print(
            f"stickjax: speed ratio {m['speed_ratio']:.2f}, heading change error {m['heading_change_error_deg']:.1f}° → {args.out}/summary.json",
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

    def common(p):
        p.add_argument(
            "--set", action="append", default=[], metavar="KEY=VALUE", help="override a job key (fit.steps=20)"
        )
        p.add_argument("--out", required=True, help="output folder")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.add_argument("--no-figure", action="store_true", help="skip the PNG figures")

    fit = sub.add_parser(
        "fit", help="fit parameters to recorded FTi data; writes fit.json, params.fitted.toml, figures"
    )
    fit.add_argument("config", help="fit job TOML, e.g. configs/fit_fti.toml")
    fit.add_argument(
        "--data", default=None, help="data root (default: config data.root, $STICKJAX_DATA, ../shared/data)"
    )
    fit.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz")
    fit.add_argument(
        "--synthetic-if-missing",
        action="store_true",
        help="without the recorded data, fit a model-generated reference (labelled synthetic)",
    )
    common(fit)
    fit.set_defaults(func=cmd_fit)

    ev = sub.add_parser("evaluate", help="compare a parameter set with a recorded trial; writes metrics.json")
    ev.add_argument("params", help="fit.json of a fit, or a parameter TOML file")
    ev.add_argument("--data", required=True, help="trial CSV path (or a trial name, looked up under --data-root)")
    ev.add_argument(
        "--data-root", default=None, help="data root for trial names (default $STICKJAX_DATA or ../shared/data)"
    )
    ev.add_argument("--leg", default="LM", help="leg prefix: LF LM LH RF RM RH (default LM)")
    ev.add_argument("--g-app5", type=float, default=None, help="override g_app5 (nS); default from fit.json or 0.2095")
    ev.add_argument("--g-app6", type=float, default=None, help="override g_app6 (nS); default from fit.json or 0.1")
    ev.add_argument("--transient-ms", type=float, default=2000.0, help="model transient to skip (ms)")
    ev.add_argument("--out", required=True, help="output folder")
    ev.set_defaults(func=cmd_evaluate)

    sw = sub.add_parser(
        "sweep", help="run a parameter grid, sharded over local devices; writes sweep.csv/.npz, heatmap"
    )
    sw.add_argument("config", help="sweep job TOML, e.g. configs/sweep_gapp.toml")
    common(sw)
    sw.set_defaults(func=cmd_sweep)

    rp = sub.add_parser(
        "replay", help="six-legged MJX replay: curve walking (T8) or recorded kinematics; writes summary.json, figures"
    )
    rp.add_argument("config", help="replay job TOML, e.g. configs/curve_walking.toml")
    rp.add_argument(
        "--data", default=None, help="data root for recorded trials (default: $STICKJAX_DATA or ../shared/data)"
    )
    common(rp)
    rp.set_defaults(func=cmd_replay)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
