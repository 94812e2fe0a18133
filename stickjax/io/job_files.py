"""Job files → typed job objects: :func:`load_scenario`, :func:`load_fit_job`,
:func:`load_sweep_job`, :func:`load_replay_job`.

Each loader reads the TOML file, applies ``--set`` overrides, validates it against its schema
(:mod:`stickjax.io.schema`) and builds the library objects the job runs: the model from its
parameter file, :class:`~stickjax.solve.settings.RunSettings`, :class:`~stickjax.FitOptions`,
the trained values' constraints, the replay body. :class:`~stickjax.io.errors.ConfigError`
reports every problem found on the way, one ``file: dotted.key: message`` line each.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from stickjax.fit.constraints import Bounded, Constraint, Positive
from stickjax.fit.drive import DriveLine
from stickjax.fit.joint import LEVEL, JointOptions, JointSpec
from stickjax.fit.likelihood import LikelihoodSettings
from stickjax.fit.measurement import MEASUREMENT
from stickjax.fit.param_paths import Subject, get_values
from stickjax.fit.sweep import SweepOptions
from stickjax.io.errors import ConfigError
from stickjax.io.fit_schema import FitFile
from stickjax.io.overrides import apply_overrides
from stickjax.io.params import load_params, read_toml
from stickjax.io.schema import (
    ReplayFile,
    ScenarioFile,
    SweepFile,
    messages,
    run_settings,
    validate_file,
)
from stickjax.model.fe import FECommands
from stickjax.model.leg import LegCommands
from stickjax.model.schedules import Schedule
from stickjax.solve.settings import RunSettings

#: Job kind (the file's ``job`` key) → its file model.
FILES = {
    "scenario": ScenarioFile,
    "fit": FitFile,
    "sweep": SweepFile,
    "curve_walking": ReplayFile,
    "recorded": ReplayFile,
}


class _Problems:
    """Collects ``file: key: message`` lines while the library objects are built."""

    def __init__(self, where: str):
        self.where, self.lines = where, []

    def attempt(self, key: str, build: Callable[[], Any]) -> Any:
        """``build()``, or None with the error recorded under ``key``."""
        try:
            return build()
        except ConfigError as err:
            self.lines += err.errors
        except ValidationError as err:
            self.lines.append(f"{self.where}: {key}: {messages(err)}")
        except (ValueError, TypeError) as err:
            self.lines.append(f"{self.where}: {key}: {str(err).splitlines()[0].removeprefix('Value error, ')}")
        return None

    def raise_any(self) -> None:
        if self.lines:
            raise ConfigError.of(self.lines)


def _read(path: str | Path, sets: list[str] | None, model: type) -> tuple[Path, Any, dict[str, Any], dict]:
    path = Path(path)
    data, param_overrides = apply_overrides(read_toml(path), list(sets or []), str(path))
    return path, validate_file(model, data, str(path)), param_overrides, data


def _constant_commands(values: dict[str, float]) -> FECommands:
    return FECommands(Schedule.constant(values["g_app5_ns"]), Schedule.constant(values["g_app6_ns"]))


def fit_commands(system: str, values: dict[str, float]) -> FECommands | LegCommands:
    """A fit's constant commands: the FE drives, inside forward stepping for the leg."""
    if system == "leg":
        return LegCommands.forward(values["g_app5_ns"], values["g_app6_ns"])
    return _constant_commands(values)


def _check_paths(params_path: str, commands: FECommands, paths: list[str], key: str, where: str) -> None:
    model, _ = load_params(params_path)
    try:
        get_values(Subject(model, commands), paths)
    except ValueError as err:
        raise ConfigError(f"{where}: {key}: {err}") from err


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A resolved scenario: everything needed to run and report one simulation."""

    name: str
    path: str
    system: str
    params_path: str
    param_overrides: dict[str, Any]
    commands: dict[str, dict[str, list[float]]]
    run: RunSettings
    resolved: dict[str, Any]

    @property
    def t_end_ms(self) -> float:
        return self.run.t_end_ms

    @property
    def transient_ms(self) -> float:
        return self.run.transient_ms

    def load_model(self):
        """``(model, provenance)`` for this scenario's system and parameter file."""
        return load_params(self.params_path, self.system, self.param_overrides)

    def build_commands(self) -> FECommands | LegCommands:
        """Command schedules as typed objects."""
        sched = {k: Schedule(v["values"], v["times_ms"]) for k, v in self.commands.items()}
        return LegCommands(**sched) if self.system == "leg" else FECommands(**sched)


def load_scenario(path: str | Path, sets: list[str] | None = None) -> Scenario:
    """Load and validate a scenario file, applying ``--set`` overrides (``params.<key>`` ones
    address the parameter file).

    Raises:
        ConfigError: every problem of the file, its overrides and its parameter file.
    """
    path, f, param_overrides, _ = _read(path, sets, ScenarioFile)
    where = str(path)
    problems = _Problems(where)
    run = problems.attempt("simulation", lambda: run_settings(f.simulation, f.solver))
    commands = {k: v.as_dict() for k, v in f.commands.items()}
    params_path = str((path.parent / f.params).resolve())
    problems.attempt("params", lambda: load_params(params_path, f.system, param_overrides))
    problems.raise_any()
    resolved = {**f.model_dump(), "param_overrides": param_overrides, "commands": commands}
    return Scenario(f.scenario, where, f.system, params_path, param_overrides, commands, run, resolved)


@dataclasses.dataclass(frozen=True)
class _FEJob:
    """What fit and sweep jobs share: name, file, the FE parameter file and constant drives."""

    name: str
    path: str
    params_path: str
    commands: dict[str, float]

    def load_model(self):
        """``(model, provenance)`` of the job's parameter file."""
        return load_params(self.params_path)

    def build_commands(self) -> FECommands:
        return _constant_commands(self.commands)


@dataclasses.dataclass(frozen=True)
class FitJob(_FEJob):
    """A resolved joint fit job (see ``configs/fit_fti.toml`` for every key, with comments).

    ``fit`` and ``evaluate`` are ``(trial, leg)`` pairs; ``commands`` is the drive line's origin.
    """

    data_root: str | None
    fit: list[tuple[str, str]]
    evaluate: list[tuple[str, str]]
    drive: dict[str, Any]  # DriveLine(origin_ns, angle_deg, offset_ns)
    spec: JointSpec
    options: JointOptions
    synthetic: dict[str, Any]
    resolved: dict[str, Any]
    system: str = "fe"  # "fe" (FE system) or "leg" (three-joint leg, forward stepping)

    def load_model(self):
        """``(model, provenance)`` of the job's parameter file, for its system."""
        return load_params(self.params_path, self.system)

    def build_commands(self) -> FECommands | LegCommands:
        """The origin's drives: FE commands, or the leg's forward stepping with those drives."""
        return fit_commands(self.system, self.commands)

    def subject(self, model) -> Subject:
        """The start subject: ``model``, the origin's commands and the drive line."""
        return Subject(model, self.build_commands(), DriveLine(**self.drive))

    @property
    def level_constraint(self) -> Constraint:
        return self.spec.per_trial.get(LEVEL) or _default_constraint(LEVEL, self.drive, self.resolved["drive"])


def _split(entry: str) -> tuple[str, str]:
    name, _, leg = entry.rpartition(":")
    return name, leg


def _default_constraint(path: str, drive: dict[str, Any], drive_table: dict[str, Any]) -> Constraint:
    """Bounded for the drive line's signed coordinates and the measurement model, else Positive."""
    if path == LEVEL:
        return Bounded(*drive_table["level_bounds_ns"])
    if path == "drive.angle_deg":
        return Bounded(drive["angle_deg"] - 90.0, drive["angle_deg"] + 90.0)
    if path == "drive.offset_ns":
        return Bounded(-0.1, 0.1)
    return MEASUREMENT.get(path, Positive())


def _published_without_prior(provenance: dict[str, str], spec: JointSpec, where: str) -> None:
    free = [p for p in [*spec.shared, *spec.per_trial] if provenance.get(p, "").startswith("published:")]
    bare = [p for p in free if p not in spec.priors]
    if bare:
        raise ConfigError.of(
            [
                f"{where}: fit.priors: {p} is published ({provenance[p]}); free it only under a prior "
                f'(fit.priors = {{ "{p}" = 0.3 }}) or leave it fixed'
                for p in bare
            ]
        )


def load_fit_job(path: str | Path, sets: list[str] | None = None) -> FitJob:
    """Load and validate a joint fit job; ``sets`` are ``key=value`` overrides (dotted keys).

    Raises:
        ConfigError: every problem of the file: unknown keys or paths, a trial-leg named twice,
            a per-trial parameter that is also shared, a published value freed without a prior …
    """
    path, f, param_overrides, _ = _read(path, sets, FitFile)
    where = str(path)
    problems = _Problems(where)
    if param_overrides:
        problems.lines.append(f"{where}: params: a fit job takes no params.* overrides (edit its parameter file)")
    drive = {"origin_ns": list(f.drive.origin_ns), "angle_deg": f.drive.angle_deg, "offset_ns": f.drive.offset_ns}
    table = f.drive.model_dump()

    def constraint(p: str) -> Constraint:
        if p in f.fit.bounds:
            return Bounded(f.fit.bounds[p].lower, f.fit.bounds[p].upper)
        return _default_constraint(p, drive, table)

    spec = JointSpec(
        shared={p: constraint(p) for p in f.fit.shared},
        per_trial={p: constraint(p) for p in f.fit.per_trial},
        priors=dict(f.fit.priors),
        per_leg={p: constraint(p) for p in f.fit.per_leg},
        pooled=tuple(f.fit.pooled),
        pooling_sd=f.fit.pooling_sd,
    )
    problems.attempt("fit", spec.check)
    run = problems.attempt("simulation", lambda: run_settings(f.simulation, f.solver))
    fit_keys = f.fit.model_dump(exclude={"shared", "per_trial", "per_leg", "pooled", "pooling_sd", "priors", "bounds"})
    likelihood = problems.attempt("likelihood", lambda: LikelihoodSettings(**f.likelihood.model_dump()))
    options = None
    if run is not None and likelihood is not None:
        options = problems.attempt("fit", lambda: JointOptions(**fit_keys, run=run, likelihood=likelihood))
    commands = {"g_app5_ns": drive["origin_ns"][0], "g_app6_ns": drive["origin_ns"][1]}
    params_path = str((path.parent / f.params).resolve())
    paths = [*spec.shared, *spec.per_trial]

    def check_paths():
        model, provenance = load_params(params_path, f.system)
        try:
            get_values(Subject(model, fit_commands(f.system, commands), DriveLine(**drive)), paths)
        except ValueError as err:
            raise ConfigError(f"{where}: fit: {err}") from err
        _published_without_prior(provenance, spec, where)

    problems.attempt("fit", check_paths)
    problems.raise_any()
    return FitJob(
        name=f.name or path.stem,
        path=where,
        params_path=params_path,
        commands=commands,
        data_root=f.data.root or None,
        fit=[_split(e) for e in f.data.fit],
        evaluate=[_split(e) for e in f.data.evaluate],
        drive=drive,
        spec=spec,
        options=options,  # type: ignore[arg-type]
        synthetic=f.synthetic.model_dump(),
        resolved={
            **f.model_dump(),
            "fit": {**f.fit.model_dump(), "bounds": {p: [b.lower, b.upper] for p, b in f.fit.bounds.items()}},
        },
        system=f.system,
    )


@dataclasses.dataclass(frozen=True)
class SweepJob(_FEJob):
    """A resolved sweep job (see ``configs/sweep_gapp.toml``)."""

    axes: dict[str, np.ndarray]
    options: SweepOptions
    resolved: dict[str, Any]


def load_sweep_job(path: str | Path, sets: list[str] | None = None) -> SweepJob:
    """Load and validate a sweep job."""
    path, f, param_overrides, _ = _read(path, sets, SweepFile)
    where = str(path)
    problems = _Problems(where)
    if param_overrides:
        problems.lines.append(f"{where}: params: a sweep job takes no params.* overrides (sweep them in [grid])")
    axes = {
        k: np.linspace(v.start, v.stop, v.num) if not isinstance(v, list) else np.asarray(v, float)
        for k, v in f.grid.items()
    }
    run = problems.attempt("simulation", lambda: run_settings(f.simulation, f.solver))
    options = None
    if run is not None:
        options = problems.attempt("sweep", lambda: SweepOptions(run=run, **f.sweep.model_dump()))
    commands = f.commands.model_dump()
    params_path = str((path.parent / f.params).resolve())
    problems.attempt("grid", lambda: _check_paths(params_path, _constant_commands(commands), list(axes), "grid", where))
    problems.raise_any()
    resolved = {**f.model_dump(), "grid": {k: v.tolist() for k, v in axes.items()}}
    return SweepJob(f.name or path.stem, where, params_path, commands, axes, options, resolved)  # type: ignore[arg-type]


@dataclasses.dataclass(frozen=True)
class ReplayJob:
    """A resolved replay job: ``kind`` is ``"curve_walking"`` or ``"recorded"``."""

    name: str
    path: str
    kind: str
    params_path: str | None
    walking: Any  # stickjax.mjx.curve_walking.CurveWalking (curve walking only)
    trial: str | None
    data_root: str | None
    geometry: Any  # stickjax.mjx.body.BodyGeometry
    options: Any  # stickjax.mjx.replay.ReplayOptions
    resolved: dict[str, Any]
    animal: Any = None  # stickjax.mjx.animal_mjcf.AnimalModelOptions: replay on the animal's body
    animal_body_trial: str | None = None  # the trial whose .mat file measures that body


def _tuples(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tuples(x) for x in value)
    return value


def load_replay_job(path: str | Path, overrides: list[str] | None = None) -> ReplayJob:
    """Read and validate a replay job file (``job = "curve_walking"`` or ``"recorded"``)."""
    from stickjax.mjx.body import BodyGeometry
    from stickjax.mjx.curve_walking import CurveWalking
    from stickjax.mjx.replay import ReplayOptions

    path, f, param_overrides, data = _read(path, overrides, ReplayFile)
    where = str(path)
    problems = _Problems(where)
    if param_overrides:
        problems.lines.append(
            f"{where}: params: a replay job takes no params.* overrides (edit the leg parameter file)"
        )
    options = problems.attempt("engine", lambda: ReplayOptions(**f.engine.model_dump()))
    body = {k: _tuples(v) for k, v in f.body.model_dump().items()}
    geometry = problems.attempt("body", lambda: BodyGeometry(**body))
    walking = animal = None
    if f.walking is not None:
        walking = problems.attempt("walking", lambda: CurveWalking(**f.walking.model_dump()))
    if f.animal is not None:
        from stickjax.mjx.animal_mjcf import AnimalModelOptions

        animal = problems.attempt("animal", lambda: AnimalModelOptions(**f.animal.model_dump()))
    problems.raise_any()
    return ReplayJob(
        name=f.name or path.stem,
        path=where,
        kind=f.job,
        params_path=str((path.parent / f.params).resolve()) if f.params else None,
        walking=walking,
        trial=f.trial,
        data_root=f.data.root or None,
        geometry=geometry,
        options=options,
        resolved={k: v for k, v in data.items()},
        animal=animal,
        animal_body_trial=f.animal_body_trial,
    )


__all__ = ["FitJob", "ReplayJob", "Scenario", "SweepJob"]
__all__ += ["load_fit_job", "load_replay_job", "load_scenario", "load_sweep_job"]
