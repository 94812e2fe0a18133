"""stickjax: a differentiable JAX simulator of the stick insect middle-leg neuro-mechanics
(Knops et al. 2013, J Neurophysiol 109:679), built to fit its parameters to recorded data.

One entry point per job: :func:`simulate`, :func:`fit`, :func:`sweep`.
``import stickjax`` imports neither matplotlib nor MuJoCo; plotting lives in
:mod:`stickjax.plotting` and is imported on use.
"""

from importlib.metadata import PackageNotFoundError, version

from .config import ConfigError as ConfigError
from .config import Scenario as Scenario
from .config import load_params as load_params
from .config import load_scenario as load_scenario
from .data import RecordedTrial as RecordedTrial
from .data import load_trial as load_trial
from .fe_system import FECommands as FECommands
from .fe_system import FEState as FEState
from .fe_system import FESystem as FESystem
from .fitting import Bounded as Bounded
from .fitting import FitOptions as FitOptions
from .fitting import FitResult as FitResult
from .fitting import Positive as Positive
from .fitting import fit as fit
from .fitting import targets_from_trial as targets_from_trial
from .integrators import UnrolledTsit5 as UnrolledTsit5
from .joints import FTiJoint as FTiJoint
from .joints import effective_femur_inertia_g_mm2 as effective_femur_inertia_g_mm2
from .schedules import Schedule as Schedule
from .simulate import simulate as simulate
from .sweeps import SweepOptions as SweepOptions
from .sweeps import SweepResult as SweepResult
from .sweeps import grid as grid
from .sweeps import sweep as sweep
from .trajectory import Trajectory as Trajectory

try:
    __version__ = version("stickjax")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.1.0"
