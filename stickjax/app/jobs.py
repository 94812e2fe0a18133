"""One entry point per job: :func:`run_simulate`, :func:`run_fit`, :func:`run_evaluate`,
:func:`run_sweep` and :func:`run_replay`.

Each takes a loaded job (:mod:`stickjax.io.job_files`) and returns a record: the numbers of
``summary.json`` / ``fit.json`` / ``metrics.json`` / ``sweep.json`` and the arrays behind them.
Nothing is written until the record's ``write(folder)`` is called, so a research script can run
a job and keep its results in memory::

    from stickjax.app.jobs import run_simulate
    from stickjax.io.job_files import load_scenario

    record = run_simulate(load_scenario("configs/fti_forward.toml"))
    print(record.summary["metrics"]["step_period_ms"])

The command line (:mod:`stickjax.app.cli`) does exactly this, writing into a staging folder
that becomes the output folder only when complete.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from stickjax.app.fit_job import FitRecord, run_fit
from stickjax.app.records import versions, write_json
from stickjax.app.replay_job import ReplayRecord, run_replay
from stickjax.io.job_files import Scenario, SweepJob
from stickjax.io.params import params_to_toml

# ---------------------------------------------------------------------------------------------
# simulate


@dataclasses.dataclass
class SimulateRecord:
    """A simulated scenario: ``summary`` (``summary.json``), the named ``arrays``
    (``trajectory.npz``), the model and its provenance (``params.resolved.toml``)."""

    scenario: Scenario
    summary: dict[str, Any]
    arrays: dict[str, np.ndarray]
    model: Any
    provenance: dict[str, str]

    @property
    def ok(self) -> bool:
        return bool(self.summary["ok"])

    def write(self, folder: Path, figures: bool = True) -> None:
        s = self.scenario
        np.savez_compressed(folder / "trajectory.npz", **self.arrays)  # type: ignore[arg-type]
        header = f"Parameters used by scenario {s.name} (resolved)"
        (folder / "params.resolved.toml").write_text(params_to_toml(self.model, self.provenance, header))
        if figures:
            from stickjax.app.plotting import fe_figure, freeze_figure, leg_figure

            if s.system == "leg":
                label = f"{s.name}: three-joint leg ({Path(s.params_path).name})"
                leg_figure(self.arrays, folder / "figure.png", label)
                freeze = s.commands["g_freeze_ns"]["times_ms"]
                if freeze:
                    freeze_figure(self.arrays, folder / "freeze.png", label, freeze[0])
            else:
                fe_figure(self.arrays, folder / "figure.png", f"{s.name}: isolated FE system")
        write_json(folder / "summary.json", {k: v for k, v in self.summary.items() if k != "ok"})


def run_simulate(scenario: Scenario, *, progress: bool = False) -> SimulateRecord:
    """Simulate one scenario and measure it (:func:`stickjax.analysis.metrics.fe_metrics` or
    :func:`stickjax.analysis.leg_measures.leg_metrics`). A failed solve gives ``ok = False``
    and no metrics."""
    import stickjax as sj
    from stickjax.analysis.leg_measures import leg_arrays, leg_metrics
    from stickjax.analysis.metrics import fe_metrics
    from stickjax.solve.simulate import resolve_backend

    model, provenance = scenario.load_model()
    run = scenario.run
    t0 = time.perf_counter()
    traj = sj.simulate(model, scenario.build_commands(), progress=progress, **run.simulate_kwargs())
    jax.block_until_ready(traj.ys)
    wall = time.perf_counter() - t0
    ok = bool(traj.ok)
    arrays: dict[str, np.ndarray] = {}
    metrics: dict[str, Any] = {}
    if ok and scenario.system == "leg":
        arrays = leg_arrays(model, traj)
        freeze = scenario.commands["g_freeze_ns"]["times_ms"]
        metrics = leg_metrics(arrays, run.transient_ms, freeze[0] if freeze else None)
    elif ok:
        arrays = traj.to_numpy()
        metrics = fe_metrics(traj, run.transient_ms)
    summary = {
        "scenario": scenario.name,
        "config": {"path": scenario.path, **scenario.resolved},
        "stickjax_version": sj.__version__,
        "metrics": metrics,
        "solver": {
            "name": scenario.resolved["solver"]["name"],
            "backend": traj.backend or resolve_backend(run.backend, solver=run.make_solver(), adjoint=run.adjoint),
            "rtol": run.rtol,
            "atol": run.atol,
            "num_steps": int(traj.num_steps),
            "num_rejected_steps": int(traj.num_rejected_steps),
            "result_code": int(traj.result_code),
        },
        "wall_time_s": wall,
        "wall_time_includes_compile": True,
        "ok": ok,
    }
    return SimulateRecord(scenario, summary, arrays, model, provenance)


# ---------------------------------------------------------------------------------------------
# evaluate


@dataclasses.dataclass
class EvaluateRecord:
    """A parameter set against one recorded trial: ``metrics`` is ``metrics.json``."""

    metrics: dict[str, Any]

    def write(self, folder: Path, figures: bool = True) -> None:
        write_json(folder / "metrics.json", self.metrics)


def model_from_params(path: str | Path, g_app5: float | None = None, g_app6: float | None = None):
    """``(model, commands, description)`` from a ``fit.json`` or a parameter TOML file; the
    drives default to the fit's, or to the published forward values."""
    from stickjax.io.errors import ConfigError
    from stickjax.io.params import load_params
    from stickjax.model.fe import FECommands
    from stickjax.model.schedules import Schedule

    path = Path(path)
    if path.suffix == ".json":
        try:
            record = json.loads(path.read_text())
            params_file = path.parent / record["params_file"]
            commands = dict(record["commands"])
        except (OSError, ValueError, KeyError) as err:
            raise ConfigError(f"{path}: not a stickjax fit.json ({err})") from err
    else:
        params_file = path
        commands = {"g_app5_ns": 0.2095, "g_app6_ns": 0.1000}  # published forward drives
    if g_app5 is not None:
        commands["g_app5_ns"] = g_app5
    if g_app6 is not None:
        commands["g_app6_ns"] = g_app6
    model, _ = load_params(params_file)
    fe = FECommands(Schedule.constant(commands["g_app5_ns"]), Schedule.constant(commands["g_app6_ns"]))
    return model, fe, {"params_file": str(params_file), "commands": commands}


def run_evaluate(
    params: str | Path,
    trial: str | Path,
    leg: str = "LM",
    *,
    data_root: str | Path | None = None,
    refit: str | None = None,
    g_app5: float | None = None,
    g_app6: float | None = None,
    transient_ms: float = 2000.0,
) -> EvaluateRecord:
    """Compare the model of ``params`` (a fit.json or a parameter file) with a recorded trial.

    With ``refit="drive"`` and a joint fit's ``fit.json``, the held-out protocol of T10 runs
    (:func:`stickjax.app.fit_job.predict_heldout`): everything shared stays frozen and only the
    trial-leg's drive level is refitted, to its period.
    """
    from stickjax.analysis.evaluation import evaluate_trial
    from stickjax.io.errors import ConfigError
    from stickjax.io.recordings import load_trial

    if refit not in (None, "drive"):
        raise ConfigError(f"--refit: unknown value '{refit}' (only 'drive')")
    path = Path(params)
    record = _read_fit_json(path) if path.suffix == ".json" else None
    joint = record is not None and "heldout_protocol" in record
    if joint and refit != "drive":
        raise ConfigError(f"{path}: a joint fit has one drive level per trial-leg; pass --refit drive")
    if refit == "drive" and not joint:
        raise ConfigError(f"{path}: --refit drive needs the fit.json of a joint fit (stickjax fit)")
    recorded = load_trial(trial, leg, root=data_root)
    if joint:
        from stickjax.app.fit_job import predict_heldout
        from stickjax.app.heldout_record import heldout_subject
        from stickjax.fit.measurement import leg_measurement, leg_of
        from stickjax.fit.param_paths import set_values
        from stickjax.fit.pooling import leg_values
        from stickjax.io.params import load_params

        assert record is not None
        params_file = path.parent / record["params_file"]
        model, _ = load_params(params_file, record["heldout_protocol"].get("system", "fe"))
        subject, constraint, options, train_rmse, null = heldout_subject(record, model)
        if recorded.label in record.get("fit_trials", []):
            raise ConfigError(
                f"{recorded.label} was fitted by {path}; a held-out prediction needs a trial-leg it never saw"
            )
        try:  # the fit's measurement model (per leg), if it has one
            on_leg = leg_measurement(record.get("per_leg") or {}, recorded.label)
        except ValueError as err:
            raise ConfigError(f"{path}: {err}") from None
        try:  # the fit's pooled mechanics (per leg), if it has them
            pooled = leg_values(record.get("pooling") or {}, leg_of(recorded.label))
        except ValueError as err:
            raise ConfigError(f"{path}: {err}") from None
        subject = set_values(subject, pooled) if pooled else subject
        by_leg = record["heldout_protocol"].get("null_per_leg")  # a per-leg fit: the leg's null, all legs' beside
        own, beside = (null, None) if not by_leg else (by_leg[leg_of(recorded.label)], null)
        metrics, _ = predict_heldout(subject, constraint, recorded, options, train_rmse, own, on_leg, beside)
        metrics |= {"pooled": pooled} if pooled else {}
        desc = {"params_file": str(params_file), "refit": "drive", "fit_trials": record.get("fit_trials", [])}
        return EvaluateRecord({"params": str(params), **desc, **metrics, "versions": versions()})
    model, commands, desc = model_from_params(params, g_app5, g_app6)
    metrics, _ = evaluate_trial(model, commands, recorded, transient_ms=transient_ms)
    return EvaluateRecord({"params": str(params), **desc, **metrics, "versions": versions()})


def _read_fit_json(path: Path) -> dict[str, Any]:
    from stickjax.io.errors import ConfigError

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path}: not a stickjax fit.json ({err})") from err


# ---------------------------------------------------------------------------------------------
# sweep


@dataclasses.dataclass
class SweepRecord:
    """A sweep: ``summary`` (``sweep.json``) and the :class:`~stickjax.SweepResult`."""

    job: SweepJob
    summary: dict[str, Any]
    result: Any

    def write(self, folder: Path, figures: bool = True) -> None:
        self.result.write_csv(folder / "sweep.csv")
        self.result.write_npz(folder / "sweep.npz")
        axes = list(self.job.axes)
        if len(axes) == 2 and figures:
            from stickjax.app.plotting import sweep_heatmap

            r = self.result
            sweep_heatmap(folder / "heatmap.png", r.samples[axes[0]], r.samples[axes[1]], r.metrics, axes[0], axes[1])
        write_json(folder / "sweep.json", self.summary)


def run_sweep(
    job: SweepJob, *, progress: bool = False, checkpoint_dir: str | Path | None = None, resume: bool = False
) -> SweepRecord:
    """Run a sweep job's grid, sharded over the local devices (and over the processes of a
    ``jax.distributed`` cluster, when this process is in one). ``checkpoint_dir`` and
    ``resume``: the chunk store of :func:`stickjax.fit.sweep.sweep`."""
    from stickjax.fit.sweep import grid, sweep

    model, _ = job.load_model()
    result = sweep(
        model,
        job.build_commands(),
        grid(job.axes),
        options=job.options,
        progress=progress,
        checkpoint_dir=checkpoint_dir,
        resume=resume,
    )
    from stickjax.fit.sweep import FAILURES

    failed = [i for i, ok in enumerate(result.metrics["ok"]) if not ok]
    summary = {
        "job": job.name,
        "config": {"path": job.path, **job.resolved},
        "n_samples": result.n,
        "n_failed": result.n_failed,
        "failed_samples": [
            {
                **{k: np.asarray(v[i]).tolist() for k, v in result.samples.items()},
                "reason": FAILURES[int(result.metrics["failure"][i])],
                "solver": str(result.metrics["solver"][i]),
            }
            for i in failed
        ],
        "failures_by_reason": result.failure_counts(),
        "finished_by_solver": result.solver_counts(),
        "stiff_fallback": result.fallback,
        "n_oscillating": int(result.metrics["oscillating"].sum()),
        "backend": result.backend,
        "n_devices": result.n_devices,
        "n_processes": result.n_processes,
        "devices": [str(d) for d in jax.devices()],
        "resumed_chunks": result.resumed_chunks,
        "chunk_size": result.chunk_size,
        "wall_time_s": result.wall_time_s,
        "compile_time_s": result.compile_time_s,
        "versions": versions(),
    }
    return SweepRecord(job, summary, result)


__all__ = [
    "EvaluateRecord",
    "FitRecord",
    "ReplayRecord",
    "SimulateRecord",
    "SweepRecord",
    "model_from_params",
    "run_evaluate",
    "run_fit",
    "run_replay",
    "run_simulate",
    "run_sweep",
    "versions",
]
