"""The thinning experiment (issue 34): material and scene parameters fitted to h_min(t) through
the thread solvers at each level, its derivatives against central differences, the classical
window line fit, and bad data refused before anything is computed."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference

import jaxvisco as jv
from jaxvisco.fitting import _thinning as th

# the elasto-capillary scene of Eggers, Herrada & Snoeijer 2020 (De = 60): eta_s 0.79, G 0.0395
TRUE = {"G": 0.0395, "lam": 60.0, "eta_s": 0.79}
# data times between the run's steps (the prediction is linear in t between them)
TIMES = np.linspace(3.3, 39.3, 10)
LEVELS = {"0d": {}, "1d": {"n_xi": 41, "dt": 1.0}, "2d": {"n_xi": 21, "n_eta": 5, "dt": 1.0}}


def _prediction(level, t=TIMES, **options):
    exp = jv.Experiment("thinning", t, np.ones_like(t), fidelity=level, t_end=45.0,
                        **LEVELS[level], **options)

    def h_min(p):
        m = jv.OldroydB(G=p[0], lam=p[1], eta_s=p[2])
        # forward mode through the 0D ODE solve needs diffrax's forward adjoint (as fit uses)
        return jv.predict(m, exp, scene={"eps": p[3], "t0": p[4]},
                          adjoint=diffrax.ForwardMode())["h_min"]

    return jax.jit(h_min)


@pytest.mark.slow
@pytest.mark.parametrize("level, mesh", [("1d", "fixed"), ("2d", "fixed"), ("1d", "moving")])
def test_thinning_derivatives_match_central_differences(level, mesh):
    """d h_min(t_i) / d(G, lam, eta_s, eps, t0) in forward mode (the fit's Jacobian) against
    central differences with relative steps 1e-5: the runs' Newton solves end in an
    implicit-function step that makes each state exact to round-off, so the differences carry
    truncation O(1e-10) and round-off O(1e-16 / 1e-5) only. Bound 1e-6 of the largest entry of
    the column (measured: 1d 5e-9, 2d 4e-9). On the moving mesh the xi lines' positions are
    unknowns of the same Newton solves."""
    f = _prediction(level, mesh=mesh)
    p0 = jnp.array([TRUE["G"], TRUE["lam"], TRUE["eta_s"], 0.05, -1.0])
    J = np.asarray(jax.jacfwd(f)(p0))
    assert np.all(np.isfinite(J))
    for k in range(5):
        step = 1e-5 * abs(float(p0[k]))
        e = np.zeros(5)
        e[k] = 1.0
        fd = np.asarray(central_difference(lambda s: f(p0 + s * e), 0.0, step))
        scale = np.max(np.abs(fd))
        assert scale > 0, k  # every parameter moves h_min
        assert np.max(np.abs(J[:, k] - fd)) <= 1e-6 * scale, (k, J[:, k], fd)


def test_thinning_derivatives_0d_match_central_differences():
    """The filament ODE (diffrax, rtol = atol = 1e-9, adaptive steps): its forward-mode
    derivative against central differences with relative steps 1e-3 (truncation 1e-6, the adaptive
    solve's noise 1e-9 / 1e-3 = 1e-6): bound 1e-4 of the column's largest entry (measured
    3e-7)."""
    f = _prediction("0d")
    p0 = jnp.array([TRUE["G"], TRUE["lam"], TRUE["eta_s"], 0.05, -1.0])
    J = np.asarray(jax.jacfwd(f)(p0))
    for k in range(5):
        step = 1e-3 * abs(float(p0[k]))
        e = np.zeros(5)
        e[k] = 1.0
        fd = np.asarray(central_difference(lambda s: f(p0 + s * e), 0.0, step))
        assert np.max(np.abs(J[:, k] - fd)) <= 1e-4 * np.max(np.abs(fd)), (k, J[:, k], fd)


@pytest.mark.parametrize("level", ["0d", "1d"])
def test_the_scene_starts_at_t0_from_the_neck(level):
    """The definitions, independent of the runs' accuracy: at the data time t0 the prediction
    is the neck of the initial bridge, 1 - eps (eq. h0), and shifting t0 shifts the curve,
    h(t; t0) = h(t - t0; 0) (the same run sampled at the same scene times: equal to
    round-off)."""
    t = np.array([2.0, 9.3, 17.1, 30.4])
    kw = dict(fidelity=level, eps=0.08, t_end=40.0, **LEVELS[level])
    m = jv.OldroydB(**TRUE)
    shifted = jv.predict(m, jv.Experiment("thinning", t, np.ones(4), t0=2.0, **kw))["h_min"]
    plain = jv.predict(m, jv.Experiment("thinning", t - 2.0, np.ones(4), **kw))["h_min"]
    assert float(shifted[0]) == pytest.approx(0.92, abs=1e-12)
    np.testing.assert_allclose(np.asarray(shifted), np.asarray(plain), rtol=1e-12)


def _data(level, noise, seed=0, t=None, **options):
    t = np.linspace(2.5, 150.0, 30) if t is None else t
    exp = jv.Experiment("thinning", t, np.ones_like(t), fidelity=level, **options)
    h = np.asarray(jax.jit(lambda m: jv.predict(m, exp)["h_min"])(jv.OldroydB(**TRUE)))
    rng = np.random.default_rng(seed)
    return t, h * (1 + noise * rng.standard_normal(t.size))


@pytest.mark.slow
def test_fit_through_the_1d_level_recovers_the_material():
    """Noise-free h_min(t) of the De = 60 thread from the 1D level (61 points, dt = 1), to
    t = 150 (h_min from 0.95 to 0.14): G, lam and eta_s, started 20% off, are recovered to
    1e-6 (the optimiser's tolerance; the data are the model's own), and with 1% noise within
    3 standard errors (a 99.7% interval), each error below 3% of the value."""
    opts = {"n_xi": 61, "dt": 1.0}
    t, h = _data("1d", 0.0, **opts)
    start = jv.OldroydB(G=0.8 * TRUE["G"], lam=1.2 * TRUE["lam"], eta_s=0.8 * TRUE["eta_s"])
    res = jv.fit(start, jv.Experiment("thinning", t, h, fidelity="1d", **opts), list(TRUE))
    assert bool(res.converged), res.message
    for n, v in TRUE.items():
        assert res.values[n] == pytest.approx(v, rel=1e-6), (n, res.values[n])
    t, h = _data("1d", 0.01, **opts)
    res = jv.fit(start, jv.Experiment("thinning", t, h, fidelity="1d", **opts), list(TRUE))
    assert bool(res.converged), res.message
    for n, v in TRUE.items():
        assert 0 < res.stderr[n] < 0.03 * v, (n, res.stderr[n])
        assert abs(res.values[n] - v) < 3 * res.stderr[n], (n, res.values[n], res.stderr[n])


@pytest.mark.slow
def test_fit_finds_the_time_origin_and_the_perturbation():
    """Data whose clock started 7.5 before the scene (t0 = 7.5) on a bridge of eps = 0.08: with
    the material known, t0 and eps come back to 1e-6 from t0 = 5, eps = 0.05 (0D level: the
    filament from R0 = 1 - eps, its time origin shifted)."""
    t = np.linspace(10.0, 60.0, 25)
    # one t_end, so that data and fit interpolate the run on the same time grid
    exp = jv.Experiment("thinning", t, np.ones_like(t), fidelity="0d", eps=0.08, t0=7.5,
                        t_end=70.0)
    h = np.asarray(jax.jit(lambda m: jv.predict(m, exp)["h_min"])(jv.OldroydB(**TRUE)))
    data = jv.Experiment("thinning", t, h, fidelity="0d", t0=5.0, t_end=70.0)
    res = jv.fit(jv.OldroydB(**TRUE), data, ["t0", "eps"])
    assert bool(res.converged), res.message
    assert res.values["t0"] == pytest.approx(7.5, rel=1e-6)
    assert res.values["eps"] == pytest.approx(0.08, rel=1e-6)
    assert res.model == jv.OldroydB(**TRUE)  # the scene's parameters are not the material's


@pytest.mark.slow
def test_joint_fit_of_thinning_and_saos_shares_the_material():
    """SAOS gives G and lam, the thread eta_s as well: the joint fit of both (0D thread, 1%
    noise on each) recovers all three within 3 standard errors."""
    w = np.geomspace(1e-3, 1.0, 15)
    r = jv.rheometry.saos(jv.OldroydB(**TRUE), w)
    rng = np.random.default_rng(3)
    saos = jv.Experiment("saos", w, {n: np.asarray(getattr(r, n)) *
                                     (1 + 0.01 * rng.standard_normal(w.size))
                                     for n in ("g_storage", "g_loss")})
    t, h = _data("0d", 0.01, t=np.linspace(1.0, 200.0, 40))
    start = jv.OldroydB(G=0.03, lam=50.0, eta_s=0.6)
    res = jv.fit(start, [saos, jv.Experiment("thinning", t, h, fidelity="0d")], list(TRUE))
    assert bool(res.converged), res.message
    for n, v in TRUE.items():
        assert abs(res.values[n] - v) < 3 * res.stderr[n], (n, res.values[n], res.stderr[n])


def test_window_fit_recovers_an_exponential_stage():
    """ln h = -t/(3 lam) after a fast transient (h = 1 - 0.8 t/20 to t = 20): the window found
    lies in the exponential part and lambda_E equals lam to round-off; Newtonian linear
    thinning (h = 1 - t/100) has no exponential stage and is refused with one line."""
    lam = 40.0
    t = np.linspace(0.0, 600.0, 121)
    h = np.where(t < 20, 1 - 0.8 * t / 20, 0.2 * np.exp(-(t - 20) / (3 * lam)))
    w = th.window_fit(t, h)
    assert w.window[0] >= 20.0 and w.window[1] == 600.0
    assert w.lambda_E == pytest.approx(lam, rel=1e-10)
    line = np.linspace(0.0, 90.0, 50)
    with pytest.raises(ValueError, match="no exponential stage"):
        th.window_fit(line, 1 - line / 100)
    with pytest.raises(ValueError, match="does not fall"):
        th.window_fit(t, np.exp(t / 100), window=(0.0, 100.0))


@pytest.mark.parametrize("data, options, message", [
    (np.array([0.9, 0.8, -0.1, 0.5, 0.4]), {}, "h_min must be positive: data point 3"),
    (np.array([0.9, 0.8, 0.5, 0.7, 0.4]), {}, "h_min rises from 0.5"),
    (np.array([0.9, 0.8, 0.7]), {}, "at least 4 data points"),
    (np.array([0.9, 0.8, 0.7, 0.6, 0.5]), {"t0": 2.0}, "t0 = 2 lies after the first"),
    (np.array([0.9, 0.8, 0.7, 0.6, 0.5]), {"fidelity": "3d"}, "fidelity must be one of"),
    (np.array([0.9, 0.8, 0.7, 0.6, 0.5]), {"eps": 1.2}, "eps must lie in"),
    (np.array([0.9, 0.8, 0.7, 0.6, 0.5]), {"rate": 1.0}, "takes no option 'rate'"),
    (np.array([0.9, 0.8, 0.7, 0.6, 0.5]), {"fidelity": "0d", "n_xi": 51}, "n_xi does not"),
    (np.array([0.9, 0.8, 0.7, 0.6, 0.5]), {"t_end": 2.0}, "does not reach the last data"),
    (np.array([0.9, 0.8, 0.7, 0.6, 0.5]), {"mesh": "curved"}, "mesh must be one of"),
    (np.array([0.9, 0.8, 0.7, 0.6, 0.5]), {"fidelity": "0d", "mesh": "moving"},
     "mesh does not apply"),
])
def test_bad_thinning_data_is_refused(data, options, message):
    t = np.linspace(1.0, 5.0, data.size)
    with pytest.raises(ValueError, match=message):
        jv.Experiment("thinning", t, data, **options)


def test_scene_parameters_need_a_thinning_experiment():
    w = np.geomspace(0.1, 10, 8)
    saos = jv.Experiment("saos", w, {"g_storage": w**2 / (1 + w**2)})
    with pytest.raises(ValueError, match="t0 is a parameter of the thinning scene"):
        jv.fit(jv.OldroydB(**TRUE), saos, ["t0"])


@pytest.mark.slow
def test_points_beyond_the_run_have_no_prediction():
    """The run covers 1.25 times the data's span after t0 by default; where a fitted t0 moves
    data times beyond the run's end (2D, 21 x 5 points, t_end = 45, t0 = -20: scene times up
    to 59) or the run fails (41 points of the 1D level fail near t = 140 at the thread/drop
    corner), the points have no prediction (NaN), which the fit reports as missing."""
    f = _prediction("2d")
    h = np.asarray(f(jnp.array([TRUE["G"], TRUE["lam"], TRUE["eta_s"], 0.05, -20.0])))
    assert np.all(np.isfinite(h[TIMES + 20 <= 45.0])) and np.all(np.isnan(h[TIMES + 20 > 45.0]))
    t = np.linspace(100.0, 180.0, 9)
    exp = jv.Experiment("thinning", t, np.linspace(0.2, 0.1, 9), fidelity="1d", n_xi=41,
                        dt=1.0)
    assert math.isclose(exp.options["t_end"], 1.25 * 180.0)
    h = np.asarray(jv.predict(jv.OldroydB(**TRUE), exp)["h_min"])
    assert np.isfinite(h[0]) and np.isnan(h[-1])
    res = jv.fit(jv.OldroydB(**TRUE), exp, ["G"], max_steps=2)
    assert not bool(res.converged) and "no model prediction" in res.message
