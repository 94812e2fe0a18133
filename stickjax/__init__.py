"""stickjax: a differentiable JAX simulator of the stick insect middle-leg neuro-mechanics
(Knops et al. 2013, J Neurophysiol 109:679), built to fit its parameters to recorded data.

``import stickjax`` imports neither matplotlib nor MuJoCo; plotting lives in
:mod:`stickjax.plotting` and is imported on use.
"""

from importlib.metadata import PackageNotFoundError, version

from .config import ConfigError as ConfigError
from .config import Scenario as Scenario
from .config import load_params as load_params
from .config import load_scenario as load_scenario
from .fe_system import FECommands as FECommands
from .fe_system import FEState as FEState
from .fe_system import FESystem as FESystem
from .joints import FTiJoint as FTiJoint
from .joints import effective_femur_inertia_g_mm2 as effective_femur_inertia_g_mm2
from .schedules import Schedule as Schedule
from .simulate import simulate as simulate
from .trajectory import Trajectory as Trajectory

try:
    __version__ = version("stickjax")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.1.0"
