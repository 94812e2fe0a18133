"""stickjax: a differentiable JAX simulator of the stick insect middle-leg neuro-mechanics
(Knops et al. 2013, J Neurophysiol 109:679), built to fit its parameters to recorded data.

One entry point per job: :func:`simulate`, :func:`fit`, :func:`sweep`; the job files' runners
are in :mod:`stickjax.app.jobs`. The layout (each subpackage's docstring says what it may
import; lower layers never import higher ones):

* :mod:`stickjax.model` — the vector fields (neurons, muscles, joints, FE system, leg);
* :mod:`stickjax.solve` — simulate, integrators, run settings, trajectory;
* :mod:`stickjax.analysis` — observables, metrics, leg measures, steps, evaluation;
* :mod:`stickjax.fit` — parameter addresses, constraints, losses, fit, sweep;
* :mod:`stickjax.io` — recordings, parameter files, the job-file schema;
* :mod:`stickjax.mjx` — the six-legged MuJoCo MJX body and replay;
* :mod:`stickjax.app` — jobs, command line, figures.

``import stickjax`` imports neither matplotlib nor MuJoCo.
"""

from importlib.metadata import PackageNotFoundError, version

from stickjax.fit.constraints import Bounded as Bounded
from stickjax.fit.constraints import Positive as Positive
from stickjax.fit.fit import FitOptions as FitOptions
from stickjax.fit.fit import FitResult as FitResult
from stickjax.fit.fit import fit as fit
from stickjax.fit.fit import targets_from_trial as targets_from_trial
from stickjax.fit.sweep import SweepOptions as SweepOptions
from stickjax.fit.sweep import SweepResult as SweepResult
from stickjax.fit.sweep import grid as grid
from stickjax.fit.sweep import sweep as sweep
from stickjax.io.errors import ConfigError as ConfigError
from stickjax.io.errors import DataError as DataError
from stickjax.io.params import load_params as load_params
from stickjax.io.recordings import RecordedTrial as RecordedTrial
from stickjax.io.recordings import load_trial as load_trial
from stickjax.model.fe import FECommands as FECommands
from stickjax.model.fe import FEState as FEState
from stickjax.model.fe import FESystem as FESystem
from stickjax.model.joints import FTiJoint as FTiJoint
from stickjax.model.joints import effective_femur_inertia_g_mm2 as effective_femur_inertia_g_mm2
from stickjax.model.leg import Leg as Leg
from stickjax.model.leg import LegCommands as LegCommands
from stickjax.model.leg import LegState as LegState
from stickjax.model.schedules import Schedule as Schedule
from stickjax.solve.integrators import UnrolledTsit5 as UnrolledTsit5
from stickjax.solve.settings import RunSettings as RunSettings
from stickjax.solve.simulate import simulate as simulate
from stickjax.solve.trajectory import Trajectory as Trajectory

try:
    __version__ = version("stickjax")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.1.0"


def __getattr__(name: str):
    """``Scenario`` and ``load_scenario`` come from the job-file layer, which sits above the
    library and imports the MJX option classes; load it only when asked for."""
    if name in ("Scenario", "load_scenario"):
        from stickjax.io import job_files

        return getattr(job_files, name)
    raise AttributeError(f"module 'stickjax' has no attribute {name!r}")
