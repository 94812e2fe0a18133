"""Strict TOML loading of fit and sweep job files (``configs/fit_*.toml``, ``configs/sweep_*.toml``).

As for scenarios (:mod:`stickjax.config`), unknown or missing keys and bad values raise
:class:`~stickjax.config.ConfigError` naming the file and the key, and the result is a typed
object (:class:`FitJob`, :class:`SweepJob`) holding library objects, not strings.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from . import losses
from .config import SOLVERS, ConfigError, _number, _read_toml, apply_overrides, load_params
from .fe_system import FECommands
from .fitting import Bounded, Constraint, FitOptions, Positive
from .schedules import Schedule
from .sweeps import SweepOptions


def _table(data: dict[str, Any], key: str, where: str, allowed: set[str], required: set[str]) -> dict[str, Any]:
    if key not in data:
        raise ConfigError(f"{where}: missing table '[{key}]'")
    t = data[key]
    if not isinstance(t, dict):
        raise ConfigError(f"{where}: '{key}' must be a table")
    unknown = sorted(set(t) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key '{key}.{unknown[0]}' (expected one of {sorted(allowed)})")
    missing = sorted(required - set(t))
    if missing:
        raise ConfigError(f"{where}: missing key '{key}.{missing[0]}'")
    return t


def _top(data: dict[str, Any], where: str, job: str, allowed: set[str]) -> None:
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key '{unknown[0]}' (expected one of {sorted(allowed)})")
    if data.get("job") != job:
        raise ConfigError(f"{where}: 'job' must be \"{job}\", got {data.get('job')!r}")
    if not isinstance(data.get("params"), str):
        raise ConfigError(f"{where}: missing key 'params' (path of the parameter file)")


def _positive(value: Any, key: str, where: str) -> float:
    x = _number(value, key, where)
    if x <= 0:
        raise ConfigError(f"{where}: '{key}' must be > 0, got {x}")
    return x


def _int(value: Any, key: str, where: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{where}: '{key}' must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _commands(data: dict[str, Any], where: str) -> dict[str, float]:
    t = _table(data, "commands", where, {"g_app5_ns", "g_app6_ns"}, {"g_app5_ns", "g_app6_ns"})
    return {k: _positive(v, f"commands.{k}", where) for k, v in t.items()}


def build_commands(values: dict[str, float]) -> FECommands:
    return FECommands(Schedule.constant(values["g_app5_ns"]), Schedule.constant(values["g_app6_ns"]))


def _solver(data: dict[str, Any], where: str) -> dict[str, Any]:
    t = _table(data, "solver", where, {"name", "rtol", "atol", "max_steps"}, {"rtol", "atol"})
    name = t.get("name", "tsit5")
    if name not in SOLVERS:
        raise ConfigError(f"{where}: unknown solver 'solver.name = {name!r}' (expected one of {sorted(SOLVERS)})")
    return {
        "name": name,
        "rtol": _positive(t["rtol"], "solver.rtol", where),
        "atol": _positive(t["atol"], "solver.atol", where),
        "max_steps": _int(t.get("max_steps", 500_000), "solver.max_steps", where),
    }


def _simulation(data: dict[str, Any], where: str) -> dict[str, float]:
    keys = {"t_end_ms", "transient_ms", "save_dt_ms"}
    t = _table(data, "simulation", where, keys, keys)
    sim = {k: _number(v, f"simulation.{k}", where) for k, v in t.items()}
    if sim["save_dt_ms"] <= 0 or not 0 <= sim["transient_ms"] < sim["t_end_ms"]:
        raise ConfigError(f"{where}: need save_dt_ms > 0 and 0 <= transient_ms < t_end_ms")
    return sim


# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Job:
    """What every job file resolves: its name and path, the parameter file and the commands."""

    name: str
    path: str
    params_path: str
    commands: dict[str, float]

    def load_model(self):
        """``(model, provenance)`` of the job's parameter file."""
        return load_params(self.params_path)

    def build_commands(self) -> FECommands:
        return build_commands(self.commands)

    def check_paths(self, paths: list[str], section: str) -> None:
        """Raise :class:`ConfigError` unless every path names a parameter of the job's system."""
        from .paths import Subject, get_values

        model, _ = self.load_model()
        try:
            get_values(Subject(model, self.build_commands()), paths)
        except ValueError as err:
            raise ConfigError(f"{self.path}: {section}: {err}") from err


@dataclasses.dataclass(frozen=True)
class FitJob(_Job):
    """A resolved fit job (see ``configs/fit_fti.toml`` for every key, with comments)."""

    data_root: str | None
    leg: str
    fit_trials: list[str]
    evaluate_trials: list[str]
    step_threshold_deg: float
    n_bins: int
    trained: dict[str, Constraint]
    options: FitOptions
    synthetic: dict[str, Any]
    resolved: dict[str, Any]


_FIT_KEYS = {"job", "name", "params", "data", "commands", "fit", "loss", "simulation", "solver", "synthetic"}
_FIT_FIT_KEYS = {
    "trained",
    "bounds",
    "steps",
    "learning_rate",
    "lr_decay",
    "n_starts",
    "start_spread",
    "seed",
    "patience",
    "min_delta",
    "checkpoint_every",
}
_LOSS_KEYS = {f.name for f in dataclasses.fields(losses.LossWeights)} | {"n_bins"}


def load_fit_job(path: str | Path, sets: list[str] | None = None) -> FitJob:
    """Load and validate a fit job; ``sets`` are ``key=value`` overrides (dotted keys)."""
    path = Path(path)
    where = str(path)
    data = apply_overrides(_read_toml(path), list(sets or []), where)
    data.pop("_param_overrides", None)
    _top(data, where, "fit", _FIT_KEYS)
    d = _table(
        data,
        "data",
        where,
        {"root", "leg", "fit_trials", "evaluate_trials", "step_threshold_deg"},
        {"leg", "fit_trials"},
    )
    from .data import LEGS

    if d["leg"] not in LEGS:
        raise ConfigError(f"{where}: 'data.leg' must be one of {LEGS}, got {d['leg']!r}")
    for key in ("fit_trials", "evaluate_trials"):
        v = d.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
            raise ConfigError(f"{where}: 'data.{key}' must be a list of trial names")
    if not d["fit_trials"]:
        raise ConfigError(f"{where}: 'data.fit_trials' must name at least one trial")
    root = d.get("root", "")
    if not isinstance(root, str):
        raise ConfigError(f"{where}: 'data.root' must be a string (\"\" = $STICKJAX_DATA or ../shared/data)")
    threshold = _positive(d.get("step_threshold_deg", 15.0), "data.step_threshold_deg", where)

    f = _table(data, "fit", where, _FIT_FIT_KEYS, {"trained"})
    if not isinstance(f["trained"], list) or not f["trained"] or not all(isinstance(x, str) for x in f["trained"]):
        raise ConfigError(f"{where}: 'fit.trained' must be a non-empty list of parameter paths")
    bounds = f.get("bounds", {})
    if not isinstance(bounds, dict):
        raise ConfigError(f"{where}: 'fit.bounds' must be a table of path = [lower, upper]")
    trained: dict[str, Constraint] = {}
    for p in f["trained"]:
        if p in bounds:
            b = bounds[p]
            if not (isinstance(b, list) and len(b) == 2):
                raise ConfigError(f"{where}: 'fit.bounds.\"{p}\"' must be [lower, upper]")
            lo, hi = (_number(x, f"fit.bounds.{p}", where) for x in b)
            if not lo < hi:
                raise ConfigError(f"{where}: 'fit.bounds.\"{p}\"' needs lower < upper")
            trained[p] = Bounded(lo, hi)
        else:
            trained[p] = Positive()
    stray = sorted(set(bounds) - set(trained))
    if stray:
        raise ConfigError(f"{where}: 'fit.bounds' names '{stray[0]}', which is not in fit.trained")

    loss_t = _table(data, "loss", where, _LOSS_KEYS, set())
    weights = losses.LossWeights(**{k: _number(v, f"loss.{k}", where) for k, v in loss_t.items() if k != "n_bins"})
    for k in (
        "angle_scale_deg",
        "period_scale_ms",
        "flexing_scale",
        "waveform_scale_deg",
        "flexing_speed_scale_deg_s",
        "range_temperature_deg",
    ):
        if getattr(weights, k) <= 0:
            raise ConfigError(f"{where}: 'loss.{k}' must be > 0")
    n_bins = _int(loss_t.get("n_bins", 50), "loss.n_bins", where, 8)
    sim = _simulation(data, where)
    solver = _solver(data, where)
    try:
        options = FitOptions(
            steps=_int(f.get("steps", 100), "fit.steps", where),
            learning_rate=_positive(f.get("learning_rate", 0.03), "fit.learning_rate", where),
            lr_decay=_positive(f.get("lr_decay", 1.0), "fit.lr_decay", where),
            n_starts=_int(f.get("n_starts", 4), "fit.n_starts", where),
            start_spread=_number(f.get("start_spread", 0.1), "fit.start_spread", where),
            seed=_int(f.get("seed", 0), "fit.seed", where, 0),
            patience=_int(f.get("patience", 15), "fit.patience", where),
            min_delta=_number(f.get("min_delta", 1e-3), "fit.min_delta", where),
            checkpoint_every=_int(f.get("checkpoint_every", 10), "fit.checkpoint_every", where),
            t_end_ms=sim["t_end_ms"],
            transient_ms=sim["transient_ms"],
            save_dt_ms=sim["save_dt_ms"],
            rtol=solver["rtol"],
            atol=solver["atol"],
            max_steps=solver["max_steps"],
            solver=SOLVERS[solver["name"]](),
            weights=weights,
        )
    except ValueError as err:
        raise ConfigError(f"{where}: {err}") from err

    syn = _table(data, "synthetic", where, {"truth_factors", "noise_deg", "duration_ms", "seed"}, set())
    factors = syn.get("truth_factors", {})
    if not isinstance(factors, dict) or set(factors) - set(trained):
        raise ConfigError(f"{where}: 'synthetic.truth_factors' must map trained paths to factors")
    synthetic = {
        "truth_factors": {k: _positive(v, f"synthetic.truth_factors.{k}", where) for k, v in factors.items()},
        "noise_deg": _number(syn.get("noise_deg", 0.5), "synthetic.noise_deg", where),
        "duration_ms": _positive(syn.get("duration_ms", 8000.0), "synthetic.duration_ms", where),
        "seed": _int(syn.get("seed", 0), "synthetic.seed", where, 0),
    }
    commands = _commands(data, where)
    params_path = str((path.parent / data["params"]).resolve())
    job = FitJob(
        name=str(data.get("name", path.stem)),
        path=where,
        params_path=params_path,
        commands=commands,
        data_root=root or None,
        leg=d["leg"],
        fit_trials=list(d["fit_trials"]),
        evaluate_trials=list(d.get("evaluate_trials", [])),
        step_threshold_deg=threshold,
        n_bins=n_bins,
        trained=trained,
        options=options,
        synthetic=synthetic,
        resolved={
            "job": "fit",
            "params": data["params"],
            "data": {**d, "step_threshold_deg": threshold},
            "commands": commands,
            "fit": {**f, "trained": list(trained)},
            "loss": {**{k.name: getattr(weights, k.name) for k in dataclasses.fields(weights)}, "n_bins": n_bins},
            "simulation": sim,
            "solver": solver,
            "synthetic": synthetic,
        },
    )
    job.check_paths(list(trained), "fit.trained")
    return job


# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SweepJob(_Job):
    """A resolved sweep job (see ``configs/sweep_gapp.toml``)."""

    axes: dict[str, np.ndarray]
    options: SweepOptions
    resolved: dict[str, Any]


def _axis(value: Any, key: str, where: str) -> np.ndarray:
    if isinstance(value, dict):
        if set(value) != {"start", "stop", "num"}:
            raise ConfigError(f"{where}: '{key}' must be a list or {{ start = .., stop = .., num = .. }}")
        return np.linspace(
            _number(value["start"], f"{key}.start", where),
            _number(value["stop"], f"{key}.stop", where),
            _int(value["num"], f"{key}.num", where),
        )
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{where}: '{key}' must be a non-empty list of numbers")
    return np.asarray([_number(x, key, where) for x in value])


def load_sweep_job(path: str | Path, sets: list[str] | None = None) -> SweepJob:
    """Load and validate a sweep job."""
    path = Path(path)
    where = str(path)
    data = apply_overrides(_read_toml(path), list(sets or []), where)
    data.pop("_param_overrides", None)
    _top(data, where, "sweep", {"job", "name", "params", "commands", "grid", "simulation", "solver", "sweep"})
    grid_t = data.get("grid")
    if not isinstance(grid_t, dict) or not grid_t:
        raise ConfigError(f"{where}: missing table '[grid]' (parameter path = values)")
    axes = {k: _axis(v, f"grid.{k}", where) for k, v in grid_t.items()}
    sw = _table(data, "sweep", where, {"chunk_size", "min_amplitude_deg"}, set()) if "sweep" in data else {}
    sim = _simulation(data, where)
    solver = _solver(data, where)
    options = SweepOptions(
        t_end_ms=sim["t_end_ms"],
        transient_ms=sim["transient_ms"],
        save_dt_ms=sim["save_dt_ms"],
        rtol=solver["rtol"],
        atol=solver["atol"],
        max_steps=solver["max_steps"],
        chunk_size=_int(sw.get("chunk_size", 64), "sweep.chunk_size", where),
        min_amplitude_deg=_positive(sw.get("min_amplitude_deg", 5.0), "sweep.min_amplitude_deg", where),
        solver=SOLVERS[solver["name"]](),
    )
    commands = _commands(data, where)
    job = SweepJob(
        name=str(data.get("name", path.stem)),
        path=where,
        params_path=str((path.parent / data["params"]).resolve()),
        commands=commands,
        axes=axes,
        options=options,
        resolved={
            "job": "sweep",
            "params": data["params"],
            "commands": commands,
            "grid": {k: v.tolist() for k, v in axes.items()},
            "simulation": sim,
            "solver": solver,
            "sweep": {"chunk_size": options.chunk_size, "min_amplitude_deg": options.min_amplitude_deg},
        },
    )
    job.check_paths(list(axes), "grid")
    return job


__all__ = ["FitJob", "SweepJob", "build_commands", "load_fit_job", "load_sweep_job"]


# --------------------------------------------------------------------------------------------
# Replay jobs: curve walking (configs/curve_walking.toml) and recorded six-leg replay
# (configs/replay_recorded.toml).


@dataclasses.dataclass(frozen=True)
class ReplayJob:
    """A resolved replay job: ``kind`` is ``"curve_walking"`` or ``"recorded"``."""

    name: str
    path: str
    kind: str
    params_path: str | None
    walking: Any  # stickjax.curve_walking.CurveWalking (curve walking only)
    trial: str | None
    data_root: str | None
    geometry: Any  # stickjax.body.BodyGeometry
    options: Any  # stickjax.replay.ReplayOptions
    resolved: dict[str, Any]


def _body_value(key: str, value: Any) -> Any:
    """A ``[body]`` value as :class:`stickjax.body.BodyGeometry` takes it: lists as tuples
    (the passive pose), ``friction_cone`` as given, everything else a float."""
    if isinstance(value, list):
        return tuple(tuple(x) if isinstance(x, list) else x for x in value)
    return value if key == "friction_cone" else float(value)


def load_replay_job(path: str | Path, overrides: list[str] | None = None) -> ReplayJob:
    """Read and validate a replay job file (``job = "curve_walking"`` or ``"recorded"``)."""
    from .body import BodyGeometry
    from .curve_walking import CurveWalking
    from .replay import ReplayOptions

    path = Path(path)
    where = str(path)
    data = apply_overrides(_read_toml(path), overrides or [], where)
    if data.pop("_param_overrides", None):
        raise ConfigError(f"{where}: a replay job takes no params.* overrides (edit the leg parameter file)")
    kind = data.get("job")
    allowed = {"job", "name", "params", "walking", "engine", "body", "trial", "data"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key '{unknown[0]}' (expected one of {sorted(allowed)})")
    if kind not in ("curve_walking", "recorded"):
        raise ConfigError(f'{where}: \'job\' must be "curve_walking" or "recorded", got {kind!r}')
    eng = _table(data, "engine", where, {"timestep_s", "substeps"}, {"timestep_s", "substeps"})
    options = ReplayOptions(
        _positive(eng["timestep_s"], "engine.timestep_s", where), _int(eng["substeps"], "engine.substeps", where)
    )
    body_fields = {f.name: f for f in dataclasses.fields(BodyGeometry)}
    body = data.get("body", {})
    if not isinstance(body, dict):
        raise ConfigError(f"{where}: 'body' must be a table")
    bad = sorted(set(body) - set(body_fields))
    if bad:
        raise ConfigError(f"{where}: unknown key 'body.{bad[0]}' (expected one of {sorted(body_fields)})")
    try:
        values = {k: _body_value(k, v) for k, v in body.items()}
        geometry = BodyGeometry(**values)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}: body: {err}") from err
    walking, params_path, trial, root = None, None, None, None
    if kind == "curve_walking":
        if not isinstance(data.get("params"), str):
            raise ConfigError(f"{where}: missing key 'params' (path of the leg parameter file)")
        params_path = str((path.parent / data["params"]).resolve())
        keys = {"forward_steps", "turn_steps", "after_steps", "transient_ms"}
        w = _table(data, "walking", where, keys, keys)
        try:
            walking = CurveWalking(
                forward_steps=_int(w["forward_steps"], "walking.forward_steps", where, 0),
                turn_steps=_int(w["turn_steps"], "walking.turn_steps", where, 1),
                after_steps=_int(w["after_steps"], "walking.after_steps", where, 0),
                transient_ms=_positive(w["transient_ms"], "walking.transient_ms", where),
            )
        except ValueError as err:
            raise ConfigError(f"{where}: walking: {err}") from err
    else:
        if not isinstance(data.get("trial"), str):
            raise ConfigError(f"{where}: missing key 'trial' (a recorded flat trial, e.g. Animal12_110415_00_32)")
        trial = data["trial"]
        d = data.get("data", {})
        if not isinstance(d, dict) or set(d) - {"root"}:
            raise ConfigError(f"{where}: '[data]' takes only 'root'")
        root = d.get("root") or None
    return ReplayJob(
        name=str(data.get("name", path.stem)),
        path=where,
        kind=kind,
        params_path=params_path,
        walking=walking,
        trial=trial,
        data_root=root,
        geometry=geometry,
        options=options,
        resolved=data,
    )
