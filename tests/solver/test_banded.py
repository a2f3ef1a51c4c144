"""Block-banded Jacobians by colouring and the block LU: against dense jax.jacfwd and dense
solves on residuals with every coupling a thread residual has (surface unknown per column,
mapping terms, parities, periodic wrap, global unknowns)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvisco.solver import _banded as bd
from jaxvisco.solver import _grid as g

N_ETA = 5


def thread_like_residual(grid, periodic):
    """Two fields on (xi, eta) plus a surface height h per column and one global p:
    nonlinear, mapped (r = h eta), FD4 in xi with parities, Chebyshev in eta, and a
    volume-like global row."""
    par = "even"

    def fn(u, gl, args):
        n = grid.n_xi
        f1 = u[:, :N_ETA]
        f2 = u[:, N_ETA:2 * N_ETA]
        h = u[:, -1]
        H = jnp.broadcast_to(h[:, None], f1.shape) * jnp.asarray(grid.eta)[None, :] + 1.0
        m = g.metric(H, jnp.broadcast_to(jnp.asarray(grid.xi)[:, None], f1.shape), grid) \
            if not periodic else None
        d1 = g.d_xi(f1 * f2, grid, parity=par) + g.d2_xi(jnp.sin(f1), grid, parity=par)
        d2 = g.d_eta(f2**2, grid) * H + g.d_xi_eta(f1, grid, parity="odd" if not periodic else par)
        if m is not None:
            d2 = d2 + g.d_r(f2, m, grid) * f1
        rh = g.d2_xi(h, grid, parity=par) + h**3 + f1[:, -1] * gl[0] + f2[:, 0]
        R = jnp.concatenate([d1 + gl[0] * f2, d2, rh[:, None]], axis=1)
        Rg = jnp.stack([jnp.sum(h**2 * f1[:, 0]) + gl[0] ** 2])
        del n, args
        return R, Rg

    return fn


def _random_point(n, b, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(0.3 * rng.standard_normal((n, b))), jnp.asarray([0.7])


def _dense_jacobian(fn, u, gl):
    def flat(z):
        uu = z[: u.size].reshape(u.shape)
        R, Rg = fn(uu, z[u.size:], None)
        return jnp.concatenate([R.ravel(), Rg])

    return jax.jit(jax.jacfwd(flat))(jnp.concatenate([u.ravel(), gl]))


@pytest.mark.parametrize("n, periodic", [(11, False), (12, True), (10, True), (13, False)])
def test_structured_jacobian_equals_dense(n, periodic):
    grid = g.Grid(n, N_ETA, periodic=periodic)
    fn = thread_like_residual(grid, periodic)
    u, gl = _random_point(n, 2 * N_ETA + 1)
    J = jax.jit(lambda u, gl: bd.assemble(fn, u, gl, periodic=periodic))(u, gl)
    dense = _dense_jacobian(fn, u, gl)
    rel = jnp.max(jnp.abs(bd.to_dense(J) - dense)) / jnp.max(jnp.abs(dense))
    assert float(rel) < 1e-12
    # the band really is the pattern: nothing outside +-2 columns in the dense Jacobian
    x = jnp.asarray(np.random.default_rng(1).standard_normal(u.shape))
    y = jnp.asarray([0.3])
    R, Rg = bd.matvec(J, x, y)
    ref = dense @ jnp.concatenate([x.ravel(), y])
    np.testing.assert_allclose(jnp.concatenate([R.ravel(), Rg]), ref, rtol=1e-12, atol=1e-12)


def _shifted_jacobian(n, periodic, m):
    """The thread-like Jacobian shifted by 5 I (well conditioned for the LU tests), with
    ``m`` (0 or 1) global unknowns, at a random point."""
    grid = g.Grid(n, N_ETA, periodic=periodic)
    fn0 = thread_like_residual(grid, periodic)
    if m == 0:
        fn = lambda u, gl, args: (fn0(u, jnp.asarray([0.7]), args)[0] + 5.0 * u, jnp.zeros(0))
        gl = jnp.zeros(0)
    else:
        fn = lambda u, gl, args: (fn0(u, gl, args)[0] + 5.0 * u, fn0(u, gl, args)[1])
        gl = jnp.asarray([0.7])
    u, _ = _random_point(n, 2 * N_ETA + 1)
    return jax.jit(lambda u, gl: bd.assemble(fn, u, gl, periodic=periodic))(u, gl)


@pytest.mark.parametrize("n, periodic, m", [(11, False, 1), (13, False, 0), (12, True, 1),
                                            (11, True, 0)])
def test_block_lu_solves_to_roundoff(n, periodic, m):
    J = _shifted_jacobian(n, periodic, m)
    b = J.shape[1]
    F = jax.jit(bd.factor)(J)
    A = np.asarray(bd.to_dense(J))
    rng = np.random.default_rng(2)
    r, rg = jnp.asarray(rng.standard_normal((n, b))), jnp.asarray(rng.standard_normal(m))
    rhs = np.concatenate([np.asarray(r).ravel(), np.asarray(rg)])
    cond = np.linalg.cond(A)
    for solver, M in ((bd.solve, A), (bd.solve_transpose, A.T)):
        x, y = jax.jit(solver)(F, r, rg)
        z = np.concatenate([np.asarray(x).ravel(), np.asarray(y)])
        ref = np.linalg.solve(M, rhs)
        # backward-stable solves: error <= cond * eps * a modest growth factor
        assert np.max(np.abs(z - ref)) / np.max(np.abs(ref)) < 1e3 * cond * np.finfo(float).eps
        assert np.max(np.abs(M @ z - rhs)) < 1e-10 * np.max(np.abs(rhs)) * max(1, cond / 1e3)


@pytest.mark.parametrize("n, periodic, m, parts", [
    (42, True, 1, 3), pytest.param(57, False, 1, 4, marks=pytest.mark.slow),
    pytest.param(40, False, 0, 2, marks=pytest.mark.slow),
    pytest.param(31, False, 0, 2, marks=pytest.mark.slow)])
def test_partitioned_factorization_equals_the_scan_lu(n, periodic, m, parts):
    """The accelerator factorization (interiors factored as one batched scan, separators by
    their Schur complement) against the scan LU on the same thread-like Jacobian: solves and
    transpose solves agree to round-off (a cond * eps bound), also where the last interior
    is padded (57 = 4 x 13 + 6 - 1) and through the periodic/global border; and reverse-mode
    differentiation of its solve is its transpose solve."""
    J = _shifted_jacobian(n, periodic, m)
    b = J.shape[1]
    scan = jax.jit(lambda J: bd.factor(J, method="scan"))(J)
    part = jax.jit(lambda J: bd.factor(J, method="partitioned", parts=parts))(J)
    assert isinstance(part.band, bd._PartLU) and isinstance(scan.band, bd._BandLU)
    cond = np.linalg.cond(np.asarray(jax.jit(bd.to_dense)(J)))
    rng = np.random.default_rng(3)
    r, rg = jnp.asarray(rng.standard_normal((n, b))), jnp.asarray(rng.standard_normal(m))
    w = jnp.asarray(rng.standard_normal((n, b)))

    @jax.jit
    def solves(scan, part, r, rg, w):
        flat = lambda xy: jnp.concatenate([xy[0].ravel(), xy[1]])
        out = [flat(solver(F, r, rg)) for solver in (bd.solve, bd.solve_transpose)
               for F in (scan, part)]
        grad = jax.grad(lambda r: jnp.sum(w * bd.solve(part, r, rg)[0]))(r)
        return out, grad, bd.solve_transpose(part, w, jnp.zeros_like(rg))[0]

    (a, c, aT, cT), grad, ref = solves(scan, part, r, rg, w)
    for x, y in ((a, c), (aT, cT)):
        assert np.max(np.abs(x - y)) / np.max(np.abs(x)) < 1e3 * cond * np.finfo(float).eps
    np.testing.assert_allclose(grad, ref, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(ref))))
    assert bd.default_method() == ("scan" if jax.default_backend() == "cpu" else "partitioned")


@pytest.mark.parametrize("n, periodic, m", [(6, False, 0), (13, False, 1), (12, True, 1),
                                            (8, True, 0)])
def test_two_ended_factorization_equals_the_scan_lu(n, periodic, m):
    """The two-ended block LU (top and bottom eliminated towards the two middle columns),
    in one program and as :func:`factor_parallel`'s programs side by side, against the scan
    LU: solves and transpose solves agree to round-off (a cond * eps bound) on even and odd
    lengths, the shortest one it cuts (6 interior columns) and through the periodic/global
    border; reverse-mode differentiation of its solve is its transpose solve; and
    ``factor_parallel`` takes the memory of the factors it is given."""
    from concurrent.futures import ThreadPoolExecutor

    J = _shifted_jacobian(n, periodic, m)
    b = J.shape[1]
    scan = jax.jit(lambda J: bd.factor(J, method="scan"))(J)
    inline = jax.jit(lambda J: bd.factor(J, method="two-ended"))(J)
    with ThreadPoolExecutor(max_workers=1) as pool:
        first = bd.factor_parallel(J, pool)
        side = bd.factor_parallel(J, pool, old=first)
        with pytest.raises(ValueError, match="two-ended"):
            bd.factor_parallel(J, pool, old=scan)
    assert first.band.top.inv.is_deleted() and first.AinvB.is_deleted()
    assert isinstance(inline.band, bd._TwistLU) and isinstance(side.band, bd._TwistLU)
    cond = np.linalg.cond(np.asarray(jax.jit(bd.to_dense)(J)))
    rng = np.random.default_rng(4)
    r, rg = jnp.asarray(rng.standard_normal((n, b))), jnp.asarray(rng.standard_normal(m))
    w = jnp.asarray(rng.standard_normal((n, b)))
    flat = lambda xy: np.concatenate([np.asarray(xy[0]).ravel(), np.asarray(xy[1])])
    for solver in (bd.solve, bd.solve_transpose):
        ref = flat(jax.jit(solver)(scan, r, rg))
        for F in (inline, side):
            x = flat(jax.jit(solver)(F, r, rg))
            assert np.max(np.abs(x - ref)) / np.max(np.abs(ref)) < 1e3 * cond * np.finfo(float).eps
    grad = jax.jit(jax.grad(lambda r: jnp.sum(w * bd.solve(side, r, rg)[0])))(r)
    ref = jax.jit(bd.solve_transpose)(side, w, jnp.zeros_like(rg))[0]
    np.testing.assert_allclose(grad, ref, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(ref))))


def test_colouring_separates_columns():
    for n in range(5, 23):
        for periodic in (False, True):
            c, ncol = bd.colouring(n, periodic)
            for i in range(n):
                for j in range(i + 1, n):
                    dist = min(j - i, n - (j - i)) if periodic else j - i
                    if c[i] == c[j]:
                        assert dist >= 5
            assert ncol <= 9


def test_coo_triplets_rebuild_the_dense_matrix():
    rng = np.random.default_rng(3)
    n, b = 9, 3
    bands = jnp.asarray(rng.standard_normal((n, bd.WIDTH, b, b)))
    J = bd.BandedJacobian(bands=bands, ug=jnp.zeros((n, b, 0)), gu=jnp.zeros((0, n, b)),
                          gg=jnp.zeros((0, 0)), periodic=False)
    rows, cols, vals = bd.coo(J)
    A = np.zeros((n * b, n * b))
    np.add.at(A, (rows, cols), vals)
    np.testing.assert_array_equal(A, np.asarray(bd.to_dense(J)))
