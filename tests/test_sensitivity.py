"""Sensitivity maps (``stickjax sensitivity``): reverse-mode elasticities against central
differences, and the job's outputs and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from stickjax.app.cli import main
from stickjax.fit.sensitivity import FE_METRICS, central_difference_check, largest_entries, sensitivities
from stickjax.io.job_files import load_scenario

FE_CFG = Path(ROOT) / "configs" / "fti_forward.toml"
SHORT = ["simulation.t_end_ms=3000.0", "simulation.transient_ms=1000.0", "solver.rtol=1e-8", "solver.atol=1e-8"]
PATHS = ["joint.extensor_l0_mm", "synapses.e_inhibitory_mv", "springs.k_extensor_extension", "cpg.m_v_half_mv"]


def test_reverse_mode_elasticities_match_central_differences():
    sc = load_scenario(FE_CFG, SHORT)
    model, _ = sc.load_model()
    r = sensitivities(model, sc.build_commands(), sc.run, PATHS)
    assert r.metric_names == FE_METRICS and r.parameters == PATHS
    assert r.gradient.shape == (4, 4) and np.all(np.isfinite(r.elasticity))
    np.testing.assert_allclose(r.elasticity, r.gradient * r.values[None, :])
    entries = [("fti_min_deg", "joint.extensor_l0_mm"), ("period_ms", "synapses.e_inhibitory_mv")]
    entries += [("period_ms", "cpg.m_v_half_mv"), ("fti_max_deg", "springs.k_extensor_extension")]
    rows = central_difference_check(model, sc.build_commands(), sc.run, r, entries)
    for row in rows:  # measured: ≤ 1e-4 for the extremes, about 1 % for the period
        assert row["relative_error"] < 0.03, row
    # A wrong elasticity would not pass: the check sees a 10 % error.
    r.elasticity[FE_METRICS.index("fti_min_deg"), 0] *= 1.1
    (bad,) = central_difference_check(model, sc.build_commands(), sc.run, r, entries[:1])
    assert bad["relative_error"] > 0.05
    assert len(largest_entries(r, 3)) == 3


@pytest.mark.slow  # 37 s; the elasticities' math keeps its default test (the default suite ran 921 s)
def test_the_sensitivity_job_writes_its_table_and_refuses_a_silent_run(tmp_path):
    out = tmp_path / "s"
    sets = [x for s in ["simulation.t_end_ms=2500.0", "simulation.transient_ms=1000.0"] for x in ("--set", s)]
    assert main(["sensitivity", str(FE_CFG), "--out", str(out), "--check", "2", "--tolerance", "1e-7"] + sets) == 0
    rec = json.loads((out / "sensitivity.json").read_text())
    assert rec["n_parameters"] == len(rec["parameters"]) >= 70
    assert set(rec["elasticity"]) == set(FE_METRICS)
    assert len(rec["central_difference_check"]["entries"]) == 2
    assert rec["config"]["solver"]["rtol"] == pytest.approx(1e-7)
    assert (out / "sensitivity.png").stat().st_size > 20_000
    # A window shorter than one step leaves the period undefined: status 1, nothing written.
    quiet = tmp_path / "q"
    silent = sets + ["--set", "simulation.t_end_ms=1200.0"]
    assert main(["sensitivity", str(FE_CFG), "--out", str(quiet), "--no-figure"] + silent) == 1
    assert not quiet.exists()
    assert main(["sensitivity", str(FE_CFG), "--out", str(quiet), "--check", "-1"]) == 2
