"""Elastic equilibrium of the capillary thread (Section IV.A of the paper), in the
Lagrangian description, for any elastic material of the material core.

Contract:

- Reference state ``R = h0(xi) eta``, ``Z = xi``, ``h0 = 1 - eps cos(xi/2)`` (eq. h0) on
  ``xi in [0, 2 pi]`` (mirror planes at both ends: z = 0 the neck, z = 2 pi the bulge) and
  ``eta in [0, 1]`` (Chebyshev points; eta = 0 the axis, eta = 1 the surface).
- Unknowns: the current positions ``r = f(xi, eta)``, ``z = g(xi, eta)`` at every node, and
  the pressure ``p``, n_eta - 1 values per column:
  * on the interior eta nodes at the xi half nodes ``xi_{i+1/2}`` (stored in column i; the
    last column holds a dummy with the equation dummy = 0). Nodal values for the momentum
    rows come from 4th-order staggered interpolation and differences
    (:func:`jaxvisco.solver._grid.from_half`, :func:`jaxvisco.solver._grid.d_from_half`): a pressure
    sawtooth along xi has a gradient there, where on collocated nodes the centred FD4
    stencil cannot see it (its symbol vanishes at the grid wavenumber);
  * on the surface nodes (eta = 1) at the xi nodes, where the normal stress condition uses
    it directly. Extrapolated from the interior instead (the P_N - P_{N-2} pairing), the
    pressure had surface modes of xi wavenumber k with a boundary layer 1/k thinner than
    the last Chebyshev interval, exactly singular on 9 x 601, 11 x 1501 and 11 x 2001; on
    the half nodes, the surface pressure's sawtooth was seen by no row. The eta profile is
    the polynomial through the interior and surface values (its derivative at the interior
    nodes is injective up to constants, and constants are seen by the surface).
- Stress: ``sigma = (G / G_m) material.stress(A) - p I`` with ``A = F F^T`` (a = 1, eq.
  true) or ``F^-T F^-1`` (a = -1) and ``G_m`` the material's shear modulus at rest, pulled
  back to ``P = sigma_e F^-T - p cof F``: for an isotropic energy ``sigma_e F^-T = dW/dF``,
  the hyperelastic stress of ``W - p (det F - 1)``; for neo-Hookean ``sigma = G (B - I) - p
  I`` (eq. neohookstress).
- Rows: incompressibility ``det F = 1`` (eq. incompr) where the pressure lives (the half
  nodes of the interior eta nodes, with r, z and their derivatives brought there by 4th-order
  staggered interpolation and differences, and the surface nodes); at the interior nodes the
  two components of ``Div P = 0`` in reference cylindrical coordinates (eq. NS with v = 0,
  pulled back), with the second derivatives of r, z entering through the chain rule
  (``jax.jvp`` of the pointwise P) so that every row reaches only 2 columns either side; on
  the axis ``r = 0`` and ``dz/deta = 0`` (regularity); on the surface the normal and
  tangential components of ``n . sigma = -kappa n`` (eq. stress_bc, eq. kappa) with
  ``sigma = P F^T / J``. At the mirror ends z-rows are ``z = Z``.
- Volume: ``r |J_cur| = R |J_ref|`` holds at every interior half node, so the volume by the
  midpoint rule on the half nodes (xi) x Fejer's second rule (interior eta nodes) is
  conserved to round-off.
"""

import math
import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._config import ensure_x64
from .._status import NewtonResult, RunStatus
from .._validate import check
from ..materials._material import AbstractEnergy, AbstractMaterial, Material, NeoHookean
from ..solver import _grid as gr
from ..solver import _newton as nw
from ._axisym import (
    Thread,
    fejer2_weights,
    graph_curvature,
    graph_gradient,
    interior_matrices,
    surface_frame,
    traction_balance,
)
from ._defaults import EQUILIBRIUM as _D


def _split(u, ne):
    return u[:, :ne], u[:, ne:2 * ne], u[:, 2 * ne:]


def _local_gradient(r, rx, re, zx, ze, eta, h0, h0p):
    """``(r_R, r_Z, z_R, z_Z, F_tt)``: F on the reference graph mapping ``R = h0(xi) eta,
    Z = xi``; ``F_tt = r/R``, with its limit ``r_R`` on the axis."""
    F = graph_gradient(r, rx, re, zx, ze, h0, h0p, eta)
    return F[0, 0], F[0, 1], F[1, 0], F[1, 1], F[2, 2]


def _det(rR, rZ, zR, zZ, ftt):
    return ftt * (rR * zZ - rZ * zR)


def _nodal_pressure(q, grid):
    """The pressure on the xi nodes from the stored pressure ``q`` (n_xi, n_eta - 1):
    columns ``:n_eta - 2`` are the interior eta nodes on the half nodes (``q[i] =
    p(xi_{i+1/2})`` for i < n_xi - 1, a dummy last row with the equation dummy = 0), the last
    column the surface pressure on the xi nodes. Returns ``(p, p_xi)`` at the interior eta
    nodes and the surface pressure."""
    qi = q[:-1, :-1]
    return gr.from_half(qi, grid), gr.d_from_half(qi, grid), q[:, -1]


def _deformation(rR, rZ, zR, zZ, ftt):
    z0 = jnp.zeros_like(rR)
    return jnp.stack([jnp.stack([rR, rZ, z0]), jnp.stack([zR, zZ, z0]),
                      jnp.stack([z0, z0, ftt])])


class _Args(eqx.Module, strict=True):
    """The material, the modulus ``G`` of the scene with ``scale = G / G_material`` (which
    sets the modulus without touching the material), and whether ``A = B`` (a = 1) or
    ``A = B^-1`` (a = -1)."""

    material: AbstractMaterial
    G: Array
    scale: Array
    upper: bool = eqx.field(static=True)


def _conformation(F, upper):
    """``A = F F^T`` (a = 1) or ``F^-T F^-1`` (a = -1): the conformation of an elastic
    material (lam = inf) deformed by F from rest (eq. true and its lower-convected twin)."""
    B = F @ F.T
    return B if upper else jnp.linalg.inv(B)


def _pointwise(args):
    """The first Piola-Kirchhoff stress at one node from local values,
    ``P = sigma_e F^-T - p cof F`` with ``sigma_e = scale * material.stress(A)``.

    ``q = (r, r_xi, r_eta, z_xi, z_eta, p)``, ``k = (eta, h0, h0')``. Returns
    ``(P_rR, P_rZ, P_zR, P_zZ, P_tt, det F)``; components in (r, z, theta) x (R, Z, Theta).
    For an isotropic energy ``sigma_e F^-T = 2 W_B F = dW/dF`` whatever det F, so this is
    the hyperelastic P of ``W(B) - p (det F - 1)``.
    """

    def fn(q, k):
        r, rx, re, zx, ze, p = q
        eta, h0, h0p = k
        rR, rZ, zR, zZ, ftt = _local_gradient(r, rx, re, zx, ze, eta, h0, h0p)
        j2 = rR * zZ - rZ * zR
        J = ftt * j2
        F = _deformation(rR, rZ, zR, zZ, ftt)
        z0 = jnp.zeros_like(rR)
        cof = jnp.stack([jnp.stack([zZ * ftt, -zR * ftt, z0]),
                         jnp.stack([-rZ * ftt, rR * ftt, z0]), jnp.stack([z0, z0, j2])])
        S = args.scale * args.material.stress(_conformation(F, args.upper))
        P = S @ cof / J - p * cof
        return jnp.stack([P[0, 0], P[0, 1], P[1, 0], P[1, 1], P[2, 2], J])

    return fn


def make_residual(thread: Thread):
    """The residual ``fn(u, g, args)`` of the equilibrium on ``thread`` (see the module
    docstring), with ``u`` of shape (n_xi, 3 n_eta - 1) = [r | z | p] per column (p: the
    interior eta nodes on the half nodes, then the surface node), no global unknowns, and
    ``args`` an ``_Args``."""
    grid = thread.grid
    ne = grid.n_eta
    h0, h0p, h0pp = (jnp.asarray(a) for a in thread.h0())
    eta = jnp.asarray(grid.eta)
    Dp, _ = (jnp.asarray(a) for a in interior_matrices(ne, surface=True))
    Z = jnp.asarray(thread.reference()[1])
    nx = grid.n_xi
    end = jnp.zeros(nx, bool).at[0].set(True).at[-1].set(True)
    h0h, h0ph = (jnp.broadcast_to(jnp.asarray(a)[:, None], (nx - 1, ne - 2))
                 for a in thread.h0_half())
    etaH = jnp.broadcast_to(eta[None, 1:-1], (nx - 1, ne - 2))

    def fn(u, g, args):
        scale = 1.0 / (1.0 + args.G)
        r, z, qp = _split(u, ne)
        p, p_x, p_s = _nodal_pressure(qp, grid)
        r_x = gr.d_xi(r, grid, parity="even")
        z_x = gr.d_xi(z, grid, parity="odd")
        r_e, z_e = gr.d_eta(r, grid), gr.d_eta(z, grid)
        r_xx = gr.d2_xi(r, grid, parity="even")
        z_xx = gr.d2_xi(z, grid, parity="odd")
        r_xe = gr.d_xi(r_e, grid, parity="even")
        z_xe = gr.d_xi(z_e, grid, parity="odd")
        r_ee, z_ee = gr.d2_eta(r, grid), gr.d2_eta(z, grid)
        p_e = jnp.concatenate([p, p_s[:, None]], axis=1) @ Dp.T
        pw = _pointwise(args)

        # interior nodes
        I = slice(1, ne - 1)
        bc = lambda a: jnp.broadcast_to(a[:, None], r.shape)[:, I]
        q = jnp.stack([r[:, I], r_x[:, I], r_e[:, I], z_x[:, I], z_e[:, I], p], -1)
        q_xi = jnp.stack([r_x[:, I], r_xx[:, I], r_xe[:, I], z_xx[:, I], z_xe[:, I], p_x], -1)
        q_eta = jnp.stack([r_e[:, I], r_xe[:, I], r_ee[:, I], z_xe[:, I], z_ee[:, I], p_e], -1)
        etaI = jnp.broadcast_to(eta[None, I], p.shape)
        k = jnp.stack([etaI, bc(h0), bc(h0p)], -1)
        k_xi = jnp.stack([jnp.zeros_like(etaI), bc(h0p), bc(h0pp)], -1)
        k_eta = jnp.stack([jnp.ones_like(etaI), 0 * etaI, 0 * etaI], -1)
        flat = lambda a: a.reshape(-1, a.shape[-1])
        f2 = jax.vmap(lambda q, k, tq, tk: jax.jvp(pw, (q, k), (tq, tk)))
        P, dP_xi = f2(flat(q), flat(k), flat(q_xi), flat(k_xi))
        _, dP_eta = f2(flat(q), flat(k), flat(q_eta), flat(k_eta))
        shp = p.shape + (6,)
        P, dP_xi, dP_eta = P.reshape(shp), dP_xi.reshape(shp), dP_eta.reshape(shp)
        hI, sI = bc(h0), etaI * bc(h0p) / bc(h0)
        dR = dP_eta / hI[..., None]
        dZ = dP_xi - sI[..., None] * dP_eta
        RI = hI * etaI
        E_r = dR[..., 0] + dZ[..., 1] + (P[..., 0] - P[..., 4]) / RI
        E_z = dR[..., 2] + dZ[..., 3] + P[..., 2] / RI
        # det F = 1 where the pressure lives: at the half nodes of the interior eta nodes
        # (4th-order staggered interpolation and differences of r, z; the last column's
        # pressure is a dummy) and at the surface nodes
        half = lambda f, par: gr.to_half(f, grid, parity=par)[:, I]
        dhalf = lambda f, par: gr.d_to_half(f, grid, parity=par)[:, I]
        Fh = _local_gradient(half(r, "even"), dhalf(r, "even"), half(r_e, "even"),
                             dhalf(z, "odd"), half(z_e, "odd"), etaH, h0h, h0ph)
        S = ne - 1
        Fs = _local_gradient(r[:, S], r_x[:, S], r_e[:, S], z_x[:, S], z_e[:, S], 1.0, h0, h0p)
        incomp = jnp.concatenate([
            jnp.concatenate([_det(*Fh) - 1.0, qp[-1:, :ne - 2]], axis=0),
            (_det(*Fs) - 1.0)[:, None]], axis=1)

        # surface: n . sigma = -kappa n, sigma = P F^T / J
        qs = jnp.stack([r[:, S], r_x[:, S], r_e[:, S], z_x[:, S], z_e[:, S], p_s], -1)
        ks = jnp.stack([jnp.ones(nx), h0, h0p], -1)
        Ps = jax.vmap(pw)(qs, ks)
        rR, rZ, zR, zZ, _ = Fs
        Js = Ps[:, 5]
        s_rr = (Ps[:, 0] * rR + Ps[:, 1] * rZ) / Js
        s_rz = (Ps[:, 0] * zR + Ps[:, 1] * zZ) / Js
        s_zr = (Ps[:, 2] * rR + Ps[:, 3] * rZ) / Js
        s_zz = (Ps[:, 2] * zR + Ps[:, 3] * zZ) / Js
        nvec, tvec, kappa = surface_frame(r[:, S], r_x[:, S], r_xx[:, S], z_x[:, S],
                                          z_xx[:, S])
        normal, tangential = traction_balance(s_rr, s_rz, s_zr, s_zz, nvec, tvec, kappa)

        Rr = jnp.concatenate([r[:, :1], scale * E_r, normal[:, None]], axis=1)
        Rz = jnp.concatenate([z_e[:, :1], scale * E_z, scale * tangential[:, None]], axis=1)
        Rz = jnp.where(end[:, None], z - Z, Rz)
        return jnp.concatenate([Rr, Rz, incomp], axis=1), jnp.zeros((0,), u.dtype)

    return fn


# --------------------------------------------------------------------------- diagnostics


class EquilibriumState(eqx.Module, strict=True):
    """A converged equilibrium at modulus ``G``.

    Fields of shape (n_xi, n_eta): ``r``, ``z`` (the deformed mesh), ``R``, ``Z`` (the
    reference), ``p`` (interpolated to every node); ``sigma`` (n_xi, n_eta, 3, 3) the Cauchy
    stress in (r, z, theta) order and ``sigma_elastic`` = ``(G / G_m) material.stress(A)``
    (eq. sigma_A, zero at rest); shape ``z_surface``, ``h`` (n_xi,); energies (elastic
    ``int W dV``, surface = area, total), ``volume`` (midpoint x Fejer on the half nodes),
    ``volume_surface`` (``int pi h^2 dz`` along the surface) and ``volume_reference``; Newton
    ``iterations`` and ``residuals`` (the RMS residual after each iteration).
    """

    G: float
    r: np.ndarray
    z: np.ndarray
    R: np.ndarray
    Z: np.ndarray
    p: np.ndarray
    sigma: np.ndarray
    sigma_elastic: np.ndarray
    z_surface: np.ndarray
    h: np.ndarray
    elastic_energy: float
    surface_energy: float
    total_energy: float
    volume: float
    volume_surface: float
    volume_reference: float
    iterations: int
    residuals: np.ndarray
    wall_time: float
    u: np.ndarray

    @property
    def h_min(self) -> float:
        return float(np.min(self.h))

    @property
    def h_max(self) -> float:
        return float(np.max(self.h))


def _fields(thread: Thread, args: _Args, u):
    """Deformation gradient, conformation, stresses and energies from an unknown vector
    ``u``."""
    grid = thread.grid
    ne = grid.n_eta
    h0, h0p, _ = (jnp.asarray(a)[:, None] for a in thread.h0())
    eta = jnp.asarray(grid.eta)[None, :]
    r, z, q = _split(u, ne)
    _, Ep = interior_matrices(ne, surface=True)
    p_i, _, p_s = _nodal_pressure(q, grid)
    p = jnp.concatenate([p_i, p_s[:, None]], axis=1) @ jnp.asarray(Ep).T
    r_x, z_x = gr.d_xi(r, grid, parity="even"), gr.d_xi(z, grid, parity="odd")
    r_e, z_e = gr.d_eta(r, grid), gr.d_eta(z, grid)
    rR, rZ, zR, zZ, ftt = _local_gradient(r, r_x, r_e, z_x, z_e, eta, h0, h0p)
    R = h0 * eta
    F = jnp.moveaxis(_deformation(rR, rZ, zR, zZ, ftt), (0, 1), (-2, -1))
    A = jax.vmap(jax.vmap(lambda F: _conformation(F, args.upper)))(F)
    mat = args.material
    W = args.scale * (mat.energy(A) - mat.energy(jnp.eye(3)))
    sig_el = args.scale * mat.stress(A)
    sigma = sig_el - p[..., None, None] * jnp.eye(3)
    wx = jnp.asarray(gr.xi_weights(grid))
    wc = jnp.asarray(gr.clenshaw_curtis_weights(ne))
    elastic = jnp.einsum("i,j,ij->", wx, wc, W * 2 * jnp.pi * R * h0)
    m = gr.metric(r, z, grid)
    wf = jnp.asarray(fejer2_weights(ne))
    # midpoint rule on the half nodes, where det F = 1 holds: exact for the conserved volume
    half = lambda f, par: gr.to_half(f, grid, parity=par)
    dhalf = lambda f, par: gr.d_to_half(f, grid, parity=par)
    J_h = dhalf(r, "even") * half(z_e, "odd") - half(r_e, "even") * dhalf(z, "odd")
    vol = grid.h * jnp.einsum("j,ij->", wf, (2 * jnp.pi * half(r, "even") * jnp.abs(J_h))[:, 1:-1])
    vol_s = jnp.sum(wx * jnp.pi * r[:, -1] ** 2 * z_x[:, -1])
    area = gr.surface_area(m, grid)
    return dict(r=r, z=z, p=p, sigma=sigma, sigma_elastic=sig_el, elastic=elastic, area=area,
                volume=vol, volume_surface=vol_s)


def total_energy(thread: Thread, material: AbstractMaterial, G, r, z) -> Array:
    """The discrete total energy ``int W dV_0 + area`` of a mesh ``(r, z)`` (quadratures of
    :func:`_fields`) for ``material`` at modulus ``G``, for variational checks; no constraint
    is imposed here."""
    ne = thread.grid.n_eta
    u = jnp.concatenate([r, z, jnp.zeros((r.shape[0], ne - 1))], axis=1)
    f = _fields(thread, _material_args(material, G), u)
    return f["elastic"] + f["area"]


def reference_volume(thread: Thread) -> float:
    """``pi int h0^2 dxi`` by the midpoint rule on the half nodes, the quadrature of the
    conserved volume (spectrally accurate: h0 is even about both mirror planes)."""
    h0 = thread.h0_half()[0]
    return float(thread.grid.h * np.sum(np.pi * h0**2))


# --------------------------------------------------------------------------- solving


def _initial_guess(thread: Thread):
    R, Z = thread.reference()
    ne = thread.grid.n_eta
    # at the reference state sigma = -p I, so the surface condition gives p = kappa(h0)
    xi, e = thread.grid.xi_half, thread.eps
    kappa = np.asarray(_curvature(1 - e * np.cos(xi / 2), 0.5 * e * np.sin(xi / 2),
                                  0.25 * e * np.cos(xi / 2)))
    p = np.zeros((R.shape[0], ne - 1))
    p[:-1, :-1] = kappa[:, None]  # the half nodes; the last row is the dummy
    p[:, -1] = np.asarray(_curvature(*thread.h0()))  # the surface nodes
    return jnp.asarray(np.concatenate([R, Z, p], axis=1))


def shear_modulus(material: AbstractMaterial) -> Array:
    """The linear shear modulus ``d sigma_xy / d gamma`` at rest of an elastic material
    (lam = inf, a = +-1) in simple shear ``F = I + gamma e_x e_y``, from ``material.stress``:
    ``G`` for neo-Hookean and the elastic limit of Oldroyd-A, ``2 (C1 + C2)`` for
    Mooney-Rivlin."""
    return _shear_modulus(material, float(material.a) > 0)


@eqx.filter_jit
def _shear_modulus(material: AbstractMaterial, upper: bool) -> Array:
    def s_xy(g):
        F = jnp.eye(3).at[0, 1].set(g)
        return material.stress(_conformation(F, upper))[0, 1]

    return jax.jvp(s_xy, (jnp.asarray(0.0),), (jnp.asarray(1.0),))[1]


def _check_elastic(material):
    if not isinstance(material, AbstractMaterial):
        raise TypeError(f"material must be a jaxvisco material, got {type(material).__name__}")
    if not bool(np.isinf(np.asarray(material.lam))):
        raise ValueError(f"the elastic equilibrium needs an elastic material (lam = inf), got "
                         f"lam = {float(material.lam):g}: a finite relaxation time has no "
                         f"equilibrium other than the fluid's")
    a = float(material.a)
    if abs(a) != 1.0:
        raise ValueError(f"the elastic equilibrium needs a = 1 (A = F F^T) or a = -1 "
                         f"(A = F^-T F^-1), got a = {a:g}: with |a| < 1 and lam = inf the "
                         f"conformation is no function of the deformation")
    Gm = float(shear_modulus(material))
    if not (math.isfinite(Gm) and Gm > 0):
        raise ValueError(f"the material's shear modulus at rest must be positive, got {Gm:g}")
    return Gm


def _material_args(material: AbstractMaterial, G, Gm=None) -> _Args:
    """The residual's arguments for ``material`` rescaled to modulus ``G`` (``Gm``: the
    material's shear modulus, if already known)."""
    G = jnp.asarray(G, float)
    Gm = shear_modulus(material) if Gm is None else Gm
    return _Args(material=material, G=G, scale=G / Gm,
                 upper=float(material.a) > 0)


@eqx.filter_jit
def _solve(thread: Thread, u0, args: _Args, options: tuple):
    """One Newton solve of the equilibrium; JAX's compile cache keys it on ``thread``,
    ``options`` and the material's structure."""
    rtol, atol, ftol, max_steps, chord = options
    fn = make_residual(thread)
    sol = nw.newton_solve(fn, u0, jnp.zeros((0,), u0.dtype), args, rtol=rtol, atol=atol,
                          ftol=ftol, max_steps=max_steps, chord=chord, implicit=False)
    m = gr.metric(*_split(sol.u, thread.grid.n_eta)[:2], thread.grid)
    folded = ~(jnp.all(m.jacobian[:, 1:] < 0) | jnp.all(m.jacobian[:, 1:] > 0))
    return sol.u, sol.result, sol.iterations, folded, sol.history


# compiled as wholes: eagerly, the fields of each state and the initial guess dispatched about
# 150 small XLA programs (7 s of compiling for a continuation on 61 x 9)
_compiled_fields = eqx.filter_jit(_fields)
_curvature = jax.jit(graph_curvature)


def _state(thread, args, u, iterations, residuals, wall):
    f = jax.tree_util.tree_map(np.asarray, _compiled_fields(thread, args, u))
    R, Z = thread.reference()
    el, ar = float(f["elastic"]), float(f["area"])
    return EquilibriumState(
        G=float(args.G), r=f["r"], z=f["z"], R=R, Z=Z, p=f["p"], sigma=f["sigma"],
        sigma_elastic=f["sigma_elastic"], z_surface=f["z"][:, -1], h=f["r"][:, -1],
        elastic_energy=el, surface_energy=ar, total_energy=el + ar, volume=float(f["volume"]),
        volume_surface=float(f["volume_surface"]), volume_reference=reference_volume(thread),
        iterations=int(iterations), residuals=residuals, wall_time=float(wall), u=np.asarray(u))


class Step(eqx.Module, strict=True):
    """One continuation attempt: ``G``, whether it converged, Newton iterations, the Newton
    result code and wall time."""

    G: float
    converged: bool
    iterations: int
    result: NewtonResult
    wall_time: float


class Continuation(eqx.Module, strict=True):
    """The result of :func:`elastic_equilibrium`.

    ``states``: the converged state at each requested G reached (largest G first);
    ``path``: every converged state of the continuation; ``steps``: every attempt;
    ``status``: :class:`RunStatus` ``COMPLETED`` or ``FAILED``; ``message``; ``wall_time``.
    """

    states: list
    path: list
    steps: list
    status: RunStatus
    message: str
    wall_time: float
    thread: Thread

    def at(self, G: float) -> EquilibriumState:
        for s in self.states:
            if math.isclose(s.G, G, rel_tol=1e-12):
                return s
        raise KeyError(f"no converged state at G = {G} ({self.message})")


def elastic_equilibrium(G: float | Sequence[float], *,
                        material: AbstractMaterial | None = None,
                        energy: AbstractEnergy | None = None,
                        eps: float = _D["eps"], n_xi: int = _D["n_xi"],
                        n_eta: int = _D["n_eta"], G_start: float = _D["G_start"],
                        first_step: float = 0.5,
                        max_step: float = 1.5, min_step: float = 1e-3, easy_iterations: int = 5,
                        max_change: float = 0.05,
                        rtol: float = 1e-10, atol: float = 1e-12, ftol: float = 1e-9,
                        max_steps: int = 25, chord: bool = True,
                        guess: EquilibriumState | Array | None = None,
                        progress: Callable[[str], None] | None = None) -> Continuation:
    """Equilibria of the thread for the moduli ``G`` by continuation from ``G_start``.

    Solves eq. incompr, ``div sigma = 0`` (eq. NS, v = 0) and eq. stress_bc with the stress
    ``sigma = (G / G_m) material.stress(A) - p I`` (eq. sigma_A), ``A = F F^T`` for a = 1 and
    ``F^-T F^-1`` for a = -1, where ``G_m`` is the material's own shear modulus
    (:func:`shear_modulus`): ``material`` gives the shape of the energy, ``G`` the modulus in
    units of gamma / R0. ``material`` must be elastic (lam = inf, a = +-1); the default is
    ``Material(energy=NeoHookean(1.0))`` (eq. neohookstress); ``energy=W`` is short for
    ``material=Material(energy=W)``. The continuation
    steps in ``log G``: a step of ``first_step`` (in ln G) is grown by 1.5 after a solve that
    took at most ``easy_iterations`` Newton iterations (up to ``max_step``) and halved after a
    failure: Newton failed, the mesh folded, or the solution moved more than ``max_change``
    (in r or z, units of R0) away from the predictor, which is how a solve jumps to another
    branch near the elastic Rayleigh-Plateau threshold. Below ``min_step`` the continuation stops
    with status ``"failed"`` and a message naming the last converged G, keeping every state.
    The grid limits how soft the thread can get: on 11 x 301 (the paper's grid for Fig. 4,
    G = 0.2 and 0.1) the continuation stalls near G = 0.0134; 11 x 601 reaches the paper's
    G = 0.0119 (``benchmarks/results/equilibrium.json``, part ``timing``).
    A secant predictor in ln G extrapolates the last two converged states. ``guess`` (a
    state, or an unknown vector ``u`` of this grid) replaces the reference state as the first
    iterate at the first G; with ``G_start`` equal to the largest requested G it solves there
    directly. ``chord=False`` refactors the Jacobian at every Newton iteration (quadratic
    convergence; each state's ``residuals`` shows it).
    """
    ensure_x64()
    Gs = [float(G)] if np.ndim(G) == 0 else [float(g) for g in G]
    if not Gs:
        raise ValueError("give at least one G")
    for g in Gs + [float(G_start)]:
        check("G", g, lower=0.0, lower_open=True, hint=" (G = mu R0/gamma, a modulus)")
    if not (0 < min_step <= first_step <= max_step):
        raise ValueError("need 0 < min_step <= first_step <= max_step")
    if energy is not None:
        if material is not None:
            raise TypeError("give material= or energy=, not both")
        if not isinstance(energy, AbstractEnergy):
            raise TypeError(f"energy must be an AbstractEnergy, got {type(energy).__name__}")
        material = Material(energy=energy)
    material = Material(energy=NeoHookean(1.0)) if material is None else material
    Gm = _check_elastic(material)
    for name, v in (("max_steps", max_steps),):
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v}")
    thread = Thread(n_xi, n_eta, eps=eps)
    say = progress or (lambda s: None)
    options = (float(rtol), float(atol), float(ftol), int(max_steps), bool(chord))
    targets = sorted(set(Gs), reverse=True)
    t_start = time.perf_counter()

    ne = thread.grid.n_eta

    def attempt(Gv, u0, check_jump=True):
        t0 = time.perf_counter()
        args = _material_args(material, Gv, Gm)
        u, code, it, folded, hist = _solve(thread, u0, args, options)
        u, code, it, folded = np.asarray(u), int(code), int(it), bool(folded)
        hist = np.asarray(hist)[:it]
        ok = code == NewtonResult.SUCCESSFUL and not folded and bool(np.all(np.isfinite(u)))
        why = "the mesh folded" if folded else NewtonResult(code).message
        if ok and check_jump:
            jump = float(np.max(np.abs(u[:, :2 * ne] - np.asarray(u0)[:, :2 * ne])))
            if jump > max_change:
                ok, why = False, f"moved {jump:.3g} from the predictor"
        return u, ok, code, it, hist, why, time.perf_counter() - t0

    path, steps, states = [], [], []
    G_cur = max(float(G_start), targets[0])
    u0 = _initial_guess(thread)
    if guess is not None:
        shape = u0.shape
        u0 = jnp.asarray(guess.u if isinstance(guess, EquilibriumState) else guess, float)
        if u0.shape != shape:
            raise ValueError(f"guess has shape {u0.shape}; this grid needs {shape}")
    u, ok, code, it, hist, why, wall = attempt(G_cur, u0, check_jump=False)
    steps.append(Step(G=G_cur, converged=ok, iterations=it, result=NewtonResult(code),
                      wall_time=wall))
    if not ok:
        msg = f"no equilibrium at the starting G = {G_cur:g}: {why}"
        say(msg)
        return Continuation(states=[], path=[], steps=steps, status=RunStatus.FAILED,
                            message=msg,
                            wall_time=time.perf_counter() - t_start, thread=thread)
    st = _state(thread, _material_args(material, G_cur, Gm), u, it, hist, wall)
    path.append(st)
    if any(math.isclose(G_cur, t, rel_tol=1e-12) for t in targets):
        states.append(st)
    say(f"G = {G_cur:10.5g}  h_min = {st.h_min:.6f}  Newton {it:2d}  {wall:6.2f} s")
    step = float(first_step)
    pending = [t for t in targets if t < G_cur * (1 - 1e-12)]
    status, msg = RunStatus.COMPLETED, f"reached every requested G down to {targets[-1]:g}"
    while pending:
        target = pending[0]
        G_try = max(target, G_cur * math.exp(-step))
        if math.log(G_try / target) < 0.25 * step:  # no sliver step before a target
            G_try = target
        if len(path) >= 2:  # secant predictor in ln G
            a, b = path[-2], path[-1]
            w = math.log(G_try / b.G) / math.log(b.G / a.G)
            u0 = jnp.asarray(b.u + w * (b.u - a.u))
        else:
            u0 = jnp.asarray(path[-1].u)
        u, ok, code, it, hist, why, wall = attempt(G_try, u0)
        steps.append(Step(G=G_try, converged=ok, iterations=it, result=NewtonResult(code),
                          wall_time=wall))
        if not ok:
            say(f"G = {G_try:10.5g}  failed ({why}); step {step:.3g} -> {step / 2:.3g}")
            step /= 2
            if step < min_step:
                status = RunStatus.FAILED
                msg = (f"continuation stalled below G = {G_cur:g} (last converged G; tried "
                       f"G = {G_try:g}: {why}); {len(states)} requested state(s) saved; "
                       f"a finer n_xi (now {n_xi}) may carry it further: the stretched "
                       f"thread holds few xi lines")
                break
            continue
        st = _state(thread, _material_args(material, G_try, Gm), u, it, hist, wall)
        path.append(st)
        G_cur = G_try
        say(f"G = {G_cur:10.5g}  h_min = {st.h_min:.6f}  Newton {it:2d}  {wall:6.2f} s")
        if math.isclose(G_cur, target, rel_tol=1e-12):
            states.append(st)
            pending.pop(0)
        if it <= easy_iterations:
            step = min(step * 1.5, max_step)
    say(msg)
    return Continuation(states=states, path=path, steps=steps, status=status, message=msg,
                        wall_time=time.perf_counter() - t_start, thread=thread)
