"""TOML at the edge, typed objects inside: strict loading of parameter and scenario files.

Parameter files (``configs/params/*.toml``) mirror the module tree of a system: a table per
sub-module, and for each array field an inline table ``{ value = ..., provenance = "..." }``
where provenance is ``published``, ``analogue: <source>`` or ``calibrated: <job>``. Unknown,
missing or malformed entries raise :class:`ConfigError` naming the key and the file.

Scenario files (``configs/*.toml``) name a system, its parameter file, the commands, the
simulated time and the solver; see :class:`Scenario`.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import typing
from pathlib import Path
from typing import Any

import diffrax as dfx
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .fe_system import FECommands, FESystem
from .integrators import UnrolledTsit5
from .leg import Leg, LegCommands
from .schedules import Schedule

PROVENANCE = re.compile(r"^(published|analogue: .+|calibrated: .+|fitted: .+)$")

SOLVERS: dict[str, type[dfx.AbstractSolver]] = {
    "tsit5": dfx.Tsit5,
    "tsit5_unrolled": UnrolledTsit5,
    "dopri5": dfx.Dopri5,
    "dopri8": dfx.Dopri8,
    "kvaerno3": dfx.Kvaerno3,
    "kvaerno5": dfx.Kvaerno5,
}

SYSTEMS: dict[str, type[eqx.Module]] = {"fe": FESystem, "leg": Leg}


class ConfigError(ValueError):
    """A configuration file or override is invalid; the message names file and key."""


def _read_toml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"{path}: file not found")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err


def _is_module_type(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, eqx.Module)


def _check_value(name: str, value: np.ndarray, where: str) -> None:
    if not np.all(np.isfinite(value)):
        raise ConfigError(f"{where}: '{name}' must be finite, got {value.tolist()}")
    positive_only = ("_pf", "_ms", "_g_mm2", "_mm", "_g_per_s", "width_deg")
    if (name.endswith("_ns") or name.startswith("k_")) and np.any(value < 0):
        raise ConfigError(
            f"{where}: '{name}' is a conductance or spring constant and must be >= 0, got {value.tolist()}"
        )
    if name.endswith(positive_only) and np.any(value <= 0):
        raise ConfigError(f"{where}: '{name}' must be > 0, got {value.tolist()}")


def _build_module(cls: type[eqx.Module], table: Any, where: str, provenance: dict[str, str], prefix: str):
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: '{prefix or cls.__name__}' must be a table")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key '{prefix}{unknown[0]}' (expected one of {fields})")
    missing = [f for f in fields if f not in table]
    if missing:
        raise ConfigError(f"{where}: missing key '{prefix}{missing[0]}'")
    kwargs = {}
    for name in fields:
        key = f"{prefix}{name}"
        entry = table[name]
        if _is_module_type(hints[name]):
            kwargs[name] = _build_module(hints[name], entry, where, provenance, key + ".")
            continue
        if not isinstance(entry, dict) or set(entry) != {"value", "provenance"}:
            raise ConfigError(f"{where}: '{key}' must be {{ value = ..., provenance = \"...\" }}")
        prov = entry["provenance"]
        if not isinstance(prov, str) or not PROVENANCE.match(prov):
            raise ConfigError(
                f"{where}: '{key}' provenance must be 'published', 'analogue: <source>' or "
                f"'calibrated: <job>', got {prov!r}"
            )
        try:
            value = np.asarray(entry["value"], dtype=float)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{where}: '{key}' value must be a number or a list of numbers") from err
        _check_value(name, value, where)
        provenance[key] = prov
        kwargs[name] = jnp.asarray(value)
    return cls(**kwargs)


def load_params(path: str | Path, system: str = "fe", overrides: dict[str, Any] | None = None):
    """Load a parameter file into a system module.

    Args:
        path: the TOML parameter file.
        system: which system class the file describes (``"fe"`` or ``"leg"``).
        overrides: dotted keys (``"cpg.g_leak_ns"``) → new values; provenance becomes
            ``calibrated: --set override`` so a changed value is never reported as published.

    Returns:
        ``(model, provenance)`` where provenance maps dotted keys to provenance strings.
    """
    path = Path(path)
    data = _read_toml(path)
    for key, value in (overrides or {}).items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise ConfigError(f"{path}: unknown key 'params.{key}' in --set")
            node = node[part]
        if parts[-1] not in node or not isinstance(node[parts[-1]], dict) or "value" not in node[parts[-1]]:
            raise ConfigError(f"{path}: unknown key 'params.{key}' in --set")
        node[parts[-1]] = {"value": value, "provenance": "calibrated: --set override"}
    provenance: dict[str, str] = {}
    model = _build_module(SYSTEMS[system], data, str(path), provenance, "")
    return model, provenance


def params_to_toml(model: eqx.Module, provenance: dict[str, str], header: str = "") -> str:
    """Write a system module back to the parameter-file format (values and provenance)."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]

    def emit(module: eqx.Module, prefix: str) -> None:
        scalars, tables = [], []
        for f in dataclasses.fields(module):
            value = getattr(module, f.name)
            (tables if isinstance(value, eqx.Module) else scalars).append((f.name, value))
        if scalars:
            lines.append(f"\n[{prefix[:-1]}]" if prefix else "")
            for name, value in scalars:
                arr = np.asarray(value).tolist()
                text = repr(arr) if isinstance(arr, list) else repr(float(arr))
                lines.append(f'{name} = {{ value = {text}, provenance = "{provenance[prefix + name]}" }}')
        for name, value in tables:
            emit(value, f"{prefix}{name}.")

    emit(model, "")
    return "\n".join(lines).strip() + "\n"


# ---------------------------------------------------------------------------------------------
# Scenarios


@dataclasses.dataclass(frozen=True)
class SolverConfig:
    """Solver choice at the edge (a name) and the object used inside."""

    name: str
    rtol: float
    atol: float

    def solver(self) -> dfx.AbstractSolver:
        return SOLVERS[self.name]()


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A resolved scenario: everything needed to run and report one simulation."""

    name: str
    path: str
    system: str
    params_path: str
    param_overrides: dict[str, Any]
    commands: dict[str, dict[str, list[float]]]
    t_end_ms: float
    transient_ms: float
    save_dt_ms: float
    solver: SolverConfig
    resolved: dict[str, Any]

    def load_model(self):
        """``(model, provenance)`` for this scenario's system and parameter file."""
        return load_params(self.params_path, self.system, self.param_overrides)

    def build_commands(self) -> FECommands | LegCommands:
        """Command schedules as typed objects."""
        sched = {k: Schedule(v["values"], v["times_ms"]) for k, v in self.commands.items()}
        return LegCommands(**sched) if self.system == "leg" else FECommands(**sched)


_SCENARIO_KEYS = {
    "scenario": str,
    "system": str,
    "params": str,
    "commands": dict,
    "simulation": dict,
    "solver": dict,
}
_SIMULATION_KEYS = {"t_end_ms", "transient_ms", "save_dt_ms"}
_SOLVER_KEYS = {"name", "rtol", "atol"}
_COMMANDS = {"fe": {"g_app5_ns", "g_app6_ns"}, "leg": {"g_sf_ns", "g_sb_ns", "g_freeze_ns", "g_app5_ns", "g_app6_ns"}}


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _key_parts(key: str, where: str) -> list[str]:
    """Split a TOML dotted key (quoted parts allowed: ``grid."commands.g_app5_ns"``)."""
    try:
        node: Any = tomllib.loads(f"{key} = 0")
    except tomllib.TOMLDecodeError:
        raise ConfigError(f"{where}: --set key {key!r} is not a valid TOML key") from None
    parts = []
    while isinstance(node, dict):
        ((k, node),) = node.items()
        parts.append(k)
    return parts


def apply_overrides(data: dict[str, Any], sets: list[str], where: str) -> dict[str, Any]:
    """Apply ``--set key=value`` overrides (dotted keys; values parsed as TOML)."""
    params: dict[str, Any] = {}
    for item in sets:
        if "=" not in item:
            raise ConfigError(f"--set expects key=value, got {item!r}")
        key, text = item.split("=", 1)
        key = key.strip()
        value = _parse_value(text.strip())
        if key.startswith("params."):
            params[key[len("params.") :]] = value
            continue
        parts = _key_parts(key, where)
        node = data
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise ConfigError(f"{where}: unknown key '{key}' in --set")
            node = node[part]
        if parts[-1] not in node:
            raise ConfigError(f"{where}: unknown key '{key}' in --set")
        node[parts[-1]] = value
    data.setdefault("_param_overrides", {}).update(params)
    return data


def _number(value: Any, key: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: '{key}' must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{where}: '{key}' must be finite, got {value!r}")
    return float(value)


def _command(value: Any, key: str, where: str) -> dict[str, list[float]]:
    if isinstance(value, dict):
        if set(value) != {"times_ms", "values"}:
            raise ConfigError(f"{where}: '{key}' must be a number or {{ times_ms = [...], values = [...] }}")
        times = [_number(x, f"{key}.times_ms", where) for x in value["times_ms"]]
        values = [_number(x, f"{key}.values", where) for x in value["values"]]
    else:
        times, values = [], [_number(value, key, where)]
    if len(values) != len(times) + 1:
        raise ConfigError(f"{where}: '{key}' needs one more value than switch times")
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ConfigError(f"{where}: '{key}.times_ms' must increase strictly")
    if key.split(".")[-1].startswith("g_") and any(v < 0 for v in values):
        raise ConfigError(f"{where}: '{key}' is a conductance and must be >= 0, got {values}")
    return {"times_ms": times, "values": values}


def load_scenario(path: str | Path, sets: list[str] | None = None) -> Scenario:
    """Load and validate a scenario file, applying ``--set`` overrides.

    Raises:
        ConfigError: missing file, invalid TOML, unknown or missing key, a negative
            conductance, a non-finite number or an unknown solver name; the message names the
            file and the key.
    """
    path = Path(path)
    where = str(path)
    data = apply_overrides(_read_toml(path), list(sets or []), where)
    param_overrides = data.pop("_param_overrides")
    unknown = sorted(set(data) - set(_SCENARIO_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key '{unknown[0]}' (expected {sorted(_SCENARIO_KEYS)})")
    for key, typ in _SCENARIO_KEYS.items():
        if key not in data:
            raise ConfigError(f"{where}: missing key '{key}'")
        if not isinstance(data[key], typ):
            raise ConfigError(f"{where}: '{key}' must be a {typ.__name__}")
    system = data["system"]
    if system not in SYSTEMS:
        raise ConfigError(f"{where}: unknown system '{system}' (expected one of {sorted(SYSTEMS)})")
    for section, keys in (("simulation", _SIMULATION_KEYS), ("solver", _SOLVER_KEYS), ("commands", _COMMANDS[system])):
        got = set(data[section])
        if got - keys:
            raise ConfigError(f"{where}: unknown key '{section}.{sorted(got - keys)[0]}' (expected {sorted(keys)})")
        if keys - got:
            raise ConfigError(f"{where}: missing key '{section}.{sorted(keys - got)[0]}'")
    sim = {k: _number(v, f"simulation.{k}", where) for k, v in data["simulation"].items()}
    if sim["t_end_ms"] <= 0 or sim["save_dt_ms"] <= 0 or not 0 <= sim["transient_ms"] < sim["t_end_ms"]:
        raise ConfigError(f"{where}: need t_end_ms > 0, save_dt_ms > 0 and 0 <= transient_ms < t_end_ms")
    solver = data["solver"]
    if solver["name"] not in SOLVERS:
        raise ConfigError(
            f"{where}: unknown solver 'solver.name = {solver['name']!r}' (expected one of {sorted(SOLVERS)})"
        )
    rtol = _number(solver["rtol"], "solver.rtol", where)
    atol = _number(solver["atol"], "solver.atol", where)
    if rtol <= 0 or atol <= 0:
        raise ConfigError(f"{where}: 'solver.rtol' and 'solver.atol' must be > 0")
    commands = {k: _command(v, f"commands.{k}", where) for k, v in data["commands"].items()}
    params_path = (path.parent / data["params"]).resolve()
    resolved = {
        "scenario": data["scenario"],
        "system": system,
        "params": data["params"],
        "param_overrides": param_overrides,
        "commands": commands,
        "simulation": sim,
        "solver": {"name": solver["name"], "rtol": rtol, "atol": atol},
    }
    scenario = Scenario(
        name=data["scenario"],
        path=where,
        system=system,
        params_path=str(params_path),
        param_overrides=param_overrides,
        commands=commands,
        t_end_ms=sim["t_end_ms"],
        transient_ms=sim["transient_ms"],
        save_dt_ms=sim["save_dt_ms"],
        solver=SolverConfig(solver["name"], rtol, atol),
        resolved=resolved,
    )
    scenario.load_model()  # validate the parameter file (and overrides) now, before any run
    return scenario
