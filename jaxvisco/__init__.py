"""jaxvisco: differentiable elastic and viscoelastic materials in JAX.

Importing jaxvisco enables JAX's 64-bit mode (``jax_enable_x64``): every computation of the
library is in float64, and public functions raise if x64 is later switched off.

Materials follow Snoeijer, Pandey, Herrada and Eggers, "The relationship between
viscoelasticity and elasticity": an energy W(A), a relaxation law, a slip parameter.
"""

from . import _config  # noqa: F401  (enables x64 first)
from ._axisym import Thread as Thread
from ._equilibrium import Continuation as Continuation
from ._equilibrium import EquilibriumState as EquilibriumState
from ._equilibrium import elastic_equilibrium as elastic_equilibrium
from ._equilibrium import shear_modulus as shear_modulus
from ._eulerian import Collapse as Collapse
from ._eulerian import Scene as Scene
from ._eulerian import ThreadState as ThreadState
from ._eulerian import collapse as collapse
from ._eulerian import collapse_fixed as collapse_fixed
from ._flowcurve import AbstractFlowCurve as AbstractFlowCurve
from ._flowcurve import Bingham as Bingham
from ._flowcurve import CarreauYasuda as CarreauYasuda
from ._flowcurve import Cross as Cross
from ._flowcurve import HerschelBulkley as HerschelBulkley
from ._flowcurve import PowerLaw as PowerLaw
from ._kinematics import FlowSolution as FlowSolution
from ._kinematics import conformation_rate as conformation_rate
from ._kinematics import extension_gradient as extension_gradient
from ._kinematics import finger_tensor as finger_tensor
from ._kinematics import lower_convected as lower_convected
from ._kinematics import shear_gradient as shear_gradient
from ._kinematics import slip_convected as slip_convected
from ._kinematics import slip_velocity_gradient as slip_velocity_gradient
from ._kinematics import solve_flow as solve_flow
from ._kinematics import upper_convected as upper_convected
from ._material import FENECR as FENECR
from ._material import FENEP as FENEP
from ._material import LCM as LCM
from ._material import PTT as PTT
from ._material import UCM as UCM
from ._material import AbstractEnergy as AbstractEnergy
from ._material import AbstractMaterial as AbstractMaterial
from ._material import AbstractRelaxation as AbstractRelaxation
from ._material import FENECRRelaxation as FENECRRelaxation
from ._material import FENEPRelaxation as FENEPRelaxation
from ._material import FunctionEnergy as FunctionEnergy
from ._material import Gent as Gent
from ._material import Giesekus as Giesekus
from ._material import GiesekusRelaxation as GiesekusRelaxation
from ._material import InvariantRelaxation as InvariantRelaxation
from ._material import JohnsonSegalman as JohnsonSegalman
from ._material import LinearRelaxation as LinearRelaxation
from ._material import Material as Material
from ._material import MooneyRivlin as MooneyRivlin
from ._material import MultiMode as MultiMode
from ._material import NeoHookean as NeoHookean
from ._material import Newtonian as Newtonian
from ._material import OldroydA as OldroydA
from ._material import OldroydB as OldroydB
from ._material import PTTRelaxation as PTTRelaxation
from ._material import RoliePoly as RoliePoly
from ._material import RoliePolyRelaxation as RoliePolyRelaxation
from ._material import SecondInvariant as SecondInvariant
from ._material import invariants as invariants
from ._material import maxwell_modes as maxwell_modes
from ._material import parameter_names as parameter_names
from ._mixed import MixedScene as MixedScene
from ._mixed import MixedState as MixedState
from ._mixed import collapse_mixed as collapse_mixed
from ._mixed import collapse_mixed_fixed as collapse_mixed_fixed
from ._status import NewtonResult as NewtonResult
from ._status import RunStatus as RunStatus

__version__ = "0.1.0"

# Rheometry and fitting import diffrax, optimistix and optax (about 1 s): they load on first
# use, so that a thread run (the CLI's main job) does not wait for them. name -> its module
# (None: the submodule of that name).
_LAZY = {
    "Experiment": "_fit",
    "FitResult": "_fit",
    "SpectrumFit": "_spectrum",
    "fit": "_fit",
    "fit_loss": "_fit",
    "fit_spectrum": "_spectrum",
    "predict": "_fit",
    "rheometry": None,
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
