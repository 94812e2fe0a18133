"""The tutorials of the documentation site (docs/tutorials/) run as written: their code blocks
are executed here, in a scratch folder that sees the repository's configs/, so they cannot rot."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = ROOT / "docs" / "tutorials"


def _blocks(name: str, language: str) -> list[str]:
    text = (TUTORIALS / name).read_text()
    return re.findall(rf"```{language}\n(.*?)```", text, re.S)


def _scratch(tmp_path: Path) -> Path:
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    return tmp_path


def _run_python(code: str, cwd: Path, timeout: int = 900) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def test_the_simulate_tutorial_runs_and_draws_figs_4_and_6(tmp_path):
    (code,) = _blocks("simulate.md", "python")
    out = _run_python(code, _scratch(tmp_path))
    period = float(re.search(r"^period (\d+) ms", out, re.M).group(1))
    assert 475.0 <= period <= 525.0  # T3's window, at the calibrated parameters
    assert re.search(r"^leg step period \d+ ms", out, re.M)
    for png in ("fig4_fe_forward.png", "fig6_leg_switch.png"):
        assert (tmp_path / png).stat().st_size > 10_000, png


def test_the_sweep_tutorial_runs_and_draws_its_heatmap(tmp_path):
    (code,) = _blocks("sweep.md", "python")
    out = _run_python(code, _scratch(tmp_path))
    n, failed, oscillating = map(int, re.search(r"(\d+) samples, (\d+) failed, (\d+) oscillate", out).groups())
    assert n == 30 and failed < n and 0 < oscillating <= n
    assert (tmp_path / "sweep_drives.png").stat().st_size > 10_000


@pytest.mark.slow  # several minutes: a short least-squares fit of three trial-legs, then a held-out refit
def test_the_fit_tutorial_fits_and_predicts_the_held_out_trial_leg(tmp_path):
    from stickjax.io.recordings import data_root

    root = data_root(None)
    if not (Path(root) / "carausius-durr" / "csv" / "Animal12_110415_00_22.csv").exists():
        pytest.skip(f"the recorded data are not at {root} (set STICKJAX_DATA)")
    cwd = _scratch(tmp_path)
    (commands,) = _blocks("fit.md", "sh")
    bin_dir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": bin_dir + os.pathsep + os.environ["PATH"], "STICKJAX_DATA": str(root)}
    result = subprocess.run(["bash", "-e", "-c", commands], cwd=cwd, capture_output=True, text=True, env=env)
    assert result.returncode == 0, result.stderr[-3000:]
    (code,) = _blocks("fit.md", "python")
    out = _run_python(code, cwd)
    assert "T10 met:" in out and "refitted drive level (nS):" in out
    assert (cwd / "results" / "tutorial_fit" / "gamma_time.png").exists()
