"""A moving axial mesh for the thread methods: the axial position ``z = Z(xi, t)`` of every
xi line becomes an unknown, closed by equidistribution, so that the points follow what
shrinks (a neck on its way to pinch-off, the corner between a thread and its drop).

Contract:

- Two unknowns per xi column: the position ``Z`` (parity ``"odd"`` about its end values, which
  are the mirror planes ``Z = 0`` and ``Z = 2 pi``) and the smoothed monitor ``M`` (parity
  ``"even"``). Their equations, in the method's Newton system (one row each per column, so the
  Jacobian keeps its block-banded structure):

  - **equidistribution** ``(M Z_xi)_xi = M Z_xixi + M_xi Z_xi = 0`` at interior columns,
    ``Z = 0, 2 pi`` at the ends: the quasi-static limit (tau -> 0) of Huang & Russell's
    MMPDE5 ``tau Z_t = (M Z_xi)_xi``, so the mesh never lags behind a neck whose time scale
    shrinks to zero. ``M Z_xi`` is then constant: the spacing is ``dz ∝ 1/M``;
  - **smoothing** ``M - (s dxi)^2 M_xixi = m`` at every column (``M_xi = 0`` at the mirrors):
    ``M`` is the convolution of the raw monitor ``m > 0`` with ``exp(-|xi|/l) / (2 l)``,
    ``l = s dxi``, so ``|M_xi| <= M / l`` and two neighbouring spacings differ by at most the
    factor ``exp(1/s)`` (1.65 at the default ``s = 2``) however sharp ``m`` is.

- The raw monitor, a function of the surface ``r = h(z)`` at each column:
  ``m = sqrt(1 + h_z^2) + alpha h^(-q) + beta (kappa_2^2 + 1)^(1/4)
  + gamma sqrt((h_z/h)^2 + 1)``, with ``kappa_2 = -h_zz / (1 + h_z^2)^(3/2)`` the meridional
  curvature; defaults ``q = 1/2``, ``alpha = 1``, ``beta = 1/2``, ``gamma = 1``, ``s = 2``.
  The arc length spreads the points along steep surfaces; ``h^(-q)`` gathers them where the
  thread is thin: on a neck of radius ``h`` and length ``l_z`` it holds ``~ l_z h^(-q)`` of the
  points, a fixed share for the viscous-inertial similarity solution (``l_z ~ h^(1/2)``,
  Eggers 1993) at ``q = 1/2``, a growing one for the Stokes solution (``l_z ~ h^0.175``,
  Papageorgiou 1995); ``q = 1`` keeps a fixed number of points per radius instead. The slope
  of ``ln h`` puts points where the radius changes by a factor, not along a long uniform
  thread: across a similarity neck ``int |h_z|/h dz`` is the same at every scale, so the neck
  keeps its points as it shrinks (without it, 1/h alone sends them to the whole thin thread
  and the thread/drop junction, where a Newtonian bridge at Oh = 0.79 pinches, is left with
  one; ``benchmarks/pinch.py``). The curvature term resolves the thread/drop corner
  (``sqrt|kappa_2|`` for a sharp corner, ``beta`` for a flat one).
- The kinematic condition of method I on a moving mesh is upwind-biased
  (:func:`upwinding`): the centred FD4 advection does not see the odd-even mode of h, which
  grows in the steep junction of a pinching bridge on either mesh. So is the advection of
  method I's conformation variable (A, its square root or its logarithm): along a thinning
  elasto-capillary thread its odd-even mode grew to +-30% of A_zz at the surface and broke
  the run (``benchmarks/thinning.py``, part ``upwind``).
- Chain rule on the mapping ``z = Z(xi)``: ``f_z = f_xi / Z_xi``,
  ``f_zz = (f_xixi - Z_xixi f_z) / Z_xi^2`` at fixed eta (:func:`to_physical`). A time
  derivative at fixed xi moves with the mesh: ``d_t f|_z = d_t f|_xi - Z_t f_z``, i.e. the
  advecting velocity of a method written at fixed z becomes ``u_z - Z_t`` (ALE).
"""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._validate import check
from ..solver import _grid as gr
from ..solver import _local as lc
from ..solver import _newton as nw
from ._axisym import graph_curvature
from ._defaults import MESHES

# the run options a moving mesh turns on unless given (:func:`jaxvisco.collapse`): a thinning
# thread is followed in steps of equal ln h_min, and stops when its neck is under-resolved
RUN_OPTIONS = {"decade_steps": 20.0, "min_neck_points": 5}


class MovingMesh(eqx.Module, strict=True):
    """The moving axial mesh's monitor (see the module docstring): ``m = sqrt(1 + h_z^2) +
    alpha h^(-q) + beta (kappa_2^2 + 1)^(1/4)``, smoothed over ``smoothing`` xi cells.
    Validated at construction: ``alpha, beta >= 0``, ``q > 0``, ``smoothing >= 1``."""

    q: float = eqx.field(static=True)
    alpha: float = eqx.field(static=True)
    beta: float = eqx.field(static=True)
    gamma: float = eqx.field(static=True)
    smoothing: float = eqx.field(static=True)
    upwind: float = eqx.field(static=True)

    def __init__(self, *, q: float = 0.5, alpha: float = 1.0, beta: float = 0.5,
                 gamma: float = 1.0, smoothing: float = 2.0, upwind: float = 1 / 12):
        check("q", q, lower=0.0, lower_open=True)
        check("alpha", alpha, lower=0.0)
        check("beta", beta, lower=0.0)
        check("gamma", gamma, lower=0.0)
        check("smoothing", smoothing, lower=1.0)
        self.q, self.alpha, self.beta = float(q), float(alpha), float(beta)
        check("upwind", upwind, lower=0.0)
        self.gamma, self.smoothing = float(gamma), float(smoothing)
        self.upwind = float(upwind)

    def monitor(self, h, h_z, h_zz):
        """The raw monitor ``m`` at each column (module docstring)."""
        g = 1 + h_z**2
        k2 = h_zz / g**1.5
        return (jnp.sqrt(g) + self.alpha * h ** (-self.q)
                + self.beta * (k2**2 + 1) ** 0.25 + self.gamma * jnp.sqrt((h_z / h) ** 2 + 1))

    def ratio_bound(self) -> float:
        """The largest ratio of two neighbouring spacings the smoothing allows."""
        return math.exp(1 / self.smoothing)


#: the monitor of a thinning elasto-capillary thread: a uniform thread needs few points and
#: its corner at the drop many, so the weight of 1/h^q is small and that of the slope of ln h
#: large, and the spacing grades more gently into the corner (``smoothing = 4``: neighbouring
#: spacings within 1.28; with 2 a ripple grew where the thread enters the corner).
#: ``benchmarks/thinning.py``, part ``mesh``, measures what it buys.
THINNING = MovingMesh(alpha=0.2, gamma=4.0, smoothing=4.0)


def mesh_of(mesh) -> "MovingMesh | None":
    """``"fixed"`` -> None, ``"moving"`` -> the default :class:`MovingMesh`, ``"thinning"`` ->
    :data:`THINNING`, a :class:`MovingMesh` as given; anything else a clear ``ValueError``."""
    if mesh is None or isinstance(mesh, MovingMesh):
        return mesh
    if mesh not in MESHES:
        raise ValueError(f"mesh must be one of {MESHES} or a MovingMesh, got {mesh!r}")
    return {"moving": MovingMesh(), "thinning": THINNING}.get(mesh)


def features(z_col: int, m_col: int) -> list:
    """The local-form features (:mod:`jaxvisco.solver._local`) of the mesh's two column
    fields: ``zm``, ``zm_x``, ``zm_xx``, ``zm_t`` and ``M``, ``M_x``, ``M_xx``."""
    zc, mc = (z_col,), (m_col,)
    F = lc.Feature
    return [F("zm", zc, column=True), F("zm_x", zc, xi=1, parity="odd", column=True),
            F("zm_xx", zc, xi=2, parity="odd", column=True),
            F("zm_t", zc, rate=True, column=True),
            F("M", mc, column=True), F("M_x", mc, xi=1, column=True),
            F("M_xx", mc, xi=2, column=True)]


def rows(mesh: MovingMesh, d, grid: gr.Grid, m):
    """The equidistribution and smoothing rows (module docstring), each (n_xi,), from the
    features ``d`` and the raw monitor ``m``."""
    end = np.zeros(grid.n_xi, bool)
    end[[0, -1]] = True
    ends = np.where(np.arange(grid.n_xi) == 0, 0.0, grid.length)
    R_z = jnp.where(end, d["zm"] - ends, d["M"] * d["zm_xx"] + d["M_x"] * d["zm_x"])
    R_m = d["M"] - (mesh.smoothing * grid.h) ** 2 * d["M_xx"] - m
    return R_z, R_m


def upwinding(mesh: MovingMesh, f_xxxx, w, zx, grid: gr.Grid):
    """The upwind-biased part of advecting a column field ``f`` with the velocity ``w``
    relative to the mesh: ``c |w| dxi^3 f_xixixixi / Z_xi``, the dissipation that turns the
    centred FD4 ``w f_z`` into a third-order upwind-biased difference at ``c = 1/12``
    (``mesh.upwind``). It damps the odd-even mode, invisible to ``f_z``, at the rate
    ``16 c |w| / dz``, and is O(dz^3) on smooth fields."""
    speed = jnp.sqrt(w**2 + 1e-12)  # |w|, smooth where the flow stops
    return mesh.upwind * speed * grid.h**3 * f_xxxx / zx


def to_physical(d, zx, zxx, *, fields=(), values=(), columns=()) -> dict:
    """The features ``d`` with xi derivatives turned into z derivatives at fixed eta on the
    mapping ``z = Z(xi)`` (module docstring): for each of ``fields`` (with ``_x``, ``_xx``,
    ``_xe`` entries, (n_xi, n_eta)), ``values`` (an ``_x`` entry only; trailing axes
    broadcast) and ``columns`` (``_x`` and ``_xx``, (n_xi,))."""
    d = dict(d)
    zb, zbb = zx[:, None], zxx[:, None]
    for f in fields:
        fz = d[f + "_x"] / zb
        d[f + "_xx"] = (d[f + "_xx"] - zbb * fz) / zb**2
        d[f + "_xe"] = d[f + "_xe"] / zb
        d[f + "_x"] = fz
    for f in values:
        v = d[f + "_x"]
        d[f + "_x"] = v / zx.reshape((-1,) + (1,) * (v.ndim - 1))
    for f in columns:
        fz = d[f + "_x"] / zx
        d[f + "_xx"] = (d[f + "_xx"] - zxx * fz) / zx**2
        d[f + "_x"] = fz
    return d


def initial_mesh(mesh: MovingMesh, grid: gr.Grid, shape):
    """``(Z, M)`` (each (n_xi,)) of the mesh equidistributed for the surface
    ``h = shape(z) -> (h, h_z, h_zz)`` (a function of z, such as eq. h0), by Newton on the
    mesh rows alone (banded, through the same local form; differentiable in what ``shape``
    closes over, by the implicit function theorem)."""
    feats = features(0, 1)

    def local(d):
        h, hz, hzz = shape(d["zm"])
        return jnp.stack(rows(mesh, d, grid, mesh.monitor(h, hz, hzz)), -1)

    zero = jnp.zeros((grid.n_xi, 2))
    rn = np.zeros(2, int)

    def fn(u, g, args):
        return local(lc.evaluate(feats, zero, u, grid)), jnp.zeros((0,), u.dtype)

    def jac(u, g, args):
        return lc.assemble(feats, local, rn, zero, u, grid, 0.0)

    xi = jnp.asarray(grid.xi)
    h, hz, hzz = shape(xi)
    u0 = jnp.stack([xi, mesh.monitor(h, hz, hzz)], -1)
    sol = nw.newton_solve(fn, u0, jnp.zeros((0,)), None, jacobian=jac, max_steps=50)
    return sol.u[:, 0], sol.u[:, 1], sol.result


def initial_h0(mesh: MovingMesh, grid: gr.Grid, eps):
    """The mesh equidistributed for the initial thread ``h0 = 1 - eps cos(z/2)`` (eq. h0):
    ``(Z, M, h, kappa)`` with the radius and twice the mean curvature exact at its points
    (the surface is known as a function of z). ``eps`` may be traced."""
    def shape(zq):
        return (1 - eps * jnp.cos(zq / 2), 0.5 * eps * jnp.sin(zq / 2),
                0.25 * eps * jnp.cos(zq / 2))

    zm, M, _ = initial_mesh(mesh, grid, shape)
    h, hz, hzz = shape(zm)
    return zm, M, h, graph_curvature(h, hz, hzz)


def stretch(mesh, z, grid: gr.Grid):
    """``(dz/dxi, the same broadcast over eta)`` of the axial positions ``z`` (n_xi,) of a
    moving mesh; ``(1.0, 1.0)`` for the fixed one (``mesh`` None), which then divides by
    nothing."""
    if mesh is None:
        return 1.0, 1.0
    zx = gr.d_xi(z, grid, parity="odd")
    return zx, zx[:, None]


def spacing(z) -> tuple[float, float]:
    """``(smallest spacing, largest ratio of neighbouring spacings)`` of axial positions."""
    dz = np.diff(np.asarray(z, float))
    if np.any(dz <= 0):
        return float(dz.min()), float("inf")
    r = dz[1:] / dz[:-1]
    return float(dz.min()), float(np.max(np.maximum(r, 1 / r)))


def neck_points(h):
    """Axial points inside the neck, where the radius is below twice its least value
    (traceable)."""
    return jnp.sum(h < 2 * jnp.min(h))
