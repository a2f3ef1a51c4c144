"""Discretisation of the thread domain: Chebyshev collocation in eta, 4th-order finite
differences in xi, metric terms of a boundary-fitted mapping and quadratures.

Contract:

- eta in [0, 1] on Chebyshev Gauss-Lobatto points ``eta_j = (1 - cos(pi j / (n - 1))) / 2``,
  so ``eta_0 = 0`` is the axis and ``eta_{n-1} = 1`` the free surface.
- xi on a uniform grid. ``Grid(periodic=False)`` has points ``xi_i = i h``, i = 0..n-1, with
  mirror planes at both ends (``h = length / (n - 1)``); ``periodic=True`` has
  ``xi_i = i h`` with ``h = length / n``.
- At a mirror end every field declares its parity. An ``"even"`` field reflects,
  ``u(end - s) = u(end + s)``; an ``"odd"`` field reflects about its end value,
  ``u(end + s) = 2 u(end) - u(end - s)``. For a genuinely odd field the end value is 0, so
  this is ``u -> -u``. For a coordinate like z it is the right extension.
- Derivatives act on arrays of shape (n_xi, n_eta, ...): xi is axis 0, eta axis 1.
- Operators are pure functions; the grid is a frozen, validated equinox Module whose sizes
  and lengths are static.
"""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

PARITIES = ("even", "odd")


def chebyshev_points(n: int) -> np.ndarray:
    """Gauss-Lobatto points on [0, 1], increasing: ``(1 - cos(pi j/(n-1)))/2``."""
    if n < 2:
        raise ValueError(f"need at least 2 Chebyshev points, got {n}")
    return 0.5 * (1.0 - np.cos(np.pi * np.arange(n) / (n - 1)))


def chebyshev_matrices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """First and second differentiation matrices on the points of :func:`chebyshev_points`.

    Built from the barycentric formula on x in [-1, 1] (Trefethen, *Spectral Methods in
    MATLAB*, cheb), with the diagonal from the negative row sums, then mapped to
    ``eta = (1 - x)/2``, so ``d/deta = -2 d/dx``.
    """
    N = n - 1
    x = np.cos(np.pi * np.arange(n) / N)
    c = np.ones(n)
    c[0] = c[-1] = 2.0
    c *= (-1.0) ** np.arange(n)
    dX = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (dX + np.eye(n))
    D -= np.diag(D.sum(axis=1))
    D1 = -2.0 * D
    D2 = D1 @ D1
    D2 -= np.diag(D2.sum(axis=1))  # exact on constants
    return D1, D2


def clenshaw_curtis_weights(n: int) -> np.ndarray:
    """Clenshaw-Curtis weights on the points of :func:`chebyshev_points` for [0, 1]."""
    N = n - 1
    theta = np.pi * np.arange(n) / N
    w = np.zeros(n)
    v = np.ones(N - 1)
    interior = slice(1, N)
    if N % 2 == 0:
        w[0] = w[N] = 1.0 / (N**2 - 1)
        for k in range(1, N // 2):
            v -= 2.0 * np.cos(2 * k * theta[interior]) / (4 * k**2 - 1)
        v -= np.cos(N * theta[interior]) / (N**2 - 1)
    else:
        w[0] = w[N] = 1.0 / N**2
        for k in range(1, (N - 1) // 2 + 1):
            v -= 2.0 * np.cos(2 * k * theta[interior]) / (4 * k**2 - 1)
    w[interior] = 2.0 * v / N
    return 0.5 * w  # [-1, 1] -> [0, 1]


class Grid(eqx.Module, strict=True):
    """A (xi, eta) grid: ``n_xi`` uniform points on ``[0, length]`` and ``n_eta`` Chebyshev
    points on [0, 1]. Frozen and validated at construction."""

    n_xi: int = eqx.field(static=True)
    n_eta: int = eqx.field(static=True)
    length: float = eqx.field(static=True)
    periodic: bool = eqx.field(static=True)

    def __init__(self, n_xi: int, n_eta: int, *, length: float = 2 * math.pi,
                 periodic: bool = False):
        if int(n_xi) != n_xi or n_xi < 5:
            raise ValueError(f"n_xi must be an integer >= 5 (the FD4 stencil), got {n_xi}")
        if int(n_eta) != n_eta or n_eta < 3:
            raise ValueError(f"n_eta must be an integer >= 3, got {n_eta}")
        if not (math.isfinite(length) and length > 0):
            raise ValueError(f"length must be finite and positive, got {length}")
        self.n_xi = int(n_xi)
        self.n_eta = int(n_eta)
        self.length = float(length)
        self.periodic = bool(periodic)

    @property
    def h(self) -> float:
        return self.length / (self.n_xi if self.periodic else self.n_xi - 1)

    @property
    def xi(self) -> np.ndarray:
        return self.h * np.arange(self.n_xi)

    @property
    def xi_half(self) -> np.ndarray:
        """The n_xi - 1 half nodes ``xi_{i+1/2}`` (mirror ends)."""
        return self.h * (np.arange(self.n_xi - 1) + 0.5)

    @property
    def eta(self) -> np.ndarray:
        return chebyshev_points(self.n_eta)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """``(XI, ETA)`` of shape (n_xi, n_eta)."""
        return np.meshgrid(self.xi, self.eta, indexing="ij")


# --------------------------------------------------------------------------- xi: FD4


def _pad(u: Array, parity: str, periodic: bool) -> Array:
    """Two ghost values at each end of axis 0."""
    if periodic:
        return jnp.concatenate([u[-2:], u, u[:2]], axis=0)
    if parity not in PARITIES:
        raise ValueError(f"parity must be one of {PARITIES}, got {parity!r}")
    lo = u[2:0:-1]  # u_2, u_1 mirrored to u_{-2}, u_{-1}
    hi = u[-2:-4:-1]  # u_{n-2}, u_{n-3} mirrored to u_n, u_{n+1}
    if parity == "odd":
        lo = 2 * u[0] - lo
        hi = 2 * u[-1] - hi
    return jnp.concatenate([lo, u, hi], axis=0)


def d_xi(u: Array, grid: Grid, *, parity: str = "even") -> Array:
    """4th-order centred first derivative along xi (axis 0):
    ``(-u_{i+2} + 8 u_{i+1} - 8 u_{i-1} + u_{i-2}) / (12 h)``."""
    p = _pad(u, parity, grid.periodic)
    return (-p[4:] + 8 * p[3:-1] - 8 * p[1:-3] + p[:-4]) / (12 * grid.h)


def d2_xi(u: Array, grid: Grid, *, parity: str = "even") -> Array:
    """4th-order centred second derivative along xi:
    ``(-u_{i+2} + 16 u_{i+1} - 30 u_i + 16 u_{i-1} - u_{i-2}) / (12 h^2)``."""
    p = _pad(u, parity, grid.periodic)
    return (-p[4:] + 16 * p[3:-1] - 30 * p[2:-2] + 16 * p[1:-3] - p[:-4]) / (12 * grid.h**2)


def d4_xi(u: Array, grid: Grid, *, parity: str = "even") -> Array:
    """2nd-order centred fourth derivative along xi, on the same five points:
    ``(u_{i+2} - 4 u_{i+1} + 6 u_i - 4 u_{i-1} + u_{i-2}) / h^4``; times ``h^4`` it is the
    undivided difference that damps the odd-even mode (which ``d_xi`` does not see)."""
    p = _pad(u, parity, grid.periodic)
    return (p[4:] - 4 * p[3:-1] + 6 * p[2:-2] - 4 * p[1:-3] + p[:-4]) / grid.h**4


def d_eta(u: Array, grid: Grid) -> Array:
    """Chebyshev first derivative along eta (axis 1)."""
    D1, _ = chebyshev_matrices(grid.n_eta)
    return jnp.einsum("jk,ik...->ij...", jnp.asarray(D1), u)


def d2_eta(u: Array, grid: Grid) -> Array:
    """Chebyshev second derivative along eta (axis 1)."""
    _, D2 = chebyshev_matrices(grid.n_eta)
    return jnp.einsum("jk,ik...->ij...", jnp.asarray(D2), u)


def d_xi_eta(u: Array, grid: Grid, *, parity: str = "even") -> Array:
    """Mixed derivative ``d^2 u / (dxi deta)``: FD4 in xi of the Chebyshev eta-derivative
    (the eta derivative keeps the xi parity)."""
    return d_xi(d_eta(u, grid), grid, parity=parity)


# --------------------------------------------------------------------------- xi: staggered


def _require_mirrors(grid: Grid) -> None:
    if grid.periodic:
        raise ValueError("the staggered xi operators are defined for mirror ends only")


def to_half(u: Array, grid: Grid, *, parity: str = "even") -> Array:
    """4th-order interpolation from the xi nodes to the n_xi - 1 half nodes
    ``xi_{i+1/2}``: ``(-u_{i-1} + 9 u_i + 9 u_{i+1} - u_{i+2}) / 16`` (ghosts by parity)."""
    _require_mirrors(grid)
    p = _pad(u, parity, False)
    n = grid.n_xi
    return (-p[1:n] + 9 * p[2:n + 1] + 9 * p[3:n + 2] - p[4:n + 3]) / 16


def d_to_half(u: Array, grid: Grid, *, parity: str = "even") -> Array:
    """4th-order staggered first derivative at the half nodes:
    ``(u_{i-1} - 27 u_i + 27 u_{i+1} - u_{i+2}) / (24 h)``."""
    _require_mirrors(grid)
    p = _pad(u, parity, False)
    n = grid.n_xi
    return (p[1:n] - 27 * p[2:n + 1] + 27 * p[3:n + 2] - p[4:n + 3]) / (24 * grid.h)


def _pad_half(q: Array) -> Array:
    """Two ghost half-node values at each end for a field even about the mirror planes
    (which lie midway between the ghost and the first half node)."""
    return jnp.concatenate([q[1::-1], q, q[-1:-3:-1]], axis=0)


def from_half(q: Array, grid: Grid) -> Array:
    """4th-order interpolation of an even half-node field ``q`` (n_xi - 1 values) to the
    xi nodes: ``(-q_{i-3/2} + 9 q_{i-1/2} + 9 q_{i+1/2} - q_{i+3/2}) / 16``."""
    _require_mirrors(grid)
    Q = _pad_half(q)
    n = grid.n_xi
    return (-Q[0:n] + 9 * Q[1:n + 1] + 9 * Q[2:n + 2] - Q[3:n + 3]) / 16


def d_from_half(q: Array, grid: Grid) -> Array:
    """4th-order staggered first derivative of an even half-node field at the xi nodes:
    ``(q_{i-3/2} - 27 q_{i-1/2} + 27 q_{i+1/2} - q_{i+3/2}) / (24 h)``. Unlike the centred
    stencil on the nodes, its symbol does not vanish at the grid wavenumber: a sawtooth
    on the half nodes has a nonzero gradient on the nodes."""
    _require_mirrors(grid)
    Q = _pad_half(q)
    n = grid.n_xi
    return (Q[0:n] - 27 * Q[1:n + 1] + 27 * Q[2:n + 2] - Q[3:n + 3]) / (24 * grid.h)


# --------------------------------------------------------------------------- mapping


class Metric(eqx.Module, strict=True):
    """Metric terms of a mapping ``r(xi, eta), z(xi, eta)`` on a grid.

    With ``J = r_xi z_eta - r_eta z_xi`` the chain rule gives
    ``d/dr = (z_eta d/dxi - z_xi d/deta) / J`` and ``d/dz = (r_xi d/deta - r_eta d/dxi) / J``.
    """

    r: Array
    z: Array
    r_xi: Array
    r_eta: Array
    z_xi: Array
    z_eta: Array
    jacobian: Array


def metric(r: Array, z: Array, grid: Grid) -> Metric:
    """Metric of a mapping; ``r`` is even in xi at mirror ends, ``z`` odd about its end
    values (see the module docstring)."""
    r_xi = d_xi(r, grid, parity="even")
    z_xi = d_xi(z, grid, parity="odd")
    r_eta = d_eta(r, grid)
    z_eta = d_eta(z, grid)
    return Metric(r=r, z=z, r_xi=r_xi, r_eta=r_eta, z_xi=z_xi, z_eta=z_eta,
                  jacobian=r_xi * z_eta - r_eta * z_xi)


def d_r(u: Array, m: Metric, grid: Grid, *, parity: str = "even") -> Array:
    """``du/dr`` on a mapped grid (chain rule through :class:`Metric`)."""
    return (m.z_eta * d_xi(u, grid, parity=parity) - m.z_xi * d_eta(u, grid)) / m.jacobian


def d_z(u: Array, m: Metric, grid: Grid, *, parity: str = "even") -> Array:
    """``du/dz`` on a mapped grid (chain rule through :class:`Metric`)."""
    return (m.r_xi * d_eta(u, grid) - m.r_eta * d_xi(u, grid, parity=parity)) / m.jacobian


def xi_weights(grid: Grid) -> np.ndarray:
    """Quadrature weights in xi: uniform for a periodic grid (spectral for smooth periodic
    integrands); otherwise Gregory's 4th-order end-corrected trapezoid
    ``h [3/8, 7/6, 23/24, 1, ..., 1, 23/24, 7/6, 3/8]`` (needs n_xi >= 6)."""
    n, h = grid.n_xi, grid.h
    if grid.periodic:
        return np.full(n, h)
    if n < 6:
        raise ValueError("the 4th-order xi quadrature needs n_xi >= 6")
    w = np.full(n, h)
    corr = np.array([3 / 8, 7 / 6, 23 / 24])
    w[:3] *= corr
    w[-3:] *= corr[::-1]
    return w


def integrate(f: Array, grid: Grid) -> Array:
    """``int int f dxi deta`` over the grid (Gregory in xi, Clenshaw-Curtis in eta)."""
    wx = jnp.asarray(xi_weights(grid))
    we = jnp.asarray(clenshaw_curtis_weights(grid.n_eta))
    return jnp.einsum("i,j,ij...->...", wx, we, f)


def volume(m: Metric, grid: Grid) -> Array:
    """Volume of the axisymmetric domain, ``int 2 pi r |J| dxi deta``."""
    return integrate(2 * jnp.pi * m.r * jnp.abs(m.jacobian), grid)


def surface_area(m: Metric, grid: Grid) -> Array:
    """Area of the surface eta = 1, ``int 2 pi r sqrt(r_xi^2 + z_xi^2) dxi``."""
    wx = jnp.asarray(xi_weights(grid))
    r, rx, zx = m.r[:, -1], m.r_xi[:, -1], m.z_xi[:, -1]
    return jnp.sum(wx * 2 * jnp.pi * r * jnp.sqrt(rx**2 + zx**2))
