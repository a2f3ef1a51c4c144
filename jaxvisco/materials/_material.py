"""Materials: an elastic energy W(A), a relaxation law f(A), a slip parameter a.

Every material is described by three ingredients (paper, Section III):

- an elastic free energy density ``W(A)`` of the conformation tensor ``A``;
- a relaxation law ``lam * A_a = f(A)``, where ``A_a`` is the Johnson-Segalman convected
  derivative with slip ``a`` (eq. slipderivative; ``a = 1`` is upper-convected, ``a = -1``
  lower-convected);
- a solvent viscosity ``eta_s``.

Only ``W`` and ``f`` are written by hand. The polymer stress and the dissipation follow from
``jax.grad`` of ``W`` (eq. non-affine_diss, which reduces to eq. sigma_A and eq. P for a = 1):

    sigma_p = 2 a dW/dA . A,        eps_p = -dW/dA : A_a,     A_a = f(A) / lam.

Stress convention. For an incompressible flow an isotropic stress is absorbed into the pressure,
so ``sigma_p`` is only defined up to a multiple of the identity. :meth:`AbstractMaterial.stress`
returns ``2 a (dW/dA . A - dW/dA|_{A=I})``, which vanishes at ``A = I``. For the neo-Hookean
energy this is exactly ``a G (A - I)`` (eq. neo_Hooke, eq. sigma_P_Hooke2); for the FENE-P/Gent
energy it is ``G (F(I1) A - I)``, which differs from the paper's ``G F(I1) (A - I)``
(eq. eq_FENE-P) by the isotropic ``G (F - 1) I`` only. Every observable of jaxvisco (shear
stress, normal-stress differences, extensional stress differences, work on traceless rates) is
independent of that choice.

Johnson-Segalman convention: ``sigma_p = a G (A - I)`` with ``lam A_a = -(A - I)``, so the
zero-shear polymer viscosity is ``a^2 G lam`` (not ``G lam``).
"""

import abc
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._validate import _concrete, as_param, check, trusted


def _built(cls, *fields):
    """A law rebuilt from a material's checked fields (see :func:`jaxvisco._validate.trusted`)."""
    with trusted():
        return cls(*fields)

_SQRT3 = 3.0**0.5


def _extensibility(L):
    """The FENE / Gent extensibility as a parameter, checked: ``L^2 > 3``."""
    return check("L", as_param(L, "L"), lower=_SQRT3, lower_open=True,
                 hint=" (FENE extensibility: L^2 > 3)")


def _eye():
    return jnp.eye(3, dtype=jnp.float64)


def invariants(A: Float[Array, "3 3"]) -> tuple[Array, Array, Array]:
    """The invariants of eq. A_inv: ``I1 = tr A``, ``I2 = (I1^2 - A:A)/2``, ``I3 = det A``."""
    I1 = jnp.trace(A)
    I2 = 0.5 * (I1**2 - jnp.sum(A * A))
    return I1, I2, jnp.linalg.det(A)


def _fene_factor(I1, L):
    """F(I1) = (L^2 - 3) / (L^2 - I1), the FENE spring factor (Section III.B)."""
    return (L**2 - 3.0) / (L**2 - I1)


# --------------------------------------------------------------------------- energies


class AbstractEnergy(eqx.Module):
    """An elastic free energy density ``W(A)``, minimal and zero at ``A = I``."""

    @abc.abstractmethod
    def __call__(self, A: Float[Array, "3 3"]) -> Float[Array, ""]:
        """Return ``W(A)`` for one symmetric positive definite 3x3 tensor."""


class NeoHookean(AbstractEnergy, strict=True):
    """``W = G/2 (I1 - 3)`` (eq. W_Hooke)."""

    G: Array

    def __init__(self, G: ArrayLike):
        self.G = as_param(G, "G")
        self.G = check("G", self.G, lower=0.0, lower_open=True)

    def __call__(self, A):
        return 0.5 * self.G * (jnp.trace(A) - 3.0)


class MooneyRivlin(AbstractEnergy, strict=True):
    """``W = C1 (I1 - 3) + C2 (I2 - 3)``; small-strain shear modulus ``2 (C1 + C2)``
    (Section II.B: W_1 and W_2 constant)."""

    C1: Array
    C2: Array

    def __init__(self, C1: ArrayLike, C2: ArrayLike):
        self.C1 = as_param(C1, "C1")
        self.C2 = as_param(C2, "C2")
        self.C1 = check("C1", self.C1, lower=0.0)
        self.C2 = check("C2", self.C2, lower=0.0)
        check("C1 + C2", self.C1 + self.C2, lower=0.0, lower_open=True)

    def __call__(self, A):
        I1, I2, _ = invariants(A)
        return self.C1 * (I1 - 3.0) + self.C2 * (I2 - 3.0)


class Gent(AbstractEnergy, strict=True):
    """The FENE-P / Gent energy ``W = G/2 (L^2 - 3) ln F(I1)``, ``F = (L^2-3)/(L^2-I1)``
    (eq. WP_FENE-P); finite only for ``I1 < L^2``."""

    G: Array
    L: Array

    def __init__(self, G: ArrayLike, L: ArrayLike):
        self.G = as_param(G, "G")
        self.G = check("G", self.G, lower=0.0, lower_open=True)
        self.L = _extensibility(L)

    def __call__(self, A):
        return 0.5 * self.G * (self.L**2 - 3.0) * jnp.log(_fene_factor(jnp.trace(A), self.L))


class SecondInvariant(AbstractEnergy, strict=True):
    """``W = G/2 (I2 - 3)``: the energy of the lower-convected elastic limit written on
    ``A = B`` (Section III.C: ``I2(B) = I1(B^-1)`` when ``det B = 1``)."""

    G: Array

    def __init__(self, G: ArrayLike):
        self.G = as_param(G, "G")
        self.G = check("G", self.G, lower=0.0, lower_open=True)

    def __call__(self, A):
        return 0.5 * self.G * (invariants(A)[1] - 3.0)


class FunctionEnergy(AbstractEnergy, strict=True):
    """A user's energy ``fn(A) -> W``. Parameters closed over in ``fn`` are constants; for
    differentiable parameters subclass :class:`AbstractEnergy` instead."""

    fn: Callable = eqx.field(static=True)

    def __call__(self, A):
        return self.fn(A)


# --------------------------------------------------------------------------- relaxation


class AbstractRelaxation(eqx.Module):
    """A relaxation law ``lam A_a = f(A)`` with ``f(I) = 0``."""

    @abc.abstractmethod
    def __call__(self, A: Float[Array, "3 3"]) -> Float[Array, "3 3"]:
        """Return ``f(A)``."""


class LinearRelaxation(AbstractRelaxation, strict=True):
    """``f(A) = -(A - I)`` (eq. eq_ucmm, eq_JS)."""

    def __call__(self, A):
        return -(A - _eye())


class FENEPRelaxation(AbstractRelaxation, strict=True):
    """``f(A) = -(F(I1) A - I)`` (eq. feneprelax)."""

    L: Array

    def __init__(self, L: ArrayLike):
        self.L = _extensibility(L)

    def __call__(self, A):
        return -(_fene_factor(jnp.trace(A), self.L) * A - _eye())


class FENECRRelaxation(AbstractRelaxation, strict=True):
    """``f(A) = -F(I1) (A - I)`` (FENE-CR, Section III.B)."""

    L: Array

    def __init__(self, L: ArrayLike):
        self.L = _extensibility(L)

    def __call__(self, A):
        return -_fene_factor(jnp.trace(A), self.L) * (A - _eye())


class GiesekusRelaxation(AbstractRelaxation, strict=True):
    """``f(A) = -[(A - I) + alpha (A - I)^2]`` (eq. eq_Giesekus)."""

    alpha: Array

    def __init__(self, alpha: ArrayLike):
        self.alpha = as_param(alpha, "alpha")
        self.alpha = check("alpha", self.alpha, lower=0.0, upper=1.0)

    def __call__(self, A):
        D = A - _eye()
        return -(D + self.alpha * D @ D)


class PTTRelaxation(AbstractRelaxation, strict=True):
    """Phan-Thien-Tanner: ``f(A) = -Y(I1) (A - I)`` with ``Y = 1 + epsilon (I1 - 3)`` (linear)
    or ``Y = exp(epsilon (I1 - 3))`` (exponential). With ``sigma_p = a G (A - I)`` this is the
    usual ``Y(lam tr(tau)/eta_p)`` of the stress form at ``a = 1``."""

    epsilon: Array
    kind: str = eqx.field(static=True)

    def __init__(self, epsilon: ArrayLike, kind: str = "exponential"):
        if kind not in ("linear", "exponential"):
            raise ValueError(f"PTT kind must be 'linear' or 'exponential', got {kind!r}")
        self.epsilon = as_param(epsilon, "epsilon")
        self.epsilon = check("epsilon", self.epsilon, lower=0.0)
        self.kind = kind

    def __call__(self, A):
        x = self.epsilon * (jnp.trace(A) - 3.0)
        Y = 1.0 + x if self.kind == "linear" else jnp.exp(x)
        return -Y * (A - _eye())


class RoliePolyRelaxation(AbstractRelaxation, strict=True):
    """Rolie-Poly (Likhtman and Graham 2003), written per reptation time ``lam = tau_d``:

        f(A) = -(A - I) - 2 ratio (1 - sqrt(3/I1)) (A + beta (I1/3)^delta (A - I)),

    ``ratio = tau_d / tau_R``. With the neo-Hookean energy the dissipation is
    ``G/(2 lam) tr(-f) >= 0`` for ``I1 >= 3``: the law fits the material core as it is."""

    ratio: Array
    beta: Array
    delta: Array

    def __init__(self, ratio: ArrayLike, beta: ArrayLike = 0.0, delta: ArrayLike = -0.5):
        self.ratio = check("ratio", as_param(ratio, "ratio"), lower=0.0)
        self.beta = check("beta", as_param(beta, "beta"), lower=0.0)
        self.delta = check("delta", as_param(delta, "delta"))

    def __call__(self, A):
        I1 = jnp.trace(A)
        D = A - _eye()
        stretch = 1.0 - jnp.sqrt(3.0 / I1)
        return -D - 2.0 * self.ratio * stretch * (A + self.beta * (I1 / 3.0) ** self.delta * D)


class InvariantRelaxation(AbstractRelaxation, strict=True):
    """The general first-invariant law ``f(A) = -(g1(I1) A - g0(I1) I)`` (Section III.B);
    thermodynamically consistent when ``I1 g1(I1) - 3 g0(I1) >= 0`` for ``I1 >= 3``."""

    g1: Callable = eqx.field(static=True)
    g0: Callable = eqx.field(static=True)

    def __call__(self, A):
        I1 = jnp.trace(A)
        return -(self.g1(I1) * A - self.g0(I1) * _eye())


# --------------------------------------------------------------------------- materials


class AbstractMaterial(eqx.Module):
    """A material: ``energy_law`` W, ``relaxation_law`` f, ``lam``, slip ``a``, ``eta_s``.

    ``lam = inf`` is the elastic limit (no relaxation). All methods act on one 3x3 tensor and
    broadcast over leading batch dimensions.
    """

    energy_law: eqx.AbstractVar[AbstractEnergy]
    relaxation_law: eqx.AbstractVar[AbstractRelaxation]
    lam: eqx.AbstractVar[Array]
    a: eqx.AbstractVar[Array]
    eta_s: eqx.AbstractVar[Array]

    def energy(self, A: Float[ArrayLike, "*batch 3 3"]) -> Float[Array, "*batch"]:
        """Elastic energy density ``W(A)``."""
        return jnp.vectorize(self.energy_law, signature="(3,3)->()")(A)

    def energy_gradient(self, A: Float[ArrayLike, "*batch 3 3"]) -> Float[Array, "*batch 3 3"]:
        """``dW/dA`` by autodiff, symmetrised (W is a function of symmetric A)."""

        def one(A):
            g = jax.grad(self.energy_law)(A)
            return 0.5 * (g + g.T)

        return jnp.vectorize(one, signature="(3,3)->(3,3)")(A)

    def stress(self, A: Float[ArrayLike, "*batch 3 3"]) -> Float[Array, "*batch 3 3"]:
        """Polymer stress ``2 a (dW/dA . A - dW/dA|_I)`` (eq. non-affine_diss; zero at A = I).

        See the module docstring for why the isotropic reference term is subtracted.
        """

        def one(A):
            g = self.energy_gradient(A)
            gA = g @ A
            return self.a * (gA + gA.T) - 2.0 * self.a * self.energy_gradient(_eye())

        return jnp.vectorize(one, signature="(3,3)->(3,3)")(A)

    def relaxation_rate(self, A: Float[ArrayLike, "*batch 3 3"]) -> Float[Array, "*batch 3 3"]:
        """``A_a = f(A) / lam``: the convected rate of A due to relaxation (0 for lam = inf)."""
        return jnp.vectorize(
            lambda A: self.relaxation_law(A) / self.lam, signature="(3,3)->(3,3)"
        )(A)

    def dissipation(self, A: Float[ArrayLike, "*batch 3 3"]) -> Float[Array, "*batch"]:
        """Polymer dissipation ``eps_p = -dW/dA : A_a`` (eq. P, eq. non-affine_diss)."""
        return -jnp.sum(self.energy_gradient(A) * self.relaxation_rate(A), axis=(-2, -1))


def _material_params(G, lam, eta_s):
    G, lam, eta_s = as_param(G, "G"), as_param(lam, "lam"), as_param(eta_s, "eta_s")
    G = check("G", G, lower=0.0, lower_open=True)
    lam = check("lam", lam, lower=0.0, lower_open=True, allow_inf=True)
    eta_s = check("eta_s", eta_s, lower=0.0)
    return G, lam, eta_s


def _slip(a):
    a = as_param(a, "a")
    a = check("a", a, lower=-1.0, upper=1.0, hint=" (slip parameter)")
    return a


class Material(AbstractMaterial, strict=True):
    """A general material from any energy and relaxation law.

    ``Material(energy=NeoHookean(1.0))`` is the neo-Hookean solid (``lam = inf``). ``energy``
    may also be a plain callable ``W(A)``; it is wrapped in :class:`FunctionEnergy`.
    """

    energy_law: AbstractEnergy
    relaxation_law: AbstractRelaxation
    lam: Array
    a: Array
    eta_s: Array

    def __init__(self, *, energy, relaxation=None, lam=jnp.inf, a=1.0, eta_s=0.0):
        if not isinstance(energy, AbstractEnergy):
            if not callable(energy):
                raise TypeError(f"energy must be an AbstractEnergy or a callable, got {energy!r}")
            energy = FunctionEnergy(energy)
        relaxation = LinearRelaxation() if relaxation is None else relaxation
        if not isinstance(relaxation, AbstractRelaxation):
            raise TypeError(f"relaxation must be an AbstractRelaxation, got {relaxation!r}")
        self.energy_law = energy
        self.relaxation_law = relaxation
        self.lam = as_param(lam, "lam")
        self.lam = check("lam", self.lam, lower=0.0, lower_open=True, allow_inf=True)
        self.a = _slip(a)
        self.eta_s = as_param(eta_s, "eta_s")
        self.eta_s = check("eta_s", self.eta_s, lower=0.0)


class OldroydB(AbstractMaterial, strict=True):
    """Oldroyd-B (eq. eq_ucmm): neo-Hookean W, linear upper-convected relaxation.
    ``eta_s = 0`` is the upper-convected Maxwell model. Polymer viscosity ``G lam``."""

    G: Array
    lam: Array
    eta_s: Array

    def __init__(self, G, lam, eta_s=0.0):
        self.G, self.lam, self.eta_s = _material_params(G, lam, eta_s)

    @property
    def energy_law(self):
        return _built(NeoHookean, self.G)

    @property
    def relaxation_law(self):
        return _built(LinearRelaxation)

    @property
    def a(self):
        return jnp.asarray(1.0)


class OldroydA(AbstractMaterial, strict=True):
    """Oldroyd-A (eq. lc_Maxwell2): neo-Hookean W, lower-convected (a = -1) relaxation,
    ``sigma_p = -G (A - I)``. ``eta_s = 0`` is the lower-convected Maxwell model."""

    G: Array
    lam: Array
    eta_s: Array

    def __init__(self, G, lam, eta_s=0.0):
        self.G, self.lam, self.eta_s = _material_params(G, lam, eta_s)

    @property
    def energy_law(self):
        return _built(NeoHookean, self.G)

    @property
    def relaxation_law(self):
        return _built(LinearRelaxation)

    @property
    def a(self):
        return jnp.asarray(-1.0)


class FENEP(AbstractMaterial, strict=True):
    """FENE-P (eq. eq_FENE-P): Gent energy, relaxation ``-(F(I1) A - I)``."""

    G: Array
    lam: Array
    L: Array
    eta_s: Array

    def __init__(self, G, lam, L, eta_s=0.0):
        self.G, self.lam, self.eta_s = _material_params(G, lam, eta_s)
        self.L = _extensibility(L)

    @property
    def energy_law(self):
        return _built(Gent, self.G, self.L)

    @property
    def relaxation_law(self):
        return _built(FENEPRelaxation, self.L)

    @property
    def a(self):
        return jnp.asarray(1.0)


class FENECR(AbstractMaterial, strict=True):
    """FENE-CR (Section III.B): Gent energy, relaxation ``-F(I1) (A - I)``."""

    G: Array
    lam: Array
    L: Array
    eta_s: Array

    def __init__(self, G, lam, L, eta_s=0.0):
        self.G, self.lam, self.eta_s = _material_params(G, lam, eta_s)
        self.L = _extensibility(L)

    @property
    def energy_law(self):
        return _built(Gent, self.G, self.L)

    @property
    def relaxation_law(self):
        return _built(FENECRRelaxation, self.L)

    @property
    def a(self):
        return jnp.asarray(1.0)


class Giesekus(AbstractMaterial, strict=True):
    """Giesekus (eq. eq_Giesekus): neo-Hookean W, ``-[(A - I) + alpha (A - I)^2]``."""

    G: Array
    lam: Array
    alpha: Array
    eta_s: Array

    def __init__(self, G, lam, alpha, eta_s=0.0):
        self.G, self.lam, self.eta_s = _material_params(G, lam, eta_s)
        self.alpha = as_param(alpha, "alpha")
        self.alpha = check("alpha", self.alpha, lower=0.0, upper=1.0)

    @property
    def energy_law(self):
        return _built(NeoHookean, self.G)

    @property
    def relaxation_law(self):
        return _built(GiesekusRelaxation, self.alpha)

    @property
    def a(self):
        return jnp.asarray(1.0)


class JohnsonSegalman(AbstractMaterial, strict=True):
    """Johnson-Segalman (eq. eq_JS): neo-Hookean W, linear relaxation in the slipping frame.
    ``sigma_p = a G (A - I)``; zero-shear polymer viscosity ``a^2 G lam``."""

    G: Array
    lam: Array
    a: Array
    eta_s: Array

    def __init__(self, G, lam, a, eta_s=0.0):
        self.G, self.lam, self.eta_s = _material_params(G, lam, eta_s)
        self.a = _slip(a)

    @property
    def energy_law(self):
        return _built(NeoHookean, self.G)

    @property
    def relaxation_law(self):
        return _built(LinearRelaxation)


class PTT(AbstractMaterial, strict=True):
    """Phan-Thien-Tanner: neo-Hookean W, relaxation ``-Y(I1) (A - I)`` (:class:`PTTRelaxation`),
    Gordon-Schowalter slip ``xi`` as the Johnson-Segalman ``a = 1 - xi``; ``sigma_p = a G
    (A - I)``. ``kind`` is ``"exponential"`` (default) or ``"linear"``. ``epsilon = 0`` is
    Oldroyd-B (``xi = 0``) or Johnson-Segalman."""

    G: Array
    lam: Array
    epsilon: Array
    xi: Array
    eta_s: Array
    kind: str = eqx.field(static=True)

    def __init__(self, G, lam, epsilon, xi=0.0, eta_s=0.0, *, kind="exponential"):
        self.G, self.lam, self.eta_s = _material_params(G, lam, eta_s)
        law = PTTRelaxation(epsilon, kind)
        self.epsilon, self.kind = law.epsilon, kind
        self.xi = check("xi", as_param(xi, "xi"), lower=0.0, upper=2.0,
                        hint=" (Gordon-Schowalter slip; a = 1 - xi)")

    @property
    def energy_law(self):
        return _built(NeoHookean, self.G)

    @property
    def relaxation_law(self):
        return _built(PTTRelaxation, self.epsilon, self.kind)

    @property
    def a(self):
        return 1.0 - self.xi


class RoliePoly(AbstractMaterial, strict=True):
    """Rolie-Poly: neo-Hookean W (``sigma_p = G (A - I)``), upper-convected, relaxation
    :class:`RoliePolyRelaxation` with reptation time ``lam = tau_d``, Rouse time ``tau_R``
    (``tau_R < tau_d``), convective constraint release ``beta`` and exponent ``delta``
    (-1/2 in Likhtman-Graham).

    Steady shear at ``tau_d rate <= 0.01`` is reported as not found (NaN; measured at
    tau_d / tau_R = 20): there ``I1 - 3`` is ~1e-4 or less and the round-off of the stretch
    term keeps the steady-state Newton polish from its 1e-13 tolerance. SAOS (the exact
    linear response) covers that range.
    """

    G: Array
    lam: Array
    tau_R: Array
    beta: Array
    delta: Array
    eta_s: Array

    def __init__(self, G, lam, tau_R, beta=0.0, delta=-0.5, eta_s=0.0):
        self.G, self.lam, self.eta_s = _material_params(G, lam, eta_s)
        check("lam", self.lam, hint=" (Rolie-Poly needs a finite reptation time)")
        self.tau_R = check("tau_R", as_param(tau_R, "tau_R"), lower=0.0, lower_open=True)
        self.beta = check("beta", as_param(beta, "beta"), lower=0.0)
        self.delta = check("delta", as_param(delta, "delta"))

    @property
    def energy_law(self):
        return _built(NeoHookean, self.G)

    @property
    def relaxation_law(self):
        return _built(RoliePolyRelaxation, self.lam / self.tau_R, self.beta, self.delta)

    @property
    def a(self):
        return jnp.asarray(1.0)


class MultiMode(eqx.Module, strict=True):
    """A material of several modes: each mode ``k`` has its own conformation tensor
    ``A_k``, energy, relaxation law and time; the polymer stresses add,
    ``sigma_p = sum_k sigma_p,k(A_k)``, and so do energies and dissipations. ``eta_s`` is the
    one solvent viscosity (the modes must carry none).

    A multi-mode state is an array ``(n_modes, 3, 3)``; the rheometric protocols and the fits
    take a ``MultiMode`` wherever they take a material; of the thread solvers, method I
    (:func:`jaxvisco.collapse`) carries one conformation tensor per mode, the others are
    single-mode.
    """

    modes: tuple
    eta_s: Array

    def __init__(self, modes, eta_s=0.0):
        modes = tuple(modes)
        if not modes:
            raise ValueError("a multi-mode material needs at least one mode")
        for k, m in enumerate(modes):
            if not isinstance(m, AbstractMaterial):
                raise TypeError(f"mode {k + 1} is not a jaxvisco material: {m!r}")
            v = _concrete(m.eta_s)
            if v is None or v != 0.0:
                raise ValueError(f"mode {k + 1} has a solvent viscosity: give the solvent "
                                 f"once, as MultiMode(..., eta_s=...)")
        self.modes = modes
        self.eta_s = check("eta_s", as_param(eta_s, "eta_s"), lower=0.0)

    @property
    def n_modes(self) -> int:
        return len(self.modes)

    def stress(self, A):
        """``sum_k sigma_p,k(A_k)`` for ``A`` of shape ``(*batch, n_modes, 3, 3)``."""
        return sum(m.stress(A[..., k, :, :]) for k, m in enumerate(self.modes))

    def energy(self, A):
        return sum(m.energy(A[..., k, :, :]) for k, m in enumerate(self.modes))

    def dissipation(self, A):
        return sum(m.dissipation(A[..., k, :, :]) for k, m in enumerate(self.modes))


def maxwell_modes(G, lam, eta_s=0.0) -> MultiMode:
    """The multi-mode Maxwell (``eta_s = 0``) or Oldroyd-B material of upper-convected modes
    ``G[k]``, ``lam[k]`` (a discrete relaxation spectrum)."""
    G, lam = np.atleast_1d(np.asarray(G, float)), np.atleast_1d(np.asarray(lam, float))
    if G.shape != lam.shape or G.ndim != 1:
        raise ValueError(f"G and lam must be 1D of one length, got {G.shape} and {lam.shape}")
    return MultiMode([OldroydB(g, t) for g, t in zip(G, lam)], eta_s=eta_s)


class _NoEnergy(AbstractEnergy, strict=True):
    def __call__(self, A):
        return 0.0 * jnp.trace(A)


class Newtonian(AbstractMaterial, strict=True):
    """A Newtonian fluid of viscosity ``eta_s``: no polymer (``W = 0``, no stress, no
    dissipation). The conformation tensor is carried along passively."""

    eta_s: Array

    def __init__(self, eta_s):
        self.eta_s = as_param(eta_s, "eta_s")
        self.eta_s = check("eta_s", self.eta_s, lower=0.0)

    @property
    def energy_law(self):
        return _NoEnergy()

    @property
    def relaxation_law(self):
        return _built(LinearRelaxation)

    @property
    def lam(self):
        return jnp.asarray(jnp.inf)

    @property
    def a(self):
        return jnp.asarray(1.0)


def UCM(G, lam) -> OldroydB:
    """Upper-convected Maxwell: Oldroyd-B without solvent."""
    return OldroydB(G, lam, eta_s=0.0)


def LCM(G, lam) -> OldroydA:
    """Lower-convected Maxwell: Oldroyd-A without solvent."""
    return OldroydA(G, lam, eta_s=0.0)


def get_parameter(model, name: str):
    """Read a (possibly dotted) parameter name, e.g. ``"lam"`` or ``"energy_law.G"``."""
    obj = model
    for part in name.split("."):
        if isinstance(obj, tuple) and part.isdigit() and int(part) < len(obj):
            obj = obj[int(part)]
            continue
        if not hasattr(type(obj), "__dataclass_fields__") or part not in obj.__dataclass_fields__:
            raise KeyError(
                f"{type(model).__name__} has no parameter {name!r}; "
                f"available: {', '.join(parameter_names(model))}"
            )
        obj = getattr(obj, part)
    return obj


def parameter_names(model) -> list[str]:
    """The names of all scalar array parameters of a material (dotted for nested ones)."""
    names = []

    def walk(obj, prefix):
        for f in getattr(obj, "__dataclass_fields__", {}).values():
            if f.metadata.get("static", False):
                continue
            value = getattr(obj, f.name)
            if isinstance(value, eqx.Module):
                walk(value, prefix + f.name + ".")
            elif isinstance(value, tuple):  # the modes of a MultiMode
                for k, item in enumerate(value):
                    walk(item, f"{prefix}{f.name}.{k}.")
            elif eqx.is_array(value):
                names.append(prefix + f.name)

    walk(model, "")
    return names


def replace_parameters(model, values: dict):
    """Return a copy of ``model`` with the named parameters replaced (no validation: used
    inside transformed code, where the values come from a bounded reparametrisation)."""
    names = list(values)
    for n in names:
        get_parameter(model, n)

    def where(m):
        out = []
        for n in names:
            obj = m
            for part in n.split("."):
                obj = obj[int(part)] if isinstance(obj, tuple) else getattr(obj, part)
            out.append(obj)
        return out

    return eqx.tree_at(where, model, [jnp.asarray(values[n], jnp.float64) for n in names])
