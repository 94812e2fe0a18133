"""The one schema of every job file (pydantic v2): scenario, fit, sweep and replay.

Each file kind is a pydantic model (:class:`ScenarioFile`, :class:`~stickjax.io.fit_schema.FitFile`,
:class:`SweepFile`, :class:`ReplayFile`) with ``extra="forbid"``, strict types (a string is not
a number, a float is not an integer, NaN and infinity are refused), ``Literal`` names and
cross-field validators. The tables that configure a library object are generated from that
object's own fields, so every default and every bound is written once, in the library:

* ``[simulation]`` and ``[solver]`` ← :class:`stickjax.solve.settings.RunSettings`
  (``[solver] name`` is its ``solver``);
* ``[fit]`` ← :class:`stickjax.fit.joint.JointOptions` (plus ``shared``, ``per_trial``,
  ``priors`` and ``bounds``) and ``[likelihood]`` ←
  :class:`stickjax.fit.likelihood.LikelihoodSettings`, in :mod:`stickjax.io.fit_schema`;
* ``[sweep]`` ← :class:`stickjax.SweepOptions`;
* ``[engine]``, ``[body]``, ``[walking]`` ← ``ReplayOptions``, ``BodyGeometry``,
  ``CurveWalking`` of :mod:`stickjax.mjx`.

A bad file reports **all** its errors at once, one line each, as ``file: dotted.key: message``
(:func:`validation_errors`). :mod:`stickjax.io.job_files` turns a validated file into the
typed job objects the jobs run.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import typing
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, create_model, model_validator

from stickjax.fit.sweep import SweepOptions
from stickjax.io.errors import ConfigError
from stickjax.mjx.animal_mjcf import AnimalModelOptions
from stickjax.mjx.body import BodyGeometry
from stickjax.mjx.curve_walking import CurveWalking
from stickjax.mjx.replay import ReplayOptions
from stickjax.solve.settings import RunSettings, SolverName

#: Model config of every table: unknown keys are errors, types are strict, no NaN/inf.
TABLE = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)

NonNegative = Annotated[float, Field(ge=0)]
Positive = Annotated[float, Field(gt=0)]


def table_from(
    name: str,
    source: type,
    *,
    only: tuple[str, ...] | None = None,
    skip: tuple[str, ...] = (),
    rename: dict[str, str] | None = None,
    narrow: dict[str, Any] | None = None,
    base: type[BaseModel] | None = None,
) -> type[BaseModel]:
    """A pydantic table model whose fields are ``source``'s dataclass fields (types, defaults and,
    for pydantic dataclasses, bounds), so the file and the library share one declaration.
    ``rename`` maps a field to its key in the file; ``narrow`` gives a field a narrower type in
    the file (a solver is named there, not passed as an object)."""
    rename, narrow = rename or {}, narrow or {}
    pyd = getattr(source, "__pydantic_fields__", {})
    hints = typing.get_type_hints(source)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(source):
        if (only is not None and f.name not in only) or f.name in skip:
            continue
        if f.name in pyd:
            info = copy.copy(pyd[f.name])
            info.annotation = narrow.get(f.name, info.annotation)
            fields[rename.get(f.name, f.name)] = (info.annotation, info)
        else:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
            fields[rename.get(f.name, f.name)] = (hints[f.name], default)
    if base is not None:
        return create_model(name, __base__=base, **fields)  # base carries TABLE
    return create_model(name, __config__=TABLE, **fields)


def messages(err: ValidationError) -> str:
    """The messages of a validation error, without pydantic's headers."""
    return "; ".join(e["msg"].removeprefix("Value error, ") for e in err.errors())


class _SimulationChecks(BaseModel):
    """The cross-field rule of ``[simulation]``: the one of :class:`RunSettings` itself."""

    model_config = TABLE

    @model_validator(mode="after")
    def _as_run_settings(self):
        try:
            RunSettings(**self.model_dump())
        except ValidationError as err:
            raise ValueError(messages(err)) from None
        return self


SIMULATION_KEYS = ("t_end_ms", "transient_ms", "save_dt_ms")
SimulationTable = table_from("SimulationTable", RunSettings, only=SIMULATION_KEYS, base=_SimulationChecks)
SolverTable = table_from(
    "SolverTable",
    RunSettings,
    only=("solver", "rtol", "atol", "max_steps", "backend"),
    rename={"solver": "name"},
    narrow={"solver": SolverName},
)
EngineTable = table_from("EngineTable", ReplayOptions)
BodyTable = table_from("BodyTable", BodyGeometry)
AnimalTable = table_from("AnimalTable", AnimalModelOptions)
WalkingTable = table_from("WalkingTable", CurveWalking)
SweepTable = table_from("SweepTable", SweepOptions, skip=("run",))


def run_settings(simulation: Any, solver: Any) -> RunSettings:
    """The :class:`RunSettings` of a file's ``[simulation]`` and ``[solver]`` tables."""
    s = solver.model_dump()
    return RunSettings(**simulation.model_dump(), solver=s.pop("name"), **s)


# ---------------------------------------------------------------------------------------------
# Commands


class Schedule(BaseModel):
    """A piecewise-constant conductance command (nS): ``values[i]`` holds until ``times_ms[i]``.
    In a file, a plain number is a constant command."""

    model_config = TABLE
    times_ms: list[float]
    values: list[float]

    @model_validator(mode="after")
    def _shape(self) -> Schedule:
        if len(self.values) != len(self.times_ms) + 1:
            raise ValueError("needs one more value than switch times")
        if any(b <= a for a, b in zip(self.times_ms, self.times_ms[1:])):
            raise ValueError("times_ms must increase strictly")
        if any(v < 0 for v in self.values):
            raise ValueError(f"is a conductance and must be >= 0, got {self.values}")
        return self

    def as_dict(self) -> dict[str, list[float]]:
        return {"times_ms": list(self.times_ms), "values": list(self.values)}


def _number_as_schedule(value: Any) -> Any:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(value):
            raise ValueError(f"must be finite, got {value}")
        return {"times_ms": [], "values": [value]}
    return value


Command = Annotated[Schedule, BeforeValidator(_number_as_schedule)]
FE_COMMANDS = ("g_app5_ns", "g_app6_ns")
LEG_COMMANDS = ("g_sf_ns", "g_sb_ns", "g_freeze_ns", "g_app5_ns", "g_app6_ns")


class ConstantCommands(BaseModel):
    """The two FE drives of a fit or a sweep (nS)."""

    model_config = TABLE
    g_app5_ns: Positive
    g_app6_ns: Positive


# ---------------------------------------------------------------------------------------------
# File models


class JobFile(BaseModel):
    model_config = TABLE
    simulation: SimulationTable = SimulationTable()  # type: ignore[valid-type]
    solver: SolverTable = SolverTable()  # type: ignore[valid-type]


class ScenarioFile(JobFile):
    """``configs/fti_*.toml``, ``configs/leg_*.toml``: one simulation of one system."""

    scenario: str
    system: Literal["fe", "leg"]
    params: str
    commands: dict[str, Command]

    @model_validator(mode="after")
    def _commands_of_the_system(self) -> ScenarioFile:
        expected = FE_COMMANDS if self.system == "fe" else LEG_COMMANDS
        unknown = sorted(set(self.commands) - set(expected))
        missing = [k for k in expected if k not in self.commands]
        problems = [f"unknown key 'commands.{k}'" for k in unknown] + [f"missing key 'commands.{k}'" for k in missing]
        if problems:
            raise ValueError(f"{self.system} system: " + "; ".join(problems))
        return self


class Linspace(BaseModel):
    model_config = TABLE
    start: float
    stop: float
    num: Annotated[int, Field(ge=1)]


class SweepFile(JobFile):
    """``configs/sweep_*.toml``: a grid of parameter or command values."""

    job: Literal["sweep"]
    name: str | None = None
    params: str
    commands: ConstantCommands
    grid: Annotated[dict[str, Annotated[list[float], Field(min_length=1)] | Linspace], Field(min_length=1)]
    sweep: SweepTable = SweepTable()  # type: ignore[valid-type]


class ReplayData(BaseModel):
    model_config = TABLE
    root: str = ""


class ReplayFile(BaseModel):
    """``configs/curve_walking.toml`` (``job = "curve_walking"``) and
    ``configs/replay_recorded.toml`` and ``configs/replay_reconstructed.toml`` (``job = "recorded"``)."""

    model_config = TABLE
    job: Literal["curve_walking", "recorded"]
    name: str | None = None
    params: str | None = None
    walking: WalkingTable | None = None  # type: ignore[valid-type]
    engine: EngineTable  # type: ignore[valid-type]
    body: BodyTable = BodyTable()  # type: ignore[valid-type]
    trial: str | None = None
    data: ReplayData = ReplayData()
    # a recorded replay on the recorded animal's body (measured on this trial's .mat file), with
    # its reconstructed parts and grip; without it, the reconstructed body of [body]
    animal_body_trial: str | None = None
    animal: AnimalTable | None = None  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _keys_of_the_kind(self) -> ReplayFile:
        if self.job == "curve_walking":
            missing = [k for k in ("params", "walking") if getattr(self, k) is None]
            if missing or self.trial is not None:
                raise ValueError(f"a curve_walking job needs {missing or 'no trial'}; 'trial' is for recorded replays")
        elif self.trial is None or self.params is not None or self.walking is not None:
            raise ValueError(
                "a recorded replay needs 'trial' (e.g. Animal12_110415_00_32) and takes no params or walking"
            )
        if (self.animal is None) != (self.animal_body_trial is None):
            raise ValueError("the animal's body needs both 'animal_body_trial' (its .mat file) and an [animal] table")
        if self.animal is not None and self.job != "recorded":
            raise ValueError("[animal] is for recorded replays")
        return self


# ---------------------------------------------------------------------------------------------
# Validation with every error at once


def _message(err: dict[str, Any]) -> str:
    kind, msg = err["type"], err["msg"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "missing key"
    if kind == "literal_error":
        return f"{msg}, got {err['input']!r}"
    return msg.removeprefix("Value error, ")


def _key(loc: tuple[Any, ...]) -> str:
    """The dotted key of an error location, without pydantic's union-member tags."""
    parts = [str(p) for p in loc if p not in ("list[float]", "Linspace")]
    return ".".join(parts) if parts else "(file)"


def validation_errors(err: ValidationError, where: str, data: dict[str, Any]) -> list[str]:
    """One ``file: dotted.key: message`` line per error, duplicates (union members) merged."""
    lines: list[str] = []
    for e in err.errors():
        line = f"{where}: {_key(tuple(e['loc']))}: {_message(e)}"
        if line not in lines:
            lines.append(line)
    return lines


def validate_file(model: type[BaseModel], data: dict[str, Any], where: str) -> Any:
    """Validate ``data`` (a parsed TOML file) against ``model``; :class:`ConfigError` with
    every error otherwise. Validation runs on the JSON form of the data, so TOML arrays are
    accepted where a tuple is declared and nothing else is coerced."""
    try:
        return model.model_validate_json(json.dumps(data, default=str))
    except ValidationError as err:
        raise ConfigError.of(validation_errors(err, where, data)) from None


__all__ = ["ReplayFile", "ScenarioFile", "SweepFile", "run_settings", "table_from", "validate_file", "JobFile"]
