"""The suite's opt-in JAX profile (STICKJAX_TEST_PROFILE, tests/conftest.py) and its summary."""

import json
import os
import subprocess
import sys
from pathlib import Path

from conftest import ROOT


def test_a_profiled_run_records_each_tests_compile_time_and_the_summary_sums_it(tmp_path):
    (tmp_path / "test_tiny.py").write_text(
        "import jax, jax.numpy as jnp\n\ndef test_one():\n    assert float(jax.jit(lambda x: jnp.sin(x) * 2)(1.0)) != 0\n"
    )
    (tmp_path / "conftest.py").write_text(Path(ROOT, "tests", "conftest.py").read_text())
    env = {**os.environ, "STICKJAX_TEST_PROFILE": str(tmp_path / "prof"), "STICKJAX_TEST_JAX_CACHE": ""}
    env.pop("PYTEST_XDIST_WORKER", None)  # the inner run is no worker of this one: its file is main.json
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / "test_tiny.py")],
        cwd=tmp_path, env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    rows = json.loads((tmp_path / "prof" / "main.json").read_text())
    (row,) = rows.values()
    assert row["wall_s"] > 0 and row["compile_s"] > 0 and row["trace_s"] > 0
    out = subprocess.run(
        [sys.executable, str(Path(ROOT, "tests", "profile_summary.py")), str(tmp_path / "prof")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 0 and "test_tiny.py" in out.stdout and "compile_s" in out.stdout
