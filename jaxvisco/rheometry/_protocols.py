"""Rheometric protocols for any material, with total (solvent + polymer) stresses.

Conventions:

- simple shear ``v = rate * y e_x``: ``sigma_xy``, ``n1 = s_xx - s_yy``, ``n2 = s_yy - s_zz``;
- uniaxial extension ``v = rate * (-x/2, -y/2, z)``: ``eta_e = (s_zz - s_xx) / rate``;
- the total stress is ``eta_s (L + L^T) + sigma_p(A)`` (eq. sigma_OB); pressure drops out of
  every reported quantity.

All results are differentiable with respect to the material's parameters. Steady states are
found by integrating from rest until ``|dA/dt| / rate < steady_tol (1 + |A|)`` and then solved
exactly by Newton's method (optimistix, implicit-function-theorem derivatives). Where no
steady state exists (the stress grows without bound, e.g. Oldroyd-B extension at
``lam * rate >= 1/2``, or an elastic solid in shear) the result's ``steady`` flag is False and
its values are NaN.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array

from .._config import ensure_x64
from .._validate import _concrete, check
from ..materials._flowcurve import AbstractFlowCurve
from ..materials._kinematics import (
    conformation_rate,
    default_solver,
    extension_gradient,
    rest_state,
    shear_gradient,
    slip_velocity_gradient,
    solve_flow,
    stiff_solver,
)
from ..materials._material import AbstractMaterial, MultiMode

_IU = np.triu_indices(3)


def _pack(A):
    return A[..., _IU[0], _IU[1]]


def _unpack(v):
    A = jnp.zeros(v.shape[:-1] + (3, 3), v.dtype)
    A = A.at[..., _IU[0], _IU[1]].set(v)
    return A.at[..., _IU[1], _IU[0]].set(v)


def _check_model(model, protocol=None):
    ensure_x64()
    if isinstance(model, AbstractFlowCurve) and protocol is not None:
        raise TypeError(f"{type(model).__name__} is a generalised-Newtonian flow curve: it "
                        f"describes steady shear only, not {protocol}")
    if not isinstance(model, AbstractMaterial | MultiMode | AbstractFlowCurve):
        raise TypeError(f"expected a jaxvisco material, got {type(model).__name__}")


def _vec(A):
    """The upper triangles of one or several modes' A, as one vector."""
    return A[..., _IU[0], _IU[1]].reshape(-1)


def _mat(v, like):
    return _unpack(v.reshape(like.shape[:-2] + (6,)))


def _longest_time(model):
    lams = [m.lam for m in model.modes] if isinstance(model, MultiMode) else [model.lam]
    return jnp.max(jnp.stack([jnp.where(jnp.isfinite(t), t, 0.0) for t in lams]))


def _check_rates(rates, name="rates", *, positive=False):
    if isinstance(rates, jax.core.Tracer):  # validated by the caller (e.g. an Experiment)
        return rates
    r = np.atleast_1d(np.asarray(rates, dtype=np.float64))
    if r.ndim != 1 or r.size == 0:
        raise ValueError(f"{name} must be a non-empty 1D array")
    if not np.all(np.isfinite(r)) or np.any(r == 0):
        raise ValueError(f"{name} must be finite and nonzero, got {r}")
    if positive and np.any(r < 0):
        raise ValueError(f"{name} must be positive, got {r}")
    return jnp.asarray(r)


def _check_times(ts):
    if isinstance(ts, jax.core.Tracer):
        return ts
    t = np.atleast_1d(np.asarray(ts, dtype=np.float64))
    if t.ndim != 1 or t.size == 0:
        raise ValueError("ts must be a non-empty 1D array")
    if not np.all(np.isfinite(t)) or t[0] < 0 or np.any(np.diff(t) <= 0):
        raise ValueError("ts must be finite, non-negative and strictly increasing")
    return jnp.asarray(t)


def _scalar(x, name):
    """A finite scalar option (a rate, a strain); a traced one (``vmap``/``grad`` over the
    rate) passes on, checked inside the compiled code."""
    if isinstance(x, jax.core.Tracer):
        return check(name, jnp.asarray(x, jnp.float64))
    v = float(np.asarray(x, dtype=np.float64))
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _total_stress(model, A, L):
    return model.eta_s * (L + L.T) + model.stress(A)


# --------------------------------------------------------------------------- results


class SteadyShear(eqx.Module, strict=True):
    """Steady simple shear at each ``rate``: ``sigma_xy``, ``n1``, ``n2``, the viscosity
    ``eta = sigma_xy / rate``, the conformation ``A`` and whether a steady state exists."""

    rate: Array
    sigma_xy: Array
    n1: Array
    n2: Array
    eta: Array
    A: Array
    steady: Array


class StartupShear(eqx.Module, strict=True):
    """Start-up of simple shear from rest (A = I) at ``t = 0``."""

    t: Array
    sigma_xy: Array
    n1: Array
    n2: Array
    A: Array


class SAOS(eqx.Module, strict=True):
    """Small-amplitude oscillatory shear: storage and loss moduli ``G'``, ``G''``."""

    omega: Array
    g_storage: Array
    g_loss: Array


class StartupExtension(eqx.Module, strict=True):
    """Start-up of uniaxial extension from rest: transient extensional viscosity."""

    t: Array
    eta_e: Array
    A: Array


class SteadyExtension(eqx.Module, strict=True):
    """Steady uniaxial extension at each ``rate``."""

    rate: Array
    eta_e: Array
    A: Array
    steady: Array


class StepStrain(eqx.Module, strict=True):
    """Relaxation after a step shear strain at ``t = 0``; ``modulus = sigma_xy / strain``."""

    t: Array
    sigma_xy: Array
    n1: Array
    n2: Array
    modulus: Array
    A: Array


class Caber(eqx.Module, strict=True):
    """Capillary thinning of a filament: ``radius(t)``, ``strain_rate`` = ``-2 R'/R``,
    ``A(t)`` and ``t_breakup`` (``inf`` if the radius never fell below ``r_min``; after
    breakup the radius is reported as 0). ``success`` is False if the integration stopped
    early (``max_steps``); the radii it could not compute are NaN."""

    t: Array
    radius: Array
    strain_rate: Array
    A: Array
    t_breakup: Array
    success: Array


# --------------------------------------------------------------------------- steady states


def _steady_one(model, L, rate, steady_tol, rtol, atol, t_max, max_steps, solver):
    """Steady A in the flow L: integrate to a steady-state event, then Newton-polish."""
    scale = 1.0 / jnp.abs(rate)
    # The transient only supplies Newton's starting guess; derivatives come from the
    # implicit function theorem at the root, so the transient sees no tangents.
    frozen = jax.lax.stop_gradient(model)

    def rhs(t, A, args):
        return conformation_rate(frozen, A, L)

    def is_steady(t, A, args, **kwargs):
        return scale * jnp.linalg.norm(rhs(t, A, args)) < steady_tol * (1 + jnp.linalg.norm(A))

    def is_unbounded(t, A, args, **kwargs):
        n = jnp.linalg.norm(A)
        return (n > 1e12) | ~jnp.isfinite(n)

    t_end = t_max * scale + 100.0 * _longest_time(frozen)
    rest = rest_state(frozen)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        default_solver() if solver is None else solver,
        0.0,
        t_end,
        None,
        rest,
        saveat=diffrax.SaveAt(t1=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        event=diffrax.Event([is_steady, is_unbounded]),
        max_steps=max_steps,
        throw=False,
    )
    reached = sol.event_mask[0] & (sol.result == diffrax.RESULTS.event_occurred)
    eye6 = _vec(rest)

    def raw_residual(v, model):
        return scale * _vec(conformation_rate(model, _mat(v, rest), L))

    newton = optx.Newton(rtol=1e-13, atol=1e-13)
    # Stage 1, no derivatives: polish the transient's end state and decide whether it is a
    # steady state (converged, finite, SPD).
    guess = jax.lax.stop_gradient(jnp.where(reached, _vec(sol.ys[-1]), eye6))
    pre = optx.root_find(raw_residual, newton, guess, args=frozen, max_steps=64, throw=False)
    pre_A = _mat(pre.value, rest)
    good = (
        reached
        & (pre.result == optx.RESULTS.successful)
        & jnp.all(jnp.isfinite(pre.value))
        & jnp.all(jnp.linalg.eigvalsh(jnp.where(jnp.isfinite(pre_A), pre_A, 0.0)) > 0)
    )

    # Stage 2, differentiable: one Newton step from the converged root v* with the Jacobian
    # held constant, v = v* - J^{-1} r(v*, theta). Its value is v* (r(v*) = 0 to round-off)
    # and its derivative is -J^{-1} dr/dtheta: the implicit function theorem, in forward and
    # reverse mode alike. Where there is no steady state the step is skipped (zero derivative).
    v_star = jax.lax.stop_gradient(jnp.where(good, pre.value, eye6))
    J = jax.jacfwd(raw_residual)(v_star, frozen)
    J = jnp.where(good & jnp.all(jnp.isfinite(J)), J, jnp.eye(eye6.size))
    r = jnp.where(good, raw_residual(v_star, model), 0.0)
    A = _mat(v_star - jnp.linalg.solve(J, r), rest)
    ok = good
    return A, ok


@eqx.filter_jit
def _steady_many(model, Ls, rates, steady_tol, rtol, atol, t_max, max_steps, solver):
    def one(L, rate):
        A, ok = _steady_one(model, L, rate, steady_tol, rtol, atol, t_max, max_steps, solver)
        return A, ok, _total_stress(model, A, L)

    return jax.vmap(one)(Ls, rates)


def _nan_where(ok, x):
    ok = jnp.reshape(ok, ok.shape + (1,) * (x.ndim - ok.ndim))
    return jnp.where(ok, x, jnp.nan)


def steady_shear(model: AbstractMaterial, rates, *, steady_tol=1e-6, rtol=1e-9, atol=1e-11,
                 t_max=1e3, max_steps=100_000, solver=None) -> SteadyShear:
    """Steady simple shear at each shear rate.

    ``steady_tol`` is the steady-state criterion of the integration phase (the Newton polish
    then solves ``dA/dt = 0`` to 1e-13); ``t_max`` bounds that phase at
    ``t_max / rate + 100 lam``. ``solver`` is any diffrax solver (default Tsit5).
    """
    _check_model(model)
    rates = _check_rates(rates)
    if isinstance(model, AbstractFlowCurve):
        return _flow_curve_shear(model, rates)
    Ls = jax.vmap(shear_gradient)(rates)
    A, ok, s = _steady_many(model, Ls, rates, steady_tol, rtol, atol, t_max, max_steps,
                            solver)
    sxy = _nan_where(ok, s[:, 0, 1])
    return SteadyShear(
        rate=rates,
        sigma_xy=sxy,
        n1=_nan_where(ok, s[:, 0, 0] - s[:, 1, 1]),
        n2=_nan_where(ok, s[:, 1, 1] - s[:, 2, 2]),
        eta=sxy / rates,
        A=_nan_where(ok, A),
        steady=ok,
    )


@eqx.filter_jit
def _flow_curve_shear(model, rates):
    sxy = model.shear_stress(rates)
    zero = jnp.zeros_like(rates)
    return SteadyShear(rate=rates, sigma_xy=sxy, n1=zero, n2=zero, eta=sxy / rates,
                       A=jnp.full(rates.shape + (3, 3), jnp.nan),
                       steady=jnp.ones(rates.shape, bool))


def steady_extension(model: AbstractMaterial, rates, *, steady_tol=1e-6, rtol=1e-9,
                     atol=1e-11, t_max=1e3, max_steps=100_000, solver=None) -> SteadyExtension:
    """Steady uniaxial extension at each rate (see :func:`steady_shear` for the options)."""
    _check_model(model, "steady extension")
    rates = _check_rates(rates)
    Ls = jax.vmap(extension_gradient)(rates)
    A, ok, s = _steady_many(model, Ls, rates, steady_tol, rtol, atol, t_max, max_steps,
                            solver)
    return SteadyExtension(
        rate=rates,
        eta_e=_nan_where(ok, (s[:, 2, 2] - s[:, 0, 0]) / rates),
        A=_nan_where(ok, A),
        steady=ok,
    )


# --------------------------------------------------------------------------- transients


@eqx.filter_jit
def _constant_flow(model, L, ts, A0, rtol, atol, max_steps, adjoint, solver, throw):
    sol = solve_flow(model, lambda t, args: L, ts, A0=A0, t0=0.0, rtol=rtol, atol=atol,
                     max_steps=max_steps, adjoint=adjoint, solver=solver, throw=throw)
    stress = jax.vmap(lambda A: _total_stress(model, A, L))(sol.A)
    return sol.A, stress


def startup_shear(model: AbstractMaterial, rate, ts, *, rtol=1e-9, atol=1e-11,
                  max_steps=100_000, adjoint=None, solver=None, throw=True) -> StartupShear:
    """Shear at constant ``rate`` switched on at ``t = 0`` with the material at rest.
    ``adjoint=diffrax.ForwardMode()`` enables ``jax.jacfwd`` through the solve. With
    ``throw=False`` a failed solve (``max_steps``) returns non-finite values instead of
    raising (the fits use this: their compiled code then has no host callback and goes to
    the persistent compilation cache)."""
    _check_model(model, "start-up shear")
    rate = _scalar(rate, "rate")
    ts = _check_times(ts)
    L = shear_gradient(rate)
    A, s = _constant_flow(model, L, ts, rest_state(model), rtol, atol, max_steps, adjoint,
                          solver, throw)
    return StartupShear(t=ts, sigma_xy=s[:, 0, 1], n1=s[:, 0, 0] - s[:, 1, 1],
                        n2=s[:, 1, 1] - s[:, 2, 2], A=A)


def startup_extension(model: AbstractMaterial, rate, ts, *, rtol=1e-9, atol=1e-11,
                      max_steps=100_000, adjoint=None, solver=None,
                      throw=True) -> StartupExtension:
    """Uniaxial extension at constant ``rate`` switched on at ``t = 0`` from rest."""
    _check_model(model, "start-up extension")
    rate = _scalar(rate, "rate")
    if _concrete(rate) == 0:
        raise ValueError("rate must be nonzero for an extensional viscosity")
    ts = _check_times(ts)
    L = extension_gradient(rate)
    A, s = _constant_flow(model, L, ts, rest_state(model), rtol, atol, max_steps, adjoint,
                          solver, throw)
    return StartupExtension(t=ts, eta_e=(s[:, 2, 2] - s[:, 0, 0]) / rate, A=A)


def step_strain(model: AbstractMaterial, strain, ts, *, rtol=1e-9, atol=1e-11,
                max_steps=100_000, adjoint=None, solver=None, throw=True) -> StepStrain:
    """A shear strain ``strain`` applied instantaneously at ``t = 0``, then relaxation at rest.

    During the step relaxation has no time to act, so ``dA/ds = M A + A M^T`` with
    ``M = L_a`` of unit-strain shear gives ``A(0+) = expm(M) expm(M)^T`` (``F F^T`` for a = 1).
    The solvent's delta function at ``t = 0`` is not reported.
    """
    _check_model(model, "a step strain")
    strain = _scalar(strain, "strain")
    ts = _check_times(ts)
    A0 = _after_step(model, strain)
    A, s = _constant_flow(model, jnp.zeros((3, 3)), ts, A0, rtol, atol, max_steps, adjoint,
                          solver, throw)
    sxy = s[:, 0, 1]
    modulus = jnp.where(strain != 0, sxy / jnp.where(strain != 0, strain, 1.0), jnp.nan)
    return StepStrain(t=ts, sigma_xy=sxy, n1=s[:, 0, 0] - s[:, 1, 1],
                      n2=s[:, 1, 1] - s[:, 2, 2], modulus=modulus, A=A)


def _after_step(model, strain):
    """A just after an instantaneous shear strain ``strain`` (relaxation has no time to act),
    mode by mode: ``E E^T`` with ``E = expm(strain M)``, ``M`` the slip gradient of unit
    shear. Since ``M^2 = -(1 - a^2)/4 P_xy`` (``P_xy`` the projector on the shear plane),

        expm(strain M) = P_z + cos(w) P_xy + sin(w)/w strain M,   w^2 = (1 - a^2) strain^2/4,

    in closed form (``I + strain M`` for a = +-1), cheap to compile and to differentiate."""
    if isinstance(model, MultiMode):
        return jnp.stack([_after_step(m, strain) for m in model.modes])
    a = model.a
    x = (1.0 - a**2) * strain**2 / 4.0
    small = x < 1e-4  # Taylor to x^2: the next terms are below 1e-15
    w = jnp.sqrt(jnp.where(small, 1.0, x))
    c = jnp.where(small, 1.0 - x / 2.0 + x**2 / 24.0, jnp.cos(w))
    sinc = jnp.where(small, 1.0 - x / 6.0 + x**2 / 120.0, jnp.sin(w) / w)
    M = slip_velocity_gradient(shear_gradient(1.0), a)
    E = jnp.diag(jnp.array([0.0, 0.0, 1.0])) + c * jnp.diag(jnp.array([1.0, 1.0, 0.0])) \
        + sinc * strain * M
    return E @ E.T


def _saos_polymer(model, omegas):
    """The polymer part of ``G' + i G''`` (one mode)."""
    eye6 = _pack(jnp.eye(3))
    J = jax.jacfwd(lambda v: _pack(model.relaxation_rate(_unpack(v))))(eye6)
    Ds = jax.jacfwd(lambda v: _pack(model.stress(_unpack(v))))(eye6)
    b = model.a * _pack(shear_gradient(1.0) + shear_gradient(1.0).T)

    def one(w):
        Ahat = jnp.linalg.solve(1j * w * jnp.eye(6) - J, 1j * w * b)
        return (Ds @ Ahat)[1]  # the xy entry of the packed (xx, xy, xz, yy, yz, zz)

    return jax.vmap(one)(omegas)


@eqx.filter_jit
def _saos(model, omegas):
    modes = model.modes if isinstance(model, MultiMode) else (model,)
    g = sum(_saos_polymer(m, omegas) for m in modes) + 1j * omegas * model.eta_s
    return jnp.real(g), jnp.imag(g)


def saos(model: AbstractMaterial, omegas) -> SAOS:
    """Storage and loss moduli from the exact linear response about ``A = I``.

    With ``A = I + Re(A_hat e^{i w t})`` under the strain ``Re(e^{i w t})``, linearising
    ``dA/dt = L_a A + A L_a^T + f(A)/lam`` gives ``(i w - J) A_hat = i w a (e_x e_y + e_y e_x)``
    with ``J`` the Jacobian of ``f/lam`` at ``I`` (by autodiff); then
    ``G' + i G'' = (Dsigma_p(I)[A_hat])_xy + i w eta_s``.
    """
    _check_model(model, "SAOS")
    omegas = _check_rates(omegas, "omegas", positive=True)
    gs, gl = _saos(model, omegas)
    return SAOS(omega=omegas, g_storage=gs, g_loss=gl)


# --------------------------------------------------------------------------- creep


class Creep(eqx.Module, strict=True):
    """Creep: the shear stress ``stress`` is switched on at ``t = 0`` and held. ``strain``
    and ``rate`` are the shear strain and rate, ``compliance = strain / stress`` is J(t)."""

    t: Array
    strain: Array
    rate: Array
    compliance: Array
    A: Array


def _shear_stress_of(model):
    return lambda A: model.stress(A)[0, 1]


@eqx.filter_jit
def _creep(model, stress, ts, rtol, atol, max_steps, adjoint, solver, throw):
    S = _shear_stress_of(model)
    polymer_only = ~(model.eta_s > 0)

    # Without solvent the stress can only be carried elastically: an instantaneous strain
    # g0 with S(A(g0)) = stress (Newton from the linear estimate stress / G0).
    def jump_stress(g):
        return S(_after_step(model, g))

    def newton(_, g):
        value, slope = jax.value_and_grad(jump_stress)(g)
        return g - (value - stress) / slope

    g = jax.lax.fori_loop(0, 30, newton, stress / jax.grad(jump_stress)(0.0))
    g0 = jnp.where(polymer_only, g, 0.0)
    A0 = _after_step(model, g0)

    def shear_rate(A):
        # with solvent: stress = eta_s rate + S(A); without: d S(A)/dt = 0, i.e.
        # S'(A)[rate B + R] = 0 with dA/dt = rate B + R (B: per unit rate, R: relaxation)
        R = conformation_rate(model, A, jnp.zeros((3, 3)))
        B = conformation_rate(model, A, shear_gradient(1.0)) - R
        dS_R = jax.jvp(S, (A,), (R,))[1]
        dS_B = jax.jvp(S, (A,), (B,))[1]
        eta = jnp.where(polymer_only, 1.0, model.eta_s)
        return jnp.where(polymer_only, -dS_R / dS_B, (stress - S(A)) / eta)

    def rhs(t, y, args):
        A, _ = y
        r = shear_rate(A)
        return conformation_rate(model, A, shear_gradient(r)), r

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        default_solver() if solver is None else solver,
        0.0, ts[-1], None, (A0, g0),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        throw=throw,
    )
    A, strain = sol.ys
    return A, strain, jax.vmap(shear_rate)(A)


def creep(model: AbstractMaterial, stress, ts, *, rtol=1e-9, atol=1e-11, max_steps=100_000,
          adjoint=None, solver=None, throw=True) -> Creep:
    """Shear creep under the constant stress ``stress`` applied at ``t = 0`` to the material
    at rest.

    With a solvent (``eta_s > 0``) the rate follows from ``stress = eta_s gammadot + S(A)``
    (``S`` the polymer shear stress) and the strain starts at 0. Without one the stress is
    first carried by an instantaneous elastic strain ``g0`` with ``S(A(g0)) = stress`` (A
    after a step strain, see :func:`step_strain`) and then ``dS(A)/dt = 0`` fixes the rate.
    For Oldroyd-B this gives ``J(t) = t/eta0 + eta_p lam / eta0^2 (1 - exp(-t eta0 /
    (eta_s lam)))`` with ``eta_p = G lam``, ``eta0 = eta_s + eta_p``, and ``1/G + t/(G lam)``
    at ``eta_s = 0``. A small ``eta_s`` makes the problem stiff (time scale ``eta_s / G``):
    pass ``solver=diffrax.Kvaerno4()`` then.
    """
    _check_model(model, "creep")
    stress = _scalar(stress, "stress")
    if _concrete(stress) == 0:
        raise ValueError("stress must be nonzero for a creep test")
    ts = _check_times(ts)
    A, strain, rate = _creep(model, stress, ts, rtol, atol, max_steps, adjoint, solver, throw)
    return Creep(t=ts, strain=strain, rate=rate, compliance=strain / stress, A=A)


# --------------------------------------------------------------------------- LAOS


class LAOS(eqx.Module, strict=True):
    """Oscillatory shear of any amplitude from rest: ``strain = strain0 sin(omega t)``."""

    t: Array
    strain: Array
    rate: Array
    sigma_xy: Array
    n1: Array
    n2: Array
    A: Array


class LAOSHarmonics(eqx.Module, strict=True):
    """The periodic state of LAOS, over one period, and its Fourier harmonics.

    ``sigma_xy = strain0 sum_n [G'_n sin(n w t) + G''_n cos(n w t)]`` over the odd harmonics
    ``n`` (``g_storage[k]``, ``g_loss[k]`` for ``n = harmonics[k]``; ``n = 1`` gives G' and
    G'' of SAOS as ``strain0 -> 0``); ``intensity`` is ``I_n / I_1``. ``n1`` is even in time:
    ``n1_mean`` and its ``n = 2, 4, ...`` sine and cosine amplitudes ``n1_sin``, ``n1_cos``.
    ``t``, ``strain``, ``rate``, ``sigma_xy`` and ``n1`` over the last period give the
    Lissajous curves.
    """

    harmonics: Array
    g_storage: Array
    g_loss: Array
    intensity: Array
    even_harmonics: Array
    n1_mean: Array
    n1_sin: Array
    n1_cos: Array
    t: Array
    strain: Array
    rate: Array
    sigma_xy: Array
    n1: Array


def _oscillation(strain0, omega):
    return lambda t, args: shear_gradient(strain0 * omega * jnp.cos(omega * t))


@eqx.filter_jit
def _laos(model, strain0, omega, ts, rtol, atol, max_steps, adjoint, solver, throw):
    flow = _oscillation(strain0, omega)
    sol = solve_flow(model, flow, ts, t0=0.0, rtol=rtol, atol=atol, max_steps=max_steps,
                     adjoint=adjoint, solver=solver, throw=throw)
    stress = jax.vmap(lambda A, t: _total_stress(model, A, flow(t, None)))(sol.A, ts)
    return sol.A, stress


def laos(model: AbstractMaterial, strain, omega, ts, *, rtol=1e-9, atol=1e-11,
         max_steps=100_000, adjoint=None, solver=None, throw=True) -> LAOS:
    """Large-amplitude oscillatory shear started from rest at ``t = 0``: the shear strain is
    ``strain sin(omega t)``, the rate ``strain omega cos(omega t)``; stresses at ``ts``."""
    _check_model(model, "LAOS")
    strain, omega = _scalar(strain, "strain"), _scalar(omega, "omega")
    if _concrete(strain) == 0:
        raise ValueError("the strain amplitude must be nonzero")
    if _concrete(omega) is not None and not _concrete(omega) > 0:
        raise ValueError("omega must be positive")
    ts = _check_times(ts)
    A, s = _laos(model, strain, omega, ts, rtol, atol, max_steps, adjoint, solver, throw)
    return LAOS(t=ts, strain=strain * jnp.sin(omega * ts),
                rate=strain * omega * jnp.cos(omega * ts), sigma_xy=s[:, 0, 1],
                n1=s[:, 0, 0] - s[:, 1, 1], n2=s[:, 1, 1] - s[:, 2, 2], A=A)


def laos_harmonics(model: AbstractMaterial, strain, omega, *, cycles=None, points=256,
                   n_harmonics=5, rtol=1e-10, atol=1e-12, max_steps=1_000_000,
                   solver=None) -> LAOSHarmonics:
    """The periodic LAOS state and its harmonics (see :class:`LAOSHarmonics`).

    The oscillation runs from rest for ``cycles`` periods (default: enough for the longest
    relaxation time to decay by 20 e-foldings, ``exp(-20) = 2e-9``; one for an elastic
    solid) and the last one is sampled at ``points`` equispaced times for the FFT;
    ``n_harmonics`` odd (and as many even) harmonics are reported.
    """
    _check_model(model, "LAOS")
    omega_v = float(_scalar(omega, "omega"))
    if not omega_v > 0:
        raise ValueError("omega must be positive")
    period = 2 * np.pi / omega_v
    if cycles is None:
        lam = float(_longest_time(model))
        cycles = max(2, int(np.ceil(20 * lam / period)) + 1)
    if points < 4 * n_harmonics + 2:
        raise ValueError(f"points must be at least {4 * n_harmonics + 2} for {n_harmonics} "
                         f"odd harmonics")
    t_last = (cycles - 1) * period + period * np.arange(points) / points
    r = laos(model, strain, omega_v, t_last, rtol=rtol, atol=atol, max_steps=max_steps,
             solver=solver)
    c = jnp.fft.rfft(r.sigma_xy) * 2.0 / points  # sigma = sum Re(c_n e^{i n w t'})
    phase = jnp.exp(1j * jnp.arange(c.size) * omega_v * t_last[0])  # t' = t - t_last[0]
    c = c / phase
    odd = np.arange(1, 2 * n_harmonics, 2)
    # Re(c e^{i n w t}) = Re(c) cos - Im(c) sin
    g_storage, g_loss = -jnp.imag(c[odd]) / strain, jnp.real(c[odd]) / strain
    d = jnp.fft.rfft(r.n1) * 2.0 / points / phase
    even = np.arange(2, 2 * n_harmonics + 1, 2)
    return LAOSHarmonics(
        harmonics=jnp.asarray(odd), g_storage=g_storage, g_loss=g_loss,
        intensity=jnp.abs(c[odd]) / jnp.abs(c[1]), even_harmonics=jnp.asarray(even),
        n1_mean=jnp.real(d[0]) / 2.0, n1_sin=-jnp.imag(d[even]), n1_cos=jnp.real(d[even]),
        t=r.t, strain=r.strain, rate=r.rate, sigma_xy=r.sigma_xy, n1=r.n1)


# --------------------------------------------------------------------------- CaBER


@eqx.filter_jit
def _caber(model, ts, gamma, R0, capillary_factor, r_min, rtol, atol, max_steps, adjoint,
           solver):
    def strain_rate(logR, A):
        s = model.stress(A)
        tension = capillary_factor * gamma * jnp.exp(-logR)
        return (tension - (s[2, 2] - s[0, 0])) / (3.0 * model.eta_s)

    def rhs(t, y, args):
        logR, A = y
        e = strain_rate(logR, A)
        return -0.5 * e, conformation_rate(model, A, extension_gradient(e))

    def thin(t, y, args, **kwargs):  # crosses zero at breakup; located by root finding
        return y[0] - jnp.log(r_min)

    def blown(t, y, args, **kwargs):
        return ~jnp.all(jnp.isfinite(y[1]))

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        stiff_solver() if solver is None else solver,
        0.0,
        ts[-1],
        None,
        (jnp.log(R0), rest_state(model)),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        event=diffrax.Event([thin, blown], root_finder=optx.Newton(rtol=1e-12, atol=1e-12)),
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        throw=False,
    )
    logR, A = sol.ys[0]
    # diffrax fills the save slots after the solve stopped with inf: after breakup the
    # radius is 0; after a failed solve (max_steps) nothing is known, so NaN.
    hit = sol.result == diffrax.RESULTS.event_occurred
    success = hit | (sol.result == diffrax.RESULTS.successful)
    after = ~jnp.isfinite(logR)
    safe_logR = jnp.where(after, 0.0, logR)
    gone = after.reshape(after.shape + (1,) * (A.ndim - 1))
    safe_A = jnp.where(gone, rest_state(model), A)
    radius = jnp.where(after, jnp.where(hit, 0.0, jnp.nan), jnp.exp(safe_logR))
    rate = jnp.where(after, jnp.nan, jax.vmap(strain_rate)(safe_logR, safe_A))
    A = jnp.where(gone, jnp.nan, A)
    t_break = jnp.where(hit, sol.ts[1][-1], jnp.inf)
    return radius, rate, A, t_break, success


def caber(model: AbstractMaterial, ts, *, gamma=1.0, R0=1.0, capillary_factor=1.0,
          r_min=1e-3, rtol=1e-9, atol=1e-9, max_steps=100_000, adjoint=None,
          solver=None) -> Caber:
    """Capillary thinning (0D CaBER) of a filament of radius ``R(t)``.

    The filament is in uniaxial extension at ``epsdot = -2 R'/R`` set by the force balance

        capillary_factor * gamma / R = 3 eta_s epsdot + (s_zz - s_rr)_p,

    i.e. the capillary pressure of a cylinder ``gamma/R`` (``capillary_factor = 1``, the
    default) balances the viscous and polymer tensile stresses. Slender-filament analyses
    replace the factor 1 by ``2X - 1`` (Entov-Hinch, X = 0.7127); pass it as
    ``capillary_factor``. For Oldroyd-B the late elasto-capillary regime thins as
    ``exp(-t / (3 lam))``. A Newtonian filament thins linearly, ``R' = -gamma / (6 eta_s)``,
    and breaks at ``R < r_min * R0``. Requires ``eta_s > 0`` (with ``eta_s = 0`` the balance is
    algebraic and the initial state A = I cannot satisfy it).

    The problem stiffens as the filament thins (the force balance couples ``A_zz ~ 1/R`` to
    the strain rate at a rate ~ 1/(eta_s R)), so an explicit solver runs out of steps and the
    default here is the implicit Kvaerno4. Its stage iterations stall when ``atol`` is far
    below the round-off of ``A_zz`` (seen at atol 1e-10 and 1e-11), hence ``atol = 1e-9``.

    Range: with these defaults an Oldroyd-B filament (G = 1, lam = 1, eta_s = 0.1) is resolved
    down to R ~ 1e-5 R0 and a Newtonian one to ``r_min = 1e-4``; below that the step count
    explodes and the run stops with ``success = False`` (radii NaN), never with wrong data.
    """
    _check_model(model, "CaBER")
    eta_s = _concrete(model.eta_s)
    if eta_s is not None and not eta_s > 0:
        raise ValueError("caber needs a solvent viscosity eta_s > 0 (the force balance "
                         "gamma/R = 3 eta_s epsdot + (s_zz - s_rr)_p is an ODE only then)")
    ts = _check_times(ts)
    gamma = _scalar(gamma, "gamma")
    R0 = _scalar(R0, "R0")
    if gamma <= 0 or R0 <= 0:
        raise ValueError("gamma and R0 must be positive")
    if not 0 < r_min < 1:
        raise ValueError("r_min must be in (0, 1) (a fraction of R0)")
    radius, rate, A, t_break, success = _caber(model, ts, gamma, R0, capillary_factor,
                                               r_min * R0, rtol, atol, max_steps, adjoint,
                                               solver)
    return Caber(t=ts, radius=radius, strain_rate=rate, A=A, t_breakup=t_break,
                 success=success)
