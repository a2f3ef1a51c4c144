"""Rheometric tests of any jaxvisco material (see :mod:`jaxvisco.rheometry._protocols`)."""

from ._protocols import LAOS as LAOS
from ._protocols import SAOS as SAOS
from ._protocols import Caber as Caber
from ._protocols import Creep as Creep
from ._protocols import LAOSHarmonics as LAOSHarmonics
from ._protocols import StartupExtension as StartupExtension
from ._protocols import StartupShear as StartupShear
from ._protocols import SteadyExtension as SteadyExtension
from ._protocols import SteadyShear as SteadyShear
from ._protocols import StepStrain as StepStrain
from ._protocols import caber as caber
from ._protocols import creep as creep
from ._protocols import laos as laos
from ._protocols import laos_harmonics as laos_harmonics
from ._protocols import saos as saos
from ._protocols import startup_extension as startup_extension
from ._protocols import startup_shear as startup_shear
from ._protocols import steady_extension as steady_extension
from ._protocols import steady_shear as steady_shear
from ._protocols import step_strain as step_strain
