"""The axisymmetric layer under every thread method: the reference thread, the mapped chain
rule, tensors in (r, z, theta), the surface frame and curvature, the traction balance and the
interior-pressure space in eta. Scenes build on this module, never on each other.

Contract:

- The domain is ``xi in [0, 2 pi]`` between mirror planes (z = 0 the neck, z = 2 pi the
  bulge) times ``eta in [0, 1]`` on Chebyshev points (eta = 0 the axis, eta = 1 the surface),
  see :mod:`jaxvisco.solver._grid`.
- A *column mapping* is ``r = r(xi, eta)``, ``z = xi``: its chain rule is
  ``d/dr = (1/r_eta) d/deta`` and ``d/dz = d/dxi - (r_xi / r_eta) d/deta``. The current state
  of the mixed method II is one. A *graph mapping* is the special case ``r = h(xi) eta``
  (the reference state of the solid with ``h = h0``, eq. h0; the current state of method I
  with ``h = h(xi, t)``).
- Tensors are 3x3 in (r, z, theta) order; symmetric ones are stored as their components
  ``(rr, rz, zz, tt)``.
- The pressure of an incompressible scene lives on the interior eta nodes (a polynomial of
  degree n_eta - 3, the P_N - P_{N-2} pairing: with pressure on all Gauss-Lobatto nodes the
  mode ``1 - (-1)^N T_N`` has zero derivative at every interior node and zero surface value,
  so it would be invisible to every equation).
"""

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..solver import _grid as gr

# --------------------------------------------------------------------------- eta tools


def fejer2_weights(n: int) -> np.ndarray:
    """Fejer's second rule on the interior Chebyshev points ``chebyshev_points(n)[1:-1]``
    for ``int_0^1``: exact for polynomials of degree n - 3 (n - 2 when n is odd)."""
    N = n - 1
    theta = np.pi * np.arange(1, N) / N
    j = np.arange(1, N // 2 + 1)
    s = np.sin(np.outer(theta, 2 * j - 1)) / (2 * j - 1)
    w = 4 * np.sin(theta) / N * s.sum(axis=1)
    return 0.5 * w


def _barycentric(x: np.ndarray):
    w = np.array([1.0 / np.prod(x[j] - np.delete(x, j)) for j in range(len(x))])
    return w


def interior_matrices(n: int, *, surface: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """For a polynomial given at the interior Chebyshev points (and, with ``surface``, at
    eta = 1 too): its eta-derivative at the interior points (n-2, m) and its values at all
    n points (n, m), m = n - 2 (n - 1 with ``surface``)."""
    eta = gr.chebyshev_points(n)
    x = eta[1:] if surface else eta[1:-1]
    w = _barycentric(x)
    m = len(x)
    D = np.zeros((m, m))
    for i in range(m):
        for j in range(m):
            if i != j:
                D[i, j] = (w[j] / w[i]) / (x[i] - x[j])
        D[i, i] = -D[i].sum()
    D = D[: n - 2]
    E = np.zeros((n, m))
    for k, e in enumerate(eta):
        hit = np.isclose(e, x, rtol=0, atol=1e-15)
        if hit.any():
            E[k, np.argmax(hit)] = 1.0
        else:
            c = w / (e - x)
            E[k] = c / c.sum()
    return D, E


# --------------------------------------------------------------------------- the problem


class Thread(eqx.Module, strict=True):
    """The reference thread: grid, perturbation ``eps`` and ``h0(xi)`` with its derivatives.
    Validated at construction: ``0 <= eps < 1`` (else the thread vanishes at the neck)."""

    grid: gr.Grid
    eps: float = eqx.field(static=True)

    def __init__(self, n_xi: int = 301, n_eta: int = 11, *, eps: float = 0.05):
        if int(n_xi) != n_xi or n_xi < 6:
            raise ValueError(f"n_xi must be an integer >= 6 (FD4 stencil and the 4th-order "
                             f"quadrature), got {n_xi}")
        if int(n_eta) != n_eta or n_eta < 5:
            raise ValueError(f"n_eta must be an integer >= 5 (pressure on n_eta - 2 interior "
                             f"points), got {n_eta}")
        if not (math.isfinite(eps) and 0.0 <= eps < 1.0):
            raise ValueError(f"eps must satisfy 0 <= eps < 1 (h0 = 1 - eps cos(z/2) must stay "
                             f"positive), got {eps}")
        self.grid = gr.Grid(int(n_xi), int(n_eta), length=2 * math.pi)
        self.eps = float(eps)

    def h0(self):
        """``(h0, h0', h0'')`` at the xi points."""
        xi, e = self.grid.xi, self.eps
        return (1 - e * np.cos(xi / 2), 0.5 * e * np.sin(xi / 2), 0.25 * e * np.cos(xi / 2))

    def h0_half(self):
        """``(h0, h0')`` at the half nodes ``xi_{i+1/2}`` (where the pressure lives)."""
        xi, e = self.grid.xi_half, self.eps
        return 1 - e * np.cos(xi / 2), 0.5 * e * np.sin(xi / 2)

    def reference(self):
        """``(R, Z)`` of shape (n_xi, n_eta)."""
        XI, ETA = self.grid.mesh()
        return self.h0()[0][:, None] * ETA, XI


def scene_structure(scene):
    """A copy of a thread scene (a frozen Module with an ``eps`` field) with ``eps = 0``:
    scenes that differ only in eps then compare equal and share compiled code."""
    out = object.__new__(type(scene))
    for f in dataclasses.fields(scene):
        object.__setattr__(out, f.name, 0.0 if f.name == "eps" else getattr(scene, f.name))
    return out


def field_derivatives(fields, grid: gr.Grid) -> dict:
    """Each ``(name, f, parity)`` of ``fields`` with its first and second xi/eta derivatives
    on the grid, as ``name``, ``name_x``, ``name_e``, ``name_xx``, ``name_xe``, ``name_ee``
    (FD4 in xi with the mirror ``parity``, Chebyshev in eta)."""
    d = {}
    for name, f, par in fields:
        d[name] = f
        d[name + "_x"] = gr.d_xi(f, grid, parity=par)
        d[name + "_e"] = gr.d_eta(f, grid)
        d[name + "_xx"] = gr.d2_xi(f, grid, parity=par)
        d[name + "_xe"] = gr.d_xi(d[name + "_e"], grid, parity=par)
        d[name + "_ee"] = gr.d2_eta(f, grid)
    return d


def volume_integral(f, r, r_eta, grid: gr.Grid):
    """``int f dV`` over the thread on a column mapping, ``dV = 2 pi r r_eta deta dxi``
    (FD4 weights in xi, Clenshaw-Curtis in eta); ``r = h eta``, ``r_eta = h`` on a graph
    mapping."""
    wx = jnp.asarray(gr.xi_weights(grid))
    wc = jnp.asarray(gr.clenshaw_curtis_weights(grid.n_eta))
    return jnp.einsum("i,j,ij->", wx, wc, f * 2 * jnp.pi * r * r_eta)


def graph_curvature(h, h_z, h_zz):
    """Twice the mean curvature of the surface ``r = h(z)`` (eq. kappa): the
    :func:`surface_frame` curvature with ``z = xi``."""
    return surface_frame(h, h_z, h_zz, 1.0, 0.0)[2]


def column_gradient(fr, fr_xi, fr_eta, fz_xi, fz_eta, r, r_xi, r_eta, eta):
    """The gradient ``d f_i / d x_j`` (3x3, (r, z, theta)) of an axisymmetric vector field
    ``(f_r, f_z)`` from its xi/eta derivatives on a *column mapping* ``r = r(xi, eta)``,
    ``z = xi`` (mesh lines xi = const stay at fixed z): with ``J = -r_eta`` the chain rule is
    ``d/dr = (1/r_eta) d/deta`` and ``d/dz = d/dxi - (r_xi/r_eta) d/deta``. The hoop entry
    ``f_r / r`` takes its limit ``d f_r/dr`` on the axis (``eta = 0``)."""
    s = r_xi / r_eta
    frr, frz = fr_eta / r_eta, fr_xi - s * fr_eta
    fzr, fzz = fz_eta / r_eta, fz_xi - s * fz_eta
    axis = eta <= 0
    hoop = jnp.where(axis, frr, fr / jnp.where(axis, 1.0, r))
    o = jnp.zeros_like(frr)
    return jnp.stack([jnp.stack([frr, frz, o]), jnp.stack([fzr, fzz, o]),
                      jnp.stack([o, o, hoop])])


def graph_gradient(fr, fr_xi, fr_eta, fz_xi, fz_eta, h, h_xi, eta):
    """:func:`column_gradient` on the graph mapping ``r = h(xi) eta`` (``r_xi = eta h_xi``,
    ``r_eta = h``). With ``f = v`` it is the velocity gradient L, with ``f = x`` on the
    reference mapping the deformation gradient F, with ``f = X`` (labels) on the current
    mapping F^-1."""
    return column_gradient(fr, fr_xi, fr_eta, fz_xi, fz_eta, h * eta, eta * h_xi, h, eta)


def deformation_conformation(Finv, *, upper: bool):
    """The conformation of an elastic (lam = inf, a = +-1) material from ``F^{-1} = grad X``
    (3x3, (r, z, theta), from :func:`column_gradient` of the labels): ``A = F F^T`` (a = 1,
    the Finger tensor B of eq. B) or ``A = F^{-T} F^{-1}`` (a = -1)."""
    if not upper:
        return Finv.T @ Finv
    return inverse(Finv) @ inverse(Finv).T


def inverse(Finv):
    """The inverse of an axisymmetric 3x3 tensor (a 2x2 meridional block and the hoop)."""
    (a, b), (c, d) = Finv[0, :2], Finv[1, :2]
    det = a * d - b * c
    o = jnp.zeros_like(a)
    return jnp.stack([jnp.stack([d / det, -b / det, o]), jnp.stack([-c / det, a / det, o]),
                      jnp.stack([o, o, 1 / Finv[2, 2]])])


def tensor(v):
    """(rr, rz, zz, tt) -> the symmetric 3x3 tensor in (r, z, theta) order."""
    rr, rz, zz, tt = v[..., 0], v[..., 1], v[..., 2], v[..., 3]
    o = jnp.zeros_like(rr)
    return jnp.stack([jnp.stack([rr, rz, o], -1), jnp.stack([rz, zz, o], -1),
                      jnp.stack([o, o, tt], -1)], -2)


def components(T):
    """The symmetric 3x3 tensor -> (rr, rz, zz, tt)."""
    return jnp.stack([T[..., 0, 0], T[..., 0, 1], T[..., 1, 1], T[..., 2, 2]], -1)


# --------------------------------------------------------------------------- conformation forms

#: how method I may carry the conformation tensor: ``A`` itself, its symmetric square root
#: ``b`` (``A = b b``, Balci et al. 2011) or its logarithm ``Psi`` (``A = exp(Psi)``,
#: Fattal & Kupferman 2004); see :func:`conformation_of`.
CONFORMATION_FORMS = ("direct", "sqrt", "log")


def _cosh_sinhc(d2):
    """``cosh(d)`` and ``sinh(d)/d`` as the entire functions of ``d2 = d^2`` they are (Taylor
    series below d2 = 1e-6, where the next term is below 1e-28 relative), so that they and
    their derivatives stay finite at ``d = 0``."""
    small = d2 < 1e-6
    d = jnp.sqrt(jnp.where(small, 1.0, d2))
    c = jnp.where(small, 1 + d2 / 2 + d2**2 / 24 + d2**3 / 720, jnp.cosh(d))
    s = jnp.where(small, 1 + d2 / 6 + d2**2 / 120 + d2**3 / 5040, jnp.sinh(d) / d)
    return c, s


def conformation_of(v, form: str):
    """The conformation ``A`` (rr, rz, zz, tt) from the variable carried for it, ``v``
    (..., 4): ``A = v`` (``"direct"``), ``A = b b`` with ``b`` symmetric (``"sqrt"``) or
    ``A = exp(Psi)`` (``"log"``). The meridional exponential is the closed form of a
    symmetric 2x2 block, ``exp(Psi) = e^m (cosh(d) I + sinh(d)/d (Psi - m I))`` with
    ``m = tr Psi / 2`` and ``d^2 = ((Psi_rr - Psi_zz)/2)^2 + Psi_rz^2``: analytic in ``Psi``, so
    autodiff's derivatives are exact; the hoop part is ``exp(Psi_tt)``. Both maps give a
    positive semi-definite ``A`` (the log map a positive definite one) for any ``v``."""
    if form == "direct":
        return v
    rr, rz, zz, tt = v[..., 0], v[..., 1], v[..., 2], v[..., 3]
    if form == "sqrt":
        return jnp.stack([rr * rr + rz * rz, rz * (rr + zz), zz * zz + rz * rz, tt * tt], -1)
    if form != "log":
        raise ValueError(f"form must be one of {CONFORMATION_FORMS}, got {form!r}")
    m, q = (rr + zz) / 2, (rr - zz) / 2
    c, s = _cosh_sinhc(q * q + rz * rz)
    e = jnp.exp(m)
    return jnp.stack([e * (c + s * q), e * s * rz, e * (c - s * q), jnp.exp(tt)], -1)


def conformation_variable(A, form: str):
    """The inverse of :func:`conformation_of` on a symmetric positive definite ``A``
    (..., 4) (numpy: for initial states and tests; the positive square root and the
    principal logarithm, by eigen-decomposition)."""
    A = np.asarray(A, float)
    if form == "direct":
        return A
    fn = {"sqrt": np.sqrt, "log": np.log}[form]
    M = np.stack([np.stack([A[..., 0], A[..., 1]], -1), np.stack([A[..., 1], A[..., 2]], -1)],
                 -2)
    lam, Q = np.linalg.eigh(M)
    V = np.einsum("...ij,...j,...kj->...ik", Q, fn(lam), Q)
    return np.stack([V[..., 0, 0], V[..., 0, 1], V[..., 1, 1], fn(A[..., 3])], -1)


def conformation_scale(v, form: str):
    """``S`` (..., 4) with which the evolution residual of the carried variable is scaled,
    ``S R S`` in place of ``R`` (a row scaling: Newton's iterates are unchanged, its residual
    norm becomes relative): ``A^{-1/2}`` (``exp(-Psi/2)`` or ``b^{-1}``), so that the rows stay
    of order one while ``A`` grows by decades; None for ``"direct"``."""
    if form == "log":
        return conformation_of(-0.5 * v, "log")
    if form == "sqrt":
        rr, rz, zz, tt = v[..., 0], v[..., 1], v[..., 2], v[..., 3]
        det = rr * zz - rz * rz
        return jnp.stack([zz / det, -rz / det, rr / det, 1 / tt], -1)
    return None


def surface_frame(r, r_xi, r_xixi, z_xi, z_xixi):
    """Outward normal ``(n_r, n_z)``, unit tangent ``(t_r, t_z)`` and twice the mean
    curvature ``kappa`` (eq. kappa) of the surface curve ``(r(xi), z(xi))`` of a body of
    revolution, for xi increasing along z."""
    ell = jnp.sqrt(r_xi**2 + z_xi**2)
    nr, nz = z_xi / ell, -r_xi / ell
    kappa = z_xi / (r * ell) + (r_xi * z_xixi - z_xi * r_xixi) / ell**3
    return (nr, nz), (r_xi / ell, z_xi / ell), kappa


def traction_balance(s_rr, s_rz, s_zr, s_zz, normal, tangent, kappa):
    """The normal and tangential components of ``n . sigma + kappa n = 0`` (eq. stress_bc):
    surface tension balances the traction of the Cauchy stress ``sigma``."""
    (nr, nz), (tr, tz) = normal, tangent
    t_r = s_rr * nr + s_rz * nz
    t_z = s_zr * nr + s_zz * nz
    return t_r * nr + t_z * nz + kappa, t_r * tr + t_z * tz
