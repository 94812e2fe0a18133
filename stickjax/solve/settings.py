"""Run settings: the one place where the time span, saving, solver, tolerances and step budget
of a run are declared, with their defaults.

:class:`RunSettings` is embedded in :class:`stickjax.FitOptions` and
:class:`stickjax.SweepOptions`, and the ``[simulation]`` and ``[solver]`` tables of every job
file are validated against its fields (:mod:`stickjax.io.schema`), so each default is written
once, here. :func:`stickjax.simulate` takes the same defaults.
"""

from __future__ import annotations

import dataclasses
import importlib.util
from typing import Annotated, Any, Literal

import diffrax as dfx
import jax
import numpy as np
import optimistix as optx
from pydantic import ConfigDict, Field, model_validator
from pydantic.dataclasses import dataclass

from stickjax.solve.cvode import CvodeBDF
from stickjax.solve.integrators import UnrolledTsit5


def default_solver() -> dfx.AbstractSolver:
    """The benchmarked default solver, Tsitouras 5(4): ``diffrax.Tsit5`` on the CPU,
    :class:`stickjax.solve.integrators.UnrolledTsit5` (same method, stages unrolled) elsewhere."""
    return dfx.Tsit5() if jax.default_backend() == "cpu" else UnrolledTsit5()


#: Solver names accepted in job files (``[solver] name``); ``"auto"`` is :func:`default_solver`
#: (``diffrax.Tsit5`` on the CPU, :class:`UnrolledTsit5` on GPUs).
#: ``"cvode_bdf"`` is SUNDIALS CVODE's BDF method on the numba field (:mod:`stickjax.solve.cvode`).
SolverName = Literal[
    "auto", "tsit5", "tsit5_unrolled", "dopri5", "dopri8", "kvaerno3", "kvaerno5", "kvaerno5_newton", "cvode_bdf"
]


def kvaerno5_newton() -> dfx.Kvaerno5:
    """``diffrax.Kvaerno5`` whose stages are solved by a full Newton method (optimistix
    ``Newton``, the Jacobian evaluated anew at every iteration) at the step size controller's
    tolerances, instead of diffrax's default chord method (``VeryChord``: one Jacobian per step).
    Where a gate's time constant depends steeply on the voltage, the chord iteration fails to
    converge and the step is rejected, again and again; on the leg's random campaign the
    Newton stages finish sets that the chord ones cannot (docs/solvers.md, "Stiff samples")."""
    return dfx.Kvaerno5(root_finder=dfx.with_stepsize_controller_tols(optx.Newton)())


def default_stiff_solver() -> str:
    """The stiff solver a fallback takes by default (``SweepOptions(stiff_solver="auto")``,
    ``simulate(solver="auto")``): ``"cvode_bdf"`` wherever numba and scikit-sundae are installed,
    on a GPU machine as well as on the CPU (CVODE runs the failed samples on the host's cores,
    one process each); else ``"kvaerno5"``.

    Measured on one H200 machine (16 cores; ``studies/results/random_parameters_h200/``): the
    campaign's fallback with CVODE finished every set, FE 1 000 in 103 s and the leg 200 in 82 s,
    while Kvaerno5 under ``vmap`` on the card had not finished either in 270 s."""
    return "cvode_bdf" if not _cvode_missing() else "kvaerno5"


def numba_installed() -> bool:
    """Whether numba can be imported (the numba backends' one requirement beyond stickjax's own)."""
    return importlib.util.find_spec("numba") is not None


def numba_is_fastest(run: RunSettings, n_devices: int = 1) -> bool:
    """Whether ``backend = "auto"`` runs forward-only work (a sweep's chunks, a derivative-free
    fit's forward runs) through the numba loop: float64 on one CPU device, Tsitouras 5(4), the
    runs not pinned to diffrax, numba installed. There a sweep ran 5.9× (FE) and 4.7× (leg)
    faster than diffrax's ``vmap``, failing on the same sets as the lean loop, where the vmapped
    diffrax solve failed on two and one more (``benchmarks/results/sweep_backend_cpu.json``), and
    the default FE fit took 491 s against 1 541 s (``studies/results/fit_fti_numba``, commit
    e806861, and ``fit_fti``, 9f38c05, the same job)."""
    return (
        type(run.make_solver()) in (dfx.Tsit5, UnrolledTsit5)
        and n_devices == 1
        and run.backend in ("auto", "lean", "numba")
        and jax.default_backend() == "cpu"
        and jax.numpy.result_type(float) == np.float64
        and numba_installed()
    )


def _cvode_missing() -> list[tuple[str, str]]:
    """The modules solver ``"cvode_bdf"`` needs that are not installed: ``(module, pip name)``."""
    needs = (("numba", "numba>=0.68"), ("sksundae", "scikit-sundae>=1.2"))
    return [(m, dist) for m, dist in needs if importlib.util.find_spec(m) is None]


#: the solvers of :data:`SolverName`, each made by calling it
SOLVERS: dict[str, Any] = {
    "tsit5": dfx.Tsit5,
    "tsit5_unrolled": UnrolledTsit5,
    "dopri5": dfx.Dopri5,
    "dopri8": dfx.Dopri8,
    "kvaerno3": dfx.Kvaerno3,
    "kvaerno5": dfx.Kvaerno5,
    "kvaerno5_newton": kvaerno5_newton,
    "cvode_bdf": CvodeBDF,
}

#: Integrators (``simulate(backend=...)``, ``[solver] backend``): ``"auto"`` picks, on the CPU for
#: the default method, the numba loop for a concrete run (numba installed) and the lean loop for a
#: traced one; diffrax elsewhere (:func:`stickjax.solve.simulate.resolve_backend`).
Backend = Literal["auto", "diffrax", "lean", "numba"]
BACKENDS: tuple[str, ...] = ("auto", "diffrax", "lean", "numba")

DEFAULT_RTOL = 1e-6
DEFAULT_ATOL = 1e-6
DEFAULT_MAX_STEPS = 500_000
DEFAULT_SAVE_DT_MS = 1.0

#: Strict validation shared by every option object and job-file table: unknown keys are
#: errors, no silent coercion (a string is not a number, a float is not an int), no NaN.
STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, arbitrary_types_allowed=True)

PositiveMs = Annotated[float, Field(gt=0)]


def save_times_ms(t0_ms: float, t1_ms: float, save_dt_ms: float) -> np.ndarray:
    """``t0, t0 + dt, …`` up to and including ``t1`` (within half a spacing)."""
    ts = np.arange(t0_ms, t1_ms + 0.5 * save_dt_ms, save_dt_ms)
    return ts[ts <= t1_ms]


def check_times(t0_ms: float, t1_ms: float, save_ts_ms: np.ndarray) -> None:
    """Raise ValueError unless ``t0_ms < t1_ms`` are finite and the saved times, non-decreasing, lie between."""
    if not (np.isfinite(t0_ms) and np.isfinite(t1_ms)) or t1_ms <= t0_ms:
        raise ValueError(f"simulate needs finite t0_ms < t1_ms, got t0_ms={t0_ms}, t1_ms={t1_ms}")
    if save_ts_ms.ndim != 1 or save_ts_ms.size == 0:
        raise ValueError("save_ts_ms must be a non-empty 1-D array of times in ms")
    if save_ts_ms[0] < t0_ms or save_ts_ms[-1] > t1_ms or np.any(np.diff(save_ts_ms) < 0):
        raise ValueError(
            f"save_ts_ms must be non-decreasing and lie in [t0_ms, t1_ms] = [{t0_ms}, {t1_ms}], "
            f"got [{save_ts_ms[0]}, {save_ts_ms[-1]}]"
        )


@dataclass(frozen=True, config=STRICT)
class RunSettings:
    """How one run is integrated (times in ms).

    Attributes:
        t_end_ms: simulated time.
        transient_ms: start-up time left out of every measure (``0 <= transient_ms < t_end_ms``).
        save_dt_ms: spacing of the saved samples.
        solver: a name from :data:`SolverName` or a diffrax solver object.
        rtol, atol: tolerances of the adaptive step-size controller.
        max_steps: step budget; running out is a failed run, not an exception.
        adjoint: how the solve is differentiated (a diffrax adjoint; ``None`` = reverse mode
            by recursive checkpointing). ``diffrax.ForwardMode()`` for forward-mode Jacobians
            and Hessians (:mod:`stickjax.fit.uncertainty`).
        backend: the integrator (:data:`Backend`): ``"auto"`` (on the CPU for the default
            Tsit5: numba for a concrete run where it is installed, lean under a trace, and numba
            again for a sweep's chunks and a forward-only fit's runs, :func:`numba_is_fastest`;
            diffrax otherwise), ``"diffrax"``, ``"lean"`` or ``"numba"``.
    """

    t_end_ms: PositiveMs = 5000.0
    transient_ms: Annotated[float, Field(ge=0)] = 2000.0
    save_dt_ms: PositiveMs = DEFAULT_SAVE_DT_MS
    solver: SolverName | dfx.AbstractSolver = "auto"
    rtol: Annotated[float, Field(gt=0)] = DEFAULT_RTOL
    atol: Annotated[float, Field(gt=0)] = DEFAULT_ATOL
    max_steps: Annotated[int, Field(ge=1)] = DEFAULT_MAX_STEPS
    adjoint: dfx.AbstractAdjoint | None = None  # None: simulate's default (RecursiveCheckpointAdjoint)
    backend: Backend = "auto"

    @model_validator(mode="after")
    def _transient_inside_run(self) -> RunSettings:
        if not self.transient_ms < self.t_end_ms:
            raise ValueError(f"need transient_ms < t_end_ms, got {self.transient_ms} and {self.t_end_ms}")
        return self

    @property
    def solver_name(self) -> str:
        """The solver as named in summaries (``"auto"`` resolved to the backend's default)."""
        if isinstance(self.solver, str) and self.solver != "auto":
            return self.solver
        return type(self.make_solver()).__name__.lower()

    def make_solver(self) -> dfx.AbstractSolver | CvodeBDF:
        """The diffrax solver object (for ``"cvode_bdf"``, :class:`stickjax.solve.cvode.CvodeBDF`)."""
        if isinstance(self.solver, dfx.AbstractSolver):
            return self.solver
        if self.solver == "auto":
            return default_solver()
        return SOLVERS[self.solver]()

    def for_gradients(self) -> RunSettings:
        """These settings for a run that is differentiated: ``"auto"`` becomes diffrax, whose
        reverse mode the gradient takes anyway (a lean forward run would be extra work)."""
        if self.backend != "auto":
            return self
        return dataclasses.replace(self, backend="diffrax")

    def save_ts_ms(self) -> np.ndarray:
        """The saved times of a run from 0 (what :func:`stickjax.simulate` saves)."""
        return save_times_ms(0.0, self.t_end_ms, self.save_dt_ms)

    def simulate_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`stickjax.simulate` for this run."""
        return {
            "t1_ms": self.t_end_ms,
            "save_dt_ms": self.save_dt_ms,
            "solver": self.make_solver(),
            "rtol": self.rtol,
            "atol": self.atol,
            "max_steps": self.max_steps,
            "backend": self.backend,
        } | ({"adjoint": self.adjoint} if self.adjoint is not None else {})


def resolve_backend(
    backend: Backend,
    *,
    solver: dfx.AbstractSolver | CvodeBDF | None = None,
    stepsize_controller: dfx.AbstractStepSizeController | None = None,
    adjoint: dfx.AbstractAdjoint | None = None,
) -> str:
    """The integrator a run uses: ``"lean"`` (:mod:`stickjax.solve.lean`) or ``"diffrax"``.

    ``"auto"`` is the lean loop on the CPU where it computes what diffrax would (Tsitouras 5(4)
    with the default PID controller and no special adjoint), else diffrax; the lean loop was
    measured faster on the CPU (``benchmarks/lean_cpu.py``), and on GPUs the vmapped diffrax
    solve stays the default. :func:`stickjax.simulate` then runs a concrete (untraced) float64
    ``"lean"`` run on the numba loop where numba is installed (3.4× faster, the same method;
    :func:`stickjax.solve.numba_loop.simulate_auto`). ``"lean"`` asked for with another solver, controller or adjoint
    is an error rather than a silent change of method. Solver ``"cvode_bdf"`` runs on ``"numba"``
    only (its field is the numba one).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if isinstance(solver, CvodeBDF):
        return _cvode_backend(backend, stepsize_controller, adjoint)
    if backend == "diffrax":
        return "diffrax"
    tsit5 = solver is None or type(solver) in (dfx.Tsit5, UnrolledTsit5)
    reasons = [
        why
        for bad, why in (
            (not tsit5, f"solver {type(solver).__name__} (the lean loop is Tsitouras 5(4) only)"),
            (stepsize_controller is not None, "a custom stepsize_controller (the lean loop has the default PID)"),
            (adjoint is not None, f"adjoint {type(adjoint).__name__} (the lean loop is differentiated by diffrax)"),
        )
        if bad
    ]
    if backend in ("lean", "numba"):
        if reasons:
            raise ValueError(f"backend={backend!r} cannot run with " + "; ".join(reasons) + "; use backend='diffrax'")
        if backend == "numba" and not numba_installed():
            raise ValueError("backend='numba' needs numba: pip install 'stickjax[cpu]' (or numba>=0.68)")
        return backend
    return "lean" if not reasons and jax.default_backend() == "cpu" else "diffrax"


def _cvode_backend(backend: Backend, stepsize_controller: Any, adjoint: Any) -> str:
    """``"numba"`` for solver ``"cvode_bdf"``, or the reason it cannot run as asked."""
    if backend not in ("auto", "numba"):
        raise ValueError(f"solver 'cvode_bdf' runs on backend 'numba' (or 'auto'), not {backend!r}")
    if stepsize_controller is not None or adjoint is not None:
        raise ValueError("solver 'cvode_bdf' has CVODE's own step control and no adjoint: pass neither")
    missing = _cvode_missing()
    if missing:
        module, dist = missing[0]
        raise ValueError(f"solver 'cvode_bdf' needs {module}: pip install 'stickjax[cpu]' (or {dist})")
    return "numba"


__all__ = [
    "check_times",
    "default_stiff_solver",
    "default_solver",
    "numba_installed",
    "numba_is_fastest",
    "BACKENDS",
    "resolve_backend",
    "Backend",
    "DEFAULT_ATOL",
    "DEFAULT_MAX_STEPS",
    "DEFAULT_RTOL",
    "SOLVERS",
    "RunSettings",
    "kvaerno5_newton",
    "SolverName",
]
