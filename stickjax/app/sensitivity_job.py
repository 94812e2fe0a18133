"""The job behind ``stickjax sensitivity CONFIG --out DIR``: the sensitivity map of a scenario.

Every parameter of the scenario's parameter file (``fe.toml`` or ``leg.toml``) against the
gait metrics of :mod:`stickjax.fit.sensitivity`, by reverse mode, with ``check`` entries (the
largest) compared with central differences. Writes ``sensitivity.json`` and
``sensitivity.png``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from stickjax.app.records import versions, write_json
from stickjax.io.job_files import Scenario


@dataclasses.dataclass
class SensitivityRecord:
    """``summary`` is ``sensitivity.json``; ``result`` the :class:`~stickjax.fit.sensitivity.Sensitivities`."""

    scenario: Scenario
    summary: dict[str, Any]
    result: Any

    def write(self, folder: Path, figures: bool = True) -> None:
        if figures:
            from stickjax.app.plotting import sensitivity_heatmap

            s = self.scenario
            sensitivity_heatmap(
                folder / "sensitivity.png",
                self.result,
                f"{s.name}: ∂ln metric/∂ln parameter ({Path(s.params_path).name}, reverse mode)",
            )
        write_json(folder / "sensitivity.json", self.summary)


def run_sensitivity(scenario: Scenario, *, check: int = 10, log=print) -> SensitivityRecord:
    """The sensitivity map of ``scenario`` and a central-difference check of ``check`` entries.

    Raises:
        RuntimeError: the run at the file's values fails, or gives NaN metrics (no oscillation).
    """
    from stickjax.fit.sensitivity import central_difference_check, largest_entries, sensitivities

    model, provenance = scenario.load_model()
    commands = scenario.build_commands()
    freeze = scenario.system == "leg" and bool(scenario.commands.get("g_freeze_ns", {}).get("times_ms"))
    paths = list(provenance)
    t0 = time.perf_counter()
    result = sensitivities(model, commands, scenario.run, paths, freeze=freeze)
    wall = time.perf_counter() - t0
    bad = [m for m, v in zip(result.metric_names, result.metric_values) if not np.isfinite(v)]
    if bad:
        raise RuntimeError(
            f"{scenario.name}: {', '.join(bad)} not finite at the file's values (a failed run, or γ does not "
            "oscillate); nothing was written"
        )
    log(f"stickjax: {len(result.parameters)} parameter values × {len(result.metric_names)} metrics in {wall:.1f} s")
    t1 = time.perf_counter()
    checks = central_difference_check(
        model, commands, scenario.run, result, largest_entries(result, check), freeze=freeze
    )
    summary = {
        "scenario": scenario.name,
        "config": {"path": scenario.path, **scenario.resolved},
        "params_file": Path(scenario.params_path).name,
        "definition": "elasticity = ∂m/∂ln|p| = p·∂m/∂p (units of the metric); relative = ∂ln m/∂ln|p|",
        "method": "reverse mode: one VJP per metric (jax.jacrev) through the diffrax solve",
        "n_parameters": len(result.parameters),
        "provenance": {p: provenance[p] for p in paths},
        **result.to_json(),
        "central_difference_check": {
            "step_ln": 1e-3,
            "entries": checks,
            "max_relative_error": max((c["relative_error"] for c in checks), default=None),
        },
        "wall_time_s": {"reverse_mode": wall, "check": time.perf_counter() - t1},
        "versions": versions(),
    }
    return SensitivityRecord(scenario, summary, result)


__all__ = ["SensitivityRecord", "run_sensitivity"]
