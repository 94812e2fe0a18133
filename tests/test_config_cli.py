"""Strict config loading and the CLI: every bad input names the problem, nothing is half-written."""

import importlib.util
import json
import re
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest
from conftest import ROOT

import stickjax as sj
from stickjax.app.cli import main

FORWARD_CFG = Path(ROOT) / "configs" / "fti_forward.toml"
PARAMS = Path(ROOT) / "configs" / "params" / "fe.toml"


def test_every_parameter_has_a_valid_provenance():
    _, prov = sj.load_params(PARAMS)
    assert len(prov) > 60
    kinds = {p.split(":")[0] for p in prov.values()}
    assert kinds <= {"published", "derived", "analogue", "reconstructed", "calibrated"}
    # the published FTi mechanics are marked as such, with where; reconstructed neurons are not
    assert prov["springs.k_extensor_extension"].startswith("published: Knops et al. 2013 Table 1")
    assert prov["joint.inertia_tibia_g_mm2"].startswith("derived: ")
    assert not prov["cpg.g_nap_ns"].startswith("published")
    # every calibrated value names the committed job script that produced it
    for key, p in prov.items():
        if p.startswith("calibrated: "):
            script = p.split()[1]
            assert script.endswith(".py") and (Path(ROOT) / script).is_file(), (key, p)


@pytest.mark.parametrize(
    "label",
    [
        "published",  # where?
        "calibrated: hand-tuned probe 2026-12-12",  # not a job
        "calibrated: MODEL.md range",
        "calibrated: --set override",
        "guessed: by eye",
    ],
)
def test_provenance_outside_the_closed_vocabulary_is_refused(tmp_path, label):
    old = (
        'lever_d_mm = { value = 0.28, provenance = "published: Knops et al. 2013 Table 1 (muscle and lever geometry)" }'
    )
    path = _edited_params(tmp_path, old, f'lever_d_mm = {{ value = 0.28, provenance = "{label}" }}')
    with pytest.raises(sj.ConfigError, match="provenance must be one of"):
        sj.load_params(path)


def test_a_set_override_is_labelled_override():
    _, prov = sj.load_params(PARAMS, overrides={"cpg.g_leak_ns": [0.3, 0.2]})
    assert prov["cpg.g_leak_ns"] == "override: --set"


def test_params_round_trip_through_toml(tmp_path):
    from stickjax.io.params import params_to_toml

    model, prov = sj.load_params(PARAMS)
    out = tmp_path / "p.toml"
    out.write_text(params_to_toml(model, prov))
    again, prov2 = sj.load_params(out)
    assert prov2 == prov
    for a, b in zip(__import__("jax").tree.leaves(model), __import__("jax").tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _edited_copy(text, path, old, new):
    """Write ``text`` with its first ``old`` replaced by ``new`` to ``path``."""
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return path


def _edited_params(tmp_path, old, new):
    return _edited_copy(PARAMS.read_text(), tmp_path / "params.toml", old, new)


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("[cpg]\n", '[cpg]\nbogus_ns = { value = 1.0, provenance = "published" }\n', "unknown key 'cpg.bogus_ns'"),
        ("g_mn_ns = {", "g_mn_nope = {", "unknown key 'synapses.g_mn_nope'"),
        ("[joint]\nlever_d_mm = { value = 0.28", "[joint]\nlever_d_mm = { value = -0.28", "'lever_d_mm' must be > 0"),
        (
            'provenance = "published: Knops et al. 2013 Table 1 (muscle and lever geometry)" }\ninertia',
            'provenance = "guess" }\ninertia',
            "provenance must be",
        ),
    ],
)
def test_bad_parameter_files_name_the_key_and_file(tmp_path, old, new, message):
    path = _edited_params(tmp_path, old, new)
    with pytest.raises(sj.ConfigError, match=message) as err:
        sj.load_params(path)
    assert str(path) in str(err.value)


def test_missing_parameter_names_key(tmp_path):
    text = "\n".join(line for line in PARAMS.read_text().splitlines() if not line.startswith("tau_ms"))
    p = tmp_path / "params.toml"
    p.write_text(text)
    with pytest.raises(sj.ConfigError, match="missing key 'muscles.tau_ms'"):
        sj.load_params(p)


def _scenario(tmp_path, old="", new=""):
    text = FORWARD_CFG.read_text().replace('params = "params/fe.toml"', f'params = "{PARAMS}"')
    return _edited_copy(text, tmp_path / "scenario.toml", old, new)


@pytest.mark.parametrize(
    "old, new, sets, message",
    [
        ("", "", ["commands.g_app5_ns=-0.1"], "scenario.toml: commands.g_app5_ns: is a conductance and must be >= 0"),
        ("", "", ["commands.g_app6_ns=nan"], "scenario.toml: commands.g_app6_ns: must be finite, got nan"),
        ("", "", ['solver.name="rk4000"'], "scenario.toml: solver.name: Input should be 'auto', 'tsit5'"),
        ("", "", ["simulation.nope=1"], "scenario.toml: simulation.nope: unknown key"),
        ("", "", ["simulation.transient_ms=1e5"], "scenario.toml: simulation: need transient_ms < t_end_ms"),
        ("", "", ["params.cpg.g_leak_ns=[-0.1, 0.2]"], "'g_leak_ns' is a conductance"),
        ("", "", ["params.cpg.nonsense=1"], "unknown key 'params.cpg.nonsense'"),
        ("[solver]", "[solvr]", [], "scenario.toml: solvr: unknown key"),
        ('scenario = "fti_forward"', "", [], "scenario.toml: scenario: missing key"),
        ('system = "fe"', 'system = "arm"', [], "scenario.toml: system: Input should be 'fe' or 'leg', got 'arm'"),
    ],
)
def test_bad_scenarios_fail_cleanly_in_the_cli(tmp_path, capsys, old, new, sets, message):
    cfg = _scenario(tmp_path, old, new)
    out = tmp_path / "out"
    argv = ["simulate", str(cfg), "--out", str(out)]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not out.exists()  # nothing half-written
    assert not list(tmp_path.glob(".out.tmp-*"))


def test_a_bad_scenario_reports_every_error_at_once(tmp_path, capsys):
    """Five problems in four tables, all reported, one ``file: key: message`` line each."""
    cfg = _scenario(tmp_path, "[solver]", "bogus = 1\n[solver]")
    sets = ["commands.g_app5_ns=-0.1", "simulation.t_end_ms='9000'", 'solver.name="rk4000"', "solver.rtol=0"]
    with pytest.raises(sj.ConfigError) as err:
        sj.load_scenario(cfg, sets)
    keys = sorted(line.split(": ")[1] for line in err.value.errors)
    assert keys == ["commands.g_app5_ns", "simulation.bogus", "simulation.t_end_ms", "solver.name", "solver.rtol"], (
        err.value
    )
    assert all(line.startswith(f"{cfg}: ") for line in err.value.errors)
    argv = ["simulate", str(cfg), "--out", str(tmp_path / "out")] + [x for s in sets for x in ("--set", s)]
    assert main(argv) == 2
    printed = capsys.readouterr().err
    assert "5 problems" in printed and all(line in printed for line in err.value.errors)
    assert not (tmp_path / "out").exists()


def test_missing_config_file(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_cli_simulate_writes_summary_trajectory_and_figure(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "simulate",
            str(FORWARD_CFG),
            "--out",
            str(out),
            "--no-progress",
            "--set",
            "simulation.t_end_ms=2500",
            "--set",
            "simulation.transient_ms=1000",
        ]
    )
    err = capsys.readouterr().err
    assert code == 0, err
    # printed rounded to what the values mean; full precision stays in the JSON
    assert re.search(r"period \d+\.\d ms, flexion fraction \d\.\d{3}, γ \d+\.\d–\d+\.\d°", err), err
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) >= {"scenario", "config", "stickjax_version", "metrics", "solver", "wall_time_s"}
    assert summary["scenario"] == "fti_forward"
    assert summary["config"]["simulation"]["t_end_ms"] == 2500.0  # the resolved config, overrides applied
    for key in ("step_period_ms", "fti_flexion_fraction", "fti_min_deg", "fti_max_deg"):
        assert summary["metrics"][key] is not None
    assert summary["solver"]["name"] == "tsit5" and summary["solver"]["num_steps"] > 100
    # what ran: backend "auto" takes the numba loop on the CPU where numba is installed
    has_numba = importlib.util.find_spec("numba") is not None
    assert summary["solver"]["backend"] == (
        ("numba" if has_numba else "lean") if jax.default_backend() == "cpu" else "diffrax"
    )
    data = np.load(out / "trajectory.npz")
    assert data["fti_deg"].shape == data["t_ms"].shape == (2501,)
    assert (out / "figure.png").stat().st_size > 10_000
    assert (out / "params.resolved.toml").exists()
    shutil.rmtree(out)


def test_every_shipped_config_loads():
    """Each TOML in configs/ (not params/) validates with the loader of its `job` kind, so a
    config that only runs on a GPU (sweep_100k.toml) is still checked here."""
    import tomllib

    from stickjax.io.job_files import load_fit_job, load_replay_job, load_scenario, load_sweep_job

    loaders = {
        "fit": load_fit_job,
        "sweep": load_sweep_job,
        "curve_walking": load_replay_job,
        "recorded": load_replay_job,
    }
    paths = sorted((Path(ROOT) / "configs").glob("*.toml"))
    assert len(paths) >= 10
    for path in paths:
        kind = tomllib.loads(path.read_text()).get("job", "simulate")
        loaders.get(kind, load_scenario)(path)


def test_a_file_in_the_old_labels_is_refused_and_migrates(tmp_path):
    """Parameter files written before the closed vocabulary are refused with the key named;
    studies/relabel_provenance.py migrates them without touching a value."""
    import importlib.util
    import re as regex

    old = regex.sub(r'provenance = "published: [^"]*"', 'provenance = "published"', PARAMS.read_text())
    old = old.replace('"reconstructed: hand-tuned probe', '"calibrated: hand-tuned probe')
    path = tmp_path / "old.toml"
    path.write_text(old)
    with pytest.raises(sj.ConfigError, match="provenance must be one of"):
        sj.load_params(path)
    spec = importlib.util.spec_from_file_location("relabel", f"{ROOT}/studies/relabel_provenance.py")
    relabel = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(relabel)
    relabel.relabel_file(str(path))
    migrated, prov = sj.load_params(path)
    reference, ref_prov = sj.load_params(PARAMS)
    assert prov["springs.k_extensor_extension"] == ref_prov["springs.k_extensor_extension"]
    assert prov["synapses.cpg_to_premotor_ns"].startswith("reconstructed: hand-tuned probe")
    for a, b in zip(jax.tree.leaves(migrated), jax.tree.leaves(reference)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
