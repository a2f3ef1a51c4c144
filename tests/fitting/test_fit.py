"""Fitting: recovery of parameters from synthetic noisy data within the reported
uncertainty, gradients of the loss against finite differences, and input errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference

import jaxvisco as jv
from jaxvisco import rheometry as rh

TRUE = dict(G=2.0, lam=1.5, alpha=0.3)


def _giesekus_data(noise, seed=0):
    m = jv.Giesekus(TRUE["G"], TRUE["lam"], TRUE["alpha"], eta_s=0.1)
    rng = np.random.default_rng(seed)
    ts = np.linspace(0.1, 8.0, 40)
    r = rh.startup_shear(m, 1.0, ts)
    sx = np.asarray(r.sigma_xy) * (1 + noise * rng.standard_normal(ts.size))
    n1 = np.asarray(r.n1) * (1 + noise * rng.standard_normal(ts.size))
    rates = np.array([0.1, 1.0, 10.0])
    ss = np.asarray(rh.steady_shear(m, rates).sigma_xy) * (1 + noise * rng.standard_normal(3))
    return [jv.Experiment("startup-shear", ts, {"sigma_xy": sx, "n1": n1}, rate=1.0),
            jv.Experiment("steady-shear", rates, {"sigma_xy": ss})]


@pytest.mark.slow
def test_recovers_giesekus_parameters_within_uncertainty():
    """1% multiplicative noise on two protocols; the fit must land within 3 standard errors
    (a 99.7% interval per parameter) and the errors must be informative (< 5%)."""
    res = jv.fit(jv.Giesekus(1.0, 1.0, 0.1, eta_s=0.1), _giesekus_data(0.01), ["G", "lam", "alpha"])
    assert bool(res.converged), res.message
    for name, truth in TRUE.items():
        value, err = float(res.values[name]), float(res.stderr[name])
        assert 0 < err < 0.05 * truth
        assert abs(value - truth) < 3 * err, (name, value, err)
    assert res.n_data == 83


@pytest.mark.slow
def test_noise_free_data_is_fitted_exactly_by_lbfgs():
    """SAOS of Oldroyd-B (no ODE): L-BFGS through optax recovers G and lam to 1e-6."""
    m = jv.OldroydB(3.0, 0.4, eta_s=0.05)
    w = np.geomspace(0.1, 100, 20)
    r = rh.saos(m, w)
    exp = jv.Experiment("saos", w, {"g_storage": r.g_storage, "g_loss": r.g_loss})
    res = jv.fit(jv.OldroydB(1.0, 1.0, eta_s=0.05), exp, ["G", "lam"], method="lbfgs",
                 max_steps=300, rtol=0.0, atol=1e-12)
    assert float(res.values["G"]) == pytest.approx(3.0, rel=1e-6)
    assert float(res.values["lam"]) == pytest.approx(0.4, rel=1e-6)


@pytest.mark.slow
def test_loss_gradient_matches_central_differences():
    exps = _giesekus_data(0.01)
    names = ["G", "lam", "alpha"]
    m = jv.Giesekus(1.0, 1.0, 0.1, eta_s=0.1)
    p0 = np.array([1.8, 1.3, 0.25])
    loss = lambda p: jv.fit_loss(m, exps, names, p)  # noqa: E731
    g = np.asarray(jax.grad(loss)(jnp.asarray(p0)))
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1.0
        fd = central_difference(lambda s, e=e: float(loss(jnp.asarray(p0 + s * e))), 0.0, 1e-5)
        assert g[i] == pytest.approx(fd, rel=1e-6)


def test_bounds_and_fixed_parameters():
    m = jv.JohnsonSegalman(1.0, 1.0, 0.5)
    w = np.geomspace(0.1, 10, 10)
    r = rh.saos(jv.JohnsonSegalman(1.0, 2.0, 0.7), w)
    exp = jv.Experiment("saos", w, {"g_storage": r.g_storage, "g_loss": r.g_loss})
    res = jv.fit(m, exp, ["lam", "a"], bounds={"a": (0.0, 1.0)})
    assert float(res.values["a"]) == pytest.approx(0.7, rel=1e-6)
    assert float(res.values["lam"]) == pytest.approx(2.0, rel=1e-6)
    assert float(res.model.G) == 1.0  # held fixed


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: jv.Experiment("shear", [1.0, 2.0], {"sigma_xy": [1, 2]}), "unknown protocol"),
        (lambda: jv.Experiment("saos", [1.0, 2.0], {"sigma_xy": [1, 2]}), "no observable"),
        (lambda: jv.Experiment("saos", [1.0, 2.0], {"g_loss": [1, 2, 3]}), "shape"),
        (lambda: jv.Experiment("startup-shear", [1.0, 2.0], {"n1": [1, 2]}), "rate"),
        (lambda: jv.Experiment("saos", [1.0, 2.0], {"g_loss": [1, np.nan]}), "non-finite"),
    ],
)
def test_bad_experiments_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_bad_fits_raise():
    exp = jv.Experiment("saos", [1.0, 2.0, 3.0], {"g_loss": [1.0, 2.0, 3.0]})
    m = jv.OldroydB(1.0, 1.0)
    with pytest.raises(KeyError, match="no parameter"):
        jv.fit(m, exp, ["alpha"])
    with pytest.raises(ValueError, match=r"not inside its bounds > 0.5: start the model"):
        jv.fit(m, exp, ["eta_s"], bounds={"eta_s": (0.5, None)})  # eta_s = 0 is outside
    with pytest.raises(ValueError, match="cannot determine"):
        jv.fit(m, jv.Experiment("saos", [1.0], {"g_loss": [1.0]}), ["G", "lam"])
    with pytest.raises(ValueError, match="method"):
        jv.fit(m, exp, ["G"], method="newton")


def test_second_fit_reuses_compiled_code(monkeypatch):
    """A fit with new data of the same structure traces nothing new (no recompilation)."""
    import jaxvisco.fitting._fit as fitmod

    calls = []
    original = fitmod._residual_fn
    counting = lambda *a, **k: calls.append(1) or original(*a, **k)
    monkeypatch.setattr(fitmod, "_residual_fn", counting)
    w = np.geomspace(0.1, 10, 13)  # a size no other test uses, so the first fit must trace
    m0 = jv.OldroydB(1.0, 1.0, eta_s=0.05)
    for G, lam in ((2.0, 0.5), (3.0, 0.7)):
        r = rh.saos(jv.OldroydB(G, lam, eta_s=0.05), w)
        exp = jv.Experiment("saos", w, {"g_storage": r.g_storage, "g_loss": r.g_loss})
        res = jv.fit(m0, exp, ["G", "lam"])
        assert float(res.values["G"]) == pytest.approx(G, rel=1e-8)
        if G == 2.0:
            first = len(calls)
    assert first > 0 and len(calls) == first


@pytest.mark.slow
def test_caber_fit_recovers_oldroyd_b():
    m = jv.OldroydB(0.3, 2.0, eta_s=0.2)
    ts = np.linspace(0.5, 20, 30)
    rng = np.random.default_rng(3)
    noisy = np.asarray(rh.caber(m, ts).radius) * (1 + 0.01 * rng.standard_normal(30))
    exp = jv.Experiment("caber", ts, {"radius": noisy})
    res = jv.fit(jv.OldroydB(0.5, 1.0, eta_s=0.2), exp, ["G", "lam"])
    assert bool(res.converged), res.message
    for name, truth in (("G", 0.3), ("lam", 2.0)):
        assert abs(float(res.values[name]) - truth) < 3 * float(res.stderr[name])


def test_per_experiment_parameters_of_a_temperature_series():
    """One modulus, one relaxation time per sweep ("lam@1", "lam@2"): recovered within 3
    standard errors; ``models`` holds each experiment's material."""
    w = np.geomspace(0.01, 100, 15)
    rng = np.random.default_rng(0)
    exps = []
    for lam in (0.5, 2.0):
        s = rh.saos(jv.OldroydB(3.0, lam), w)
        gp, gl = (np.asarray(v) * (1 + 0.01 * rng.standard_normal(w.size))
                  for v in (s.g_storage, s.g_loss))
        exps.append(jv.Experiment("saos", w, {"g_storage": gp, "g_loss": gl},
                                  sigma={"g_storage": 0.01 * gp, "g_loss": 0.01 * gl}))
    res = jv.fit(jv.OldroydB(1.0, 1.0), exps, ["G", "lam@1", "lam@2"], absolute_sigma=True)
    for name, truth in (("G", 3.0), ("lam@1", 0.5), ("lam@2", 2.0)):
        assert abs(float(res.values[name]) - truth) < 3 * float(res.stderr[name])
    assert float(res.models[1].lam) == float(res.values["lam@2"])
    with pytest.raises(ValueError, match="no experiment 3"):
        jv.fit(jv.OldroydB(1.0, 1.0), exps, ["lam@3"])
    with pytest.raises(ValueError, match="both shared and per experiment"):
        jv.fit(jv.OldroydB(1.0, 1.0), exps, ["lam", "lam@1"])


def test_a_start_on_its_bound_moves_inside():
    """``jv.fit(jv.UCM(1, 1), exp, ["G", "lam", "eta_s"])``: eta_s = 0 sits on its default
    bound, where the log transform is -inf; the start moves to 1e-3 (with a warning) and the
    noise-free SAOS of Oldroyd-B(3, 0.4, eta_s = 0.05) is fitted to the optimiser's
    tolerance (closed-form SAOS, no ODE)."""
    truth = jv.OldroydB(3.0, 0.4, eta_s=0.05)
    w = np.geomspace(0.1, 100, 20)
    r = rh.saos(truth, w)
    exp = jv.Experiment("saos", w, {"g_storage": r.g_storage, "g_loss": r.g_loss})
    with pytest.warns(UserWarning, match="eta_s = 0 lies on its bound; starting at 0.001"):
        res = jv.fit(jv.UCM(1.0, 1.0), exp, ["G", "lam", "eta_s"])
    assert bool(res.converged)
    for name, value in dict(G=3.0, lam=0.4, eta_s=0.05).items():
        assert res.values[name] == pytest.approx(value, rel=1e-6)
        assert type(res.values[name]) is float
    # the summary names every parameter with its value, as the command line's table does
    text = str(res)
    assert "converged" in text and all(n in text for n in ("G", "lam", "eta_s"))


def _wide_saos(seed=5):
    """SAOS of Oldroyd-B over five decades of frequency (G' spans ten decades), 2% noise."""
    w = np.geomspace(1e-2, 1e3, 26)
    r = rh.saos(jv.OldroydB(3.0, 0.4, eta_s=0.05), w)
    rng = np.random.default_rng(seed)
    gs = np.asarray(r.g_storage) * (1 + 0.02 * rng.standard_normal(w.size))
    gl = np.asarray(r.g_loss) * (1 + 0.02 * rng.standard_normal(w.size))
    return jv.Experiment("saos", w, {"g_storage": gs, "g_loss": gl})


@pytest.mark.parametrize("weighting", ["relative", "rms"])
def test_a_fit_minimises_the_loss_of_its_weighting(weighting):
    """Each weighting is a different least-squares problem: the fitted values are a
    stationary point of ``fit_loss`` with that weighting (its gradient in the log-parameters
    vanishes to the optimiser's tolerance), and not of the other one's (issue 38: the
    relative weighting had no test)."""
    exp = _wide_saos()
    names = ["G", "lam", "eta_s"]
    start = jv.OldroydB(1.0, 1.0, eta_s=0.1)
    res = jv.fit(start, exp, names, weighting=weighting)
    assert bool(res.converged), res.message
    v = jnp.array([res.values[n] for n in names])
    other = "rms" if weighting == "relative" else "relative"

    def grad(w):  # d loss / d log p, so that the three parameters weigh alike
        return jax.grad(lambda lv: jv.fit_loss(start, [exp], names, jnp.exp(lv),
                                               weighting=w))(jnp.log(v))

    own, theirs = np.abs(grad(weighting)), np.abs(grad(other))
    assert own.max() < 1e-6 * max(theirs.max(), 1e-300), (own, theirs)


def test_adam_reaches_the_noise_free_optimum():
    """optax's Adam (``method="adam"``, issue 38: untested) on noise-free SAOS of Oldroyd-B
    from a start a factor 3 off: the generating values to 1e-3 (Adam's fixed learning rate
    leaves a small limit cycle; Levenberg-Marquardt reaches 1e-8 on the same problem)."""
    w = np.geomspace(0.1, 100, 20)
    r = rh.saos(jv.OldroydB(3.0, 0.4), w)
    exp = jv.Experiment("saos", w, {"g_storage": r.g_storage, "g_loss": r.g_loss})
    res = jv.fit(jv.OldroydB(1.0, 1.0), exp, ["G", "lam"], method="adam", max_steps=2000)
    assert res.values["G"] == pytest.approx(3.0, rel=1e-3)
    assert res.values["lam"] == pytest.approx(0.4, rel=1e-3)
