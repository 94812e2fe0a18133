"""What one sample of a sweep is: the options of its run, how it is integrated (the backends),
and the metrics it is reduced to on the device (:mod:`stickjax.fit.sweep` runs many).

Both backends reduce a sample the same way (:func:`_sample_metrics`): ``vmap`` of
:func:`stickjax.simulate` (:func:`one_sample`) and the per-lane kernel
(:func:`kernel_chunk`, :mod:`stickjax.solve.kernel`).
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any, Literal

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from pydantic import Field
from pydantic.dataclasses import dataclass

from stickjax.analysis.observables import crossing_period_ms, flexion_time_fraction
from stickjax.fit.param_paths import Subject, set_values
from stickjax.solve.settings import STRICT, RunSettings, default_stiff_solver, numba_is_fastest

METRICS = (
    "period_ms",
    "flexion_time_fraction",
    "fti_min_deg",
    "fti_max_deg",
    "oscillating",
    "num_steps",
    "ok",
    "failure",
)
#: The leg's sweeps add the ranges of its ThC (α) and CTr (β) angles.
LEG_METRICS = (*METRICS, "thc_min_deg", "thc_max_deg", "ctr_min_deg", "ctr_max_deg")
FAILURES = ("none", "step budget", "non-finite state", "solver failure")  # the ``failure`` codes


def failure_code(result_code: jax.Array, finite: jax.Array) -> jax.Array:
    """Why a run failed, as an index into :data:`FAILURES`: 0 it did not; 1 the step budget
    (``max_steps``) ran out; 2 the solver finished but a state is not finite; 3 any other solver
    failure (e.g. a step size that underflowed at a non-finite vector field)."""
    budget = result_code == dfx.RESULTS.max_steps_reached._value
    success = result_code == dfx.RESULTS.successful._value
    return jnp.where(success, jnp.where(finite, 0, 2), jnp.where(budget, 1, 3)).astype(jnp.int32)


SweepBackend = Literal["auto", "vmap", "kernel", "numba", "cuda"]


#: chunk sizes when ``SweepOptions.chunk_size`` is ``None``. One thread per run of the leg is
#: bound by its step's latency: 1 000 runs take 0.45 of the time of 10 000 on an H200
#: (``benchmarks/results/kernel_gpu_h200_cuda_scaling.json``), so the GPU kernels take large chunks.
DEFAULT_CHUNK = {"vmap": 64, "numba": 64, "kernel": 16384, "cuda": 16384}


@dataclass(frozen=True, config=STRICT)
class SweepOptions:
    """Settings of :func:`sweep`: the run of every sample (``run``), how many samples one
    compiled chunk holds, the γ range below which a sample counts as not oscillating, and how
    a chunk is integrated (``backend``):

    * ``"vmap"``: :func:`stickjax.simulate` under ``vmap``, sharded over the devices;
    * ``"kernel"``: one Pallas kernel per chunk in which every lane integrates its own sample
      (:mod:`stickjax.solve.kernel`; on one device, through interpret mode off the GPU);
    * ``"numba"``: the ``vmap`` path with every run through ``simulate(backend="numba")`` (the
      lean loop compiled by numba, :mod:`stickjax.solve.numba_loop`), which runs a chunk's
      samples on the host, one thread per CPU core. CPU only;
    * ``"cuda"``: one numba CUDA kernel per chunk, one GPU thread per sample, with the
      model's field generated from its jaxpr (:mod:`stickjax.solve.cuda_lanes`; needs
      ``numba-cuda``, and runs in numba's CUDA simulator off the GPU);
    * ``"auto"``: ``numba`` for a float64 sweep on one CPU device with Tsitouras 5(4), its runs not
      pinned to diffrax (``run.backend = "diffrax"``), numba installed; ``numba`` for solver
      ``"cvode_bdf"``, whose runs go through CVODE on the numba field (:mod:`stickjax.solve.cvode`);
      else ``vmap``. The kernels become the default on a single GPU once they pass their GPU
      checks (``benchmarks/kernel_gpu.py``); until then they are asked for by name.

    ``stiff_fallback``: the samples that the explicit solver gives up on (its step budget ran
    out, or its step size collapsed: failures 1 and 3 of :data:`FAILURES`) are run again, and
    only those, with the implicit ``stiff_solver`` (diffrax ESDIRK, the same tolerances times
    ``stiff_tolerance_factor``, default 1; its own budget ``stiff_max_steps``; ``None``: the
    explicit run's), through ``vmap``; ``"cvode_bdf"`` is SUNDIALS CVODE's BDF method instead,
    on the numba field, its samples on a pool of host processes (:mod:`stickjax.solve.cvode`; no Newton
    pass follows it). Kvaerno5 at the explicit run's tolerance is several
    hundred times less accurate than Tsit5 there (``studies/results/stiff_fallback_accuracy.json``;
    its Newton stages, below, some thousands of times: ``stiff_fallback_accuracy_newton.json``);
    a factor below 1 tightens it. Those it does not finish are run with Kvaerno5 again, its
    stages solved by Newton's method instead of diffrax's chord method (``newton_retry``): several
    times the cost of a step, so only where the chord stages failed. The samples that
    neither finishes are run once more with the explicit solver at
    ``long_retry_factor`` times its budget (``long_retry = False``: no such pass): most of them spike fast
    rather than being stiff, so an explicit method needs more steps, and an implicit one cannot
    take longer ones (``studies/remaining_failures.py``). The table's ``solver`` column says
    whose result each row holds (``num_steps`` above ``max_steps`` marks the long pass).
    """

    run: RunSettings = RunSettings()
    #: samples per chunk (``None``: :data:`DEFAULT_CHUNK` for the backend: a per-run GPU kernel
    #: needs thousands of runs in a chunk to occupy the card, vmap compiles per chunk size)
    chunk_size: Annotated[int, Field(ge=1)] | None = None
    min_amplitude_deg: Annotated[float, Field(gt=0)] = 5.0
    backend: SweepBackend = "auto"
    stiff_fallback: bool = True
    stiff_solver: Literal["auto", "kvaerno3", "kvaerno5", "kvaerno5_newton", "cvode_bdf"] = "auto"
    #: the samples the stiff solver leaves are run once more with Kvaerno5's stages solved by
    #: Newton's method (:func:`stickjax.solve.settings.kvaerno5_newton`; same tolerances and budget)
    newton_retry: bool = True
    stiff_max_steps: Annotated[int, Field(ge=1)] | None = None
    #: the stiff solver's rtol and atol over the explicit run's (1: the same tolerances)
    stiff_tolerance_factor: Annotated[float, Field(gt=0, le=1)] = 1.0
    long_retry: bool = True
    long_retry_factor: Annotated[int, Field(ge=2)] = 10
    #: lanes per program instance of the ``"kernel"`` backend (``None``: 32 on a GPU, 8 in
    #: interpret mode; :func:`stickjax.solve.kernel.solve_lanes`), threads per block of the
    #: ``"cuda"`` backend (``None``: :data:`stickjax.solve.cuda_lanes.DEFAULT_THREADS`)
    kernel_block: Annotated[int, Field(ge=1)] | None = None
    #: the ``"cuda"`` backend's warps per run: the field and the step split over this many warps
    #: (:mod:`stickjax.solve.cuda_warps`; 1: one thread a run; ``None``: 8 for the leg, 4 for the
    #: FE system, :func:`stickjax.solve.cuda_warps.default_warps`)
    cuda_warps: Annotated[int, Field(ge=1)] | None = None

    def chunk_for(self, backend: str) -> int:
        """The chunk size on ``backend`` (a resolved one: :func:`resolve_sweep_backend`)."""
        return int(self.chunk_size) if self.chunk_size is not None else DEFAULT_CHUNK[backend]

    def resolved_stiff_solver(self) -> str:
        """``stiff_solver`` with ``"auto"`` resolved (:func:`stickjax.solve.settings.default_stiff_solver`)."""
        return default_stiff_solver() if self.stiff_solver == "auto" else self.stiff_solver

    def stiff_options(self) -> SweepOptions:
        """The options of the fallback's sweep: the stiff solver and its budget (``None``: the
        explicit run's; for CVODE ``long_retry_factor`` times it, since a CVODE run waits for no
        other), through vmap (CVODE: the numba backend), with no fallback of its own."""
        solver = self.resolved_stiff_solver()
        cvode = solver == "cvode_bdf"
        budget = self.stiff_max_steps or self.run.max_steps * (self.long_retry_factor if cvode else 1)
        run = dataclasses.replace(
            self.run, solver=solver, max_steps=budget,
            rtol=self.run.rtol * self.stiff_tolerance_factor, atol=self.run.atol * self.stiff_tolerance_factor,
        )  # fmt: skip
        return dataclasses.replace(self, run=run, backend="numba" if cvode else "vmap", stiff_fallback=False)

    def newton_options(self) -> SweepOptions:
        """The options of the Newton pass: :meth:`stiff_options` with Kvaerno5's Newton stages."""
        stiff = self.stiff_options()
        return dataclasses.replace(stiff, run=dataclasses.replace(stiff.run, solver="kvaerno5_newton"))

    def long_retry_options(self) -> SweepOptions:
        """The options of the last pass: the explicit solver at ``long_retry_factor`` times its
        step budget, through vmap (through numba where the sweep ran there), with no fallback
        of its own."""
        if not self.long_retry:
            raise ValueError("long_retry is off: the sweep has no long explicit pass")
        run = dataclasses.replace(self.run, max_steps=self.long_retry_factor * self.run.max_steps)
        backend = "numba" if self.backend == "numba" else "vmap"  # the same explicit method either way
        return dataclasses.replace(self, run=run, backend=backend, stiff_fallback=False)


#: The failures a stiff solver is tried on (indices into :data:`FAILURES`): the step budget, and
#: a step size that collapsed. A non-finite state after a successful solve is divergent dynamics.
STIFF_RETRIED = (1, 3)


def resolve_sweep_backend(options: SweepOptions, n_devices: int) -> str:
    """``"vmap"``, ``"kernel"``, ``"numba"`` or ``"cuda"`` for these options on ``n_devices``
    local devices.

    Raises:
        ValueError: ``"kernel"`` or ``"cuda"`` asked for with several devices, or with another
            solver than Tsitouras 5(4) (the only method the kernels have); ``"cuda"`` without
            numba's CUDA target or without a GPU.
    """
    from stickjax.solve.integrators import UnrolledTsit5

    solver = options.run.make_solver()
    tsit5 = type(solver) in (dfx.Tsit5, UnrolledTsit5)
    cvode = options.run.solver == "cvode_bdf"
    if cvode and options.backend not in ("auto", "numba"):
        raise ValueError(f"solver 'cvode_bdf' runs on the sweep backend 'numba' (or 'auto'), not {options.backend!r}")
    if options.backend == "auto" and not cvode and numba_is_fastest(options.run, n_devices):
        return "numba"
    if options.backend == "numba" or cvode:
        from stickjax.solve.settings import resolve_backend

        if not (tsit5 or cvode):
            raise ValueError(
                f"sweep backend 'numba' runs Tsitouras 5(4) or cvode_bdf only, not solver {options.run.solver!r}; "
                "use 'vmap'"
            )
        # raises, with the install line, where numba (or, for cvode_bdf, scikit-sundae) is missing
        resolve_backend("numba", solver=None if tsit5 else solver)
        return "numba"
    if options.backend in ("kernel", "cuda"):
        name = options.backend
        if not tsit5:
            raise ValueError(
                f"sweep backend {name!r} runs Tsitouras 5(4) only, not solver {options.run.solver!r}; use 'vmap'"
            )
        if n_devices != 1:
            raise ValueError(
                f"sweep backend {name!r} runs on one device per process, got {n_devices}; pass devices=[one] "
                "or start one process per GPU (stickjax.app.cluster)"
            )
        if name == "cuda":
            from stickjax.solve.cuda_lanes import import_numba_cuda

            try:
                cuda = import_numba_cuda()
            except ImportError as err:
                raise ValueError(f"sweep backend 'cuda': {err}") from err
            if not cuda.is_available():
                raise ValueError(
                    "sweep backend 'cuda' needs a CUDA GPU (or, for tests, numba's CUDA simulator: "
                    "NUMBA_ENABLE_CUDASIM=1); on a CPU use 'numba' or 'vmap'"
                )
        return name
    return "vmap"


def _gait_scalars(ts_ms, gamma_deg, omega_deg_s, transient_ms: float, min_amplitude_deg: float):
    """On-device exact metrics of one run: the period as
    :func:`stickjax.analysis.observables.step_period_ms` defines it, and
    :func:`~stickjax.analysis.observables.flexion_time_fraction` over the window after the
    transient (T3's :func:`~stickjax.analysis.observables.flexion_fraction` counts whole cycles)."""
    keep = ts_ms >= transient_ms
    lo = jnp.min(jnp.where(keep, gamma_deg, jnp.inf))
    hi = jnp.max(jnp.where(keep, gamma_deg, -jnp.inf))
    period = crossing_period_ms(ts_ms, gamma_deg, keep.astype(gamma_deg.dtype), min_amplitude_deg)
    oscillating = jnp.isfinite(period)
    flex = flexion_time_fraction(omega_deg_s, keep.astype(omega_deg_s.dtype))
    return period, jnp.where(oscillating, flex, jnp.nan), lo, hi, oscillating


def metric_names(model: Any) -> tuple[str, ...]:
    """The metric columns of a sweep of ``model``: :data:`LEG_METRICS` for the leg, else
    :data:`METRICS`."""
    return LEG_METRICS if hasattr(model, "coupling") else METRICS


def _sample_metrics(ts_ms, gamma_rad, omega_rad_s, angles_deg, num_steps, result_code, finite, options: SweepOptions):
    """One sample's metrics from its saved FTi angle and velocity (and, for the leg, its α and
    β in deg): the same reduction for both backends."""
    period, flex, lo, hi, osc = _gait_scalars(
        ts_ms, jnp.rad2deg(gamma_rad), jnp.rad2deg(omega_rad_s), options.run.transient_ms, options.min_amplitude_deg
    )
    ok = (result_code == dfx.RESULTS.successful._value) & finite
    nan = jnp.nan
    out = {
        "period_ms": jnp.where(ok, period, nan),
        "flexion_time_fraction": jnp.where(ok, flex, nan),
        "fti_min_deg": jnp.where(ok, lo, nan),
        "fti_max_deg": jnp.where(ok, hi, nan),
        "oscillating": ok & osc,
        "num_steps": num_steps,
        "ok": ok,
        "failure": failure_code(result_code, finite),
    }
    keep = ts_ms >= options.run.transient_ms
    for name, angle in zip(("thc", "ctr"), angles_deg):
        out[f"{name}_min_deg"] = jnp.where(ok, jnp.min(jnp.where(keep, angle, jnp.inf)), nan)
        out[f"{name}_max_deg"] = jnp.where(ok, jnp.max(jnp.where(keep, angle, -jnp.inf)), nan)
    return out


def _fe(y: Any) -> Any:
    return y.fe if hasattr(y, "fe") else y


def observed_states(y: Any) -> tuple:
    """What a sweep reads of a state: the FTi angle and velocity, and the leg's PR and LD
    joint angles θ (rad), which its coupling maps to α and β."""
    legs = (y.pr.gamma_rad, y.ld.gamma_rad) if hasattr(y, "pr") else ()
    return (_fe(y).gamma_rad, _fe(y).omega_rad_s, *legs)


def _angles_deg(model: Any, thetas: tuple) -> tuple:
    """α and β (deg) of the leg from its PR and LD angles θ (rad); nothing for the FE system."""
    if not thetas:
        return ()
    c = model.coupling
    return (c.alpha_gain * jnp.rad2deg(thetas[0]) + c.alpha_offset_deg,
            c.beta_gain * jnp.rad2deg(thetas[1]) + c.beta_offset_deg)  # fmt: skip


def one_sample(values: dict[str, jax.Array], subject: Subject, options: SweepOptions) -> dict[str, jax.Array]:
    """Simulate one sample and reduce it to the sweep's metrics (on the device).

    The samples of a sweep run under ``vmap``, where ``backend = "auto"`` means diffrax: the lean
    loop, the faster one for a single run on the CPU, was measured 1.5-4× slower than diffrax
    under ``vmap`` (``benchmarks/sweep_backend_cpu.py``)."""
    sample = set_values(subject, values)
    run = options.run if options.run.backend != "auto" else dataclasses.replace(options.run, backend="diffrax")
    traj = sample.run(run)
    gamma, omega, *thetas = observed_states(traj.ys)
    return _sample_metrics(
        traj.ts_ms, gamma, omega, _angles_deg(sample.model, tuple(thetas)), traj.num_steps, traj.result_code,
        traj.finite, options,
    )  # fmt: skip


def kernel_chunk(batch: dict[str, jax.Array], subject: Subject, options: SweepOptions) -> dict[str, jax.Array]:
    """One chunk through a per-lane kernel (the Pallas one, or with ``backend="cuda"`` numba's):
    every sample a lane; the metrics reduced from what the kernel saved (the FTi angle and
    velocity, the leg's α and β) by the same :func:`_sample_metrics` as on the ``vmap`` path."""
    run = options.run
    samples = eqx.filter_vmap(lambda v: set_values(subject, v))(batch)
    commands = eqx.filter_vmap(lambda s: s.effective_commands())(samples)
    ts = run.save_ts_ms()
    common = dict(t1_ms=run.t_end_ms, save_ts_ms=ts, observe=observed_states, rtol=run.rtol, atol=run.atol)
    if options.backend == "cuda":
        from stickjax.solve.cuda_lanes import solve_cuda

        observed, res = solve_cuda(
            samples.model, commands, **common, max_steps=run.max_steps, threads=options.kernel_block,
            warps=options.cuda_warps,
        )  # fmt: skip
    else:
        from stickjax.solve.kernel import solve_lanes

        # the parameters a sample sets, as flat indices: set them to NaN and see where NaN appears
        marked = set_values(subject, {k: jnp.full(v.shape[1:], jnp.nan) for k, v in batch.items()})
        flat, _ = ravel_pytree(eqx.filter((marked.model, marked.effective_commands()), eqx.is_array))
        observed, res = solve_lanes(
            samples.model, commands, **common, max_steps=run.max_steps,
            varying=np.nonzero(np.isnan(np.asarray(flat)))[0], block=options.kernel_block,
        )  # fmt: skip
    return _kernel_metrics(jnp.asarray(ts), observed, res, samples.model, options)


@eqx.filter_jit
def _kernel_metrics(ts, observed, res, models, options: SweepOptions):
    # as Trajectory.finite on the vmap path: every state finite wherever it was saved (the kernel
    # checks all of them at each saved time's step, LaneResult.finite), and the end
    finite = res.finite & jnp.all(jnp.isfinite(res.final), 0)
    for x in observed:
        finite = finite & jnp.all(jnp.isfinite(x), 1)

    def one(obs, model, num_steps, code, fin):
        gamma, omega, *thetas = obs
        return _sample_metrics(ts, gamma, omega, _angles_deg(model, tuple(thetas)), num_steps, code, fin, options)

    return jax.vmap(one)(observed, models, res.num_steps, res.result_code, finite)


__all__ = [
    "DEFAULT_CHUNK",
    "FAILURES",
    "STIFF_RETRIED",
    "LEG_METRICS",
    "METRICS",
    "SweepBackend",
    "SweepOptions",
    "failure_code",
    "metric_names",
    "observed_states",
    "resolve_sweep_backend",
    "kernel_chunk",
    "one_sample",
]
