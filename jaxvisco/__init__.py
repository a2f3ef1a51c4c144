"""jaxvisco: differentiable elastic and viscoelastic materials in JAX.

Importing jaxvisco enables JAX's 64-bit mode (``jax_enable_x64``): every computation of the
library is in float64, and public functions raise if x64 is later switched off.

Materials follow Snoeijer, Pandey, Herrada and Eggers, "The relationship between
viscoelasticity and elasticity": an energy W(A), a relaxation law, a slip parameter.
"""

from . import _config  # noqa: F401  (enables x64 first)
from . import rheometry as rheometry
from ._fit import (
    Experiment as Experiment,
    FitResult as FitResult,
    fit as fit,
    loss as fit_loss,
    predict as predict,
)
from ._kinematics import (
    FlowSolution as FlowSolution,
    conformation_rate as conformation_rate,
    extension_gradient as extension_gradient,
    finger_tensor as finger_tensor,
    lower_convected as lower_convected,
    shear_gradient as shear_gradient,
    slip_convected as slip_convected,
    slip_velocity_gradient as slip_velocity_gradient,
    solve_flow as solve_flow,
    upper_convected as upper_convected,
)
from ._material import (
    FENECR as FENECR,
    FENEP as FENEP,
    LCM as LCM,
    UCM as UCM,
    AbstractEnergy as AbstractEnergy,
    AbstractMaterial as AbstractMaterial,
    AbstractRelaxation as AbstractRelaxation,
    FENECRRelaxation as FENECRRelaxation,
    FENEPRelaxation as FENEPRelaxation,
    FunctionEnergy as FunctionEnergy,
    Gent as Gent,
    Giesekus as Giesekus,
    GiesekusRelaxation as GiesekusRelaxation,
    InvariantRelaxation as InvariantRelaxation,
    JohnsonSegalman as JohnsonSegalman,
    LinearRelaxation as LinearRelaxation,
    Material as Material,
    MooneyRivlin as MooneyRivlin,
    NeoHookean as NeoHookean,
    Newtonian as Newtonian,
    OldroydA as OldroydA,
    OldroydB as OldroydB,
    SecondInvariant as SecondInvariant,
    invariants as invariants,
    parameter_names as parameter_names,
)

__version__ = "0.1.0"
