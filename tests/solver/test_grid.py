"""Discretisation: spectral Chebyshev derivatives and quadrature, FD4 of order 4 with each
parity and periodically, mapped derivatives and quadratures on a curved domain. Orders are
fitted by least squares over a refinement sequence (as diffrax's test_ode_order)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxvisco.solver import _grid as g


def fitted_order(hs, errors):
    return np.polyfit(np.log(hs), np.log(errors), 1)[0]


def test_chebyshev_derivatives_converge_spectrally():
    f = lambda x: np.exp(np.sin(3 * x))
    f1 = lambda x: 3 * np.cos(3 * x) * f(x)
    f2 = lambda x: (9 * np.cos(3 * x) ** 2 - 9 * np.sin(3 * x)) * f(x)
    errs = []
    for n in (8, 12, 16, 24, 32):
        x = g.chebyshev_points(n)
        D1, D2 = g.chebyshev_matrices(n)
        errs.append((np.max(np.abs(D1 @ f(x) - f1(x))), np.max(np.abs(D2 @ f(x) - f2(x)))))
    errs = np.array(errs)
    ns = np.array([8, 12, 16, 24])
    # exponential decay: log10(error) falls linearly in n, faster than 0.4 decades a point
    for k in range(2):
        assert np.polyfit(ns, np.log10(errs[:4, k]), 1)[0] < -0.4
    assert errs[-1, 0] < 1e-11 and errs[-1, 1] < 1e-8  # round-off level at n = 32


def test_chebyshev_exact_on_polynomials():
    n = 9
    x = g.chebyshev_points(n)
    D1, D2 = g.chebyshev_matrices(n)
    p = x**8 - 3 * x**5 + x
    np.testing.assert_allclose(D1 @ p, 8 * x**7 - 15 * x**4 + 1, atol=1e-11)
    np.testing.assert_allclose(D2 @ p, 56 * x**6 - 60 * x**3, atol=1e-9)


@pytest.mark.parametrize("n", [5, 6, 11, 12])
def test_clenshaw_curtis_exact_on_polynomials(n):
    x = g.chebyshev_points(n)
    w = g.clenshaw_curtis_weights(n)
    for k in range(n):  # exact up to degree n - 1
        assert np.sum(w * x**k) == pytest.approx(1 / (k + 1), rel=1e-13, abs=1e-14)


def _fd_errors(parity, periodic, ns):
    errs1, errs2, hs = [], [], []
    for n in ns:
        grid = g.Grid(n, 3, length=2 * np.pi, periodic=periodic)
        x = grid.xi
        if periodic:
            u, u1, u2 = np.exp(np.sin(x)), np.cos(x) * np.exp(np.sin(x)), (
                np.cos(x) ** 2 - np.sin(x)) * np.exp(np.sin(x))
        elif parity == "even":  # even about 0 and 2 pi, not periodic-trivial
            u, u1, u2 = np.cos(x / 2) ** 3, -1.5 * np.cos(x / 2) ** 2 * np.sin(x / 2), (
                1.5 * np.cos(x / 2) * np.sin(x / 2) ** 2 - 0.75 * np.cos(x / 2) ** 3)
        else:  # z-like: odd about 0 and about its value at 2 pi
            u, u1, u2 = x + np.sin(x / 2), 1 + 0.5 * np.cos(x / 2), -0.25 * np.sin(x / 2)
        U = jnp.asarray(np.repeat(u[:, None], 3, axis=1))
        e1 = np.max(np.abs(np.asarray(g.d_xi(U, grid, parity=parity))[:, 0] - u1))
        e2 = np.max(np.abs(np.asarray(g.d2_xi(U, grid, parity=parity))[:, 0] - u2))
        errs1.append(e1)
        errs2.append(e2)
        hs.append(grid.h)
    return np.array(hs), np.array(errs1), np.array(errs2)


@pytest.mark.parametrize("parity, periodic", [("even", False), ("odd", False), ("even", True)])
def test_fd4_converges_at_order_4(parity, periodic):
    hs, e1, e2 = _fd_errors(parity, periodic, [21, 41, 81, 161])
    assert fitted_order(hs, e1) == pytest.approx(4.0, abs=0.25)
    assert fitted_order(hs, e2) == pytest.approx(4.0, abs=0.25)


def test_wrong_parity_loses_accuracy():
    """An odd field differentiated as even is wrong at the ends (the test can fail)."""
    grid = g.Grid(81, 3)
    x = grid.xi
    U = jnp.asarray(np.repeat(np.sin(x / 2)[:, None], 3, axis=1))
    good = np.asarray(g.d_xi(U, grid, parity="odd"))[:, 0]
    bad = np.asarray(g.d_xi(U, grid, parity="even"))[:, 0]
    exact = 0.5 * np.cos(x / 2)
    assert np.max(np.abs(good - exact)) < 1e-6 < np.max(np.abs(bad - exact))


def _curved(n_xi, n_eta):
    """r = h(xi) eta (1 + 0.1 eta^2 sin^2(xi/2)), z = xi + 0.05 eta^2 sin(xi): a curved,
    mirror-symmetric mapping (r even in xi, z odd about 0 and 2 pi)."""
    grid = g.Grid(n_xi, n_eta)
    XI, ETA = grid.mesh()
    h = 1 - 0.3 * np.cos(XI / 2)
    r = h * ETA * (1 + 0.1 * ETA**2 * np.sin(XI / 2) ** 2)
    z = XI + 0.05 * ETA**2 * np.sin(XI)
    return grid, g.metric(jnp.asarray(r), jnp.asarray(z), grid)


def test_mapped_derivatives_converge_at_order_4():
    """u = r^2 cos(z/2): mapped d/dr and d/dz against the exact ones, FD4 in xi dominant."""
    hs, er, ez = [], [], []
    for n in (41, 81, 161, 321):
        grid, m = _curved(n, 15)
        r, z = np.asarray(m.r), np.asarray(m.z)
        u = jnp.asarray(r**2 * np.cos(z / 2))
        er.append(np.max(np.abs(np.asarray(g.d_r(u, m, grid)) - 2 * r * np.cos(z / 2))))
        ez.append(np.max(np.abs(np.asarray(g.d_z(u, m, grid)) + 0.5 * r**2 * np.sin(z / 2))))
        hs.append(grid.h)
    assert fitted_order(hs, er) == pytest.approx(4.0, abs=0.3)
    assert fitted_order(hs, ez) == pytest.approx(4.0, abs=0.3)


def test_volume_and_area_quadratures():
    """r = h(xi) eta, z = xi: V = pi int h^2 dz, area = 2 pi int h sqrt(1 + h'^2) dz.
    Fourth order in xi; references from 20001-point composite Simpson."""
    zf = np.linspace(0, 2 * np.pi, 20001)
    hf = 1 - 0.3 * np.cos(zf / 2)
    hpf = 0.15 * np.sin(zf / 2)

    def simpson(f):
        dz = zf[1] - zf[0]
        return dz / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())

    V_ref, A_ref = simpson(np.pi * hf**2), simpson(2 * np.pi * hf * np.sqrt(1 + hpf**2))
    hs, ev, ea = [], [], []
    for n in (41, 81, 161, 321):  # the asymptotic range (error ratios 13.7, 14.9, ... -> 16)
        grid = g.Grid(n, 7)
        XI, ETA = grid.mesh()
        h = 1 - 0.3 * np.cos(XI / 2)
        m = g.metric(jnp.asarray(h * ETA), jnp.asarray(XI), grid)
        ev.append(abs(float(g.volume(m, grid)) - V_ref))
        ea.append(abs(float(g.surface_area(m, grid)) - A_ref))
        hs.append(grid.h)
    assert ev[-1] < 1e-9 and ea[-1] < 1e-8
    assert fitted_order(hs, ea) == pytest.approx(4.0, abs=0.3)


def test_curved_volume_is_exact_to_quadrature_order():
    """On the curved mapping the volume converges under refinement in both directions."""
    vols = [float(g.volume(m, grid)) for grid, m in (_curved(n, k) for n, k in
                                                     ((81, 11), (161, 15), (321, 21)))]
    assert abs(vols[1] - vols[2]) < abs(vols[0] - vols[1]) / 10


@pytest.mark.parametrize(
    "args, match",
    [((4, 5), "n_xi"), ((5, 2), "n_eta"), ((10.5, 5), "n_xi")],
)
def test_grid_validation(args, match):
    with pytest.raises(ValueError, match=match):
        g.Grid(*args)


def test_grid_rejects_bad_length():
    with pytest.raises(ValueError, match="length"):
        g.Grid(11, 5, length=-1.0)
    with pytest.raises(ValueError, match="length"):
        g.Grid(11, 5, length=float("inf"))


# --------------------------------------------------------------------------- staggered xi


def _staggered_errors(ns):
    """Errors of the four staggered operators on fields with the thread's parities:
    u = cos(xi/2) + 0.3 cos(xi) (even about both mirrors), w = xi + 0.2 sin(xi) (odd about
    its end values), q = exp(cos(xi)) on the half nodes (even)."""
    out = []
    for n in ns:
        grid = g.Grid(n, 3)
        x, xh = grid.xi, grid.xi_half
        col = lambda f: jnp.asarray(np.repeat(f[:, None], 3, axis=1))
        u, w = col(np.cos(x / 2) + 0.3 * np.cos(x)), col(x + 0.2 * np.sin(x))
        q = col(np.exp(np.cos(xh)))
        errs = [
            g.to_half(u, grid)[:, 0] - (np.cos(xh / 2) + 0.3 * np.cos(xh)),
            g.d_to_half(u, grid)[:, 0] - (-0.5 * np.sin(xh / 2) - 0.3 * np.sin(xh)),
            g.to_half(w, grid, parity="odd")[:, 0] - (xh + 0.2 * np.sin(xh)),
            g.d_to_half(w, grid, parity="odd")[:, 0] - (1 + 0.2 * np.cos(xh)),
            g.from_half(q, grid)[:, 0] - np.exp(np.cos(x)),
            g.d_from_half(q, grid)[:, 0] + np.sin(x) * np.exp(np.cos(x)),
        ]
        out.append([float(np.max(np.abs(np.asarray(e)))) for e in errs])
    return [2 * np.pi / (n - 1) for n in ns], np.asarray(out)


def test_staggered_operators_converge_at_order_4():
    hs, E = _staggered_errors([21, 41, 81, 161])
    for k in range(E.shape[1]):
        assert fitted_order(hs, E[:, k]) == pytest.approx(4.0, abs=0.3), k


def test_staggered_gradient_sees_the_sawtooth():
    """The reason for the half nodes: the centred FD4 derivative of a node sawtooth is zero
    (its symbol vanishes at the grid wavenumber), the staggered derivative of a half-node
    sawtooth is not (56/(24 h) in the interior), and interpolation to the nodes removes it."""
    grid = g.Grid(41, 3)
    saw = jnp.asarray(np.repeat(((-1.0) ** np.arange(41))[:, None], 3, axis=1))
    assert float(jnp.max(jnp.abs(g.d_xi(saw, grid)[3:-3]))) < 1e-12
    saw_h = jnp.asarray(np.repeat(((-1.0) ** np.arange(40))[:, None], 3, axis=1))
    d = np.asarray(g.d_from_half(saw_h, grid))[3:-3, 0]
    np.testing.assert_allclose(np.abs(d), 56 / (24 * grid.h), rtol=1e-12)
    assert float(jnp.max(jnp.abs(g.from_half(saw_h, grid)[3:-3]))) < 1e-12
