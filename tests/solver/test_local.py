"""Jacobians by the chain rule on residuals in local form (linear features, then a nodewise
function): against dense jax.jacfwd on a synthetic residual with every kind of feature, on
every Eulerian and mixed (method II) scene kind, and in a whole BDF run against the coloured
assembly."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvisco as jv
from jaxvisco.solver import _banded as bd
from jaxvisco.solver import _bdf
from jaxvisco.solver import _grid as gr
from jaxvisco.solver import _local as lc
from jaxvisco.thread import _eulerian as eu
from jaxvisco.thread import _mixed as mx
from jaxvisco.thread._axisym import interior_matrices

NE = 5


def synthetic_form():
    """Fields a (every node, odd), b (interior nodes, even) and a column unknown h; features
    of every kind (xi orders 0-2 and 4, both parities, eta matrices, a node subset, an
    interpolation to the surface, column features, rates); rows on every node kind."""
    D1, D2 = gr.chebyshev_matrices(NE)
    Dp, Ep = interior_matrices(NE)
    A, B, H = tuple(range(NE)), tuple(range(NE, 2 * NE - 2)), (2 * NE - 2,)
    inner, S = tuple(range(1, NE - 1)), NE - 1
    F = lc.Feature
    feats = [F("a", A, parity="odd"), F("a_x", A, xi=1, parity="odd"),
             F("a_xx", A, xi=2, parity="odd"), F("a_e", A, eta=D1),
             F("a_xe", A, xi=1, parity="odd", eta=D1), F("a_ee", A, eta=D2),
             F("a_t", A, rate=True),
             F("b", B, nodes=inner), F("b_x", B, xi=1, nodes=inner),
             F("b_e", B, eta=Dp, nodes=inner), F("b_s", B, eta=Ep[S:S + 1], nodes=(S,)),
             F("h", H, column=True), F("h_x", H, xi=1, column=True),
             F("h_xx", H, xi=2, column=True), F("h_t", H, rate=True, column=True),
             F("h_xxxx", H, xi=4, column=True), F("a_xxxx", A, xi=4, parity="odd")]
    rows = np.concatenate([np.arange(NE), np.arange(1, NE - 1), [S]])

    def local(d):
        h = d["h"][:, None]
        ra = (d["a_t"] + jnp.sin(d["a"]) * d["a_x"] + d["a_xx"] / (1.5 + h**2)
              + 0.01 * d["a_xxxx"] * h
              + d["a_e"] * d["a_xe"] + 0.3 * d["a_ee"] * d["h_x"][:, None])
        I = slice(1, NE - 1)
        rb = d["b"] ** 2 * d["b_x"] + jnp.exp(0.2 * d["b_e"]) * d["a"][:, I] + d["a_x"][:, I]
        rh = (d["h_t"] + d["h_xx"] * d["b_s"][:, 0] + jnp.cos(d["h"]) * d["a"][:, S]
              + 0.01 * d["h_xxxx"] * d["h"] ** 2
              + d["a_e"][:, S] * d["h_x"])
        return jnp.concatenate([ra, rb, rh[:, None]], axis=1)

    return feats, local, rows


def _dense(fn, u):
    return jax.jit(jax.jacfwd(lambda z: fn(z.reshape(u.shape)).ravel()))(u.ravel())


@pytest.mark.parametrize("n, periodic", [(11, False), (12, True), (13, False)])
def test_chain_rule_jacobian_equals_dense(n, periodic):
    grid = gr.Grid(n, NE, periodic=periodic)
    feats, local, rows = synthetic_form()
    rng = np.random.default_rng(3)
    b = 2 * NE - 1
    u, u_dot = (jnp.asarray(0.4 * rng.standard_normal((n, b))) for _ in range(2))
    c = 3.7  # u_dot = c u + const, as in a BDF step
    R = lambda v: local(lc.evaluate(feats, u_dot + c * (v - u), v, grid))
    J = jax.jit(lambda u, ud: lc.assemble(feats, local, rows, ud, u, grid, c))(u, u_dot)
    dense = _dense(R, u)
    rel = jnp.max(jnp.abs(bd.to_dense(J) - dense)) / jnp.max(jnp.abs(dense))
    assert float(rel) < 1e-13  # both are exact derivatives: round-off only


def test_a_mapped_field_gets_the_maps_derivative():
    """A feature of a nodewise map of a field (``pre``: here ``g(a) = a^3 + sin(a) eta``, as
    method II's ``R = h0(Z) eta``) is differentiated through the map: against dense jacfwd,
    also where the map is the only dependence on the field (b)."""
    grid = gr.Grid(12, NE, periodic=True)
    eta = np.asarray(grid.eta)[None, :]
    D1, _ = gr.chebyshev_matrices(NE)
    A = tuple(range(NE))
    F = lc.Feature
    feats = [F("a", A), F("g", A, pre="g"), F("g_x", A, xi=1, pre="g", parity="odd"),
             F("g_xe", A, xi=1, eta=D1, pre="g"), F("g_xx", A, xi=2, pre="g"),
             F("a_t", A, rate=True)]
    maps = {"g": lambda a: a**3 + jnp.sin(a) * eta}
    local = lambda d: (d["a_t"] + d["a"] * d["g_x"] + jnp.exp(0.1 * d["g"]) * d["g_xe"]
                       + d["g_xx"] / (2.0 + d["a"] ** 2))
    rng = np.random.default_rng(6)
    u, u_dot = (jnp.asarray(0.5 * rng.standard_normal((12, NE))) for _ in range(2))
    c = 2.5
    J = jax.jit(lambda u, ud: lc.assemble(feats, local, np.arange(NE), ud, u, grid, c,
                                          maps=maps))(u, u_dot)
    dense = _dense(lambda v: local(lc.evaluate(feats, u_dot + c * (v - u), v, grid, maps)), u)
    rel = jnp.max(jnp.abs(bd.to_dense(J) - dense)) / jnp.max(jnp.abs(dense))
    assert float(rel) < 1e-13
    with pytest.raises(ValueError, match="a rate cannot be mapped"):
        F("x", A, rate=True, pre="g")


def test_a_residual_that_is_not_nodewise_is_not_assembled_right():
    """The nodewise promise matters: a row that reads a feature at another node (here the
    axis row reads a at the surface) gets a wrong Jacobian; the dense check sees it."""
    grid = gr.Grid(11, NE)
    feats, local, rows = synthetic_form()
    bad = lambda d: local(d).at[:, 0].add(d["a"][:, NE - 1] ** 2)
    rng = np.random.default_rng(4)
    u = jnp.asarray(0.4 * rng.standard_normal((11, 2 * NE - 1)))
    J = jax.jit(lambda u: lc.assemble(feats, bad, rows, u, u, grid, 1.0))(u)
    dense = _dense(lambda v: bad(lc.evaluate(feats, u + (v - u), v, grid)), u)
    assert float(jnp.max(jnp.abs(bd.to_dense(J) - dense))) > 1e-3


def test_feature_checks():
    with pytest.raises(ValueError, match="xi must be 0, 1, 2 or 4"):
        lc.Feature("f", (0, 1), xi=3)
    with pytest.raises(ValueError, match="column feature"):
        lc.Feature("f", (0, 1), column=True)
    grid = gr.Grid(11, NE)
    u = jnp.zeros((11, 4))
    overlap = [lc.Feature("f", (0, 1)), lc.Feature("g", (1, 2))]
    with pytest.raises(ValueError, match="overlap"):
        lc.assemble(overlap, lambda d: jnp.zeros((11, 4)), np.zeros(4, int), u, u, grid, 1.0)
    with pytest.raises(ValueError, match="one eta node per block row"):
        lc.assemble(overlap[:1], lambda d: jnp.zeros((11, 4)), np.zeros(3, int), u, u, grid, 1.0)
    with pytest.raises(ValueError, match="assembly must be one of"):
        jv.collapse(jv.Newtonian(1.0), n_xi=21, n_eta=5, assembly="dense")


SCENES = {
    "newtonian": (jv.Newtonian(0.79), {}),
    "labels (Oldroyd-B, lam = inf)": (jv.OldroydB(0.1, float("inf"), 0.79), {}),
    "labels, lower convected": (jv.OldroydA(0.1, float("inf"), 0.79), {}),
    "conformation, lam = inf": (jv.OldroydB(0.1, float("inf"), 0.79),
                                {"polymer_field": "conformation"}),
    "Johnson-Segalman a = 0.9": (jv.JohnsonSegalman(0.1, float("inf"), 0.9, 0.79), {}),
    "finite lam": (jv.OldroydB(0.1, 5.0, 0.79), {}),
    "FENE-P, Oh = 0": (jv.FENEP(0.1, 5.0, 50.0, 0.0), {}),
    "newtonian, moving mesh": (jv.Newtonian(0.79), {"mesh": "moving"}),
    "labels, moving mesh": (jv.OldroydB(0.1, float("inf"), 0.79), {"mesh": "moving"}),
    "Johnson-Segalman a = 0.9, moving mesh": (jv.JohnsonSegalman(0.1, float("inf"), 0.9, 0.79),
                                              {"mesh": "moving"}),
}


# the default run covers the main job's scene (labels); the rest are slow (each compiles its
# residual, its chain-rule Jacobian and a dense jacfwd: 20-35 s on 2 cores)
DEFAULT = ("labels (Oldroyd-B, lam = inf)", "newtonian, moving mesh")


@pytest.mark.parametrize("name", [n if n in DEFAULT else pytest.param(n, marks=pytest.mark.slow)
                                  for n in SCENES])
def test_every_eulerian_scene_has_its_jacobian_by_the_chain_rule(name):
    material, kw = SCENES[name]
    scene = eu.Scene(material, n_xi=11, n_eta=6, **kw)
    rng = np.random.default_rng(5)
    u0 = scene.initial_state(0.1)
    u = u0 + 0.05 * jnp.asarray(rng.standard_normal(u0.shape))
    u_dot = 0.1 * jnp.asarray(rng.standard_normal(u0.shape))
    res, jac = eu.make_residual(scene), eu.make_jacobian(scene)
    g, c = jnp.zeros((0,)), 12.5
    J = jax.jit(lambda u, ud: jac(ud, u, g, 0.0, material, c))(u, u_dot)
    dense = _dense(lambda v: res(u_dot + c * (v - u), v, g, 0.0, material)[0], u)
    rel = jnp.max(jnp.abs(bd.to_dense(J) - dense)) / jnp.max(jnp.abs(dense))
    assert float(rel) < 1e-13


@pytest.mark.slow
def test_bdf_steps_with_the_chain_rule_equal_the_coloured_ones():
    """Adaptive steps of a thread to t = 0.3, once with the scene's chain-rule Jacobian and once
    with colouring (the same residual without it): the same states to Newton's round-off."""
    material = jv.OldroydB(0.0119, float("inf"), 0.79)
    scene = eu.Scene(material, n_xi=21, n_eta=7, eps=0.1)
    chain = eu.Residual(scene)
    coloured = eu.Residual(scene, assembly="colouring")
    assert chain.jacobian is not None and coloured.jacobian is None
    u0, g0 = scene.initial_state(), jnp.zeros((0,))
    runs = [_bdf.integrate(r, u0, g0, material, t0=0.0, t_end=0.3, dt0=0.05, rtol=1e-4)
            for r in (chain, coloured)]
    assert len(runs[0].t) == len(runs[1].t) > 2
    np.testing.assert_allclose(runs[0].t, runs[1].t, rtol=1e-12)
    np.testing.assert_allclose(runs[0].u, runs[1].u, rtol=0, atol=1e-11)


MIXED = {
    "Fig. 3 (Oldroyd-B, lam = inf, Oh 0.79)": jv.OldroydB(0.0119, float("inf"), 0.79),
    "Newtonian": jv.Newtonian(0.79),
    "elastic solid (Oh = 0)": jv.OldroydB(0.0119, float("inf"), 0.0),
    "lower convected (a = -1)": jv.OldroydA(0.1, float("inf"), 0.79),
    "Fig. 3, moving mesh": jv.OldroydB(0.0119, float("inf"), 0.79),
}


@pytest.mark.parametrize("name", [n if n.startswith("Fig. 3") else
                                  pytest.param(n, marks=pytest.mark.slow) for n in MIXED])
def test_every_mixed_scene_has_its_jacobian_by_the_chain_rule(name):
    """Method II's local form (R = h0(Z) eta read through a nodewise map): the chain-rule
    Jacobian against dense jacfwd of its residual."""
    material = MIXED[name]
    scene = mx.MixedScene(material, n_xi=13, n_eta=5, eps=0.1,
                          mesh="moving" if "moving" in name else "fixed")
    rng = np.random.default_rng(7)
    u0 = scene.initial_state()
    u = u0 + 1e-2 * jnp.asarray(rng.standard_normal(u0.shape))
    u_dot = 0.1 * jnp.asarray(rng.standard_normal(u0.shape))
    res, jac = mx.make_residual(scene.structure()), mx.make_jacobian(scene.structure())
    args, g, c = (material, jnp.asarray(0.1)), jnp.zeros((0,)), 37.0
    J = jax.jit(lambda u, ud: jac(ud, u, g, 0.3, args, c))(u, u_dot)
    dense = _dense(lambda v: res(u_dot + c * (v - u), v, g, 0.3, args)[0], u)
    rel = jnp.max(jnp.abs(bd.to_dense(J) - dense)) / jnp.max(jnp.abs(dense))
    assert float(rel) < 1e-13  # both exact derivatives: round-off only
    with pytest.raises(ValueError, match="assembly must be one of"):
        jv.collapse_mixed(material, n_xi=13, n_eta=5, assembly="dense")


@pytest.mark.slow
def test_mixed_bdf_steps_with_the_chain_rule_equal_the_coloured_ones():
    """Adaptive method II steps to t = 0.3 with the chain-rule Jacobian and with colouring:
    the same states to Newton's round-off."""
    material = MIXED["Fig. 3 (Oldroyd-B, lam = inf, Oh 0.79)"]
    scene = mx.MixedScene(material, n_xi=21, n_eta=7, eps=0.1)
    chain, coloured = mx.Residual(scene), mx.Residual(scene, assembly="colouring")
    assert chain.jacobian is not None and coloured.jacobian is None
    u0, g0, args = scene.initial_state(), jnp.zeros((0,)), (material, jnp.asarray(0.1))
    runs = [_bdf.integrate(r, u0, g0, args, t0=0.0, t_end=0.3, dt0=0.05, rtol=1e-4,
                           error_weight=scene.error_weight()) for r in (chain, coloured)]
    assert len(runs[0].t) == len(runs[1].t) > 2
    np.testing.assert_allclose(runs[0].t, runs[1].t, rtol=1e-12)
    np.testing.assert_allclose(runs[0].u, runs[1].u, rtol=0, atol=1e-11)


def test_linearise_by_the_chain_rule_equals_colouring():
    """``linearise`` (K = dR/du, M = dR/du_dot at rest, for the rest-state spectrum) by the
    chain rule with ``state_coef = 0`` for M: equal to the coloured Jacobians of the residual
    (round-off)."""
    material = jv.OldroydB(0.0119, float("inf"), 0.79)
    scene = eu.Scene(material, n_xi=11, n_eta=5, eps=0.1)
    u = scene.initial_state(0.1)
    u = u + 0.01 * jnp.asarray(np.random.default_rng(8).standard_normal(u.shape))
    K, M = eu.linearise(scene, u, material)
    res, g, zero = eu.Residual(scene), jnp.zeros((0,)), jnp.zeros_like(u)
    Kc, Mc = jax.jit(lambda u: (
        bd.assemble(lambda v, g, a: res(zero, v, g, 0.0, a), u, g, material).bands,
        bd.assemble(lambda v, g, a: res(v, u, g, 0.0, a), zero, g, material).bands))(u)
    for J, ref in ((K.bands, Kc), (M.bands, Mc)):
        assert float(jnp.max(jnp.abs(J - ref)) / jnp.max(jnp.abs(ref))) < 1e-13
