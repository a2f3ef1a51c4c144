"""Rheometric tests of any jaxvisco material (see :mod:`jaxvisco._rheometry`)."""

from ._rheometry import LAOS as LAOS
from ._rheometry import SAOS as SAOS
from ._rheometry import Caber as Caber
from ._rheometry import Creep as Creep
from ._rheometry import LAOSHarmonics as LAOSHarmonics
from ._rheometry import StartupExtension as StartupExtension
from ._rheometry import StartupShear as StartupShear
from ._rheometry import SteadyExtension as SteadyExtension
from ._rheometry import SteadyShear as SteadyShear
from ._rheometry import StepStrain as StepStrain
from ._rheometry import caber as caber
from ._rheometry import creep as creep
from ._rheometry import laos as laos
from ._rheometry import laos_harmonics as laos_harmonics
from ._rheometry import saos as saos
from ._rheometry import startup_extension as startup_extension
from ._rheometry import startup_shear as startup_shear
from ._rheometry import steady_extension as steady_extension
from ._rheometry import steady_shear as steady_shear
from ._rheometry import step_strain as step_strain
