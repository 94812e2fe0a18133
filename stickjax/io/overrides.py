"""``--set key=value`` overrides of a parsed job file (dotted TOML keys, values parsed as TOML)."""

from __future__ import annotations

import tomllib
from typing import Any

from stickjax.io.errors import ConfigError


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
        raise ConfigError(f"{where}: {key}: --set key is not a valid TOML key") from None
    parts = []
    while isinstance(node, dict):
        ((k, node),) = node.items()
        parts.append(k)
    return parts


def apply_overrides(data: dict[str, Any], sets: list[str], where: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Apply ``--set key=value`` overrides (dotted keys, values parsed as TOML) to a parsed file.

    Returns ``(data, param_overrides)``: ``params.<key>`` overrides address the parameter file
    and are returned apart. Other keys are set (tables created as needed); the schema then
    rejects any key it does not know.
    """
    params: dict[str, Any] = {}
    for item in sets:
        if "=" not in item:
            raise ConfigError(f"{where}: --set expects key=value, got {item!r}")
        key, text = (s.strip() for s in item.split("=", 1))
        value = _parse_value(text)
        if key.startswith("params."):
            params[key.removeprefix("params.")] = value
            continue
        parts = _key_parts(key, where)
        node = data
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{where}: {key}: --set goes inside '{part}', which is not a table")
        node[parts[-1]] = value
    return data, params


__all__ = ["apply_overrides"]
