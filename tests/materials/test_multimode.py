"""Multi-mode materials: every protocol of a sum of modes is the sum of its modes' stresses
(modes are independent), a discrete Maxwell spectrum in SAOS against its closed form, and
spectra recovered from noisy SAOS with the number of modes chosen by AIC/BIC."""

import numpy as np
import pytest

import jaxvisco as jv
from jaxvisco import rheometry as rh

# transient solves at rtol 1e-9: ~1e-8 relative global error on each side
TRANSIENT_RTOL = 1e-7

MODES = (jv.Giesekus(1.0, 0.5, 0.3), jv.OldroydB(2.0, 2.0))
ETA_S = 0.1


def _sum(results, name):
    return sum(np.asarray(getattr(r, name)) for r in results)


@pytest.mark.slow
def test_protocols_add_the_modes_stresses():
    mm = jv.MultiMode(MODES, eta_s=ETA_S)
    single = [MODES[0].__class__(*[getattr(MODES[0], f) for f in ("G", "lam", "alpha")],
                                 eta_s=ETA_S), *MODES[1:]]
    ts = np.linspace(0.0, 4.0, 9)
    for protocol, args, names in [(rh.startup_shear, (2.0, ts), ("sigma_xy", "n1", "n2")),
                                  (rh.steady_shear, ([0.1, 1.0, 3.0],), ("sigma_xy", "n1"))]:
        whole = protocol(mm, *args)
        parts = [protocol(m, *args) for m in single]
        for name in names:
            np.testing.assert_allclose(getattr(whole, name), _sum(parts, name),
                                       rtol=TRANSIENT_RTOL, atol=1e-10, err_msg=name)


def test_maxwell_spectrum_saos_closed_form():
    G, lam = np.array([3.0, 1.0, 0.2]), np.array([0.01, 0.1, 1.0])
    w = np.geomspace(0.1, 1e3, 13)
    r = rh.saos(jv.maxwell_modes(G, lam, eta_s=0.01), w)
    wl = w[:, None] * lam
    np.testing.assert_allclose(r.g_storage, np.sum(G * wl**2 / (1 + wl**2), axis=1), rtol=1e-12)
    np.testing.assert_allclose(r.g_loss, np.sum(G * wl / (1 + wl**2), axis=1) + 0.01 * w,
                               rtol=1e-12)


def test_multimode_parameters_are_named_by_mode():
    mm = jv.maxwell_modes([1.0, 2.0], [0.1, 1.0])
    assert jv.parameter_names(mm) == ["modes.0.G", "modes.0.lam", "modes.0.eta_s",
                                      "modes.1.G", "modes.1.lam", "modes.1.eta_s", "eta_s"]


def _noisy_saos(G, lam, w, noise, seed):
    r = rh.saos(jv.maxwell_modes(G, lam), w)
    rng = np.random.default_rng(seed)
    gs = np.asarray(r.g_storage) * (1 + noise * rng.standard_normal(w.size))
    gl = np.asarray(r.g_loss) * (1 + noise * rng.standard_normal(w.size))
    return jv.Experiment("saos", w, {"g_storage": gs, "g_loss": gl},
                         sigma={"g_storage": noise * gs, "g_loss": noise * gl})


def _within(fit, G, lam, k):
    for est, err, truth in ((fit.G, fit.G_stderr, G), (fit.lam, fit.lam_stderr, lam)):
        assert np.all(np.abs(np.asarray(est) - truth) < k * np.asarray(err)), (est, err, truth)


def test_two_mode_spectrum_recovered():
    """2% noise, two modes a decade apart, N given: within 3 standard errors."""
    G, lam = np.array([1e3, 1e2]), np.array([0.01, 0.3])
    fit = jv.fit_spectrum(_noisy_saos(G, lam, np.geomspace(0.3, 3e3, 25), 0.02, 3), 2,
                          absolute_sigma=True)
    assert fit.n_modes == 2 and bool(fit.result.converged)
    _within(fit, G, lam, 3)


@pytest.mark.slow
def test_four_mode_spectrum_over_four_decades_chosen_by_information_criteria():
    """The issue's case: 4 modes, lam from 1e-3 to 1, 2% noise on G', G'' over 41
    frequencies (0.3 to 3e3 rad/s): BIC and AIC both choose N = 4, the moduli and times lie
    within 3 standard errors, and chi2_red is ~1 (the errors are the noise's)."""
    G, lam = np.array([1e4, 3e3, 1e3, 2e2]), np.array([1e-3, 1e-2, 1e-1, 1.0])
    exp = _noisy_saos(G, lam, np.geomspace(0.3, 3e3, 41), 0.02, 1)
    for criterion in ("bic", "aic"):
        fit = jv.fit_spectrum(exp, "auto", criterion=criterion, absolute_sigma=True)
        assert fit.n_modes == 4, fit.scores
        _within(fit, G, lam, 3)
        assert 0.6 < float(fit.result.chi2_red) < 1.5
        assert fit.scores[3][criterion] > fit.scores[4][criterion]


def test_split_modes_are_one_mode_in_every_protocol():
    """Two Oldroyd-B modes of one relaxation time carry the same A in any flow, so their sum
    is one mode of the summed modulus, exactly (A obeys the same equation): creep, LAOS,
    CaBER, start-up extension and step strain of MultiMode([OB(G1, lam), OB(G2, lam)]) equal
    those of OB(G1 + G2, lam), to the transient solves' ~1e-8 (issue 38: these protocols had
    no MultiMode test)."""
    split = jv.MultiMode([jv.OldroydB(0.7, 1.5), jv.OldroydB(1.3, 1.5)], eta_s=0.2)
    one = jv.OldroydB(2.0, 1.5, eta_s=0.2)
    ts = np.linspace(0.0, 3.0, 7)
    cases = [(rh.creep, (0.5, ts), {}, ("strain", "compliance")),
             (rh.laos, (1.5, 2.0, ts), {}, ("sigma_xy", "n1")),
             (rh.caber, (np.linspace(0.0, 2.0, 5),), {"gamma": 0.5}, ("radius",)),
             (rh.startup_extension, (0.3, ts), {}, ("eta_e",)),
             (rh.step_strain, (1.0, ts[1:]), {}, ("sigma_xy", "n1", "modulus"))]
    for protocol, args, kw, names in cases:
        a, b = protocol(split, *args, **kw), protocol(one, *args, **kw)
        for name in names:
            np.testing.assert_allclose(getattr(a, name), getattr(b, name),
                                       rtol=TRANSIENT_RTOL, atol=1e-10,
                                       err_msg=f"{protocol.__name__}: {name}")
