"""Sweeps and fits as several processes of one ``jax.distributed`` cluster (gloo on the CPU).

Real clusters: ``--local-processes 2`` starts two CPU processes on 127.0.0.1 that form one JAX
cluster, and their outputs are compared with one process's, a killed process is seen by the
other, and a killed sweep resumes from its finished chunks.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, SMALL_FIT

from stickjax.app.cli import main
from stickjax.app.cluster import ClusterSettings, child_argv, child_env, settings_from
from stickjax.app.outputs import chunks_path
from stickjax.fit import processes
from stickjax.fit.sweep_store import ChunkStore

SWEEP_CFG = Path(ROOT) / "configs" / "sweep_gapp.toml"
FIT_CFG = Path(ROOT) / "configs" / "fit_fti.toml"
CLI = [sys.executable, "-m", "stickjax.app.cli"]


def _sets(*pairs: str) -> list[str]:
    return [x for s in pairs for x in ("--set", s)]


SOLVER_CODES = {
    "tsit5": 0.0,
    "kvaerno3": 1.0,
    "kvaerno5": 2.0,
    "kvaerno5_newton": 3.0,
}  # the solver column, as numbers to compare


def _csv(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    cell = lambda x: SOLVER_CODES[x] if x in SOLVER_CODES else float(x)  # noqa: E731
    return lines[0].split(","), np.asarray([[cell(x) for x in row.split(",")] for row in lines[1:]])


# --------------------------------------------------------------------------------------------
# The pieces, without a cluster.


def test_shares_are_whole_blocks_that_cover_every_item_once():
    for n in (1, 2, 7, 8, 9, 10, 17, 64, 100):
        for p in (1, 2, 3, 5):
            parts = [processes.share(n, i, p, block=8) for i in range(p)]
            assert parts[0][0] == 0 and parts[-1][1] == n
            assert all(a[1] == b[0] for a, b in zip(parts, parts[1:]))  # contiguous, no overlap
            assert all((b - a) % 8 == 0 for a, b in parts[:-1] if b < n)  # whole blocks but the last
    assert processes.share(10, 0, 2, block=8) == (0, 8) and processes.share(10, 1, 2, block=8) == (8, 10)
    assert processes.share(2, 1, 2, block=8) == (2, 2)  # fewer starts than a block: process 1 runs none


def test_one_process_gathers_are_the_identity():
    a = {"x": np.arange(3.0), "n": np.asarray(4, np.int64)}
    (got,) = processes.gather_arrays(a)
    assert got["x"].tolist() == [0.0, 1.0, 2.0] and int(got["n"]) == 4
    assert processes.gather_json({"a": [1, None]}) == [{"a": [1, None]}]
    assert processes.per_process_path(Path("a/.out.checkpoint.npz")) == Path("a/.out.checkpoint.npz")


def _args(**kw):
    base = dict(coordinator=None, num_processes=None, process_id=None, distributed=False, heartbeat_timeout_s=100)
    return argparse.Namespace(**{**base, **kw})


def test_cluster_settings_from_flags_and_the_environment():
    assert settings_from(_args(), {"JAX_COORDINATOR_ADDRESS": "h:1"}) is None  # variables alone: one process
    env = {"JAX_COORDINATOR_ADDRESS": "h:1234", "JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "3"}
    assert settings_from(_args(distributed=True), env) == ClusterSettings("h:1234", 4, 3)
    got = settings_from(_args(coordinator="a:9", num_processes=2, process_id=1), env)  # flags win
    assert got == ClusterSettings("a:9", 2, 1)
    assert settings_from(_args(distributed=True), {}) == ClusterSettings()  # SLURM: JAX finds them
    with pytest.raises(ValueError, match="needs all of"):
        settings_from(_args(coordinator="a:9"), {})
    with pytest.raises(ValueError, match="0 … 1"):
        settings_from(_args(coordinator="a:9", num_processes=2, process_id=2), {})
    with pytest.raises(ValueError, match="HOST:PORT"):
        settings_from(_args(coordinator="a", num_processes=2, process_id=0), {})
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES must be an integer"):
        settings_from(_args(distributed=True), {"JAX_NUM_PROCESSES": "two"})
    assert child_argv(["sweep", "c.toml", "--local-processes", "2", "--out", "o"]) == ["sweep", "c.toml", "--out", "o"]
    assert child_argv(["fit", "--local-processes=3", "c.toml"]) == ["fit", "c.toml"]


def test_a_local_clusters_processes_keep_the_xla_flags_but_a_forced_device_count():
    env = child_env({"XLA_FLAGS": "--xla_force_host_platform_device_count=4 --xla_cpu_use_fusion_emitters=false"})
    assert env["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=false" and env["PYTHONUNBUFFERED"] == "1"
    assert "XLA_FLAGS" not in child_env({"XLA_FLAGS": "--xla_force_host_platform_device_count=2"})


def test_a_chunk_store_of_another_sweep_is_refused_and_a_torn_chunk_runs_again(tmp_path):
    store = ChunkStore(tmp_path / "s", "abc")
    store.create()
    store.save(0, {"ok": np.ones(8, bool)})
    (tmp_path / "s" / "chunk_00001.npz").write_bytes(b"PK\x03\x04 torn")
    assert sorted(store.load()) == [0]
    with pytest.raises(ValueError, match="different sweep"):
        ChunkStore(tmp_path / "s", "xyz").load()


def test_a_left_over_chunk_store_needs_resume_and_cv_joins_no_cluster(tmp_path, capsys):
    out = tmp_path / "sw"
    chunks_path(out).mkdir()
    assert main(["sweep", str(SWEEP_CFG), "--out", str(out)]) == 2
    assert "pass --resume" in capsys.readouterr().err
    argv = ["fit", str(FIT_CFG), "--cv", "--local-processes", "2", "--out", str(tmp_path / "cv")]
    assert main(argv) == 2
    assert "does not join a cluster" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# Real two-process clusters.

# the run settings of the killed sweep below too: one process's sweep, run in this test's
# process, compiles once for both tests
RUN_SETS = ("simulation.t_end_ms=3000.0", "simulation.transient_ms=500.0", "sweep.chunk_size=8")
SWEEP_SETS = _sets(
    'grid."commands.g_app5_ns"=[0.15, 0.19, 0.23]',
    'grid."commands.g_app6_ns"=[0.04, 0.08, 0.12, 0.16, 0.2]',
    *RUN_SETS,
)


def test_a_sweep_on_two_processes_equals_one_process(tmp_path):
    """15 samples in two chunks of 8, one per process: the table equals one process's (to 1e-12;
    it is in fact bitwise), and only process 0 wrote it."""
    one, two = tmp_path / "one", tmp_path / "two"
    base = ["sweep", str(SWEEP_CFG), "--no-figure", "--no-progress", *SWEEP_SETS]
    cluster = subprocess.Popen(
        CLI + base + ["--out", str(two), "--local-processes", "2"], cwd=ROOT, stderr=subprocess.PIPE, text=True
    )
    assert main(base + ["--out", str(one)]) == 0  # one process, while the cluster runs
    err = cluster.communicate(timeout=600)[1]
    assert cluster.returncode == 0, err
    h1, a = _csv(one / "sweep.csv")
    h2, b = _csv(two / "sweep.csv")
    assert h1 == h2 and a.shape == b.shape == (15, len(h1))
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=0.0)
    summary = json.loads((two / "sweep.json").read_text())
    assert summary["n_processes"] == 2 and summary["n_devices"] == 2 and summary["n_samples"] == 15
    assert "process 1 of 2 joined the cluster" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one", "two"]  # no store or staging left behind


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    kids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(stat[1]) == pid:
                kids.append(int(d))
    return kids


def _process_id(pid: int) -> int | None:
    args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    return int(args[args.index(b"--process-id") + 1]) if b"--process-id" in args else None


KILL_SETS = _sets(
    'grid."commands.g_app5_ns"=[0.15, 0.17, 0.19, 0.21, 0.23, 0.25]',
    'grid."commands.g_app6_ns"=[0.04, 0.07, 0.1, 0.13, 0.16, 0.19, 0.21, 0.22]',
    *RUN_SETS,
)


def test_a_killed_process_stops_the_other_and_the_sweep_resumes_from_its_chunks(tmp_path, capsys):
    """48 samples in six chunks, three rounds of two. ``kill -9`` of process 1 after the first
    round: process 0 exits with a clear error, nothing is written, the finished chunks stay;
    ``--resume`` (here in this test's process: the chunks do not depend on how many processes
    made them) runs only the missing chunks and gives an uninterrupted run's table."""
    out = tmp_path / "killed"
    store = chunks_path(out)
    argv = ["sweep", str(SWEEP_CFG), "--no-figure", "--no-progress", *KILL_SETS, "--out", str(out)]
    proc = subprocess.Popen(CLI + argv + ["--local-processes", "2"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline and len(list(store.glob("chunk_*.npz"))) < 2:
        time.sleep(0.05)
    assert proc.poll() is None, "the sweep ended before it could be killed"
    victim = [k for k in _children(proc.pid) if _process_id(k) == 1]
    assert len(victim) == 1
    os.kill(victim[0], signal.SIGKILL)  # a child of the process this test started
    err = proc.communicate(timeout=300)[1]
    assert proc.returncode == 1
    assert "another process of the run has stopped" in err and "nothing was written" in err
    assert "rerun with --resume" in err and "process 1: killed by SIGKILL" in err
    assert not out.exists()
    finished = sorted(p.name for p in store.glob("chunk_*.npz"))
    assert 2 <= len(finished) < 6

    assert main(argv + ["--resume"]) == 0, capsys.readouterr().err
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["resumed_chunks"] == len(finished) and summary["n_samples"] == 48
    assert not store.exists()
    # An uninterrupted run gives the same table.
    ref = tmp_path / "one"
    assert main(["sweep", str(SWEEP_CFG), "--no-figure", "--no-progress", *KILL_SETS, "--out", str(ref)]) == 0
    h1, a = _csv(ref / "sweep.csv")
    h2, b = _csv(out / "sweep.csv")
    assert h1 == h2
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=0.0)


FIT_SETS = _sets(
    'data.fit=["Animal12_110415_00_32:LM"]',
    "data.evaluate=[]",
    "fit.steps=2",
    "fit.n_starts=10",
    "synthetic.duration_ms=4500.0",
    *SMALL_FIT,
)


@pytest.mark.slow  # three fit processes compiling at once: 82 s on 2 cores, over the default suite's budget
def test_a_multi_start_fit_on_two_processes_gives_one_process_per_start_results(tmp_path):
    """Ten starts: process 0 runs starts 0–7, process 1 starts 8–9 (whole blocks of 8). Every
    start's loss history, best loss and best values equal one process's to 1e-6 (on the
    development machine, bit for bit; docs/fitting.md says why they may differ by rounding,
    and how that grows over many steps)."""
    nowhere = tmp_path / "nowhere"
    base = ["fit", str(FIT_CFG), "--data", str(nowhere), "--synthetic-if-missing", "--no-figure", "--no-progress"]
    base += FIT_SETS
    one, two = tmp_path / "one", tmp_path / "two"
    runs = [
        subprocess.Popen(CLI + base + ["--out", str(one)], cwd=ROOT, stderr=subprocess.PIPE, text=True),
        subprocess.Popen(
            CLI + base + ["--out", str(two), "--local-processes", "2"], cwd=ROOT, stderr=subprocess.PIPE, text=True
        ),
    ]
    errs = [p.communicate(timeout=900)[1] for p in runs]
    assert [p.returncode for p in runs] == [0, 0], errs
    a = json.loads((one / "fit.json").read_text())
    b = json.loads((two / "fit.json").read_text())
    assert "process 1 (starts 8–9)" in errs[1] and "process 0 (starts 0–7)" in errs[1]
    close = dict(rtol=1e-6, atol=0.0)
    np.testing.assert_allclose(np.asarray(b["loss_history"], float), np.asarray(a["loss_history"], float), **close)
    np.testing.assert_allclose(np.asarray(b["best_loss"], float), np.asarray(a["best_loss"], float), **close)
    for key in ("shared_per_start", "per_trial_per_start"):
        assert set(b[key]) == set(a[key]), key
        for p in a[key]:
            np.testing.assert_allclose(np.asarray(b[key][p], float), np.asarray(a[key][p], float), err_msg=p, **close)
    assert b["converged"] == a["converged"] and b["best_start"] == a["best_start"]
    assert len(b["best_loss"]) == 10 and b["steps_run"] == a["steps_run"] == 2
    leftovers = sorted(p.name for p in tmp_path.iterdir())
    assert leftovers == ["one", "two"]  # the per-process checkpoints are gone


@pytest.mark.slow  # three fits of ten starts in subprocesses (about 4 minutes on 2 cores)
def test_a_fit_whose_process_dies_stops_at_once_and_resumes_per_process(tmp_path):
    """``kill -9`` of process 1 after its second checkpointed step: process 0 stops at its next
    step with the clear error, nothing is written, each process's checkpoint stays; ``--resume``
    on two processes ends with the uninterrupted two-process fit's per-start results, exactly."""
    from stickjax.app.outputs import checkpoint_path
    from stickjax.fit.descent import check_checkpoint

    nowhere = tmp_path / "nowhere"
    sets = [*FIT_SETS, *_sets("fit.steps=5", "fit.checkpoint_every=1", "fit.patience=50")]
    base = ["fit", str(FIT_CFG), "--data", str(nowhere), "--synthetic-if-missing", "--no-figure", "--no-progress"]
    base += sets
    whole, out = tmp_path / "whole", tmp_path / "killed"
    ref = subprocess.Popen(
        CLI + base + ["--out", str(whole), "--local-processes", "2"], cwd=ROOT, stderr=subprocess.PIPE, text=True
    )
    proc = subprocess.Popen(
        CLI + base + ["--out", str(out), "--local-processes", "2"], cwd=ROOT, stderr=subprocess.PIPE, text=True
    )
    ck1 = checkpoint_path(out).with_name(f".{out.name}.checkpoint.process-1-of-2.npz")
    deadline, done = time.monotonic() + 600, 0
    while proc.poll() is None and time.monotonic() < deadline and done < 2:
        if ck1.exists():
            try:
                done = len(check_checkpoint(ck1)["history"])
            except ValueError:
                done = 0  # caught mid-replace
        time.sleep(0.1)
    assert proc.poll() is None, "the fit ended before it could be killed"
    victim = [k for k in _children(proc.pid) if _process_id(k) == 1]
    os.kill(victim[0], signal.SIGKILL)  # a child of the process this test started
    err = proc.communicate(timeout=600)[1]
    assert proc.returncode == 1 and "another process of the run has stopped" in err, err
    assert "gathering step" in err and not out.exists() and ck1.exists()
    again = subprocess.run(
        CLI + base + ["--out", str(out), "--local-processes", "2", "--resume"], cwd=ROOT, capture_output=True, text=True
    )
    assert again.returncode == 0, again.stderr
    assert ref.wait(timeout=600) == 0, ref.communicate()[1]
    a = json.loads((whole / "fit.json").read_text())
    b = json.loads((out / "fit.json").read_text())
    for key in ("loss_history", "best_loss", "shared_per_start", "per_trial_per_start", "converged"):
        assert b[key] == a[key], key
    assert not list(tmp_path.glob(".killed.checkpoint*"))
