"""Rheometry against closed forms: Oldroyd-B/UCM in every protocol, Giesekus, Johnson-Segalman
and FENE-P steady shear, FENE-P limits, SAOS against a time-domain experiment, CaBER."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference
from scipy.optimize import brentq

import jaxvisco as jv
from jaxvisco import rheometry as rh

# Transient solves run at rtol 1e-9 (defaults): global errors ~1e-8 relative. Steady states
# are Newton-solved to 1e-13, so they meet closed forms to ~1e-11.
TRANSIENT_RTOL = 1e-7
STEADY_RTOL = 1e-10

G, LAM, ETA_S = 1.3, 0.8, 0.2
OB = jv.OldroydB(G, LAM, eta_s=ETA_S)


def test_oldroyd_b_steady_shear():
    rates = np.geomspace(0.01, 100, 9)
    r = rh.steady_shear(OB, rates)
    assert np.all(r.steady)
    np.testing.assert_allclose(r.sigma_xy, (ETA_S + G * LAM) * rates, rtol=STEADY_RTOL)
    np.testing.assert_allclose(r.n1, 2 * G * LAM**2 * rates**2, rtol=STEADY_RTOL)
    np.testing.assert_allclose(r.n2, 0.0, atol=1e-9 * G * LAM**2 * rates.max() ** 2)


def test_ucm_is_oldroyd_b_without_solvent():
    r = rh.steady_shear(jv.UCM(G, LAM), [1.0])
    np.testing.assert_allclose(r.sigma_xy, G * LAM, rtol=STEADY_RTOL)


def test_oldroyd_b_startup_shear():
    rate = 2.0
    ts = np.linspace(0, 5, 26)
    r = rh.startup_shear(OB, rate, ts)
    e = np.exp(-ts / LAM)
    np.testing.assert_allclose(r.sigma_xy, ETA_S * rate + G * LAM * rate * (1 - e),
                               rtol=TRANSIENT_RTOL)
    np.testing.assert_allclose(r.n1[1:], (2 * G * LAM**2 * rate**2 * (1 - e * (1 + ts / LAM)))[1:],
                               rtol=TRANSIENT_RTOL)


def test_oldroyd_b_saos():
    w = np.geomspace(0.01, 100, 11)
    r = rh.saos(OB, w)
    wl = w * LAM
    np.testing.assert_allclose(r.g_storage, G * wl**2 / (1 + wl**2), rtol=1e-12)
    np.testing.assert_allclose(r.g_loss, G * wl / (1 + wl**2) + ETA_S * w, rtol=1e-12)


@pytest.mark.slow
def test_oldroyd_b_extension_startup_and_steady():
    ts = np.linspace(0, 4, 21)
    for rate in (0.3, 1.0):  # Wi = 0.24 (bounded) and 0.8 (unbounded)
        r = rh.startup_extension(OB, rate, ts)
        wi = LAM * rate
        Azz = (1 - 2 * wi * np.exp((2 * rate - 1 / LAM) * ts)) / (1 - 2 * wi)
        Axx = (1 + wi * np.exp(-(rate + 1 / LAM) * ts)) / (1 + wi)
        np.testing.assert_allclose(r.eta_e, 3 * ETA_S + G * (Azz - Axx) / rate, rtol=TRANSIENT_RTOL)
    rates = np.array([0.1, 0.3, 0.6, 0.7, 2.0])  # Wi = 0.08, 0.24, 0.48 | 0.56, 1.6
    s = rh.steady_extension(OB, rates)
    wi = LAM * rates
    exists = wi < 0.5
    np.testing.assert_array_equal(np.asarray(s.steady), exists)
    np.testing.assert_allclose(np.asarray(s.eta_e)[exists],
                               (3 * ETA_S + 3 * G * LAM / ((1 - 2 * wi) * (1 + wi)))[exists],
                               rtol=STEADY_RTOL)
    assert np.all(np.isnan(np.asarray(s.eta_e)[~exists]))


def test_oldroyd_b_step_strain():
    ts = np.linspace(0, 3, 13)
    g0 = 0.7
    r = rh.step_strain(OB, g0, ts)
    np.testing.assert_allclose(r.sigma_xy, G * g0 * np.exp(-ts / LAM), rtol=TRANSIENT_RTOL)
    np.testing.assert_allclose(r.n1, G * g0**2 * np.exp(-ts / LAM), rtol=TRANSIENT_RTOL)
    np.testing.assert_allclose(r.modulus, G * np.exp(-ts / LAM), rtol=TRANSIENT_RTOL)


@pytest.mark.slow
def test_oldroyd_b_caber_decays_at_one_over_three_lambda():
    """Elasto-capillary thinning R ~ exp(-t / (3 lam)). The solvent correction to the rate
    decays like R, so fitting ln R over t in [60, 80] (R ~ 1e-5) gives 1/(3 lam) to 1e-4."""
    lam = 3.0
    m = jv.OldroydB(0.05, lam, eta_s=0.1)
    ts = np.linspace(60.0, 80.0, 21)
    r = rh.caber(m, np.concatenate([[0.0], ts]), r_min=1e-12)
    assert bool(r.success) and np.isinf(float(r.t_breakup))
    slope = np.polyfit(ts, np.log(np.asarray(r.radius)[1:]), 1)[0]
    assert -slope * 3 * lam == pytest.approx(1.0, rel=1e-4)


@pytest.mark.slow
def test_newtonian_caber_breaks_up_linearly():
    eta = 0.5
    ts = np.linspace(0, 4, 9)
    r = rh.caber(jv.Newtonian(eta), ts, gamma=2.0, R0=1.5, r_min=1e-3)
    t_b = 6 * eta * 1.5 / 2.0 * (1 - 1e-3)  # R = R0 - gamma t / (6 eta) down to r_min R0
    assert float(r.t_breakup) == pytest.approx(t_b, rel=1e-6)
    before = ts < t_b
    np.testing.assert_allclose(np.asarray(r.radius)[before], 1.5 - 2.0 * ts[before] / (6 * eta),
                               rtol=1e-7)
    assert np.all(np.asarray(r.radius)[~before] == 0.0)


def _js_steady(a, G, lam, rate):
    wi = lam * rate
    d = 1 + (1 - a**2) * wi**2
    return a**2 * G * wi / d, 2 * a**2 * G * wi**2 / d, -a**2 * (1 - a) * G * wi**2 / d


@pytest.mark.parametrize("a", [1.0, 0.6, -1.0])
def test_johnson_segalman_steady_shear(a):
    """Closed form from (A)_a = -(A - I)/lam in shear; a = -1 is Oldroyd-A (N2 = -N1)."""
    rates = np.geomspace(0.05, 20, 7)
    m = jv.JohnsonSegalman(G, LAM, a) if a != -1.0 else jv.OldroydA(G, LAM)
    r = rh.steady_shear(m, rates)
    sxy, n1, n2 = _js_steady(a, G, LAM, rates)
    np.testing.assert_allclose(r.sigma_xy, sxy / LAM * LAM, rtol=STEADY_RTOL)
    np.testing.assert_allclose(r.n1, n1, rtol=STEADY_RTOL)
    np.testing.assert_allclose(r.n2, n2, rtol=STEADY_RTOL, atol=1e-12)


def test_johnson_segalman_zero_shear_viscosity_is_a2_G_lam():
    r = rh.saos(jv.JohnsonSegalman(G, LAM, 0.5), [1e-6])
    assert float(r.g_loss[0]) / 1e-6 == pytest.approx(0.25 * G * LAM, rel=1e-9)


def _giesekus_viscosity(alpha, wi):
    """Bird, Armstrong & Hassager's closed form for the Giesekus shear viscosity / eta_p."""
    chi2 = (np.sqrt(1 + 16 * alpha * (1 - alpha) * wi**2) - 1) / (8 * alpha * (1 - alpha) * wi**2)
    chi = np.sqrt(chi2)
    f = (1 - chi) / (1 + (1 - 2 * alpha) * chi)
    return (1 - f) ** 2 / (1 + (1 - 2 * alpha) * f)


def _giesekus_tau_residual(alpha, G, lam, rate, tau):
    """Residual of eq. Giesekus written on tau (an independent path from A):
    tau + lam tau_upper + alpha lam / eta_p tau.tau - eta_p gammadot, in steady shear."""
    eta_p = G * lam
    L = np.zeros((3, 3))
    L[0, 1] = rate
    upper = -L @ tau - tau @ L.T
    return tau + lam * upper + alpha * lam / eta_p * tau @ tau - eta_p * (L + L.T)


@pytest.mark.parametrize("alpha", [0.1, 0.5, 0.9])
def test_giesekus_steady_shear(alpha):
    rates = np.geomspace(0.1, 50, 6)
    r = rh.steady_shear(jv.Giesekus(G, LAM, alpha, eta_s=ETA_S), rates)
    eta = ETA_S + G * LAM * _giesekus_viscosity(alpha, LAM * rates)
    np.testing.assert_allclose(r.eta, eta, rtol=1e-9)
    for i, rate in enumerate(rates):
        tau = np.asarray(r.A[i] - np.eye(3)) * G
        res = _giesekus_tau_residual(alpha, G, LAM, rate, tau)
        assert np.max(np.abs(res)) < 1e-11 * (1 + np.max(np.abs(tau)))


def test_fene_p_steady_shear_closed_form():
    """Steady shear: A_yy = A_zz = 1/f, A_xy = Wi/f^2 and f^2 (f - 1) = 2 Wi^2 / L^2."""
    Lext = 5.0
    rates = np.geomspace(0.1, 30, 6)
    r = rh.steady_shear(jv.FENEP(G, LAM, Lext), rates)
    for i, wi in enumerate(LAM * rates):
        f = brentq(lambda f: f**2 * (f - 1) - 2 * wi**2 / Lext**2, 1.0, 1e3, xtol=1e-15)
        assert float(r.sigma_xy[i]) == pytest.approx(G * wi / f, rel=STEADY_RTOL)
        assert float(r.n1[i]) == pytest.approx(2 * G * wi**2 / f**2, rel=STEADY_RTOL)


def test_fene_p_steady_extension_is_bounded():
    """Past the coil-stretch transition (Wi >= 1/2) FENE-P keeps a steady state: with
    A_zz = 1/(f - 2 Wi), A_xx = 1/(f + Wi), f (L^2 - I1) = L^2 - 3."""
    Lext = 6.0
    rates = np.array([0.2, 1.0, 5.0]) / LAM
    s = rh.steady_extension(jv.FENEP(G, LAM, Lext), rates)
    assert np.all(s.steady)
    for i, wi in enumerate(LAM * rates):
        def g(f):
            return f * (Lext**2 - 1 / (f - 2 * wi) - 2 / (f + wi)) - (Lext**2 - 3)
        f = brentq(g, 2 * wi + 1e-12, 1e4, xtol=1e-15)
        eta = G * f * (1 / (f - 2 * wi) - 1 / (f + wi)) / rates[i]
        assert float(s.eta_e[i]) == pytest.approx(eta, rel=STEADY_RTOL)


def test_fene_p_tends_to_oldroyd_b_for_large_L():
    """sigma_xy = G Wi / f with f - 1 = 2 Wi^2 / L^2 + O(L^-4): the relative gap to
    Oldroyd-B is 2 Wi^2 / L^2 to leading order (next order ~ (Wi/L)^2 relative)."""
    Lext = 1e3
    rates = np.array([0.1, 1.0, 10.0])
    r = rh.steady_shear(jv.FENEP(G, LAM, Lext), rates)
    gap = 1 - np.asarray(r.sigma_xy) / (G * LAM * rates)
    np.testing.assert_allclose(gap, 2 * (LAM * rates) ** 2 / Lext**2, rtol=1e-3)


def test_saos_matches_time_domain_oscillation():
    """G', G'' from the linearisation equal a simulated small-amplitude oscillation,
    projected on sin and cos over whole periods after the transient (nonlinear error O(g0^2))."""
    m = jv.JohnsonSegalman(G, LAM, 0.7, eta_s=ETA_S)
    w, g0 = 1.7, 1e-4
    period = 2 * np.pi / w
    ts = np.linspace(20 * period, 22 * period, 801)
    flow = lambda t, args: jv.shear_gradient(g0 * w * jnp.cos(w * t))  # noqa: E731
    sol = jv.solve_flow(m, flow, ts, t0=0.0, rtol=1e-12, atol=1e-16)
    sxy = np.asarray(m.stress(sol.A)[:, 0, 1]) + ETA_S * g0 * w * np.cos(w * ts)
    h = ts[1] - ts[0]
    wts = np.full(ts.size, h)
    wts[0] = wts[-1] = h / 2
    gs = 2 / (2 * period) * np.sum(wts * sxy * np.sin(w * ts)) / g0
    gl = 2 / (2 * period) * np.sum(wts * sxy * np.cos(w * ts)) / g0
    lin = rh.saos(m, [w])
    assert gs == pytest.approx(float(lin.g_storage[0]), rel=1e-5)
    assert gl == pytest.approx(float(lin.g_loss[0]), rel=1e-5)


@pytest.mark.slow
def test_gradients_match_finite_differences():
    rates = jnp.array([0.5, 5.0])

    def steady(p):
        return jnp.sum(rh.steady_shear(jv.Giesekus(p[0], p[1], p[2], eta_s=0.1), rates).n1)

    def startup(p):
        return rh.startup_shear(jv.Giesekus(p[0], p[1], p[2], eta_s=0.1), 1.0, [0.0, 2.0],
                                rtol=1e-12, atol=1e-14).sigma_xy[-1]

    p0 = np.array([1.2, 0.9, 0.3])
    for f in (steady, startup):
        g = np.asarray(jax.grad(f)(jnp.asarray(p0)))
        for i in range(3):
            e = np.zeros(3)
            e[i] = 1.0
            fd = central_difference(lambda s, e=e: float(f(jnp.asarray(p0 + s * e))), 0.0, 1e-5)
            assert g[i] == pytest.approx(fd, rel=1e-6)


def test_forward_mode_steady_state():
    jac = jax.jacfwd(lambda G: rh.steady_shear(jv.OldroydB(G, LAM), [1.0, 3.0]).n1)(G)
    np.testing.assert_allclose(jac, 2 * LAM**2 * np.array([1.0, 9.0]), rtol=1e-10)


def test_elastic_solid_has_no_steady_shear():
    r = rh.steady_shear(jv.Material(energy=jv.NeoHookean(1.0)), [1.0])
    assert not bool(r.steady[0]) and np.isnan(float(r.sigma_xy[0]))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: rh.steady_shear(OB, [0.0, 1.0]), "nonzero"),
        (lambda: rh.startup_shear(OB, 1.0, [0.0, 2.0, 1.0]), "increasing"),
        (lambda: rh.startup_shear(OB, 1.0, [-1.0, 2.0]), "non-negative"),
        (lambda: rh.caber(jv.OldroydB(1.0, 1.0), [0.0, 1.0]), "eta_s"),
        (lambda: rh.saos(OB, [-1.0]), "positive"),
        (lambda: rh.steady_shear("oldroyd", [1.0]), "material"),
    ],
)
def test_bad_input_raises(call, match):
    with pytest.raises((ValueError, TypeError), match=match):
        call()


def test_stiff_relaxation_with_explicit_and_implicit_solvers():
    """lam = 1e-4 against a unit-time experiment: Kvaerno4 (default) solves it; both solvers
    agree with the closed form."""
    m = jv.OldroydB(1.0, 1e-4)
    ts = np.linspace(0, 1, 5)
    for solver in (None, diffrax.Tsit5()):
        r = rh.startup_shear(m, 1.0, ts, solver=solver)
        np.testing.assert_allclose(r.sigma_xy, 1e-4 * (1 - np.exp(-ts / 1e-4)), rtol=1e-6)


def test_new_parameter_values_do_not_recompile(monkeypatch):
    import jaxvisco.rheometry._protocols as rmod

    calls = []
    original = rmod._total_stress
    monkeypatch.setattr(rmod, "_total_stress", lambda *a: calls.append(1) or original(*a))
    ts = np.linspace(0, 1, 17)  # a size no other test uses, so the first call must trace
    rh.startup_shear(jv.Giesekus(1.0, 1.0, 0.2, eta_s=0.1), 1.0, ts)
    first = len(calls)
    rh.startup_shear(jv.Giesekus(2.0, 0.3, 0.6, eta_s=0.0), 1.0, ts)
    assert first > 0 and len(calls) == first


def test_protocols_vmap_over_the_rate():
    """``vmap`` over the rate or strain of a start-up or step test equals the loop."""
    m = jv.Giesekus(1.0, 1.0, 0.3, 0.1)
    ts = jnp.linspace(0.0, 3.0, 7)
    for fn, v, field in ((rh.startup_shear, 1.0, "n1"), (rh.startup_extension, 0.3, "eta_e"),
                         (rh.step_strain, 0.5, "modulus")):
        batched = jax.vmap(lambda r, fn=fn, field=field: getattr(fn(m, r, ts), field))(
            jnp.array([v, 2 * v]))
        looped = np.stack([getattr(fn(m, r, ts), field) for r in (v, 2 * v)])
        np.testing.assert_allclose(batched, looped, rtol=1e-12, atol=1e-14)


# --------------------------------------------------------------------------- new models


def test_ptt_steady_shear_closed_form():
    """xi = 0 steady shear: A_yy = 1, A_xy = Wi / Y, I1 - 3 = 2 (Wi / Y)^2, so the linear PTT
    has Y^3 - Y^2 - 2 eps Wi^2 = 0 (one real root > 1) and sigma_xy = G Wi / Y."""
    Gp, lam, eps = 1.5, 2.0, 0.25
    rates = np.array([0.1, 1.0, 10.0])
    r = rh.steady_shear(jv.PTT(Gp, lam, eps, kind="linear"), rates)
    for rate, sxy in zip(rates, np.asarray(r.sigma_xy)):
        wi = lam * rate
        Y = brentq(lambda y: y**3 - y**2 - 2 * eps * wi**2, 1.0, 10.0 + wi, xtol=1e-15)
        assert sxy == pytest.approx(Gp * wi / Y, rel=STEADY_RTOL)
    # epsilon = 0 is Oldroyd-B
    r0 = rh.steady_shear(jv.PTT(Gp, lam, 0.0), rates)
    np.testing.assert_allclose(r0.sigma_xy, Gp * lam * rates, rtol=STEADY_RTOL)


def test_rolie_poly_linear_response_is_maxwell():
    """The stretch term is isotropic to first order about A = I (1 - sqrt(3/I1) ~ (I1-3)/6),
    so SAOS of Rolie-Poly is that of a Maxwell mode (G, tau_d) for any tau_R, beta."""
    w = np.geomspace(0.01, 100, 9)
    rp = rh.saos(jv.RoliePoly(1.3, 0.8, 0.05, beta=0.7), w)
    ob = rh.saos(jv.OldroydB(1.3, 0.8), w)
    np.testing.assert_allclose(rp.g_storage, ob.g_storage, rtol=1e-12)
    np.testing.assert_allclose(rp.g_loss, ob.g_loss, rtol=1e-12)
    # steady shear thins below the zero-shear viscosity G tau_d = 10 as Wi_d = tau_d rate
    # grows (steady states at Wi_d < 0.1 are not found: see RoliePoly)
    eta = np.asarray(rh.steady_shear(jv.RoliePoly(1.0, 10.0, 0.5, beta=0.5),
                                     [0.01, 1.0, 10.0]).eta)
    assert eta[2] < eta[1] < eta[0] < 10.0 and eta[0] > 9.5


# --------------------------------------------------------------------------- creep


@pytest.mark.parametrize("eta_s", [0.0, 0.3])
def test_oldroyd_b_creep_compliance(eta_s):
    """Oldroyd-B shear is linear (A_yy = 1), so its creep compliance is Jeffreys':
    J = t/eta0 + eta_p lam/eta0^2 (1 - exp(-t eta0/(eta_s lam))), and 1/G + t/(G lam) at
    eta_s = 0, whatever the stress."""
    Gp, lam, stress = 2.0, 1.5, 0.7
    ts = np.linspace(0.0, 5.0, 11)
    r = rh.creep(jv.OldroydB(Gp, lam, eta_s=eta_s), stress, ts)
    eta_p = Gp * lam
    eta0 = eta_s + eta_p
    if eta_s == 0:
        J = 1 / Gp + ts / (Gp * lam)
    else:
        J = ts / eta0 + eta_p * lam / eta0**2 * (1 - np.exp(-ts * eta0 / (eta_s * lam)))
    np.testing.assert_allclose(r.compliance, J, rtol=TRANSIENT_RTOL, atol=1e-12)
    np.testing.assert_allclose(r.strain, stress * J, rtol=TRANSIENT_RTOL, atol=1e-12)


def test_creep_ends_on_the_flow_curve():
    """A Giesekus fluid under a stress below its maximum flows at the steady-shear rate of
    that stress once it has crept for many relaxation times."""
    m = jv.Giesekus(2.0, 0.5, 0.3, eta_s=0.05)
    r = rh.creep(m, 1.0, np.array([0.0, 30.0]))
    s = rh.steady_shear(m, [float(r.rate[-1])])
    assert float(s.sigma_xy[0]) == pytest.approx(1.0, rel=1e-6)


# --------------------------------------------------------------------------- LAOS


def test_oldroyd_b_laos_harmonics():
    """Oldroyd-B shear stress is linear in the strain history: the first harmonic is SAOS
    and the odd higher ones vanish. N1 = G (A_xx - 1) with dA_xx/dt = 2 rate A_xy -
    (A_xx - 1)/lam: with rate = Re(R e^{iwt}), R = w g0, and A_xy = Re(X e^{iwt}),
    X = R lam/(1 + i w lam), its mean is G lam Re(R conj X) and its second harmonic
    G R X / (2 i w + 1/lam)."""
    Gp, lam, eta_s, g0, w = 2.0, 1.5, 0.1, 3.0, 2.0
    m = jv.OldroydB(Gp, lam, eta_s=eta_s)
    h = rh.laos_harmonics(m, g0, w)
    s = rh.saos(m, [w])
    # the periodic state is reached to exp(-20) = 2e-9 (the default number of cycles)
    tol = 1e-7
    assert float(h.g_storage[0]) == pytest.approx(float(s.g_storage[0]), rel=tol)
    assert float(h.g_loss[0]) == pytest.approx(float(s.g_loss[0]), rel=tol)
    assert np.all(np.abs(np.asarray(h.intensity[1:])) < tol)
    R = w * g0
    X = R * lam / (1 + 1j * w * lam)
    second = Gp * R * X / (2j * w + 1 / lam)
    assert float(h.n1_mean) == pytest.approx(Gp * lam * np.real(R * np.conj(X)), rel=tol)
    assert float(h.n1_cos[0]) == pytest.approx(np.real(second), rel=tol)
    assert float(h.n1_sin[0]) == pytest.approx(-np.imag(second), rel=tol)


def test_giesekus_laos_is_nonlinear_and_tends_to_saos():
    """Giesekus: a third harmonic grows like strain^2 and the first tends to SAOS."""
    m = jv.Giesekus(1.0, 1.0, 0.3)
    s = rh.saos(m, [1.0])
    small, large = (rh.laos_harmonics(m, g, 1.0) for g in (0.01, 1.0))
    assert float(small.g_storage[0]) == pytest.approx(float(s.g_storage[0]), rel=1e-3)
    assert float(large.intensity[1]) > 1e-3
    assert float(small.intensity[1]) < 1e-3 * float(large.intensity[1])


@pytest.mark.parametrize("a", [1.0, 0.6, 0.0, -1.0])
def test_step_state_closed_form_is_the_matrix_exponential(a):
    """expm(g M_a) in closed form (M_a^2 = -(1 - a^2)/4 P_xy) against scipy's expm."""
    from scipy.linalg import expm

    from jaxvisco.materials._kinematics import shear_gradient, slip_velocity_gradient
    from jaxvisco.rheometry._protocols import _after_step

    for g in (0.003, 0.7, 3.0):
        E = expm(np.asarray(slip_velocity_gradient(shear_gradient(g), a)))
        np.testing.assert_allclose(_after_step(jv.JohnsonSegalman(1.0, 1.0, a), g), E @ E.T,
                                   atol=1e-14)
