"""Test set-up: float64 everywhere (set here, never by importing the library)."""

import os

# One compilation cache on disk for every pytest-xdist worker, every process a test starts and
# every later run: the tests compile many of the same programs (the FE system's and the leg's
# solves, often from closures made anew), and whoever needs one again reads it instead of
# compiling it. XLA caches no program that calls back to the host, and equinox's run-time checks
# (``error_if`` inside diffrax) are host callbacks unless EQX_ON_ERROR=nan: with it, a failed
# check gives NaN instead of raising, which no test relies on (stickjax's own errors are
# Python-level, and its solves run with ``throw=False``). Set STICKJAX_TEST_JAX_CACHE="" to
# switch the cache off (and leave EQX_ON_ERROR alone).
_CACHE = os.environ.get(
    "STICKJAX_TEST_JAX_CACHE", os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".jax_cache")
)
if _CACHE:
    # environment variables, so that the processes the tests start use the same cache
    os.environ.setdefault("EQX_ON_ERROR", "nan")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

# XLA's older CPU code generator (its fusion emitters off) compiles in about half the time, and
# the suite spends most of its time compiling: `make test` took 4 min 11 s with it against
# 5 min 24 s with XLA's defaults, one after the other on 2 cores with cold caches (2026-12-24;
# XLA's compile time summed over the workers, in two profiled runs: 284 s against 557 s). It
# rounds some results differently, at 1e-8 relative, so the tests that need the default
# generator's exact numbers (bit-level agreement across batch sizes, a committed record
# re-derived) carry ``@pytest.mark.default_codegen`` and run in a process of their own with
# XLA's defaults. The flag is probed first (an XLA that no longer knows it aborts on it), then set
# in the environment, so that pytest-xdist's workers and every process a test starts use it too.
# STICKJAX_TEST_CODEGEN=default keeps XLA's defaults everywhere, and an XLA_FLAGS that sets the
# emitters itself is left as it is (benchmarks/xla_cpu_flags.py times the suite both ways).
FAST_CODEGEN = "--xla_cpu_use_fusion_emitters=false"


def _use_fast_codegen() -> None:
    import subprocess
    import sys

    flags = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("STICKJAX_TEST_CODEGEN", "fast") != "fast" or FAST_CODEGEN.split("=")[0] in flags:
        return  # XLA's defaults asked for, or XLA_FLAGS already sets the emitters either way
    wanted = f"{flags} {FAST_CODEGEN}".strip()
    probe = [sys.executable, "-c", "import jax; jax.devices('cpu')"]
    env = {**os.environ, "XLA_FLAGS": wanted, "JAX_PLATFORMS": "cpu"}
    if subprocess.run(probe, env=env, capture_output=True).returncode == 0:
        os.environ["XLA_FLAGS"] = wanted


_use_fast_codegen()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
if _CACHE:
    jax.config.update("jax_compilation_cache_dir", _CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

import pytest  # noqa: E402

import stickjax as sj  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CALIBRATED = os.path.join(ROOT, "configs", "params", "fe.toml")
FORWARD = (0.2095, 0.1000)  # published drives (nS), Knops et al. 2013 section 3.1
# `--set` overrides that make a fit job small enough for a test (5 s runs, loose tolerances).
SMALL_FIT = [
    # the job plumbing these tests check does not depend on the optimiser: Adam's one step is
    # cheaper than a least-squares step (tests/test_least_squares.py and test_joint_fit.py test lm)
    "fit.method=adam",
    "fit.uncertainty=false",  # the Laplace step has its own tests (test_uncertainty, the synthetic end-to-end fit)
    "fit.profile=[]",  # so do the profiles (test_profile_likelihood; the least-squares job in test_joint_fit)
    "fit.level_grid=5",
    "likelihood.n_boot=100",
    "solver.rtol=1e-5",
    "solver.atol=1e-5",
    "simulation.t_end_ms=5000.0",
    "simulation.transient_ms=1500.0",
]
SIDEWARD = (0.1895, 0.1200)


@pytest.fixture(scope="session")
def fe_model():
    """The calibrated FE system."""
    model, _ = sj.load_params(CALIBRATED)
    return model


def commands(g5: float, g6: float) -> sj.FECommands:
    return sj.FECommands(sj.Schedule.constant(g5), sj.Schedule.constant(g6))


def model_trial(model, cmds, t1_ms: float, name: str = "model_0", seed: int = 0, **simulate_kw):
    """A trial-leg made by the model: its FTi angle after 1.5 s, saved every 1 ms, with 0.5°
    of noise and the recordings' 20 Hz low-pass (:func:`stickjax.io.recordings.synthetic_trial`)."""
    import numpy as np

    from stickjax.io.recordings import synthetic_trial

    tr = sj.simulate(model, cmds, t1_ms=t1_ms, save_dt_ms=1.0, **simulate_kw)
    t, g = np.asarray(tr.ts_ms), np.asarray(tr.fti_deg)
    keep = t >= 1500.0
    return synthetic_trial(t[keep], g[keep], name=name, noise_deg=0.5, seed=seed)


@pytest.fixture
def data_root():
    """The recorded-data root; skips the test when the data are absent."""
    from stickjax.io import recordings as d

    root = d.data_root()
    if not (root / d.DATASET / "csv").is_dir():
        pytest.skip(f"recorded data not found at {root / d.DATASET} (set STICKJAX_DATA to the data root)")
    return root


# ------------------------------------------------------------------------------------------
# Where a test's time goes: STICKJAX_TEST_PROFILE=<folder> writes, per pytest-xdist worker, the
# seconds each test (set-up, call and tear-down together) spent tracing, lowering to MLIR and
# compiling in XLA, from JAX's own monitoring events; the rest is running and Python.
# `python tests/profile_summary.py <folder>` sums them.
_PROFILE = os.environ.get("STICKJAX_TEST_PROFILE")
if _PROFILE:
    import json
    import time

    from jax._src import monitoring

    _EVENTS = {
        "/jax/core/compile/jaxpr_trace_duration": "trace_s",
        "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
        "/jax/core/compile/backend_compile_duration": "compile_s",
        "/jax/compilation_cache/cache_retrieval_time_sec": "cache_read_s",
    }
    _now: dict[str, float] = {}
    _compiles: list[tuple[str, float]] = []  # the test's XLA compiles of at least 1 s: (function, seconds)
    _rows: dict[str, dict[str, object]] = {}

    def _listen(event: str, duration: float, **kwargs: object) -> None:
        key = _EVENTS.get(event)
        if key:
            _now[key] = _now.get(key, 0.0) + duration
        if key == "compile_s" and duration >= 1.0:
            _compiles.append((str(kwargs.get("fun_name", "?")), round(duration, 2)))

    monitoring.register_event_duration_secs_listener(_listen)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _now.clear()
        _compiles.clear()
        t0 = time.perf_counter()
        yield
        _rows[item.nodeid] = {"wall_s": time.perf_counter() - t0, **_now, "compiles": list(_compiles)}

    def pytest_sessionfinish(session):
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        os.makedirs(_PROFILE, exist_ok=True)
        with open(os.path.join(_PROFILE, f"{worker}.json"), "w") as f:
            json.dump(_rows, f, indent=1)


# ------------------------------------------------------------------------------------------
# The heaviest files first: pytest-xdist's `--dist loadfile` hands out files in collection
# order, so a heavy file collected last leaves one worker running it alone at the end. Longest
# first evens the workers out; the order inside each file is kept; a file not listed (each
# under 20 s) follows in collection order. The seconds are worker-seconds of one profiled run
# (STICKJAX_TEST_PROFILE, tests/profile_summary.py) on the 2-core machine beside two fit jobs
# (so about 2.5x a quiet run), 2026-12-22, without the tests that need the recorded data (CI
# has none).
_HEAVY_FIRST = (
    "test_joint_fit.py",  # 355 s
    "test_replay.py",  # 294 s
    "test_stiff_fallback.py",  # 181 s
    "test_faults.py",  # 146 s
    "test_cluster.py",  # 132 s
    "test_targets_leg.py",  # 131 s
    "test_kernel.py",  # 105 s
    "test_numba_backend.py",  # 101 s
    "test_least_squares.py",  # 99 s
    "test_cmaes.py",  # 92 s
    "test_pooling.py",  # 87 s
    "test_fit.py",  # 85 s
    "test_t9b.py",  # 76 s
    "test_simulate.py",  # 69 s
    "test_sweep.py",  # 68 s
    "test_sensitivity.py",  # 65 s
    "test_measurement.py",  # 60 s
    "test_gradients.py",  # 60 s
    "test_tutorials.py",  # 54 s
    "test_readme.py",  # 54 s
    "test_lean.py",  # 53 s
    "test_gait_phase_loss.py",  # 51 s
    "test_cuda_lanes.py",  # 47 s
    "test_observables.py",  # 46 s
    "test_reference_rhs.py",  # 39 s
    "test_integrators.py",  # 28 s
    "test_jobs_cli.py",  # 23 s
)


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    """A ``default_codegen`` test, where this process compiles with :data:`FAST_CODEGEN`, runs in
    a pytest process of its own with XLA's default CPU code generator; its result is this one's."""
    if pyfuncitem.get_closest_marker("default_codegen") is None or FAST_CODEGEN not in os.environ.get("XLA_FLAGS", ""):
        return None
    import subprocess
    import sys

    flags = os.environ["XLA_FLAGS"].replace(FAST_CODEGEN, "").strip()
    env = {**os.environ, "XLA_FLAGS": flags, "STICKJAX_TEST_CODEGEN": "default"}
    env.pop("PYTEST_XDIST_WORKER", None)
    # no addopts there: the test was selected here (a slow-marked one under `make test-slow` too)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=", pyfuncitem.nodeid]
    run = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if run.returncode != 0:
        pytest.fail(f"with XLA's default code generator (a process of its own):\n{run.stdout[-6000:]}", pytrace=False)
    return True


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
