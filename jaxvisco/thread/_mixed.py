"""The mixed Euler-Lagrange method (method II of the paper, Section IV.C) for the capillary
thread: the unknown is the map ``x(X, t)`` itself, so that a purely elastic solid
(``Oh = 0``), a viscoelastic liquid (lam = inf) and a Newtonian liquid (``G = 0``) are one
set of equations.

Contract:

- Both the current and the reference state are mapped onto the numerical domain
  ``(xi, eta) in [0, 2 pi] x [0, 1]``: ``r = r_n, z = z_n`` and ``R = R_n, Z = Z_n``, with the
  closure (eq. mapping1) ``z_n = xi`` (a column mapping: the mesh keeps its axial positions in
  the current state, :func:`jaxvisco.thread._axisym.column_gradient`), or with
  ``mesh="moving"`` ``z_n = Z(xi, t)``, the moving axial mesh of :mod:`jaxvisco.thread._mesh`
  (two more unknowns per column; xi derivatives become z derivatives at fixed eta and
  ``x_n,t = (r_n,t, Z_t)``) and ``R_n = h0(Z_n) eta``
  (eta = const are material surfaces; eta = 1 is the reference surface ``R = h0(Z)``, so the
  free surface is material by construction and no kinematic condition is needed).
- Unknowns per xi column: ``r_n``, ``Z_n``, ``v_r``, ``v_z`` on every eta node and the
  pressure on the interior eta nodes (the P_N - P_{N-2} pairing of :mod:`jaxvisco.thread._axisym`):
  ``5 n_eta - 2``; ``R_n`` and ``z_n`` are eliminated by the closure.
- Deformation gradient: ``F^{-1} = grad_x X`` from the xi/eta derivatives of ``(R_n, Z_n)``
  on the current column mapping (the chain rule through both maps; hoop entry ``R/r``),
  ``F`` its inverse; incompressibility ``det F = 1`` (eq. incompr) at the interior nodes
  instead of ``div v = 0``.
- Velocity (eq. velocity). The numerical point ``q = (xi, eta)`` sits at ``x_n(q, t)`` and
  at the label ``X_n(q, t)``; at fixed ``x`` it moves through the numerical domain with
  ``q_t|_x = -J_x^{-1} x_n,t`` (``J_x = dx_n/dq``), so
  ``dX/dt|_x = X_n,t + J_X q_t|_x = X_n,t - F^{-1} x_n,t`` and eq. velocity
  ``v = -F . dX/dt|_x`` becomes ``v = x_n,t - F . X_n,t`` with ``x_n,t = (r_n,t, 0)``
  (``z_n = xi`` does not move) and ``X_n,t = (h0'(Z_n) eta Z_n,t, Z_n,t)`` (the closure).
  These two rows at every node evolve ``r_n`` and ``Z_n``.
- Momentum (eq. NS), ``Dv/Dt = v_t|_q + (grad v) . (v - x_n,t) = div sigma`` with
  ``sigma = -p I + Oh (L + L^T) + sigma_e(A)``, ``sigma_e`` the material's ``2a W_A . A``
  (eq. neohookstress1 for the neo-Hookean energy) and ``A = F F^T`` (a = 1) or
  ``F^{-T} F^{-1}`` (a = -1). ``Oh = 0`` is a purely elastic solid, a ``Newtonian`` material
  a viscous liquid (the map is then carried but exerts no stress).
- Boundaries: on the axis ``r_n = 0``, ``v_r = 0``, ``d_eta v_z = 0``; on the surface the
  normal and tangential stress balance (eq. stress_bc) with kappa from
  ``h(z_n(xi, 1, t), t) = r_n(xi, 1, t)`` (eq. kappa); at the mirror ends ``v_z = 0`` and
  ``Z_n = z`` (mirror planes are material planes).
- Initial state: the reference at rest, ``r_n = h0(xi) eta``, ``Z_n = xi`` (eq. h0).
- Jacobian: the residual is written in local form (:func:`make_local`,
  :mod:`jaxvisco.solver._local`)
  and its banded Jacobian built by the chain rule; ``R_n = h0(Z_n) eta`` is differentiated
  as a field (FD4/Chebyshev of its nodal values), so its features read a nodewise map of
  ``Z_n`` (``Feature(pre=...)``). ``assembly="colouring"`` keeps the coloured assembly.
- The residual's parameters are ``(material, eps)``: ``eps`` enters through the closure.
  Only lam = inf with ``a = +-1`` (or a Newtonian liquid) is carried: the map is the
  elastic memory. A finite lam would need the conformation as a further field advected with
  the material (the paper's remark); it is not built here.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._config import ensure_x64
from .._status import RunStatus
from .._validate import _concrete, check
from ..materials._material import AbstractMaterial, Newtonian
from ..solver import _bdf
from ..solver import _grid as gr
from ..solver import _local as lc
from . import _mesh
from ._axisym import (
    Thread,
    column_gradient,
    components,
    deformation_conformation,
    field_derivatives,
    graph_curvature,
    interior_matrices,
    inverse,
    scene_structure,
    surface_frame,
    traction_balance,
    volume_integral,
)
from ._defaults import MIXED as _D
from ._threadrun import (
    HISTORY,
    Collapse,
    SceneResidual,
    check_run_options,
    drive,
    pinch_text,
)

MESH_COLUMNS = ("mesh_jacobian_min", "reference_jacobian_min", "mesh_skew_max")
MIXED_HISTORY = HISTORY + MESH_COLUMNS


def h0_of(Z, eps):
    """``(h0, h0')`` of eq. h0 at the reference axial position ``Z``."""
    return 1 - eps * jnp.cos(Z / 2), 0.5 * eps * jnp.sin(Z / 2)


class MixedScene(eqx.Module, strict=True):
    """A thread scene for method II: grid, perturbation and the material (``eta_s`` is Oh).
    ``polymer`` is false for a ``Newtonian`` material, ``solvent`` false for ``Oh = 0``
    (concrete values); the material must have lam = inf and ``a = +-1``."""

    grid: gr.Grid
    eps: float = eqx.field(static=True)
    polymer: bool = eqx.field(static=True)
    solvent: bool = eqx.field(static=True)
    upper: bool = eqx.field(static=True)
    mesh: _mesh.MovingMesh | None = eqx.field(static=True)

    def __init__(self, material: AbstractMaterial, *, n_xi: int = 301, n_eta: int = 11,
                 eps: float = 0.05, mesh="fixed"):
        self.mesh = _mesh.mesh_of(mesh)
        if not isinstance(material, AbstractMaterial):
            raise TypeError(f"material must be an AbstractMaterial, got {type(material)}")
        thread = Thread(n_xi, n_eta, eps=eps)
        self.grid, self.eps = thread.grid, thread.eps
        self.polymer = not isinstance(material, Newtonian)
        oh = _concrete(material.eta_s)
        self.solvent = oh is None or oh > 0.0
        with jax.ensure_compile_time_eval():  # a constant slip stays concrete under jit
            a = _concrete(material.a)
        if self.polymer:
            lam = _concrete(material.lam)
            if lam is None or not math.isinf(lam):
                raise ValueError("method II (mixed) carries the elastic memory in the map: it "
                                 "needs lam = inf (a concrete value); for finite lam use "
                                 f"method I (eulerian), got lam = {lam}")
            if a is None or abs(a) != 1.0:
                raise ValueError("method II (mixed) needs a = +1 or -1 (A = F F^T or "
                                 f"F^-T F^-1, a function of the deformation), got a = {a}")
        self.upper = a is None or a > 0

    def structure(self) -> "MixedScene":
        """This scene with ``eps = 0`` (eps is a residual parameter here, see the module)."""
        return scene_structure(self)

    @property
    def n_mesh(self) -> int:
        """Mesh unknowns per column: the position and the monitor of a moving mesh, or none."""
        return 0 if self.mesh is None else 2

    @property
    def block(self) -> int:
        return 5 * self.grid.n_eta - 2 + self.n_mesh

    def axial(self, u):
        """The current axial position of every xi line, (n_xi,): the moving mesh's unknown,
        or xi (the column mapping z_n = xi)."""
        if self.mesh is None:
            return jnp.asarray(self.grid.xi) if isinstance(u, jax.Array) else self.grid.xi
        return u[:, 5 * self.grid.n_eta - 2]

    def error_weight(self) -> np.ndarray:
        """Weights of the unknowns in the time-step error estimate: 1 on the positions
        ``(r, Z)``, 0 on ``v`` and ``p``. Method II is an index-3 system (det F = 1 acts on
        positions): the Milne estimate is O(dt^3) only on the differential unknowns, and
        with ``v`` and ``p`` in the norm the error test rejects ever smaller steps (the
        Fig. 3 scene at rtol 1e-4 failed at t = 20; positions only: 94 steps to t = 60)."""
        ne = self.grid.n_eta
        w = np.zeros((self.grid.n_xi, self.block))
        w[:, :2 * ne] = 1.0
        return w

    def split(self, u):
        """``(r, Z, v_r, v_z, p)``; ``p`` on the interior eta nodes."""
        ne = self.grid.n_eta
        return (u[:, :ne], u[:, ne:2 * ne], u[:, 2 * ne:3 * ne], u[:, 3 * ne:4 * ne],
                u[:, 4 * ne:5 * ne - 2])

    def join(self, r, Z, vr, vz, p, mesh=None):
        extra = [] if self.mesh is None else [mesh[0][:, None], mesh[1][:, None]]
        return jnp.concatenate([r, Z, vr, vz, p, *extra], axis=1)

    def initial_state(self, eps=None):
        """The reference at rest: ``r_n = h0(xi) eta``, ``Z_n = xi``, ``v = 0``,
        ``p = kappa(h0)``; ``eps`` (default the scene's) may be traced."""
        eps = self.eps if eps is None else eps
        return _initial_state(self.structure(), jnp.asarray(eps, jnp.float64))

    def state(self, u) -> "MixedState":
        return mixed_state(self, u)


# compiled as a whole: op by op, each operation would compile on its own (about 1 s of a
# cold launch here, 2.5 s more for the state's conformation)
@eqx.filter_jit
def _initial_state(scene: MixedScene, eps):
    grid = scene.grid
    XI, ETA = (jnp.asarray(a) for a in grid.mesh())
    mesh = None
    if scene.mesh is None:
        h = h0_of(jnp.asarray(grid.xi), eps)[0]
        kappa = graph_curvature(h, gr.d_xi(h, grid), gr.d2_xi(h, grid))
    else:
        zm, M, h, kappa = _mesh.initial_h0(scene.mesh, grid, eps)
        XI, mesh = jnp.broadcast_to(zm[:, None], XI.shape), (zm, M)
    p = jnp.broadcast_to(kappa[:, None], (grid.n_xi, grid.n_eta - 2))
    z = jnp.zeros_like(XI)
    return scene.join(h[:, None] * ETA, XI, z, z, p, mesh)


class MixedState(eqx.Module, strict=True):
    """One state of a method II run: ``h`` (n_xi,) the surface ``r_n(xi, 1)``; ``r``, ``z``
    the current mesh and ``R``, ``Z`` the reference positions (labels) of its nodes (n_xi,
    n_eta); ``u_r``, ``u_z`` the velocity; ``p`` (n_xi, n_eta - 2) the interior pressure;
    ``A`` (n_xi, n_eta, 4) the conformation (rr, rz, zz, tt) or None (Newtonian)."""

    h: np.ndarray
    r: np.ndarray
    z: np.ndarray
    R: np.ndarray
    Z: np.ndarray
    u_r: np.ndarray
    u_z: np.ndarray
    p: np.ndarray
    A: np.ndarray | None

    @property
    def z_surface(self) -> np.ndarray:
        """The axial positions of the surface points, where ``h`` is the radius."""
        return self.z[:, -1]


def _fields(scene: MixedScene, u, eps):
    """Every field with its xi/eta derivatives (dict of (n_xi, n_eta) arrays)."""
    grid = scene.grid
    r, Z, vr, vz, _ = scene.split(u)
    eta = jnp.asarray(grid.eta)[None, :]
    R = h0_of(Z, eps)[0] * eta
    d = field_derivatives((("r", r, "even"), ("Z", Z, "odd"), ("R", R, "even"),
                           ("vr", vr, "even"), ("vz", vz, "odd")), grid)
    if scene.mesh is not None:  # z derivatives at fixed eta on z = Z(xi) (see _mesh)
        zm = scene.axial(u)
        d = _mesh.to_physical(d, gr.d_xi(zm, grid, parity="odd"),
                              gr.d2_xi(zm, grid, parity="odd"), fields=_FIELDS)
    return d


_FIELDS = ("r", "Z", "R", "vr", "vz")


def _inverse_gradient(d, eta):
    """``F^{-1} = grad_x X`` at every node (shape (n_xi, n_eta, 3, 3))."""
    g = [d[k] for k in ("R", "R_x", "R_e", "Z_x", "Z_e", "r", "r_x", "r_e")]
    e = jnp.broadcast_to(eta, g[0].shape)
    return jax.vmap(jax.vmap(lambda *q: column_gradient(*q)))(*g, e)


def _derivative_names(s):
    """``f -> f_s``, ``f_x -> f_x s``, ``f_e -> f_e s`` with the suffix sorted (xe)."""
    out = {"p": "p" + s}
    for f in ("vr", "vz", "r", "R", "Z"):
        out[f] = f + s
        for t in ("_x", "_e"):
            out[f + t] = f + "_" + "".join(sorted(t[1] + s[1], key="xe".index))
    return out


_D_XI, _D_ETA = _derivative_names("_x"), _derivative_names("_e")


def make_local(scene: MixedScene):
    """The residual in local form (:mod:`jaxvisco.solver._local`): ``(features, local, row_nodes,
    maps)`` with ``local(phi, t, (material, eps)) -> R`` nodewise in the features ``phi`` and
    ``maps(eps)`` the nodewise map ``R = h0(Z) eta`` that the reference coordinate's features
    read (R is differentiated as a field, FD4/Chebyshev of its nodal values, as in
    :func:`_fields`)."""
    grid = scene.grid
    nx, ne = grid.n_xi, grid.n_eta
    # numpy constants: the residual may be built inside a trace and cached (no tracers kept)
    eta = np.asarray(grid.eta)[None, :]
    Dp, Ep = interior_matrices(ne)
    D1, D2 = gr.chebyshev_matrices(ne)
    end = np.zeros(nx, bool)
    end[[0, -1]] = True
    z_end = np.where(np.arange(nx) == 0, 0.0, grid.length)[:, None]
    I, S = slice(1, ne - 1), ne - 1
    interior = tuple(range(1, ne - 1))
    polymer, solvent, upper = scene.polymer, scene.solvent, scene.upper
    block = lambda start: tuple(range(start, start + ne))

    def derivatives(name, cols, par, pre=None):
        """A field and its first and second xi/eta derivatives (as
        :func:`jaxvisco.thread._axisym.field_derivatives`)."""
        F = lambda sfx, **kw: lc.Feature(name + sfx, cols, parity=par, pre=pre, **kw)
        return [F(""), F("_x", xi=1), F("_e", eta=D1), F("_xx", xi=2), F("_xe", xi=1, eta=D1),
                F("_ee", eta=D2)]

    feats = (derivatives("r", block(0), "even") + derivatives("Z", block(ne), "odd")
             + derivatives("R", block(ne), "even", pre="R")
             + derivatives("vr", block(2 * ne), "even") + derivatives("vz", block(3 * ne), "odd"))
    feats += [lc.Feature(f + "_t", block(c * ne), rate=True)
              for c, f in enumerate(("r", "Z", "vr", "vz"))]
    pc = tuple(range(4 * ne, 5 * ne - 2))
    feats += [lc.Feature("p", pc, nodes=interior), lc.Feature("p_x", pc, xi=1, nodes=interior),
              lc.Feature("p_e", pc, eta=Dp, nodes=interior),
              lc.Feature("p_s", pc, eta=Ep[S:S + 1], nodes=(S,))]
    moving = scene.mesh is not None
    if moving:
        feats += _mesh.features(5 * ne - 2, 5 * ne - 1)
    row_nodes = np.concatenate([np.arange(ne)] * 4 + [np.arange(1, ne - 1)]
                               + [[S]] * scene.n_mesh)

    def maps(eps):
        return {"R": lambda Z: h0_of(Z, eps)[0] * eta}

    def stress(q, k, material):
        """Cauchy stress (rr, rz, zz, tt) from the local values ``q = (v_r, v_r_xi,
        v_r_eta, v_z_xi, v_z_eta, p, r, r_xi, r_eta, R, R_xi, R_eta, Z_xi, Z_eta)``."""
        vr, vrx, vre, vzx, vze, p, r, rx, re, R, Rx, Re, Zx, Ze = (q[i] for i in range(14))
        T = -p * jnp.eye(3)
        if solvent:
            L = column_gradient(vr, vrx, vre, vzx, vze, r, rx, re, k[0])
            T = T + material.eta_s * (L + L.T)
        if polymer:
            Finv = column_gradient(R, Rx, Re, Zx, Ze, r, rx, re, k[0])
            T = T + material.stress(deformation_conformation(Finv, upper=upper))
        return components(T)

    names = ("vr", "vr_x", "vr_e", "vz_x", "vz_e", "p", "r", "r_x", "r_e", "R", "R_x",
             "R_e", "Z_x", "Z_e")
    fields = [f.name for f in feats if not f.rate and not f.column and not f.name.startswith("p")]

    def local(phi, t, args):
        material, eps = args
        raw = phi
        zt = 0.0
        if moving:  # z derivatives at fixed eta on z = Z(xi); the mesh moves at zm_t
            phi = _mesh.to_physical(phi, phi["zm_x"], phi["zm_xx"], fields=_FIELDS,
                                    values=("p",))
            zt = phi["zm_t"][:, None]
        d = {k: phi[k] for k in fields}
        rt, Zt, vrt, vzt = (phi[f + "_t"] for f in ("r", "Z", "vr", "vz"))
        p, p_x, p_e = phi["p"], phi["p_x"], phi["p_e"]

        # ---- eq. velocity at every node: v = x_n,t - F . X_n,t, x_n,t = (r_n,t, Z_t)
        Finv = _inverse_gradient(d, eta)
        F = jax.vmap(jax.vmap(inverse))(Finv)
        Rt = h0_of(d["Z"], eps)[1] * eta * Zt
        rel_r = rt - (F[..., 0, 0] * Rt + F[..., 0, 1] * Zt) - d["vr"]
        rel_z = zt - (F[..., 1, 0] * Rt + F[..., 1, 1] * Zt) - d["vz"]

        # ---- momentum and det F = 1 at interior nodes
        bc = lambda a: jnp.broadcast_to(a, (nx, ne))[:, I]
        dI = {k: bc(v) for k, v in d.items()}
        dI["p"], dI["p_x"], dI["p_e"] = p, p_x, p_e
        q = jnp.stack([dI[k] for k in names], -1).reshape(-1, 14)
        q_x = jnp.stack([dI[_D_XI[k]] for k in names], -1).reshape(-1, 14)
        q_e = jnp.stack([dI[_D_ETA[k]] for k in names], -1).reshape(-1, 14)
        k = bc(eta).reshape(-1, 1)
        st = lambda q, k: stress(q, k, material)
        jv = jax.vmap(lambda q, k, tq: jax.jvp(st, (q, k), (tq, jnp.zeros_like(k))))
        T, T_x = jv(q, k, q_x)
        _, T_e = jv(q, k, q_e)
        shp = (nx, ne - 2, 4)
        T, T_x, T_e = T.reshape(shp), T_x.reshape(shp), T_e.reshape(shp)
        rI, rxI, reI = dI["r"], dI["r_x"], dI["r_e"]
        sI = rxI / reI
        T_r = T_e / reI[..., None]
        T_z = T_x - sI[..., None] * T_e
        div_r = T_r[..., 0] + T_z[..., 1] + (T[..., 0] - T[..., 3]) / rI
        div_z = T_r[..., 1] + T_z[..., 2] + T[..., 1] / rI
        wr, wz = dI["vr"] - rt[:, I], dI["vz"] - zt
        grad = lambda f: wr * dI[f + "_e"] / reI + wz * (dI[f + "_x"] - sI * dI[f + "_e"])
        mom_r = vrt[:, I] + grad("vr") - div_r
        mom_z = vzt[:, I] + grad("vz") - div_z
        Fi = Finv[:, I]
        det = (Fi[..., 0, 0] * Fi[..., 1, 1] - Fi[..., 0, 1] * Fi[..., 1, 0]) * Fi[..., 2, 2]
        cont = 1.0 / det - 1.0

        # ---- surface: stress balance with kappa of h(xi) = r_n(xi, 1) (eq. kappa)
        dS = {k: v[:, S] for k, v in d.items()}
        dS["p"] = phi["p_s"][:, 0]
        qs = jnp.stack([dS[k] for k in names], -1)
        Ts = jax.vmap(st)(qs, jnp.ones((nx, 1)))
        h, hx, hxx = dS["r"], dS["r_x"], dS["r_xx"]
        nvec, tvec, kappa = surface_frame(h, hx, hxx, 1.0, 0.0)
        normal, tangential = traction_balance(Ts[:, 0], Ts[:, 1], Ts[:, 1], Ts[:, 2], nvec,
                                              tvec, kappa)

        R_r = jnp.concatenate([d["r"][:, :1], rel_r[:, 1:]], axis=1)
        R_Z = jnp.where(end[:, None], d["Z"] - z_end, rel_z)
        R_vr = jnp.concatenate([d["vr"][:, :1], mom_r, normal[:, None]], axis=1)
        R_vz = jnp.concatenate([d["vz_e"][:, :1], mom_z, tangential[:, None]], axis=1)
        R_vz = jnp.where(end[:, None], d["vz"], R_vz)
        parts = [R_r, R_Z, R_vr, R_vz, cont]
        if moving:
            m = scene.mesh.monitor(h, hx, hxx)
            parts += [r[:, None] for r in _mesh.rows(scene.mesh, raw, grid, m)]
        return jnp.concatenate(parts, axis=1)

    return feats, local, row_nodes, maps


def make_residual(scene: MixedScene):
    """``residual(u_dot, u, g, t, (material, eps))`` of method II for
    :func:`jaxvisco.solver._bdf.integrate` (see the module docstring): the local form of
    :func:`make_local` evaluated on the state; no global unknowns."""
    feats, local, _, maps = make_local(scene)
    grid = scene.grid

    def residual(u_dot, u, g, t, args):
        phi = lc.evaluate(feats, u_dot, u, grid, maps(args[1]))
        return local(phi, t, args), jnp.zeros((0,), u.dtype)

    return residual


def make_jacobian(scene: MixedScene):
    """``jacobian(u_dot, u, g, t, args, c)``: the block-banded ``dR/du + c dR/du_dot`` of
    :func:`make_residual` by the chain rule on its local form
    (:func:`jaxvisco.solver._local.assemble`)."""
    feats, local, row_nodes, maps = make_local(scene)
    grid = scene.grid

    def jacobian(u_dot, u, g, t, args, c):
        return lc.assemble(feats, lambda phi: local(phi, t, args), row_nodes, u_dot, u, grid,
                           c, maps=maps(args[1]))

    return jacobian


ASSEMBLIES = ("chain", "colouring")


def Residual(scene: MixedScene, *, assembly: str = "chain") -> SceneResidual:
    """The method II residual of a scene as a hashable callable, equal for scenes of equal
    :meth:`MixedScene.structure` (one compiled step serves them all). ``assembly`` picks
    Newton's banded Jacobian: ``"chain"`` by the chain rule on the local form
    (:func:`make_jacobian`), ``"colouring"`` by ``5 b`` JVPs of the whole residual
    (:func:`jaxvisco.solver._banded.assemble`). Both are exact; they agree to round-off."""
    if assembly not in ASSEMBLIES:
        raise ValueError(f"assembly must be one of {ASSEMBLIES}, got {assembly!r}")
    return SceneResidual(scene, make_residual, make_jacobian if assembly == "chain" else None)


# --------------------------------------------------------------------------- diagnostics


def diagnostics(scene: MixedScene, u, args) -> dict:
    """Scalars of a state: h_min, h at both ends, volume ``int pi h^2 dz``, kinetic, elastic
    (``int W(A) dV``) and surface energy (area), viscous dissipation ``int 2 Oh D:D dV``, the
    largest speed, and the mesh quality: the smallest ``r_eta`` (the current mesh folds when
    it reaches 0), the smallest ``dR_n/deta`` (the reference map stops being monotone) and
    the largest skew ``|r_xi| / r_eta`` of the eta lines. ``dV = 2 pi r r_eta deta dxi``."""
    material, eps = args
    grid = scene.grid
    d = _fields(scene, u, eps)
    eta = jnp.asarray(grid.eta)[None, :]
    # the moving mesh's stretch dz/dxi (1 on the fixed mesh): integrals over z
    zx, zb = _mesh.stretch(scene.mesh, scene.axial(u), grid)
    wx = jnp.asarray(gr.xi_weights(grid)) * zx
    dV = lambda f: volume_integral(f * zb, d["r"], d["r_e"], grid)  # noqa: E731
    nx, ne = d["r"].shape
    e = jnp.broadcast_to(eta, (nx, ne))
    L = jax.vmap(jax.vmap(column_gradient))(d["vr"], d["vr_x"], d["vr_e"], d["vz_x"],
                                            d["vz_e"], d["r"], d["r_x"], d["r_e"], e)
    D = 0.5 * (L + jnp.swapaxes(L, -1, -2))
    h, hx = d["r"][:, -1], d["r_x"][:, -1]
    out = {
        "h_min": jnp.min(h), "h_neck": h[0], "h_bulge": h[-1],
        "volume": jnp.sum(wx * jnp.pi * h**2),
        "kinetic": dV(0.5 * (d["vr"] ** 2 + d["vz"] ** 2)),
        "surface": jnp.sum(wx * 2 * jnp.pi * h * jnp.sqrt(1 + hx**2)),
        "viscous_dissipation": dV(2 * material.eta_s * jnp.sum(D * D, axis=(-2, -1))),
        "elastic": jnp.asarray(0.0), "polymer_dissipation": jnp.asarray(0.0),
        "max_speed": jnp.max(jnp.sqrt(d["vr"] ** 2 + d["vz"] ** 2)),
        "neck_points": _mesh.neck_points(h),
        "slope_max": jnp.max(jnp.abs(hx)),
        "mesh_jacobian_min": jnp.min(d["r_e"]),
        "reference_jacobian_min": jnp.min(d["R_e"]),
        "mesh_skew_max": jnp.max(jnp.abs(d["r_x"]) / jnp.abs(d["r_e"])),
    }
    if scene.polymer:
        out["elastic"] = dV(material.energy(_conformation3(scene, d)))
    return out


def _conformation3(scene, d):
    eta = jnp.asarray(scene.grid.eta)[None, :]
    Finv = _inverse_gradient(d, eta)
    return jax.vmap(jax.vmap(lambda G: deformation_conformation(G, upper=scene.upper)))(Finv)


@eqx.filter_jit
def _diagnostics(scene: MixedScene, u, args) -> dict:
    return diagnostics(scene, u, args)


def mixed_state(scene: MixedScene, u, eps=None) -> MixedState:
    """The named fields of the unknown vector ``u`` of ``scene``."""
    eps = scene.eps if eps is None else eps
    R, A = _reference_and_conformation(scene.structure(), jnp.asarray(u),
                                       jnp.asarray(eps, jnp.float64))
    r, Z, vr, vz, p = scene.split(np.asarray(u))
    z = np.broadcast_to(np.asarray(scene.axial(np.asarray(u)))[:, None], r.shape)
    return MixedState(h=r[:, -1], r=r, z=z, R=np.asarray(R), Z=Z, u_r=vr, u_z=vz, p=p,
                      A=None if A is None else np.asarray(A))


@eqx.filter_jit
def _reference_and_conformation(scene: MixedScene, u, eps):
    d = _fields(scene, u, eps)
    return d["R"], components(_conformation3(scene, d)) if scene.polymer else None


def _diagnosis(scene: MixedScene, u, hist) -> str:
    text, rate = pinch_text(hist)
    st = mixed_state(scene, u)
    xi = st.z_surface
    speed = np.sqrt(st.u_r**2 + st.u_z**2)
    i = np.unravel_index(np.argmax(speed), speed.shape)[0]
    parts = [f"{text} at z = {xi[int(np.argmin(st.h))]:.3g}, changing at {rate:.3g} per "
             f"unit time; largest speed {speed.max():.3g} at z = {xi[i]:.3g}",
             f"mesh: min r_eta {hist['mesh_jacobian_min'][-1]:.3g}, min dR/deta "
             f"{hist['reference_jacobian_min'][-1]:.3g}, max skew "
             f"{hist['mesh_skew_max'][-1]:.3g}"]
    if np.asarray(hist["h_min"])[-1] < 0.1 and rate < 0:
        parts.append("the thread is pinching: the solution is breaking up")
    return ", ".join(parts)


# --------------------------------------------------------------------------- runs


def collapse_mixed(material: AbstractMaterial, *, eps: float = _D["eps"],
                   n_xi: int = _D["n_xi"], n_eta: int = _D["n_eta"], dt: float = _D["dt"],
                   t_end: float = _D["t_end"], dt_min: float | None = None,
                   dt_max: float | None = None, rtol: float | None = _D["rtol"],
                   atol: float | None = None, h_break: float = _D["h_break"],
                   steady_speed: float = _D["steady_speed"], max_skew: float = 50.0,
                   snapshot_every: int = _D["snapshot_every"], newton: dict | None = None,
                   reuse_factors: bool = True, checkpoint=None,
                   checkpoint_every: float = _D["checkpoint_every"], resume=None,
                   progress=None, assembly: str = "chain", mesh="fixed",
                   **run_options) -> Collapse:
    """Run the thread scene from rest (eq. h0) with method II (see the module docstring):
    the same options, outputs and statuses as :func:`jaxvisco.collapse` (method I), and the
    status ``singular-map`` when the mapping of eq. mapping1 can no longer represent the
    shape: the current mesh folds (``r_eta <= 0``), the reference map stops being monotone
    (``dR_n/deta <= 0``) or the eta lines tilt beyond ``max_skew`` (``|r_xi|/r_eta``).
    Every accepted step is kept. The defaults are those of ``jaxvisco collapse --method
    mixed`` (:mod:`jaxvisco.thread._defaults`): 9 x 201, fixed steps of 0.1 to ``t_end = 60``
    (the paper's Fig. 8 used 0.01).
    ``assembly`` (``"chain"`` or ``"colouring"``) picks how the Jacobian is built, as for
    method I (:func:`Residual`). ``mesh="moving"`` makes the current axial positions
    ``z_n = Z(xi, t)`` unknowns (see :mod:`jaxvisco.thread._mesh` and
    :func:`jaxvisco.collapse`; the same run options come with it)."""
    ensure_x64()
    check_run_options(collapse_mixed, run_options, {
        "method": "collapse_mixed is method II; method I is jaxvisco.collapse",
        "polymer_field": "method II carries the map, not a polymer field (method I: "
                         "jaxvisco.collapse)"})
    for name, v in (("dt", dt), ("t_end", t_end), ("h_break", h_break), ("atol", atol),
                    ("rtol", rtol), ("dt_max", dt_max), ("max_skew", max_skew)):
        if v is not None:
            check(name, v, lower=0.0, lower_open=True)
    scene = MixedScene(material, n_xi=n_xi, n_eta=n_eta, eps=eps, mesh=mesh)
    if scene.mesh is not None:
        run_options = {**_mesh.RUN_OPTIONS, **run_options}
    structure = scene.structure()
    args = (material, jnp.asarray(scene.eps))
    singular = [
        (lambda H: H["mesh_jacobian_min"][-1] <= 0, RunStatus.SINGULAR_MAP,
         lambda t: f"the current mesh folds at t = {t:.6g} (r_eta <= 0)"),
        (lambda H: H["reference_jacobian_min"][-1] <= 0, RunStatus.SINGULAR_MAP,
         lambda t: f"the reference map R_n = h0(Z_n) eta is no longer monotone in eta at "
                   f"t = {t:.6g}"),
        (lambda H: H["mesh_skew_max"][-1] > max_skew, RunStatus.SINGULAR_MAP,
         lambda t: f"the eta lines tilt beyond |r_xi|/r_eta = {max_skew} at t = {t:.6g} "
                   f"(the mapping cannot represent the shape)"),
    ]
    return drive(Residual(scene, assembly=assembly), scene.initial_state(), args,
                 diagnostics=lambda u, a: _diagnostics(structure, u, a),
                 describe=lambda u, hist: _diagnosis(scene, u, hist), block=scene.block,
                 columns=MIXED_HISTORY, dt=dt, t_end=t_end, dt_min=dt_min, dt_max=dt_max,
                 rtol=rtol, atol=atol, h_break=h_break, steady_speed=steady_speed,
                 snapshot_every=snapshot_every, newton=newton, reuse_factors=reuse_factors,
                 checkpoint=checkpoint, checkpoint_every=checkpoint_every, resume=resume,
                 progress=progress, events=singular, scene=scene,
                 material=material, error_weight=scene.error_weight(),
                 reference=scene.initial_state(0.0), **run_options)


def collapse_mixed_fixed(material: AbstractMaterial, *, eps, n_xi: int, n_eta: int,
                         dt: float, n_steps: int, newton: dict | None = None):
    """``n_steps`` method II steps of size ``dt`` from rest inside ``lax.scan`` with
    implicit-function derivatives: differentiable with respect to the material's parameters
    and ``eps``. Returns the 3-tuple ``(t, h, codes)``: ``h = r_n(xi, 1)`` of shape
    (n_steps + 1, n_xi), and the Newton result codes of the steps. lam must stay concrete
    (build the material outside the traced function and swap traced parameters in with
    ``eqx.tree_at``)."""
    scene = MixedScene(material, n_xi=n_xi, n_eta=n_eta, eps=0.0)
    u0 = scene.initial_state(eps)
    ne = scene.grid.n_eta
    ts, us, _, codes = _bdf.integrate_fixed(Residual(scene), u0, jnp.zeros((0,)),
                                            (material, jnp.asarray(eps)), t0=0.0, dt=dt,
                                            n_steps=n_steps,
                                            newton={"chord": False, **(newton or {})})
    h = jnp.concatenate([u0[None, :, ne - 1], us[:, :, ne - 1]], axis=0)
    return jnp.concatenate([jnp.zeros(1), ts]), h, codes
