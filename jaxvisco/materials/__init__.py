"""Materials: elastic energies W(A), relaxation laws, slip, the closed-form materials of
the paper (Oldroyd-B/A, FENE-P/CR, Giesekus, Johnson-Segalman, PTT, Rolie-Poly), spectra of
modes, generalized-Newtonian flow curves and the kinematics of the conformation tensor
(convected derivatives, homogeneous flows)."""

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
