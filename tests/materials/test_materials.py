"""Material core: stress and dissipation from W by autodiff, checked against the paper's
closed forms (Section III, Appendix A); thermodynamic consistency; parameter validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_spd
from helpers import deviatoric

import jaxvisco as jv

# Autodiff of W and the closed forms agree to round-off; stresses are O(10) here, so 1e-11
# absolute leaves a margin of ~100 ulp.
RT = 1e-11


def test_neo_hookean_stresses(rng):
    A = random_spd(rng, 200, unimodular=False)
    I = np.eye(3)
    np.testing.assert_allclose(jv.OldroydB(2.0, 1.0).stress(A), 2.0 * (A - I), atol=RT)
    np.testing.assert_allclose(jv.OldroydA(2.0, 1.0).stress(A), -2.0 * (A - I), atol=RT)
    js = jv.JohnsonSegalman(2.0, 1.0, 0.7)
    np.testing.assert_allclose(js.stress(A), 0.7 * 2.0 * (A - I), atol=RT)  # eq. eq_JS


def test_stress_vanishes_at_identity():
    for m in [jv.OldroydB(1.0, 1.0), jv.FENEP(1.0, 1.0, 5.0), jv.Giesekus(1.0, 1.0, 0.2),
              jv.Material(energy=jv.MooneyRivlin(0.3, 0.2)), jv.Material(energy=jv.Gent(1.0, 4.0))]:
        np.testing.assert_allclose(m.stress(jnp.eye(3)), 0.0, atol=1e-14)


def test_mooney_rivlin_matches_eq_sigmaelastic(rng):
    """2 W1 (A - I) + 2 W2 (I - A^-1) (eq. stressfromenergy) up to an isotropic term."""
    A = random_spd(rng, 200)
    C1, C2 = 0.3, 0.2
    m = jv.Material(energy=jv.MooneyRivlin(C1, C2))
    expected = 2 * C1 * (A - np.eye(3)) + 2 * C2 * (np.eye(3) - np.linalg.inv(A))
    np.testing.assert_allclose(deviatoric(m.stress(A)), deviatoric(expected), atol=RT)


def test_fene_p_stress_matches_eq_fene_p(rng):
    L = 6.0
    A = random_spd(rng, 500)
    A = A[np.trace(A, axis1=1, axis2=2) < 0.9 * L**2]
    f = (L**2 - 3) / (L**2 - np.trace(A, axis1=1, axis2=2))
    expected = 1.5 * f[:, None, None] * (A - np.eye(3))
    for m in [jv.FENEP(1.5, 1.0, L), jv.FENECR(1.5, 1.0, L)]:
        np.testing.assert_allclose(deviatoric(m.stress(A)), deviatoric(expected), atol=RT)


def test_second_invariant_is_lower_convected_limit(rng):
    """Section III.C: sigma = G (I - B^-1) is the stress of W = G/2 (I2(B) - 3)."""
    B = random_spd(rng, 100)
    m = jv.Material(energy=jv.SecondInvariant(1.3))
    np.testing.assert_allclose(deviatoric(m.stress(B)),
                               deviatoric(1.3 * (np.eye(3) - np.linalg.inv(B))), atol=RT)


def _appendix_dissipation(name, m, A):
    I1 = np.trace(A, axis1=1, axis2=2)
    G, lam = float(m.G), float(m.lam)
    W = 0.5 * G * (I1 - 3)
    if name in ("oldroyd-b", "oldroyd-a", "johnson-segalman"):
        return W / lam  # eq. WP_ucmm, WP_lcmm, WP_JS
    if name == "fene-p":
        f = (float(m.L) ** 2 - 3) / (float(m.L) ** 2 - I1)
        return G / (2 * lam) * f * (I1 * f - 3)  # eq. WP_FENE-P
    if name == "fene-cr":
        f = (float(m.L) ** 2 - 3) / (float(m.L) ** 2 - I1)
        return G * f / (2 * lam) * f * (I1 - 3)  # W1/lam [I1 g1 - 3 g0], g1 = g0 = f
    if name == "giesekus":
        AA = np.sum(A * A, axis=(1, 2))
        return G / (2 * lam) * (I1 - 3) + G * float(m.alpha) / (2 * lam) * (AA - 2 * I1 + 3)
    if name.startswith("ptt"):  # W_1 tr(-f)/lam = G/(2 lam) Y (I1 - 3)
        x = float(m.epsilon) * (I1 - 3)
        Y = 1 + x if m.kind == "linear" else np.exp(x)
        return G / (2 * lam) * Y * (I1 - 3)
    if name == "rolie-poly":
        ratio, beta, delta = lam / float(m.tau_R), float(m.beta), float(m.delta)
        stretch = 1 - np.sqrt(3 / I1)
        return G / (2 * lam) * ((I1 - 3) + 2 * ratio * stretch
                                * (I1 + beta * (I1 / 3) ** delta * (I1 - 3)))
    raise KeyError(name)


MODELS = {
    "oldroyd-b": jv.OldroydB(1.7, 2.5),
    "oldroyd-a": jv.OldroydA(1.7, 2.5),
    "johnson-segalman": jv.JohnsonSegalman(1.7, 2.5, 0.6),
    "fene-p": jv.FENEP(1.7, 2.5, 8.0),
    "fene-cr": jv.FENECR(1.7, 2.5, 8.0),
    "giesekus": jv.Giesekus(1.7, 2.5, 0.35),
    "ptt": jv.PTT(1.7, 2.5, 0.3, xi=0.2),
    "ptt-linear": jv.PTT(1.7, 2.5, 0.3, kind="linear"),
    "rolie-poly": jv.RoliePoly(1.7, 2.5, 0.4, beta=0.5),
}


@pytest.mark.parametrize("name", list(MODELS))
def test_appendix_dissipation(name, rng):
    m = MODELS[name]
    A = random_spd(rng, 300)
    if hasattr(m, "L"):
        A = A[np.trace(A, axis1=1, axis2=2) < 0.95 * float(m.L) ** 2]
    np.testing.assert_allclose(m.dissipation(A), _appendix_dissipation(name, m, A),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", list(MODELS))
def test_dissipation_nonnegative(name, rng):
    """eps_p >= 0 on 4000 random unimodular SPD tensors, from near I to strongly stretched."""
    m = MODELS[name]
    A = np.concatenate([random_spd(rng, 2000, scale=s) for s in (0.05, 1.0)])
    if hasattr(m, "L"):
        A = A[np.trace(A, axis1=1, axis2=2) < float(m.L) ** 2]
    assert np.all(np.asarray(m.dissipation(A)) >= -1e-14)


def test_ptt_stress_is_slip_times_neo_hookean(rng):
    """PTT with Gordon-Schowalter slip xi: a = 1 - xi and sigma_p = a G (A - I)."""
    A = random_spd(rng, 50)
    m = jv.PTT(1.7, 2.5, 0.3, xi=0.2)
    np.testing.assert_allclose(m.stress(A), 0.8 * 1.7 * (A - np.eye(3)), atol=RT)


def test_new_models_check_their_parameters():
    for make, match in [(lambda: jv.PTT(1.0, 1.0, -0.1), "epsilon"),
                        (lambda: jv.PTT(1.0, 1.0, 0.1, xi=2.5), "xi"),
                        (lambda: jv.PTT(1.0, 1.0, 0.1, kind="quadratic"), "kind"),
                        (lambda: jv.RoliePoly(1.0, 1.0, 0.0), "tau_R"),
                        (lambda: jv.RoliePoly(1.0, np.inf, 0.1), "lam"),
                        (lambda: jv.RoliePoly(1.0, 1.0, 0.1, beta=-1.0), "beta"),
                        (lambda: jv.MultiMode([jv.OldroydB(1.0, 1.0, eta_s=0.1)]), "solvent"),
                        (lambda: jv.MultiMode([]), "at least one"),
                        (lambda: jv.CarreauYasuda(1.0, 0.0, 1.0, 2.0, -0.5), "n"),
                        (lambda: jv.HerschelBulkley(-1.0, 1.0, 0.5), "tau_y")]:
        with pytest.raises(ValueError, match=match):
            make()


def test_custom_energy_and_relaxation_by_autodiff(rng):
    """A user's W (here Gent written by hand) gives the same stress as the built-in one."""
    G, L = 1.2, 5.0

    def W(A):
        return -0.5 * G * (L**2 - 3) * jnp.log((L**2 - jnp.trace(A)) / (L**2 - 3))

    relax = jv.InvariantRelaxation(g1=lambda I1: (L**2 - 3) / (L**2 - I1), g0=lambda I1: 1.0)
    mine = jv.Material(energy=W, relaxation=relax, lam=2.0)
    ref = jv.FENEP(G, 2.0, L)
    A = random_spd(rng, 50, scale=0.5)
    np.testing.assert_allclose(mine.stress(A), ref.stress(A), atol=RT)
    np.testing.assert_allclose(mine.dissipation(A), ref.dissipation(A), rtol=1e-12)


def test_elastic_limit_has_no_relaxation(rng):
    A = random_spd(rng, 10)
    m = jv.Material(energy=jv.NeoHookean(1.0))
    assert float(m.lam) == np.inf
    np.testing.assert_array_equal(m.relaxation_rate(A), 0.0)
    np.testing.assert_array_equal(m.dissipation(A), 0.0)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: jv.OldroydB(0.0, 1.0), "G"),
        (lambda: jv.OldroydB(-1.0, 1.0), "G"),
        (lambda: jv.OldroydB(1.0, 0.0), "lam"),
        (lambda: jv.OldroydB(1.0, -2.0), "lam"),
        (lambda: jv.OldroydB(1.0, 1.0, eta_s=-0.1), "eta_s"),
        (lambda: jv.JohnsonSegalman(1.0, 1.0, 1.1), "a"),
        (lambda: jv.JohnsonSegalman(1.0, 1.0, -1.5), "a"),
        (lambda: jv.FENEP(1.0, 1.0, 1.7), "L"),
        (lambda: jv.FENECR(1.0, 1.0, np.sqrt(3.0)), "L"),
        (lambda: jv.Giesekus(1.0, 1.0, 1.2), "alpha"),
        (lambda: jv.Giesekus(1.0, 1.0, -0.1), "alpha"),
        (lambda: jv.OldroydB(np.nan, 1.0), "G"),
        (lambda: jv.Material(energy=jv.NeoHookean(1.0), a=2.0), "a"),
        (lambda: jv.MooneyRivlin(0.0, 0.0), "C1"),
        (lambda: jv.Newtonian(-1.0), "eta_s"),
    ],
)
def test_invalid_parameters_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_parameters_are_float64_and_do_not_recompile():
    traces = []

    @jax.jit
    def f(m):
        traces.append(1)
        return m.stress(2 * jnp.eye(3))[0, 0]

    m = jv.Giesekus(1.0, 2.0, 0.1, eta_s=0.3)
    assert all(getattr(m, n).dtype == jnp.float64 for n in ("G", "lam", "alpha", "eta_s"))
    assert float(f(m)) == pytest.approx(1.0)
    assert float(f(jv.Giesekus(3.0, 5.0, 0.4, eta_s=0.0))) == pytest.approx(3.0)
    assert len(traces) == 1


def test_float32_is_refused():
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(RuntimeError, match="float64"):
            jv.OldroydB(1.0, 1.0)
    finally:
        jax.config.update("jax_enable_x64", True)


def test_stress_is_differentiable_in_parameters():
    A = jnp.diag(jnp.array([2.0, 0.7, 1 / 1.4]))
    g = jax.grad(lambda G: jv.FENEP(G, 1.0, 5.0).stress(A)[0, 0])(1.0)
    assert float(g) == pytest.approx(float(jv.FENEP(1.0, 1.0, 5.0).stress(A)[0, 0]))


def test_rheometry_and_fitting_load_on_first_use():
    """``import jaxvisco`` leaves diffrax, optimistix and optax unloaded (a thread run does not
    wait for them); the public names still resolve, and unknown ones raise."""
    import subprocess
    import sys

    code = ("import sys, jaxvisco as jv; "
            "heavy = [m for m in ('diffrax', 'optimistix', 'optax') if m in sys.modules]; "
            "assert not heavy, heavy; "
            "assert {'fit', 'rheometry', 'SpectrumFit'} <= set(dir(jv)); "
            "jv.rheometry.saos; jv.fit; from jaxvisco import Experiment, fit_spectrum; "
            "assert 'diffrax' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        jv.nothing  # noqa: B018
