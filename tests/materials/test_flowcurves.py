"""Generalised-Newtonian flow curves: closed forms, limits, fits to noisy flow curves that
recover the generating parameters within their standard errors, and clear errors."""

import numpy as np
import pytest

import jaxvisco as jv
from jaxvisco import rheometry as rh


def test_closed_forms_and_limits():
    rates = np.geomspace(1e-3, 1e3, 13)
    cy = rh.steady_shear(jv.CarreauYasuda(10.0, 0.01, 2.0, 2.0, 0.4), rates)
    expected = 0.01 + (10.0 - 0.01) * (1 + (2.0 * rates) ** 2) ** ((0.4 - 1) / 2)
    np.testing.assert_allclose(cy.eta, expected, rtol=1e-13)
    np.testing.assert_allclose(cy.sigma_xy, expected * rates, rtol=1e-13)
    assert np.all(np.asarray(cy.n1) == 0) and bool(np.all(cy.steady))
    # power law at n = 1 is Newtonian; Cross at m = 1 - n tends to the power law
    np.testing.assert_allclose(rh.steady_shear(jv.PowerLaw(3.0, 1.0), rates).eta, 3.0)
    hb = rh.steady_shear(jv.HerschelBulkley(2.0, 0.5, 1.0), rates)
    np.testing.assert_allclose(hb.sigma_xy, rh.steady_shear(jv.Bingham(2.0, 0.5), rates).sigma_xy,
                               rtol=1e-14)
    np.testing.assert_allclose(hb.sigma_xy, 2.0 + 0.5 * rates, rtol=1e-14)
    # odd in the rate
    r = rh.steady_shear(jv.Cross(1.0, 0.1, 1.0, 0.7), [-2.0, 2.0])
    assert float(r.sigma_xy[0]) == pytest.approx(-float(r.sigma_xy[1]), rel=1e-15)


def test_flow_curves_describe_steady_shear_only():
    with pytest.raises(TypeError, match="steady shear only"):
        rh.startup_shear(jv.PowerLaw(1.0, 0.5), 1.0, np.linspace(0, 1, 3))
    with pytest.raises(TypeError, match="steady shear only"):
        rh.saos(jv.PowerLaw(1.0, 0.5), [1.0])


def _noisy(model, rates, observable, noise, seed):
    r = rh.steady_shear(model, rates)
    y = np.asarray(getattr(r, observable))
    y = y * (1 + noise * np.random.default_rng(seed).standard_normal(y.size))
    return jv.Experiment("steady-shear", rates, {observable: y},
                         sigma={observable: noise * np.abs(y)})


@pytest.mark.parametrize(
    "truth, start, observable",
    [
        (jv.CarreauYasuda(10.0, 0.05, 2.0, 1.5, 0.35),
         jv.CarreauYasuda(5.0, 0.01, 1.0, 2.0, 0.5), "eta"),
        (jv.HerschelBulkley(3.0, 1.2, 0.6), jv.HerschelBulkley(1.0, 1.0, 0.5), "sigma_xy"),
        (jv.Cross(4.0, 0.02, 0.5, 0.8), jv.Cross(2.0, 0.01, 1.0, 1.0), "eta"),
    ],
    ids=["carreau-yasuda", "herschel-bulkley", "cross"],
)
def test_flow_curve_fits_recover_parameters(truth, start, observable):
    """2% noise on 30 rates over five decades: every parameter within 3 standard errors."""
    exp = _noisy(truth, np.geomspace(1e-3, 1e2, 30), observable, 0.02, 5)
    names = [n for n in jv.parameter_names(truth)]
    res = jv.fit(start, exp, names, absolute_sigma=True)
    assert bool(res.converged), res.message
    for n in names:
        value, err = float(res.values[n]), float(res.stderr[n])
        assert abs(value - float(getattr(truth, n))) < 3 * err, (n, value, err)
    assert 0.4 < float(res.chi2_red) < 2.0


def test_levenberg_marquardt_cut_short_is_not_reported_converged():
    """The round-off stop (a Gauss-Newton step within the tolerances, for a minimum that
    Levenberg-Marquardt reaches but cannot confirm by an accepted step) must not pass a run
    stopped far from the minimum: two steps from the start above are not converged, the
    full run is."""
    truth = jv.HerschelBulkley(3.0, 1.2, 0.6)
    exp = _noisy(truth, np.geomspace(1e-3, 1e2, 30), "sigma_xy", 0.02, 5)
    names = list(jv.parameter_names(truth))
    start = jv.HerschelBulkley(1.0, 1.0, 0.5)
    short = jv.fit(start, exp, names, max_steps=2)
    assert not bool(short.converged)
    assert short.message == "did not converge within max_steps"
    assert bool(jv.fit(start, exp, names).converged)
