"""Parameter files with per-value provenance: strict loading into system modules, and writing back.

Parameter files (``configs/params/*.toml``) mirror the module tree of a system: a table per
sub-module, and for each array field an inline table ``{ value = ..., provenance = "..." }``
where provenance is one label of a closed vocabulary — ``published: <where>``, ``derived:
<formula>``, ``analogue: <source>``, ``reconstructed: <reason>``, ``calibrated: <job script>``
(a committed ``.py`` job), ``fitted: <trials>``, ``measured: <file, field>``, ``override: <how>``
(see docs/model.md). Unknown,
missing or malformed entries raise :class:`ConfigError` naming the key and the file.

The loader reflects over the equinox module tree of the system (no schema library does), so a
new parameter field is a new key of the file with no other change. Job files are validated in
:mod:`stickjax.io.schema`.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
import typing
from pathlib import Path
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from stickjax.io.errors import ConfigError
from stickjax.model.fe import FESystem
from stickjax.model.leg import Leg

#: The closed provenance vocabulary (docs/model.md): a label, a colon and what it names.
PROVENANCE_LABELS = (
    "published",
    "derived",
    "analogue",
    "reconstructed",
    "calibrated",
    "fitted",
    "measured",
    "override",
)
PROVENANCE = re.compile(
    r"^(published|derived|analogue|reconstructed|fitted|measured|override): \S.*$|^calibrated: \S+\.py\b.*$"
)

SYSTEMS: dict[str, type[eqx.Module]] = {"fe": FESystem, "leg": Leg}


def read_toml(path: Path) -> dict[str, Any]:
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


def _defaults(cls: type[eqx.Module]) -> dict[str, tuple[float, str]]:
    """The fields of ``cls`` a parameter file may leave out, with value and provenance
    (:data:`stickjax.model.leg.DEFAULTS`)."""
    from stickjax.model.leg import DEFAULTS

    return {f: v for (c, f), v in DEFAULTS.items() if c == cls.__name__}


def _build_module(cls: type[eqx.Module], table: Any, where: str, provenance: dict[str, str], prefix: str):
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: '{prefix or cls.__name__}' must be a table")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key '{prefix}{unknown[0]}' (expected one of {fields})")
    defaults = _defaults(cls)
    missing = [f for f in fields if f not in table and f not in defaults]
    if missing:
        raise ConfigError(f"{where}: missing key '{prefix}{missing[0]}'")
    kwargs = {}
    for name in fields:
        key = f"{prefix}{name}"
        if name not in table:  # a field newer than the file: its documented default
            value, provenance[key] = defaults[name]
            kwargs[name] = jnp.asarray(value, float)
            continue
        entry = table[name]
        if _is_module_type(hints[name]):
            kwargs[name] = _build_module(hints[name], entry, where, provenance, key + ".")
            continue
        if not isinstance(entry, dict) or set(entry) != {"value", "provenance"}:
            raise ConfigError(f"{where}: '{key}' must be {{ value = ..., provenance = \"...\" }}")
        prov = entry["provenance"]
        if not isinstance(prov, str) or not PROVENANCE.match(prov):
            raise ConfigError(
                f"{where}: '{key}' provenance must be one of "
                f"{', '.join(label + ': ...' for label in PROVENANCE_LABELS)} "
                f"(calibrated: naming the committed .py job that produced it), got {prov!r}"
            )
        try:
            value = np.asarray(entry["value"], dtype=float)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{where}: '{key}' value must be a number or a list of numbers") from err
        _check_value(name, value, where)
        provenance[key] = prov
        kwargs[name] = jnp.asarray(value)
    return cls(**kwargs)


def load_params(
    path: str | Path, system: str = "fe", overrides: dict[str, Any] | None = None
) -> tuple[eqx.Module, dict[str, str]]:
    """Load a parameter file into a system module.

    Args:
        path: the TOML parameter file.
        system: which system class the file describes (``"fe"`` or ``"leg"``).
        overrides: dotted keys (``"cpg.g_leak_ns"``) → new values; provenance becomes
            ``override: --set`` so a changed value is never reported as published.

    Returns:
        ``(model, provenance)`` where provenance maps dotted keys to provenance strings.
    """
    path = Path(path)
    data = read_toml(path)
    for key, value in (overrides or {}).items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise ConfigError(f"{path}: unknown key 'params.{key}' in --set")
            node = node[part]
        if parts[-1] not in node or not isinstance(node[parts[-1]], dict) or "value" not in node[parts[-1]]:
            raise ConfigError(f"{path}: unknown key 'params.{key}' in --set")
        node[parts[-1]] = {"value": value, "provenance": "override: --set"}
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
