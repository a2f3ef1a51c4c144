"""Rheometric tests of any jaxvisco material (see :mod:`jaxvisco._rheometry`)."""

from ._rheometry import (
    SAOS as SAOS,
    Caber as Caber,
    StartupExtension as StartupExtension,
    StartupShear as StartupShear,
    SteadyExtension as SteadyExtension,
    SteadyShear as SteadyShear,
    StepStrain as StepStrain,
    caber as caber,
    saos as saos,
    startup_extension as startup_extension,
    startup_shear as startup_shear,
    steady_extension as steady_extension,
    steady_shear as steady_shear,
    step_strain as step_strain,
)
