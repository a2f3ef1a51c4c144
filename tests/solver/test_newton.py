"""Newton on a structured residual: quadratic (full) and linear (chord) convergence, result
codes, and implicit-function-theorem derivatives against central differences."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference

from jaxvisco.solver import _grid as g
from jaxvisco.solver import _newton as nt

GRID = g.Grid(21, 7)


def bratu(u, gl, lam):
    """d2u/dxi2 + 4 d2u/deta2 + lam exp(u) = p, du/deta = 0 at eta = 0, u = 0 at eta = 1,
    mirror ends in xi, and the global p fixed by mean(u) = 0.05."""
    lap = g.d2_xi(u, GRID) + 4 * g.d2_eta(u, GRID) + lam * jnp.exp(u) - gl[0]
    R = lap.at[:, 0].set(g.d_eta(u, GRID)[:, 0]).at[:, -1].set(u[:, -1])
    return R, jnp.stack([jnp.mean(u) - 0.05])


def solve(lam, **kw):
    return _solver(**kw)(lam)


@functools.cache
def _solver(**kw):
    # one compiled solve per set of options (eagerly its loops compiled op by op: 17 s)
    return jax.jit(lambda lam: nt.newton_solve(bratu, jnp.zeros((21, 7)), jnp.zeros(1), lam,
                                               **kw))


def test_full_newton_converges_quadratically():
    sol = solve(1.5)
    assert int(sol.result) == nt.SUCCESS
    e = np.asarray(sol.history)[: int(sol.iterations)]
    e = e[(e > 1e-11) & (e < 1e-1)]
    assert len(e) >= 2
    # quadratic: log e_{k+1} / log e_k -> 2
    assert np.all(np.log(e[1:]) / np.log(e[:-1]) > 1.7)


def test_chord_converges_linearly_with_fewer_factorizations():
    full = solve(1.5)
    chord = solve(1.5, chord=True, contraction=0.5)
    assert int(chord.result) == nt.SUCCESS
    assert int(chord.factorizations) < int(chord.iterations)
    assert int(chord.iterations) > int(full.iterations)
    e = np.asarray(chord.history)[: int(chord.iterations)]
    e = e[e > 1e-11]
    ratios = e[1:] / e[:-1]
    assert np.all(ratios < 1.0) and np.max(ratios[1:]) > 1e-3  # linear, not quadratic
    np.testing.assert_allclose(chord.u, full.u, atol=1e-10)


def test_host_driven_iteration_repeats_the_compiled_one():
    """``host_solve`` (three compiled pieces, the refactor decision on the host: what the time
    stepper runs) takes the same iterations, factorizations and iterates as the one-program
    ``newton_solve``: the same arithmetic, compiled apart (round-off of fusion order)."""
    kw = dict(chord=False)  # a factorization per iteration: the host's refactor path
    one = solve(1.5, implicit=False, **kw)
    opts = nt.iteration_options(kw)
    u0, g0 = jnp.zeros((21, 7)), jnp.zeros(1)
    start = jax.jit(lambda: nt.host_start(bratu, u0, g0, 1.5, max_steps=opts["max_steps"],
                                          fresh=True))
    refactor = jax.jit(lambda s, f: nt.host_refactor(bratu, s, 1.5))
    iterate = jax.jit(lambda s, f: nt.host_iterate(bratu, s, f, 1.5, **opts))
    placeholder = nt.bd.placeholder(21, 7, 1)
    host = nt.host_solve(start, refactor, iterate, placeholder, max_steps=opts["max_steps"])
    assert int(host.result) == int(one.result) == nt.SUCCESS
    assert int(one.factorizations) >= 3
    assert int(host.iterations) == int(one.iterations)
    assert int(host.factorizations) == int(one.factorizations)
    n = int(one.iterations)
    np.testing.assert_allclose(np.asarray(host.history)[:n], np.asarray(one.history)[:n],
                               rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(host.u, one.u, rtol=0, atol=1e-12)
    with pytest.raises(TypeError, match="unknown Newton options"):
        nt.iteration_options({"chrod": True})


def no_root(u, gl, args):
    """u^2 + 1 = 0 has no real root: Newton must fail, with a code, not an exception."""
    return u**2 + 1.0 + 0.0 * g.d2_xi(u, GRID), gl - 1.0


def test_failure_is_a_result_code_and_throw_raises():
    u0 = jnp.full((21, 7), 0.5)
    run = lambda throw: jax.jit(  # noqa: E731
        lambda u0: nt.newton_solve(no_root, u0, jnp.zeros(1), None, max_steps=12, throw=throw))
    bad = run(False)(u0)
    assert int(bad.result) in (nt.MAX_STEPS, nt.DIVERGED, nt.LINESEARCH)
    assert np.all(np.isfinite(np.asarray(bad.u)))  # the last accepted iterate is kept
    with pytest.raises(Exception, match="Newton"):
        jax.block_until_ready(run(True)(u0).u)


@pytest.mark.slow
def test_implicit_derivatives_match_central_differences():
    def objective(lam):
        sol = solve(lam)
        return jnp.sum(sol.u**2) + sol.g[0]

    lam0 = 1.2
    fd = central_difference(lambda s: float(objective(lam0 + s)), 0.0, 1e-5)
    assert float(jax.grad(objective)(lam0)) == pytest.approx(fd, rel=1e-6)
    assert float(jax.jacfwd(objective)(lam0)) == pytest.approx(fd, rel=1e-6)


@pytest.mark.slow
def test_chord_derivatives_are_exact_too():
    def objective(lam):
        return jnp.sum(solve(lam, chord=True, contraction=0.5).u ** 3)

    fd = central_difference(lambda s: float(objective(1.2 + s)), 0.0, 1e-5)
    assert float(jax.grad(objective)(1.2)) == pytest.approx(fd, rel=1e-6)
