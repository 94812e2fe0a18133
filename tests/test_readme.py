"""The README's Python quickstart runs as written; importing stickjax stays light."""

import os
import re
import subprocess
import sys

import pytest
from conftest import ROOT


def test_readme_quickstart_runs():
    text = open(os.path.join(ROOT, "README.md")).read()
    block = re.search(r"## Python quickstart\n\n```python\n(.*?)```", text, re.S).group(1)
    result = subprocess.run([sys.executable, "-c", block], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    period, flex, lo, hi = map(float, result.stdout.split("\n")[0].split())
    assert 450 < period < 550 and 0.4 < flex < 0.6 and lo < 50 and hi > 105
    assert result.stdout.split("\n")[1].startswith("published: Knops et al. 2013 Table 1")
    assert " | calibrated: studies/calibrate_fe.py" in result.stdout.split("\n")[1]


def test_import_does_not_pull_in_matplotlib_or_mujoco():
    code = "import sys, stickjax; print('matplotlib' in sys.modules, 'mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.stdout.strip() == "False False", out.stderr


@pytest.mark.slow  # 181 s; the sweep and fit it calls are tested in test_sweep.py and test_fit.py
def test_readme_fitting_and_sweep_example_runs():
    text = open(os.path.join(ROOT, "README.md")).read()
    block = re.search(r"## Fitting and sweeps\n\n```python\n(.*?)```", text, re.S).group(1)
    result = subprocess.run([sys.executable, "-c", block], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr
    sweep_line, fit_line = result.stdout.strip().split("\n")[-2:]
    assert sweep_line.endswith(" 0")  # no failed samples
    g5, failed = fit_line.split(" ", 1)
    assert "sj.Schedule.constant(0.18)" in block  # the fit starts 0.04 nS away from the truth (0.22)
    assert abs(float(g5) - 0.22) < 0.003 and failed == "{}"  # and ends within 0.003 nS of it


def test_readme_leg_example_runs():
    text = open(os.path.join(ROOT, "README.md")).read()
    block = re.search(r"## The three-joint leg and the six-legged replay\n\n```python\n(.*?)```", text, re.S).group(1)
    result = subprocess.run([sys.executable, "-c", block], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    period, lo, hi, retractor = result.stdout.split()
    assert 450 < float(period) < 550 and float(lo) < 35 and float(hi) > 120 and retractor == "True"


def test_readme_job_without_the_cli_runs():
    text = open(os.path.join(ROOT, "README.md")).read()
    block = re.search(r"A job without the CLI:\n\n```python\n(.*?)```", text, re.S).group(1)
    result = subprocess.run([sys.executable, "-c", block], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert 450 < float(result.stdout.strip()) < 550
