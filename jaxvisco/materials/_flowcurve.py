"""Generalised-Newtonian flow-curve models: a viscosity ``eta(gammadot)`` and no memory.

They describe steady simple shear only, ``sigma_xy = eta(gammadot) gammadot`` with no normal
stresses, and are fitted to flow curves (``steady-shear`` data of ``sigma_xy`` or ``eta``).
Rates enter through their magnitude, so ``sigma_xy`` is odd in the rate.
"""

import abc

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array

from .._validate import as_param, check


def _positive(name, v):
    return check(name, as_param(v, name), lower=0.0, lower_open=True)


def _nonnegative(name, v):
    return check(name, as_param(v, name), lower=0.0)


class AbstractFlowCurve(eqx.Module):
    """A generalised-Newtonian fluid: ``eta(gammadot)``."""

    # bounds of the fit's reparametrisation, per parameter name
    _bounds = {}

    @abc.abstractmethod
    def viscosity(self, rate) -> Array:
        """``eta(|gammadot|)``."""

    def shear_stress(self, rate) -> Array:
        """``sigma_xy = eta(|gammadot|) gammadot``."""
        return self.viscosity(jnp.abs(rate)) * rate


class PowerLaw(AbstractFlowCurve, strict=True):
    """``eta = K gammadot^(n - 1)`` (Ostwald-de Waele)."""

    K: Array
    n: Array
    _bounds = {"K": (0.0, None), "n": (0.0, None)}

    def __init__(self, K, n):
        self.K, self.n = _positive("K", K), _positive("n", n)

    def viscosity(self, rate):
        return self.K * jnp.abs(rate) ** (self.n - 1.0)


class CarreauYasuda(AbstractFlowCurve, strict=True):
    """``eta = eta_inf + (eta0 - eta_inf) (1 + (lam gammadot)^a)^((n - 1)/a)``; ``a = 2`` is
    the Carreau model."""

    eta0: Array
    eta_inf: Array
    lam: Array
    a: Array
    n: Array
    _bounds = {"eta0": (0.0, None), "eta_inf": (0.0, None), "lam": (0.0, None),
               "a": (0.0, None), "n": (0.0, None)}

    def __init__(self, eta0, eta_inf, lam, a, n):
        self.eta0, self.eta_inf = _positive("eta0", eta0), _nonnegative("eta_inf", eta_inf)
        self.lam, self.a, self.n = _positive("lam", lam), _positive("a", a), _positive("n", n)

    def viscosity(self, rate):
        x = (self.lam * jnp.abs(rate)) ** self.a
        return self.eta_inf + (self.eta0 - self.eta_inf) * (1.0 + x) ** ((self.n - 1.0) / self.a)


class Cross(AbstractFlowCurve, strict=True):
    """``eta = eta_inf + (eta0 - eta_inf) / (1 + (lam gammadot)^m)``."""

    eta0: Array
    eta_inf: Array
    lam: Array
    m: Array
    _bounds = {"eta0": (0.0, None), "eta_inf": (0.0, None), "lam": (0.0, None),
               "m": (0.0, None)}

    def __init__(self, eta0, eta_inf, lam, m):
        self.eta0, self.eta_inf = _positive("eta0", eta0), _nonnegative("eta_inf", eta_inf)
        self.lam, self.m = _positive("lam", lam), _positive("m", m)

    def viscosity(self, rate):
        return self.eta_inf + (self.eta0 - self.eta_inf) / (1.0 + (self.lam * jnp.abs(rate))
                                                            ** self.m)


class HerschelBulkley(AbstractFlowCurve, strict=True):
    """``sigma = tau_y + K gammadot^n`` while flowing (``gammadot > 0``): a yield stress
    ``tau_y``; ``n = 1`` is Bingham. The flow curve is defined for non-zero rates only."""

    tau_y: Array
    K: Array
    n: Array
    _bounds = {"tau_y": (0.0, None), "K": (0.0, None), "n": (0.0, None)}

    def __init__(self, tau_y, K, n):
        self.tau_y, self.K, self.n = (_nonnegative("tau_y", tau_y), _positive("K", K),
                                      _positive("n", n))

    def viscosity(self, rate):
        r = jnp.abs(rate)
        return self.tau_y / r + self.K * r ** (self.n - 1.0)


class Bingham(AbstractFlowCurve, strict=True):
    """``sigma = tau_y + eta_p gammadot`` while flowing: Herschel-Bulkley with ``n = 1``."""

    tau_y: Array
    eta_p: Array
    _bounds = {"tau_y": (0.0, None), "eta_p": (0.0, None)}

    def __init__(self, tau_y, eta_p):
        self.tau_y, self.eta_p = _nonnegative("tau_y", tau_y), _positive("eta_p", eta_p)

    def viscosity(self, rate):
        return self.tau_y / jnp.abs(rate) + self.eta_p
