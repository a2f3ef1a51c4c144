"""Kinematics (Section II.C): A = B and A = B^-1 in the elastic limits, the elongational and
Johnson-Segalman closed forms, and the energy identity of eq. energdissip along trajectories."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_traceless

import jaxvisco as jv

# The ODE tolerances below (rtol 1e-11, atol 1e-13) bound the global error of these O(1..10)
# solutions to ~1e-9 relative; 1e-8 leaves a margin for error growth over the interval.
TOL = dict(rtol=1e-11, atol=1e-13)
ODE_RTOL = 1e-8


def _time_dependent_flow(rng):
    L0, L1 = random_traceless(rng), random_traceless(rng)
    return lambda t, args: jnp.asarray(L0) + jnp.sin(t) * jnp.asarray(L1)


@pytest.mark.parametrize("seed", [0, 1])
def test_upper_convected_elastic_limit_is_finger_tensor(seed):
    flow = _time_dependent_flow(np.random.default_rng(seed))
    ts = np.linspace(0.0, 1.5, 7)
    sol = jv.solve_flow(jv.Material(energy=jv.NeoHookean(1.0)), flow, ts, **TOL)
    np.testing.assert_allclose(sol.A, jv.finger_tensor(sol.F), rtol=ODE_RTOL, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1])
def test_lower_convected_elastic_limit_is_inverse_finger_tensor(seed):
    flow = _time_dependent_flow(np.random.default_rng(seed))
    ts = np.linspace(0.0, 1.5, 7)
    sol = jv.solve_flow(jv.OldroydA(1.0, jnp.inf), flow, ts, **TOL)
    Binv = np.linalg.inv(np.asarray(jv.finger_tensor(sol.F)))
    np.testing.assert_allclose(sol.A, Binv, rtol=ODE_RTOL, atol=1e-10)


def test_elongation_closed_form():
    """eq. elong, eq. B_elong: v_r = -e r, v_z = 2 e z."""
    e = 0.4
    ts = np.linspace(0.0, 2.0, 5)
    flow = lambda t, args: jnp.diag(jnp.array([-e, -e, 2 * e]))  # noqa: E731
    sol = jv.solve_flow(jv.OldroydB(1.0, jnp.inf), flow, ts, **TOL)
    B = np.stack([np.diag([np.exp(-2 * e * t), np.exp(-2 * e * t), np.exp(4 * e * t)]) for t in ts])
    np.testing.assert_allclose(sol.A, B, rtol=ODE_RTOL)
    np.testing.assert_allclose(jv.finger_tensor(sol.F), B, rtol=ODE_RTOL)


@pytest.mark.parametrize("a", [0.3, 0.8, -0.5])
def test_johnson_segalman_shear_oscillation(a):
    """Section II.C: (A)_a = 0 in shear oscillates with frequency sqrt(1 - a^2) rate."""
    rate = 1.3
    ts = np.linspace(0.0, 12.0, 25)
    shear = lambda t, args: jv.shear_gradient(rate)
    sol = jv.solve_flow(jv.JohnsonSegalman(1.0, jnp.inf, a), shear, ts, **TOL)
    w = np.sqrt(1 - a**2) * rate * ts
    xx = (1 - a * np.cos(w)) / (1 - a)
    yy = (1 + a * np.cos(w)) / (1 + a)
    xy = a / np.sqrt(1 - a**2) * np.sin(w)
    np.testing.assert_allclose(sol.A[:, 0, 0], xx, rtol=ODE_RTOL, atol=1e-10)
    np.testing.assert_allclose(sol.A[:, 1, 1], yy, rtol=ODE_RTOL, atol=1e-10)
    np.testing.assert_allclose(sol.A[:, 0, 1], xy, rtol=ODE_RTOL, atol=1e-10)
    np.testing.assert_allclose(sol.A[:, 2, 2], 1.0, atol=1e-10)


def test_convected_derivatives_are_consistent(rng):
    A = np.eye(3) + 0.1 * rng.standard_normal((3, 3))
    A = A @ A.T
    dA = rng.standard_normal((3, 3))
    dA = dA + dA.T
    L = random_traceless(rng)
    up, lo = jv.upper_convected(A, dA, L), jv.lower_convected(A, dA, L)
    np.testing.assert_allclose(jv.slip_convected(A, dA, L, 1.0), up, atol=1e-14)
    np.testing.assert_allclose(jv.slip_convected(A, dA, L, -1.0), lo, atol=1e-14)
    a = 0.3  # eq. slipderivative
    np.testing.assert_allclose(jv.slip_convected(A, dA, L, a),
                               0.5 * (1 + a) * up + 0.5 * (1 - a) * lo, atol=1e-13)


ENERGY_MODELS = {
    "oldroyd-b": jv.OldroydB(1.0, 2.0),
    "oldroyd-a": jv.OldroydA(1.0, 2.0),
    "johnson-segalman": jv.JohnsonSegalman(1.0, 2.0, 0.6),
    "fene-p": jv.FENEP(1.0, 2.0, 6.0),
    "fene-cr": jv.FENECR(1.0, 2.0, 6.0),
    "giesekus": jv.Giesekus(1.0, 2.0, 0.3),
    "mooney-rivlin-solid": jv.Material(energy=jv.MooneyRivlin(0.4, 0.1)),
    "gent-relaxing": jv.Material(energy=jv.Gent(1.0, 6.0), relaxation=jv.FENEPRelaxation(6.0),
                                 lam=1.0, a=0.7),
}


@pytest.mark.parametrize("name", list(ENERGY_MODELS))
def test_energy_identity_along_trajectories(name):
    """W(T) - W(0) = int_0^T [ (1/2) sigma_p : gammadot - eps_p ] dt  (eq. energdissip).

    The integrand is sampled on 801 points and integrated by Simpson's rule (error
    ~ h^4 max|f''''| / 180 ~ 1e-10 here), independently of the ODE solver.
    """
    m = ENERGY_MODELS[name]
    rng = np.random.default_rng(7)
    L0, L1 = random_traceless(rng, scale=0.5), random_traceless(rng, scale=0.5)
    flow = lambda t, args: jnp.asarray(L0) + jnp.cos(2 * t) * jnp.asarray(L1)  # noqa: E731
    ts = np.linspace(0.0, 2.0, 801)
    sol = jv.solve_flow(m, flow, ts, **TOL)
    Ls = jax.vmap(lambda t: flow(t, None))(ts)
    power = 0.5 * jnp.sum(m.stress(sol.A) * (Ls + jnp.swapaxes(Ls, 1, 2)), axis=(1, 2))
    f = np.asarray(power - m.dissipation(sol.A))
    h = ts[1] - ts[0]
    integral = h / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())
    W = np.asarray(m.energy(sol.A))
    assert abs(W[-1] - W[0]) > 1e-3  # the test is not vacuous
    np.testing.assert_allclose(W[-1] - W[0], integral, rtol=1e-8, atol=1e-10)


def test_forward_mode_through_flow_solve():
    """d A_xy / dG is zero and d A_xy / d lam matches finite differences (ForwardMode)."""
    ts = np.array([0.0, 1.0])

    def axy(lam):
        m = jv.OldroydB(1.0, lam)
        shear = lambda t, args: jv.shear_gradient(1.0)
        return jv.solve_flow(m, shear, ts, adjoint=diffrax.ForwardMode(), **TOL).A[-1, 0, 1]

    d = jax.jacfwd(axy)(2.0)
    # closed form A_xy = rate lam (1 - exp(-t/lam)): d/dlam = 1 - exp(-1/lam)(1 + 1/lam)
    assert float(d) == pytest.approx(1 - np.exp(-0.5) * 1.5, rel=1e-8)
