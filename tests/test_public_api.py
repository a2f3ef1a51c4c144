"""Every public function called as its docstring documents it (issue 37: ``collapse_fixed``'s
docstring promised a pair where it returns a 3-tuple): each entry of ``CALLS`` makes the
documented call on a small case and checks what the docstring says comes back. A public
function without an entry fails ``test_every_public_function_has_a_documented_call``."""

import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvisco as jv

LAZY = ("fit", "fit_loss", "fit_spectrum", "predict", "window_fit")  # loaded on first use
FIG3 = jv.OldroydB(0.1, float("inf"), 0.79)
SHORT = dict(eps=0.05, n_xi=21, n_eta=7, dt=0.5, t_end=1.0, rtol=None)  # other tests' scene
A = jnp.diag(jnp.array([2.0, 0.5, 1.0]))
L = jv.shear_gradient(1.0)


def _fixed(fn):
    """What the docstring promises, traced without compiling (``jax.eval_shape``: 1 s, not
    30): the 3-tuple ``(t, h, codes)`` and its shapes. The values, and their derivatives,
    are the slow gradient tests' (tests/thread/test_eulerian.py, test_mixed.py)."""
    out = jax.eval_shape(lambda: fn(FIG3, eps=0.05, n_xi=21, n_eta=7, dt=0.5, n_steps=2))
    t, h, codes = out  # "the 3-tuple (t, h, codes)"
    assert t.shape == (3,) and h.shape == (3, 21) and codes.shape == (2,)


def _batch():
    """The batch's shapes, traced without compiling: t (B, n_steps + 1), h and z
    (B, n_steps + 1, n_xi), codes (B, n_steps)."""
    out = jax.eval_shape(lambda: jv.collapse_slender_batch(
        [FIG3, FIG3], eps=[0.05, 0.1], n_xi=21, dt=0.5, n_steps=2))
    t, h, codes, z = out
    assert t.shape == (2, 3) and h.shape == z.shape == (2, 3, 21) and codes.shape == (2, 2)
    assert out.h is h and out.z is z


def _run(fn):
    run = fn(FIG3, **SHORT)
    assert isinstance(run, jv.Collapse) and run.status == "completed", run.message
    assert run.t[-1] == pytest.approx(1.0) and run.h_min.shape == run.t.shape
    st = run.state()
    assert np.shape(st.z_surface) == np.shape(st.h) == (21,)
    return run


def _experiment():
    w = np.geomspace(0.1, 10.0, 6)
    s = jv.rheometry.saos(jv.UCM(2.0, 0.5), w)
    return jv.Experiment("saos", w, {"g_storage": s.g_storage, "g_loss": s.g_loss})


def _fit():
    res = jv.fit(jv.UCM(1.0, 1.0), [_experiment()], ["G", "lam"])
    assert isinstance(res, jv.FitResult) and res.converged
    assert isinstance(res.values["G"], float) and res.values["G"] == pytest.approx(2.0)
    assert "G" in str(res)


def _fit_loss():
    loss = jv.fit_loss(jv.UCM(1.0, 1.0), [_experiment()], ["G", "lam"], jnp.array([2.0, 0.5]))
    assert jnp.shape(loss) == () and float(loss) < 1e-20  # the truth: zero misfit


def _fit_spectrum():
    spec = jv.fit_spectrum(_experiment(), 1)
    assert isinstance(spec, jv.SpectrumFit) and spec.n_modes == 1
    np.testing.assert_allclose(spec.G, [2.0], rtol=1e-6)


def _predict():
    out = jv.predict(jv.UCM(2.0, 0.5), _experiment())
    assert set(out) == {"g_storage", "g_loss"}


def _window_fit():
    t = np.linspace(0.0, 30.0, 31)
    w = jv.window_fit(t, np.exp(-t / 6.0))  # h = exp(-t / (3 lam)), lam = 2
    assert isinstance(w, jv.WindowFit) and abs(w.lambda_E - 2.0) < 1e-12 and w.points == 31


def _equilibrium():
    res = jv.elastic_equilibrium([100.0, 50.0], n_xi=61, n_eta=9)  # test_equilibrium's
    assert isinstance(res, jv.Continuation) and res.status == "completed"
    st = res.at(50.0)
    assert isinstance(st, jv.EquilibriumState) and np.shape(st.h) == np.shape(st.z_surface)


def _solve_flow():
    sol = jv.solve_flow(jv.UCM(1.0, 1.0), lambda t, args: L, jnp.linspace(0.0, 1.0, 5))
    assert isinstance(sol, jv.FlowSolution) and np.shape(sol.A) == (5, 3, 3)


def _cache(tmp_path):
    where = jv.enable_compilation_cache(tmp_path / "cache")
    assert where is None or isinstance(where, str)


CALLS = {
    "collapse": lambda tmp: _run(jv.collapse),
    "collapse_mixed": lambda tmp: _run(jv.collapse_mixed),
    "collapse_slender": lambda tmp: _run(lambda m, n_eta, **kw: jv.collapse_slender(m, **kw)),
    "collapse_fixed": lambda tmp: _fixed(jv.collapse_fixed),
    "collapse_mixed_fixed": lambda tmp: _fixed(jv.collapse_mixed_fixed),
    "collapse_slender_fixed": lambda tmp: _fixed(
        lambda m, n_eta, **kw: jv.collapse_slender_fixed(m, **kw)),
    "collapse_slender_batch": lambda tmp: _batch(),
    "elastic_equilibrium": lambda tmp: _equilibrium(),
    "fit": lambda tmp: _fit(),
    "fit_loss": lambda tmp: _fit_loss(),
    "fit_spectrum": lambda tmp: _fit_spectrum(),
    "predict": lambda tmp: _predict(),
    "window_fit": lambda tmp: _window_fit(),
    "solve_flow": lambda tmp: _solve_flow(),
    "enable_compilation_cache": _cache,
    "UCM": lambda tmp: isinstance(jv.UCM(1.0, 2.0), jv.OldroydB) or pytest.fail("UCM"),
    "LCM": lambda tmp: isinstance(jv.LCM(1.0, 2.0), jv.OldroydA) or pytest.fail("LCM"),
    "maxwell_modes": lambda tmp: (isinstance(jv.maxwell_modes([1.0, 2.0], [0.1, 1.0]),
                                             jv.MultiMode) or pytest.fail("maxwell_modes")),
    "shear_modulus": lambda tmp: np.testing.assert_allclose(jv.shear_modulus(FIG3), 0.1),
    "parameter_names": lambda tmp: (set(jv.parameter_names(FIG3)) >= {"G", "lam"}
                                    or pytest.fail("parameter_names")),
    "invariants": lambda tmp: np.testing.assert_allclose(  # (I1^2 - A:A)/2 = 3.5
        jv.invariants(A), (3.5, 3.5, 1.0)),
    "shear_gradient": lambda tmp: np.testing.assert_allclose(L[0, 1], 1.0),
    "extension_gradient": lambda tmp: np.testing.assert_allclose(
        jnp.diag(jv.extension_gradient(2.0)), [-1.0, -1.0, 2.0]),  # v = rate (-x/2, -y/2, z)
    "finger_tensor": lambda tmp: np.testing.assert_allclose(
        jv.finger_tensor(jnp.eye(3) + L), (jnp.eye(3) + L) @ (jnp.eye(3) + L).T),
    "upper_convected": lambda tmp: np.testing.assert_allclose(
        jv.upper_convected(A, jnp.zeros((3, 3)), L), -(L @ A + A @ L.T)),
    "lower_convected": lambda tmp: np.testing.assert_allclose(
        jv.lower_convected(A, jnp.zeros((3, 3)), L), L.T @ A + A @ L),
    "slip_convected": lambda tmp: np.testing.assert_allclose(
        jv.slip_convected(A, jnp.zeros((3, 3)), L, 1.0), -(L @ A + A @ L.T)),
    "slip_velocity_gradient": lambda tmp: np.testing.assert_allclose(
        jv.slip_velocity_gradient(L, 1.0), L),
    "conformation_rate": lambda tmp: np.testing.assert_allclose(
        jv.conformation_rate(jv.UCM(1.0, 1.0), jnp.eye(3), L),
        L + L.T),  # dA/dt at A = I: L A + A L^T - (A - I)/lam
}


def test_every_public_function_has_a_documented_call():
    public = {n for n in dir(jv) if not n.startswith("_")
              and inspect.isfunction(getattr(jv, n))} | set(LAZY)
    assert public == set(CALLS), (public ^ set(CALLS))


@pytest.mark.parametrize("name", sorted(CALLS))
def test_public_function_as_documented(name, tmp_path):
    fn = getattr(jv, name)
    assert fn.__doc__ and fn.__doc__.strip(), f"{name} has no docstring"
    CALLS[name](tmp_path)
