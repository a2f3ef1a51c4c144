"""Fitting material parameters to rheometric data: experiments, least squares with
uncertainties (``_fit``), discrete relaxation spectra (``_spectrum``) and the thinning
thread's experiment with its classical window line fit (``_thinning``). Imports diffrax,
optimistix and optax: ``import jaxvisco`` loads this subpackage only on first use."""

from ._fit import Experiment as Experiment
from ._fit import FitResult as FitResult
from ._fit import fit as fit
from ._fit import fit_loss as fit_loss
from ._fit import predict as predict
from ._spectrum import SpectrumFit as SpectrumFit
from ._spectrum import fit_spectrum as fit_spectrum
from ._thinning import WindowFit as WindowFit
from ._thinning import window_fit as window_fit
