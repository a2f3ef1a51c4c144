"""jaxvisco: differentiable elastic and viscoelastic materials in JAX.

Importing jaxvisco enables JAX's 64-bit mode (``jax_enable_x64``): every computation of the
library is in float64, and public functions raise if x64 is later switched off.

Materials follow Snoeijer, Pandey, Herrada and Eggers, "The relationship between
viscoelasticity and elasticity": an energy W(A), a relaxation law, a slip parameter.
"""

from . import _config  # noqa: F401  (enables x64 first)
from ._compile_cache import enable_compilation_cache as enable_compilation_cache
from ._status import NewtonResult as NewtonResult
from ._status import RunStatus as RunStatus
from .materials._flowcurve import AbstractFlowCurve as AbstractFlowCurve
from .materials._flowcurve import Bingham as Bingham
from .materials._flowcurve import CarreauYasuda as CarreauYasuda
from .materials._flowcurve import Cross as Cross
from .materials._flowcurve import HerschelBulkley as HerschelBulkley
from .materials._flowcurve import PowerLaw as PowerLaw
from .materials._kinematics import FlowSolution as FlowSolution
from .materials._kinematics import conformation_rate as conformation_rate
from .materials._kinematics import extension_gradient as extension_gradient
from .materials._kinematics import finger_tensor as finger_tensor
from .materials._kinematics import lower_convected as lower_convected
from .materials._kinematics import shear_gradient as shear_gradient
from .materials._kinematics import slip_convected as slip_convected
from .materials._kinematics import slip_velocity_gradient as slip_velocity_gradient
from .materials._kinematics import solve_flow as solve_flow
from .materials._kinematics import upper_convected as upper_convected
from .materials._material import FENECR as FENECR
from .materials._material import FENEP as FENEP
from .materials._material import LCM as LCM
from .materials._material import PTT as PTT
from .materials._material import UCM as UCM
from .materials._material import AbstractEnergy as AbstractEnergy
from .materials._material import AbstractMaterial as AbstractMaterial
from .materials._material import AbstractRelaxation as AbstractRelaxation
from .materials._material import FENECRRelaxation as FENECRRelaxation
from .materials._material import FENEPRelaxation as FENEPRelaxation
from .materials._material import FunctionEnergy as FunctionEnergy
from .materials._material import Gent as Gent
from .materials._material import Giesekus as Giesekus
from .materials._material import GiesekusRelaxation as GiesekusRelaxation
from .materials._material import InvariantRelaxation as InvariantRelaxation
from .materials._material import JohnsonSegalman as JohnsonSegalman
from .materials._material import LinearRelaxation as LinearRelaxation
from .materials._material import Material as Material
from .materials._material import MooneyRivlin as MooneyRivlin
from .materials._material import MultiMode as MultiMode
from .materials._material import NeoHookean as NeoHookean
from .materials._material import Newtonian as Newtonian
from .materials._material import OldroydA as OldroydA
from .materials._material import OldroydB as OldroydB
from .materials._material import PTTRelaxation as PTTRelaxation
from .materials._material import RoliePoly as RoliePoly
from .materials._material import RoliePolyRelaxation as RoliePolyRelaxation
from .materials._material import SecondInvariant as SecondInvariant
from .materials._material import invariants as invariants
from .materials._material import maxwell_modes as maxwell_modes
from .materials._material import parameter_names as parameter_names
from .thread._axisym import Thread as Thread
from .thread._equilibrium import Continuation as Continuation
from .thread._equilibrium import EquilibriumState as EquilibriumState
from .thread._equilibrium import elastic_equilibrium as elastic_equilibrium
from .thread._equilibrium import shear_modulus as shear_modulus
from .thread._eulerian import Collapse as Collapse
from .thread._eulerian import Scene as Scene
from .thread._eulerian import ThreadState as ThreadState
from .thread._eulerian import collapse as collapse
from .thread._eulerian import collapse_fixed as collapse_fixed
from .thread._mesh import MovingMesh as MovingMesh
from .thread._mixed import MixedScene as MixedScene
from .thread._mixed import MixedState as MixedState
from .thread._mixed import collapse_mixed as collapse_mixed
from .thread._mixed import collapse_mixed_fixed as collapse_mixed_fixed
from .thread._slender import SlenderScene as SlenderScene
from .thread._slender import SlenderState as SlenderState
from .thread._slender import collapse_slender as collapse_slender
from .thread._slender import collapse_slender_batch as collapse_slender_batch
from .thread._slender import collapse_slender_fixed as collapse_slender_fixed

__version__ = "0.1.0"

# Rheometry and fitting import diffrax, optimistix and optax (about 1 s): they load on first
# use, so that a thread run (the CLI's main job) does not wait for them. name -> its module
# (None: the submodule of that name).
_LAZY = {
    "Experiment": "fitting._fit",
    "FitResult": "fitting._fit",
    "SpectrumFit": "fitting._spectrum",
    "fit": "fitting._fit",
    "fit_loss": "fitting._fit",
    "fit_spectrum": "fitting._spectrum",
    "predict": "fitting._fit",
    "rheometry": None,
    "WindowFit": "fitting._thinning",
    "window_fit": "fitting._thinning",
}


def __getattr__(name):
    if name not in _LAZY:
        raise AttributeError(f"module 'jaxvisco' has no attribute {name!r}")
    import importlib

    module = importlib.import_module("." + (_LAZY[name] or name), __name__)
    value = module if _LAZY[name] is None else getattr(module, name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
