"""Eulerian dynamics of the capillary thread (method I of the paper, Section IV), for any
material of the material core.

Contract:

- Mapping ``r = h(xi, t) eta``, ``z = xi`` on ``xi in [0, 2 pi]`` (mirror planes at both ends)
  and ``eta in [0, 1]`` (Chebyshev); so ``d_r = (1/h) d_eta``, ``d_z = d_xi - s d_eta`` with
  ``s = eta h_xi / h``, and ``d_t|_(r,z) = d_t|_(xi,eta) - (eta h_t / h) d_eta``.
- Unknowns per xi column: ``u_r``, ``u_z`` on every eta node, the pressure on the interior
  eta nodes (the P_N - P_{N-2} pairing of :mod:`jaxvisco.thread._axisym`; on the xi nodes: the
  half-node pressure of the equilibrium made the rest state of the A field more unstable
  here, see ``benchmarks/rest_state.py``), the surface height ``h``, and, only when the
  material has a polymer (``G > 0``), the labels ``R, Z`` (lam = inf, a = +-1) or the
  conformation tensor ``A_rr, A_rz, A_zz, A_tt`` on every node (see :class:`Scene`).
- Equations (units R0, gamma/R0, sqrt(rho R0^3/gamma)): interior nodes carry continuity and
  ``Dv/Dt = div T`` (eq. NS) with ``T = -p I + Oh (L + L^T) + sigma_p(A)``, ``sigma_p`` the
  material's ``2a W_A . A`` stress (eq. sigma_A); second derivatives enter through the chain
  rule on the pointwise ``T`` (``jax.jvp``), so rows reach 2 columns either side. On the
  axis ``u_r = 0`` and ``d_eta u_z = 0``; on the surface the normal and tangential stress
  balance ``n . T = -kappa n`` (eq. stress_bc, eq. kappa) and the kinematic condition
  (eq. kin_bc). At the mirror ends ``u_z = 0``. The conformation tensor obeys
  ``DA/Dt = L_a A + A L_a^T + f(A)/lam`` (eq. eq:slipderivative, eq. eq:alambda) at every
  node, with ``u_r / r -> d_r u_r`` on the axis; with ``lam = inf`` the relaxation term is not
  built at all.
- Initial state: ``h = 1 - eps cos(xi/2)`` (eq. h0), fluid at rest, ``A = I``.
- The residual is written in local form (:mod:`jaxvisco.solver._local`): the fields and their
  FD4/Chebyshev derivatives as linear features, then a nodewise function of them, so that
  Newton's Jacobian comes by the chain rule (:func:`make_jacobian`).
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._config import ensure_x64
from .._status import RunStatus
from .._validate import _concrete, check
from ..materials._kinematics import slip_velocity_gradient
from ..materials._material import AbstractMaterial, MultiMode, Newtonian, OldroydB
from ..solver import _bdf
from ..solver import _grid as gr
from ..solver import _local as lc
from . import _mesh
from ._axisym import (
    CONFORMATION_FORMS,
    Thread,
    components,
    conformation_of,
    conformation_scale,
    conformation_variable,
    deformation_conformation,
    graph_curvature,
    graph_gradient,
    interior_matrices,
    scene_structure,
    surface_frame,
    tensor,
    traction_balance,
    volume_integral,
)
from ._defaults import EULERIAN as _D
from ._defaults import POLYMER_FIELDS
from ._threadrun import (
    HISTORY,
    Collapse,
    SceneResidual,
    check_run_options,
    drive,
    pinch_text,
)

__all__ = ["HISTORY", "Collapse", "Scene", "collapse", "collapse_fixed"]

# method I's history: the shared columns and the steepest surface slope (a graph mapping
# r = h(z) eta cannot follow an interface that overturns)
EULERIAN_HISTORY = HISTORY + ("slope_max",)



class Scene(eqx.Module, strict=True):
    """A thread scene: grid, perturbation and the material (its ``eta_s`` is ``Oh``).

    What the scene carries is decided here, from concrete parameter values: no polymer fields
    when the material has no elastic energy (``Newtonian``), no relaxation terms when
    ``lam = inf``, no solvent stress when ``Oh = 0``.

    ``polymer_field`` chooses how an elastic (``lam = inf``) polymer is carried. With
    ``"labels"`` the scene advects the reference position ``X = (R, Z)`` of every fluid
    particle (``DX/Dt = 0``) and builds ``A`` from ``F^{-1} = grad X`` (``A = F F^T`` for
    ``a = 1``, eq. B; ``A = F^{-T} F^{-1}`` for ``a = -1``): two fields instead of four, and
    every conformation is that of a deformation, so the discrete rest state cannot carry the
    incompatible surface modes of ``A`` that grow at the thread/drop junction (see
    ``benchmarks/rest_state.py``). ``"conformation"`` advects ``A`` itself (the paper's
    method I, and the only choice for finite ``lam`` or ``|a| < 1``); ``"sqrt-conformation"``
    and ``"log-conformation"`` carry its symmetric square root ``b`` (``A = b b``) or its
    logarithm ``Psi`` (``A = exp(Psi)``) instead, which keep ``A`` positive definite and the
    variable of order one while ``A`` grows by decades in a thinning thread (see
    :func:`jaxvisco.thread._axisym.conformation_of`); ``"auto"`` picks labels wherever they
    apply, the logarithm at finite ``lam`` (it held longest on the elasto-capillary thread,
    ``benchmarks/thinning.py``, and is exactly the direct form in linear theory, since
    ``exp'(0)`` is the identity), else ``A`` itself."""

    grid: gr.Grid
    eps: float = eqx.field(static=True)
    polymer: bool = eqx.field(static=True)
    relax: bool = eqx.field(static=True)
    solvent: bool = eqx.field(static=True)
    labels: bool = eqx.field(static=True)
    upper: bool = eqx.field(static=True)
    n_modes: int = eqx.field(static=True)
    mesh: _mesh.MovingMesh | None = eqx.field(static=True)
    form: str = eqx.field(static=True)

    def __init__(self, material: AbstractMaterial | MultiMode, *, n_xi: int = 301,
                 n_eta: int = 11, eps: float = 0.05, polymer_field: str = "auto",
                 mesh="fixed"):
        self.mesh = _mesh.mesh_of(mesh)
        if polymer_field not in POLYMER_FIELDS:
            raise ValueError(f"polymer_field must be one of {POLYMER_FIELDS}, got "
                             f"{polymer_field!r}")
        self.form = _FORM.get(polymer_field, "direct")
        if isinstance(material, MultiMode):
            self._multi_mode(material, n_xi, n_eta, eps, polymer_field)
            return
        if not isinstance(material, AbstractMaterial):
            raise TypeError(f"material must be an AbstractMaterial or a MultiMode, got "
                            f"{type(material)}")
        thread = Thread(n_xi, n_eta, eps=eps)  # the same grid and validation as the solid
        self.grid = thread.grid
        self.eps = thread.eps
        self.polymer = not isinstance(material, Newtonian)
        # traced values (under jax.grad) cannot drop terms: keep them
        lam, oh = _concrete(material.lam), _concrete(material.eta_s)
        a = _concrete(material.a)
        self.relax = self.polymer and not (lam is not None and math.isinf(lam))
        self.solvent = oh is None or oh > 0.0
        can = self.polymer and not self.relax and a is not None and abs(a) == 1.0
        if polymer_field == "labels" and not can:
            raise ValueError("polymer_field='labels' needs a polymer with lam = inf and "
                             "a = +1 or -1 (concrete values): only then is A a function of "
                             "the deformation")
        self.labels = can if polymer_field == "auto" else polymer_field == "labels"
        self.upper = a is None or a > 0
        self.n_modes = 1
        if polymer_field == "auto" and self.relax and not self.labels:
            self.form = "log"

    def _multi_mode(self, material, n_xi, n_eta, eps, polymer_field):
        """A spectrum of modes: one conformation tensor per mode (labels do not apply: each
        mode relaxes on its own), the polymer stresses added."""
        if polymer_field == "labels":
            raise ValueError("polymer_field='labels' needs a single-mode elastic polymer; a "
                             "MultiMode carries one conformation tensor per mode")
        thread = Thread(n_xi, n_eta, eps=eps)
        self.grid, self.eps = thread.grid, thread.eps
        lams = [_concrete(m.lam) for m in material.modes]
        oh = _concrete(material.eta_s)
        self.polymer, self.labels, self.upper = True, False, True
        self.relax = not all(lam is not None and math.isinf(lam) for lam in lams)
        self.solvent = oh is None or oh > 0.0
        self.n_modes = material.n_modes
        if polymer_field == "auto" and self.relax:
            self.form = "log"

    def state(self, u) -> "ThreadState":
        """The named fields of a state ``u`` (see :class:`ThreadState`)."""
        return thread_state(self, u)

    def structure(self) -> "Scene":
        """This scene with ``eps = 0``: what its residual depends on (eps enters the initial
        state only), so scenes of equal structure share compiled code."""
        return scene_structure(self)

    @property
    def polymer_field(self) -> str:
        """What the scene carries for the polymer: ``"labels"``, ``"conformation"``,
        ``"sqrt-conformation"``, ``"log-conformation"`` or ``"none"``."""
        if not self.polymer:
            return "none"
        return "labels" if self.labels else {v: k for k, v in _FORM.items()}[self.form]

    @property
    def n_polymer(self) -> int:
        """Polymer fields per node: 2 labels (R, Z), 4 components of A per mode, or none."""
        return 2 if self.labels else 4 * self.n_modes if self.polymer else 0

    @property
    def n_mesh(self) -> int:
        """Mesh unknowns per column: the position and the monitor of a moving mesh, or none."""
        return 0 if self.mesh is None else 2

    @property
    def block(self) -> int:
        ne = self.grid.n_eta
        return 3 * ne - 1 + self.n_mesh + self.n_polymer * ne

    def split(self, u):
        """``(u_r, u_z, p, h, P)`` with the polymer field ``P`` (n_xi, n_eta, k): ``A``
        (rr, rz, zz, tt) or the labels (R, Z); None for a Newtonian scene."""
        ne = self.grid.n_eta
        ur, uz, p = u[:, :ne], u[:, ne:2 * ne], u[:, 2 * ne:3 * ne - 2]
        h = u[:, 3 * ne - 2]
        P = None
        if self.polymer:
            P = u[:, 3 * ne - 1 + self.n_mesh:].reshape(u.shape[0], self.n_polymer,
                                                         ne).transpose(0, 2, 1)
        return ur, uz, p, h, P

    def axial(self, u):
        """The axial position of every xi line, (n_xi,): the moving mesh's unknown, or xi."""
        if self.mesh is None:
            return jnp.asarray(self.grid.xi) if isinstance(u, jax.Array) else self.grid.xi
        return u[:, 3 * self.grid.n_eta - 1]

    def join(self, ur, uz, p, h, P=None, mesh=None):
        parts = [ur, uz, p, h[:, None]]
        if self.mesh is not None:
            parts += [mesh[0][:, None], mesh[1][:, None]]
        if self.polymer:
            parts.append(P.transpose(0, 2, 1).reshape(P.shape[0], -1))
        return jnp.concatenate(parts, axis=1)

    def initial_state(self, eps=None):
        """Rest, ``A = I`` (labels ``R = r``, ``Z = z``), ``h = h0`` (eq. h0) and
        ``p = kappa(h0)``; ``eps`` (default the scene's) may be traced."""
        eps = self.eps if eps is None else eps
        return _initial_state(self.structure(), jnp.asarray(eps, jnp.float64))

    def conformation(self, u):
        """``A`` (rr, rz, zz, tt) at every node, shape (n_xi, n_eta, 4), or
        (n_xi, n_eta, n_modes, 4) for a ``MultiMode``; None if Newtonian."""
        return _conformation(self.structure(), jnp.asarray(u))


# compiled as a whole: op by op, each of their few dozen operations would compile on its own
# (about 1 s of a cold launch for the initial state, 2.5 s for the conformation and figures)
@eqx.filter_jit
def _initial_state(scene: Scene, eps):
    grid = scene.grid
    nx, ne = grid.n_xi, grid.n_eta
    z = jnp.zeros((nx, ne))
    mesh = None
    if scene.mesh is None:
        zm = jnp.asarray(grid.xi)
        h = 1 - eps * jnp.cos(zm / 2)
        kappa = graph_curvature(h, gr.d_xi(h, grid), gr.d2_xi(h, grid))
    else:
        zm, M, h, kappa = _mesh.initial_h0(scene.mesh, grid, eps)
        mesh = (zm, M)
    p = jnp.broadcast_to(kappa[:, None], (nx, ne - 2))
    P = None
    if scene.labels:
        ETA = jnp.asarray(grid.mesh()[1])
        P = jnp.stack([h[:, None] * ETA, jnp.broadcast_to(zm[:, None], (nx, ne))], -1)
    elif scene.polymer:
        rest = conformation_variable(np.array([1.0, 0.0, 1.0, 1.0]), scene.form)
        P = jnp.broadcast_to(jnp.asarray(np.tile(rest, scene.n_modes)),
                             (nx, ne, 4 * scene.n_modes))
    return scene.join(z, z, p, h, P, mesh)


@eqx.filter_jit
def _conformation(scene: Scene, u):
    ur, uz, p, h, P = scene.split(u)
    if not scene.labels:
        if P is None:
            return None
        A = conformation_of(P.reshape(*P.shape[:2], scene.n_modes, 4), scene.form)
        return A[:, :, 0] if scene.n_modes == 1 else A
    grid = scene.grid
    zx, zb = _mesh.stretch(scene.mesh, scene.axial(u), grid)
    hx = gr.d_xi(h, grid, parity="even") / zx
    R, Z = P[..., 0], P[..., 1]
    bc = lambda a: jnp.broadcast_to(a, R.shape)
    eta = bc(jnp.asarray(grid.eta)[None, :])
    q = (R, gr.d_xi(R, grid, parity="even") / zb, gr.d_eta(R, grid),
         gr.d_xi(Z, grid, parity="odd") / zb, gr.d_eta(Z, grid), bc(h[:, None]),
         bc(hx[:, None]), eta)
    fn = lambda *q: components(_label_conformation(*q, upper=scene.upper))
    return jax.vmap(jax.vmap(fn))(*q)


def _label_conformation(R, Rx, Re, Zx, Ze, h, hx, eta, *, upper):
    """``A`` (3x3, (r, z, theta)) from the labels: ``F^{-1} = grad X`` on the mapping
    ``r = h eta``, ``z = xi`` (``R/r -> R_r`` on the axis), then
    :func:`jaxvisco.thread._axisym.deformation_conformation`."""
    Gi = graph_gradient(R, Rx, Re, Zx, Ze, h, hx, eta)
    return deformation_conformation(Gi, upper=upper)


_PAR_A = ("even", "odd", "even", "even")

# the polymer_field values that carry the conformation, and the form each carries
_FORM = {"conformation": "direct", "sqrt-conformation": "sqrt", "log-conformation": "log"}
assert tuple(_FORM.values()) == CONFORMATION_FORMS
assert POLYMER_FIELDS == ("auto", "labels", *_FORM)


def make_local(scene: Scene):
    """The scene's residual in local form (:mod:`jaxvisco.solver._local`): ``(features, local,
    row_nodes)`` with ``local(phi, t, material) -> R`` nodewise in the features ``phi``."""
    grid = scene.grid
    nx, ne = grid.n_xi, grid.n_eta
    # numpy constants: the residual may be built inside a trace and cached (no tracers kept)
    eta = np.asarray(grid.eta)
    Dp, Ep = interior_matrices(ne)
    D1, D2 = gr.chebyshev_matrices(ne)
    end = np.zeros(nx, bool)
    end[[0, -1]] = True
    I = slice(1, ne - 1)
    S = ne - 1
    interior = tuple(range(1, ne - 1))
    polymer, solvent, labels = scene.polymer, scene.solvent, scene.labels
    n_modes, form = scene.n_modes, scene.form
    block = lambda start: tuple(range(start, start + ne))
    # the components of mode m's A (one mode: "A0" .. "A3", as before multi-mode scenes)
    a_name = lambda m, c: f"A{c}" if n_modes == 1 else f"A{m}.{c}"  # noqa: E731
    NA = 4 * n_modes

    def derivatives(name, cols, par):
        """A field and its first and second xi/eta derivatives (as
        :func:`jaxvisco.thread._axisym.field_derivatives`)."""
        F = lambda sfx, **kw: lc.Feature(name + sfx, cols, parity=par, **kw)
        return [F(""), F("_x", xi=1), F("_e", eta=D1), F("_xx", xi=2), F("_xe", xi=1, eta=D1),
                F("_ee", eta=D2)]

    moving = scene.mesh is not None
    P0 = 3 * ne - 1 + scene.n_mesh
    feats = (derivatives("ur", block(0), "even") + derivatives("uz", block(ne), "odd")
             + [lc.Feature("ur_t", block(0), rate=True), lc.Feature("uz_t", block(ne), rate=True)])
    pc = tuple(range(2 * ne, 3 * ne - 2))
    feats += [lc.Feature("p", pc, nodes=interior), lc.Feature("p_x", pc, xi=1, nodes=interior),
              lc.Feature("p_e", pc, eta=Dp, nodes=interior),
              lc.Feature("p_s", pc, eta=Ep[S:S + 1], nodes=(S,))]
    hc = (3 * ne - 2,)
    feats += [lc.Feature("h", hc, column=True), lc.Feature("h_x", hc, xi=1, column=True),
              lc.Feature("h_xx", hc, xi=2, column=True),
              lc.Feature("h_t", hc, rate=True, column=True)]
    if moving:
        feats += _mesh.features(3 * ne - 1, 3 * ne)
        feats.append(lc.Feature("h_xxxx", hc, xi=4, column=True))
    if labels:
        for c, (f, par) in enumerate((("R", "even"), ("Z", "odd"))):
            feats += derivatives(f, block(P0 + c * ne), par)
            feats.append(lc.Feature(f + "_t", block(P0 + c * ne), rate=True))
    elif polymer:
        for m in range(n_modes):
            for c in range(4):
                cols, n = block(P0 + (4 * m + c) * ne), a_name(m, c)
                feats += [lc.Feature(n, cols), lc.Feature(n + "_x", cols, xi=1,
                                                          parity=_PAR_A[c]),
                          lc.Feature(n + "_e", cols, eta=D1),
                          lc.Feature(n + "_t", cols, rate=True)]
                if moving:
                    feats.append(lc.Feature(n + "_xxxx", cols, xi=4, parity=_PAR_A[c]))
    row_nodes = np.concatenate([np.arange(ne), np.arange(ne), np.arange(1, ne - 1), [S]]
                               + [[S]] * scene.n_mesh + [np.arange(ne)] * scene.n_polymer)

    def stress(q, k, material):
        """Total stress (rr, rz, zz, tt) at a node from local values
        ``q = (u_r, u_r_xi, u_r_eta, u_z_xi, u_z_eta, p, h, h_xi, *polymer)`` with
        ``polymer = (A_rr, A_rz, A_zz, A_tt)`` or the labels ``(R, R_xi, R_eta, Z_xi, Z_eta)``."""
        ur, urx, ure, uzx, uze, p, h, hx = (q[i] for i in range(8))
        etak = k[0]
        T = -p * jnp.eye(3)
        if solvent:
            L = graph_gradient(ur, urx, ure, uzx, uze, h, hx, etak)
            T = T + material.eta_s * (L + L.T)
        if labels:
            T = T + material.stress(_label_conformation(*q[8:13], h, hx, etak,
                                                        upper=scene.upper))
        elif polymer and n_modes == 1:
            T = T + material.stress(tensor(conformation_of(q[8:12], form)))
        elif polymer:  # MultiMode.stress sums the modes of A (n_modes, 3, 3)
            v = jnp.reshape(q[8:8 + NA], (n_modes, 4))
            T = T + material.stress(tensor(conformation_of(v, form)))
        return components(T)

    def local(d, t, material):
        raw = d
        if moving:  # z derivatives at fixed eta on the mapping z = Z(xi) (see _mesh)
            d = _mesh.to_physical(
                d, d["zm_x"], d["zm_xx"], columns=("h",),
                fields=("ur", "uz") + (("R", "Z") if labels else ()),
                values=("p",) + tuple(a_name(m, c) for m in range(n_modes) for c in range(4)
                                      if polymer and not labels))
        ur, uz, p, h = d["ur"], d["uz"], d["p"], d["h"]
        # the velocity that advects, relative to the mesh lines (ALE)
        w = uz - d["zm_t"][:, None] if moving else uz
        urt, uzt, ht = d["ur_t"], d["uz_t"], d["h_t"]
        hx, hxx = d["h_x"], d["h_xx"]
        hb = h[:, None]
        hxb, htb = hx[:, None], ht[:, None]
        s = eta[None, :] * hxb / hb

        def material_rate(f_t, f_x, f_e):
            """``Df/Dt`` at every node from the time derivative at fixed (xi, eta):
            ``d_t|_(r,z) = d_t|_(xi,eta) - (eta h_t / h) d_eta`` plus ``u . grad f`` on the
            mapping (trailing component axes broadcast)."""
            x = lambda a: a.reshape(a.shape + (1,) * (f_e.ndim - 2))
            mesh, sv = x(eta[None, :] * htb / hb), x(s)
            return f_t - mesh * f_e + x(ur) * f_e / x(hb) + x(w) * (f_x - sv * f_e)

        # ---- momentum and continuity at interior nodes
        bc = lambda a: jnp.broadcast_to(a, (nx, ne))[:, I]
        cols = [bc(d["ur"]), bc(d["ur_x"]), bc(d["ur_e"]), bc(d["uz_x"]), bc(d["uz_e"]), p,
                bc(hb), bc(hxb)]
        cols_x = [bc(d["ur_x"]), bc(d["ur_xx"]), bc(d["ur_xe"]), bc(d["uz_xx"]),
                  bc(d["uz_xe"]), d["p_x"], bc(hxb), bc(hxx[:, None])]
        cols_e = [bc(d["ur_e"]), bc(d["ur_xe"]), bc(d["ur_ee"]), bc(d["uz_xe"]),
                  bc(d["uz_ee"]), d["p_e"], jnp.zeros_like(p), jnp.zeros_like(p)]
        if labels:
            cols += [bc(d[k]) for k in ("R", "R_x", "R_e", "Z_x", "Z_e")]
            cols_x += [bc(d[k]) for k in ("R_x", "R_xx", "R_xe", "Z_xx", "Z_xe")]
            cols_e += [bc(d[k]) for k in ("R_e", "R_xe", "R_ee", "Z_xe", "Z_ee")]
        elif polymer:
            # every mode's components along the last axis, mode by mode
            comp = lambda sfx: jnp.stack([d[a_name(m, c) + sfx] for m in range(n_modes)  # noqa: E731
                                          for c in range(4)], -1)
            A, A_x, A_e, At = comp(""), comp("_x"), comp("_e"), comp("_t")
            A_xxxx = comp("_xxxx") if moving else None
            cols += [A[:, I, c] for c in range(NA)]
            cols_x += [A_x[:, I, c] for c in range(NA)]
            cols_e += [A_e[:, I, c] for c in range(NA)]
        q, q_x, q_e = (jnp.stack(c, -1).reshape(-1, len(c)) for c in (cols, cols_x, cols_e))
        k = bc(eta[None, :]).reshape(-1, 1)
        st = lambda q, k: stress(q, k, material)
        jv = jax.vmap(lambda q, k, tq, tk: jax.jvp(st, (q, k), (tq, tk)))
        T, T_x = jv(q, k, q_x, jnp.zeros_like(k))
        _, T_e = jv(q, k, q_e, jnp.ones_like(k))
        shp = (nx, ne - 2, 4)
        T, T_x, T_e = T.reshape(shp), T_x.reshape(shp), T_e.reshape(shp)
        hI, sI = bc(hb), s[:, I]
        T_r = T_e / hI[..., None]
        T_z = T_x - sI[..., None] * T_e
        rI = hI * eta[None, I]
        div_r = T_r[..., 0] + T_z[..., 1] + (T[..., 0] - T[..., 3]) / rI
        div_z = T_r[..., 1] + T_z[..., 2] + T[..., 1] / rI
        mom_r = material_rate(urt, d["ur_x"], d["ur_e"])[:, I] - div_r
        mom_z = material_rate(uzt, d["uz_x"], d["uz_e"])[:, I] - div_z
        cont = (d["ur_e"][:, I] / hI + ur[:, I] / rI + d["uz_x"][:, I]
                - sI * d["uz_e"][:, I])

        # ---- surface: stress balance with kappa (eq. kappa) and the kinematic condition
        if labels:
            poly_s = [d[k][:, S] for k in ("R", "R_x", "R_e", "Z_x", "Z_e")]
        else:
            poly_s = [A[:, S, c] for c in range(NA)] if polymer else []
        qs = jnp.stack([d["ur"][:, S], d["ur_x"][:, S], d["ur_e"][:, S], d["uz_x"][:, S],
                        d["uz_e"][:, S], d["p_s"][:, 0], h, hx] + poly_s, -1)
        Ts = jax.vmap(st)(qs, jnp.ones((nx, 1)))
        nvec, tvec, kappa = surface_frame(h, hx, hxx, 1.0, 0.0)
        normal, tangential = traction_balance(Ts[:, 0], Ts[:, 1], Ts[:, 1], Ts[:, 2], nvec,
                                              tvec, kappa)
        kinematic = ht + w[:, S] * hx - ur[:, S]
        if moving:
            kinematic = kinematic + _mesh.upwinding(scene.mesh, d["h_xxxx"], w[:, S],
                                                    raw["zm_x"], grid)

        R_ur = jnp.concatenate([ur[:, :1], mom_r, normal[:, None]], axis=1)
        R_uz = jnp.concatenate([d["uz_e"][:, :1], mom_z, tangential[:, None]], axis=1)
        R_uz = jnp.where(end[:, None], uz, R_uz)
        parts = [R_ur, R_uz, cont, kinematic[:, None]]
        if moving:
            m = scene.mesh.monitor(h, hx, hxx)
            parts += [r[:, None] for r in _mesh.rows(scene.mesh, raw, grid, m)]

        # ---- labels at every node: DX/Dt = 0 (on the surface the advection is tangential)
        if labels:
            parts.append(jnp.concatenate([material_rate(d[f + "_t"], d[f + "_x"], d[f + "_e"])
                                          for f in ("R", "Z")], axis=1))
        # ---- conformation tensor at every node (axis limit for u_r/r)
        elif polymer:
            L = jax.vmap(jax.vmap(graph_gradient))(
                d["ur"], d["ur_x"], d["ur_e"], d["uz_x"], d["uz_e"],
                jnp.broadcast_to(hb, (nx, ne)), jnp.broadcast_to(hxb, (nx, ne)),
                jnp.broadcast_to(eta[None, :], (nx, ne)))
            # DA/Dt through the carried variable v: A = phi(v), DA/Dt = phi'(v)[Dv/Dt]
            Dv = material_rate(At, A_x, A_e)
            if moving:  # upwind-biased, as the kinematic condition: no odd-even mode in xi
                Dv = Dv + _mesh.upwinding(scene.mesh, A_xxxx, w[..., None],
                                          raw["zm_x"][:, None, None], grid)
            rows = []
            for m, mode in enumerate(material.modes if n_modes > 1 else (material,)):
                La = jax.vmap(jax.vmap(lambda L, a=mode.a: slip_velocity_gradient(L, a)))(L)
                v, Dvm = A[..., 4 * m:4 * m + 4], Dv[..., 4 * m:4 * m + 4]
                Am, DAm = jax.jvp(lambda v: conformation_of(v, form), (v,), (Dvm,))
                At3 = tensor(Am)
                rate = La @ At3 + At3 @ jnp.swapaxes(La, -1, -2)
                if scene.relax:
                    rate = rate + mode.relaxation_rate(At3)
                R = tensor(DAm) - rate
                scale = conformation_scale(v, form)
                if scale is not None:
                    R = tensor(scale) @ R @ tensor(scale)
                rows.append(components(R))
            R_A = jnp.concatenate(rows, -1)
            parts.append(R_A.transpose(0, 2, 1).reshape(nx, -1))
        return jnp.concatenate(parts, axis=1)

    return feats, local, row_nodes


def make_residual(scene: Scene):
    """``residual(u_dot, u, g, t, material)`` of the scene for
    :func:`jaxvisco.solver._bdf.integrate`
    (see the module docstring): the local form of :func:`make_local` evaluated on the state;
    no global unknowns."""
    feats, local, _ = make_local(scene)
    return lc.local_residual(feats, local, scene.grid)


def make_jacobian(scene: Scene):
    """``jacobian(u_dot, u, g, t, material, c)``: the block-banded ``dR/du + c dR/du_dot`` of
    :func:`make_residual` by the chain rule on its local form
    (:func:`jaxvisco.solver._local.assemble`)."""
    feats, local, row_nodes = make_local(scene)
    return lc.local_jacobian(feats, local, row_nodes, scene.grid)


def linearise(scene: Scene, u, material):
    """``(K, M)``, the block-banded Jacobians ``dR/du`` and ``dR/du_dot`` of the scene's
    residual at the state ``u`` with ``u_dot = 0``: the semi-discrete system linearised about
    a rest state is ``M du/dt + K du = 0``, and its modes ``exp(s t) v`` solve
    ``(K + s M) v = 0``. Both by the chain rule on the local form (:func:`make_local`)."""
    return _linearise(scene.structure(), jnp.asarray(u), material)


@eqx.filter_jit
def _linearise(scene: Scene, u, material):
    feats, local, row_nodes = make_local(scene)
    zero = jnp.zeros_like(u)
    R = lambda phi: local(phi, 0.0, material)
    K = lc.assemble(feats, R, row_nodes, zero, u, scene.grid, 0.0)
    M = lc.assemble(feats, R, row_nodes, zero, u, scene.grid, 1.0, state_coef=0.0)
    return K, M


# --------------------------------------------------------------------------- diagnostics


def diagnostics(scene: Scene, u, material) -> dict:
    """Scalars of a state: h_min, h at both ends, volume ``int pi h^2 dz``, kinetic,
    elastic (``int W(A) dV``) and surface energy (area), viscous dissipation rate
    ``int 2 Oh D:D dV`` and polymer dissipation rate ``int eps_p dV`` (eq. P)."""
    grid = scene.grid
    ur, uz, p, h, A = scene.split(u)
    eta = jnp.asarray(grid.eta)[None, :]
    hb = h[:, None]
    # the moving mesh's stretch dz/dxi (1 on the fixed mesh): integrals over z, derivatives d/dz
    zx, zb = _mesh.stretch(scene.mesh, scene.axial(u), grid)
    hx = gr.d_xi(h, grid, parity="even") / zx
    wx = jnp.asarray(gr.xi_weights(grid)) * zx
    dV = lambda f: volume_integral(f * zb, hb * eta, hb, grid)  # noqa: E731
    ur_x = gr.d_xi(ur, grid, parity="even") / zb
    uz_x = gr.d_xi(uz, grid, parity="odd") / zb
    ur_e, uz_e = gr.d_eta(ur, grid), gr.d_eta(uz, grid)
    nx, ne = ur.shape
    L = jax.vmap(jax.vmap(graph_gradient))(ur, ur_x, ur_e, uz_x, uz_e,
                                           jnp.broadcast_to(hb, (nx, ne)),
                                           jnp.broadcast_to(hx[:, None], (nx, ne)),
                                           jnp.broadcast_to(eta, (nx, ne)))
    D = 0.5 * (L + jnp.swapaxes(L, -1, -2))
    out = {
        "h_min": jnp.min(h), "h_neck": h[0], "h_bulge": h[-1],
        "volume": jnp.sum(wx * jnp.pi * h**2),
        "kinetic": dV(0.5 * (ur**2 + uz**2)),
        "surface": jnp.sum(wx * 2 * jnp.pi * h * jnp.sqrt(1 + hx**2)),
        "viscous_dissipation": dV(2 * material.eta_s * jnp.sum(D * D, axis=(-2, -1))),
        "elastic": jnp.asarray(0.0), "polymer_dissipation": jnp.asarray(0.0),
        "max_speed": jnp.max(jnp.sqrt(ur**2 + uz**2)),
        "neck_points": _mesh.neck_points(h),
        "slope_max": jnp.max(jnp.abs(hx)),
    }
    if scene.polymer:
        At = tensor(scene.conformation(u))
        out["elastic"] = dV(material.energy(At))
        if scene.relax:
            out["polymer_dissipation"] = dV(material.dissipation(At))
    return out


class ThreadState(eqx.Module, strict=True):
    """One state of a thread scene with named fields, from :meth:`Collapse.state`.

    ``h`` (n_xi,) the surface height at ``z = xi``; ``u_r``, ``u_z`` (n_xi, n_eta) the
    velocity; ``p`` (n_xi, n_eta - 2) the pressure on the interior eta nodes; ``A``
    (n_xi, n_eta, 4) the conformation tensor (rr, rz, zz, tt), built from the labels where the
    scene carries those, (n_xi, n_eta, n_modes, 4) for a ``MultiMode``, None for a
    Newtonian scene; ``labels`` (n_xi, n_eta, 2) the
    reference position ``(R, Z)`` or None; ``r``, ``z`` (n_xi, n_eta) the mesh."""

    h: np.ndarray
    u_r: np.ndarray
    u_z: np.ndarray
    p: np.ndarray
    A: np.ndarray | None
    labels: np.ndarray | None
    r: np.ndarray
    z: np.ndarray

    @property
    def z_surface(self) -> np.ndarray:
        """The axial positions of the surface points, where ``h`` is the radius."""
        return self.z[:, -1]


def thread_state(scene: Scene, u) -> ThreadState:
    """The named fields of the unknown vector ``u`` of ``scene``."""
    ur, uz, p, h, P = scene.split(np.asarray(u))  # numpy: no compilation per slice
    A = scene.conformation(u)
    _, ETA = scene.grid.mesh()
    Z = np.broadcast_to(np.asarray(scene.axial(np.asarray(u)))[:, None], ETA.shape)
    return ThreadState(h=h, u_r=ur, u_z=uz, p=p, A=None if A is None else np.asarray(A),
                       labels=P if scene.labels else None, r=h[:, None] * ETA, z=Z)


ASSEMBLIES = ("chain", "colouring")


def Residual(scene: Scene, *, assembly: str = "chain") -> SceneResidual:
    """The residual of a scene (see :func:`make_residual`) as a hashable callable, equal for
    scenes of equal :meth:`Scene.structure`. ``assembly`` picks how Newton gets its banded
    Jacobian: ``"chain"`` by the chain rule on the local form (:func:`make_jacobian`; about
    6x faster than colouring at 11 x 301 and 8x at 22 x 1000, ``benchmarks/eulerian.py``,
    part ``assembly``), ``"colouring"`` by ``5 b`` JVPs of the whole residual
    (:func:`jaxvisco.solver._banded.assemble`). Both are exact; they agree to round-off."""
    if assembly not in ASSEMBLIES:
        raise ValueError(f"assembly must be one of {ASSEMBLIES}, got {assembly!r}")
    return SceneResidual(scene, make_residual, make_jacobian if assembly == "chain" else None)


@eqx.filter_jit
def _diagnostics(scene: Scene, u, material) -> dict:
    return diagnostics(scene, u, material)


def collapse(material: AbstractMaterial | MultiMode, *, eps: float = _D["eps"],
             n_xi: int = _D["n_xi"], n_eta: int = _D["n_eta"], dt: float = _D["dt"],
             t_end: float = _D["t_end"], dt_min: float | None = None,
             dt_max: float | None = None, rtol: float | None = _D["rtol"],
             atol: float | None = None, h_break: float = _D["h_break"],
             steady_speed: float = _D["steady_speed"],
             snapshot_every: int = _D["snapshot_every"], newton: dict | None = None,
             reuse_factors: bool = True, checkpoint=None,
             checkpoint_every: float = _D["checkpoint_every"], resume=None,
             progress=None, polymer_field: str = "auto",
             assembly: str = "chain", mesh="fixed", max_slope: float = 50.0,
             **run_options) -> Collapse:
    """Run the thread scene from rest (eq. h0) with ``material`` (``eta_s`` is Oh; a
    :class:`jaxvisco.MultiMode` carries one conformation tensor per mode, whose stresses add).

    The defaults are those of ``jaxvisco collapse`` (:mod:`jaxvisco.thread._defaults`): the
    9 x 201 grid, adaptive steps at ``rtol = 1e-4`` from ``dt = 0.05``, until the thread rests
    (``steady_speed = 1e-5``) or ``t_end = 1000``.

    BDF2 with step ``dt`` when ``rtol=None`` (halved on Newton failure down to ``dt_min``,
    grown back after). With ``rtol`` the step follows the local error estimate (Milne device,
    RMS of the components weighted by ``atol + rtol D``, ``D`` the largest change of that
    state column since the start, at least the initial perturbation:
    ``error_scale="deviation"``, so that an eps = 1e-4 thread grows at its linear rate to
    1e-4 rather than to 1%; ``"state"``
    weighs by ``atol + rtol |u|`` as before, ``atol`` then 1e-6 by default). ``dt`` is then
    the first step and ``dt_max`` the largest, default 10; the step is held unless a change
    is worth a refactorization, and Newton's tolerance follows the error tolerance (see
    :func:`jaxvisco.solver._bdf.integrate`). ``benchmarks/eulerian.py`` (parts ``linear`` and
    ``adaptive``) measures what each choice costs and buys. With ``lam = inf`` the
    conformation tensor remembers the whole history, so the time-step error of the fast
    collapse stays in the final shape: choose ``dt`` (or ``rtol``) for the collapse, not for
    the plateau. ``reuse_factors`` starts each step's chord Newton iteration
    from the previous step's Jacobian factors (see :func:`jaxvisco.solver._bdf.integrate`): same
    tolerances, far fewer factorizations; ``history["factorizations"]`` counts them per step.

    Stops with status ``breakup`` when ``h_min < h_break``, ``steady`` when the largest speed
    falls below ``steady_speed`` after the thread has moved, ``failed`` when Newton cannot
    converge at ``dt_min`` or the state stops being finite (every accepted step kept, and the
    message describes the last good state), ``completed`` at ``t_end``.
    ``progress(t, h_min, dt, newton_iterations, max_speed)`` is called after each step. With
    ``checkpoint`` (a file path) the run state is written there at the start, every
    ``checkpoint_every`` seconds of wall time and at the end; ``resume`` (such a file)
    continues a run where its checkpoint left it, refusing a checkpoint of another scene,
    material or time stepping: the checkpoint holds the step controller (the last three
    states, the next step, the error scale, where the held Jacobian was factored), so a
    resumed run, fixed or adaptive, repeats the uninterrupted one step for step.
    ``run_options`` are those of :func:`jaxvisco.thread._threadrun.drive`: ``checkpoint_steps``,
    ``checkpoint_dt``, ``history_file``, ``steady_window``, ``integrator``, ``energy_rtol``,
    ``max_steps``, ``handle_signals``, ``error_scale``, ``output_dt`` (rows of the
    diagnostics at the multiples of ``output_dt`` in ``run.output``, from BDF2's
    interpolant). ``polymer_field`` chooses labels
    or the conformation tensor for an elastic polymer (see :class:`Scene`; default: labels
    wherever they apply). ``assembly`` chooses how the Jacobian is built (see
    :func:`Residual`).

    ``mesh`` places the xi lines: ``"fixed"`` (the default: uniform in z, what the Fig. 3 scene,
    the growth rates and the stored references use) or ``"moving"`` (the axial positions become
    unknowns equidistributing a monitor of the surface, see :mod:`jaxvisco.thread._mesh`; or a
    :class:`jaxvisco.MovingMesh` with its parameters), for a thread that thins towards
    pinch-off. A moving mesh also turns on, unless given, ``decade_steps = 20`` (steps per
    decade of h_min) and ``min_neck_points = 5`` (points in the neck, see
    :func:`jaxvisco.thread._threadrun.drive`), and its kinematic condition is upwind-biased
    (:func:`jaxvisco.thread._mesh.upwinding`). Any run stops with status ``singular-map`` when
    the surface slope ``|dh/dz|`` exceeds ``max_slope``: the interface is overturning, which the
    graph mapping cannot follow.
    """
    ensure_x64()
    check_run_options(collapse, run_options, {
        "method": "collapse is method I; method II is jaxvisco.collapse_mixed"})
    for name, v in (("dt", dt), ("t_end", t_end), ("h_break", h_break), ("atol", atol),
                    ("rtol", rtol), ("dt_max", dt_max), ("max_slope", max_slope)):
        if v is not None:
            check(name, v, lower=0.0, lower_open=True)
    overturn = [(lambda H: H["slope_max"][-1] > max_slope, RunStatus.SINGULAR_MAP,
                 lambda t: f"the surface is overturning at t = {t:.6g} (|dh/dz| > "
                           f"max_slope = {max_slope:g}): the mapping r = h(z) eta cannot "
                           f"follow an interface that is no longer a graph over z")]
    scene = Scene(material, n_xi=n_xi, n_eta=n_eta, eps=eps, polymer_field=polymer_field,
                  mesh=mesh)
    if scene.mesh is not None:
        run_options = {**_mesh.RUN_OPTIONS, **run_options}
    structure = scene.structure()
    return drive(Residual(scene, assembly=assembly), scene.initial_state(), material,
                 diagnostics=lambda u, m: _diagnostics(structure, u, m),
                 describe=lambda u, hist: _diagnosis(scene, u, material, hist),
                 block=scene.block, columns=EULERIAN_HISTORY, events=overturn,
                 dt=dt, t_end=t_end, dt_min=dt_min, dt_max=dt_max,
                 rtol=rtol, atol=atol, h_break=h_break, steady_speed=steady_speed,
                 snapshot_every=snapshot_every, newton=newton, reuse_factors=reuse_factors,
                 checkpoint=checkpoint, checkpoint_every=checkpoint_every, resume=resume,
                 progress=progress, scene=scene, material=material,
                 reference=scene.initial_state(0.0), **run_options)


def _diagnosis(scene: Scene, u, material, hist) -> str:
    """What the last good state looked like when a run failed: how thin and how fast the
    thread was getting, where the largest speed and polymer stress sit."""
    text, rate = pinch_text(hist)
    h = np.asarray(hist["h_min"])
    ur, uz, _, hs, A = scene.split(jnp.asarray(u))
    xi = np.asarray(scene.axial(np.asarray(u)))
    speed = np.asarray(jnp.sqrt(ur**2 + uz**2))
    i = np.unravel_index(np.argmax(speed), speed.shape)[0]
    parts = [f"{text} at z = {xi[int(np.argmin(np.asarray(hs)))]:.3g}, changing at "
             f"{rate:.3g} per unit time; largest speed {speed.max():.3g} at z = {xi[i]:.3g}"]
    if A is not None:
        S = np.abs(polymer_stress(scene, u, material))
        j = np.unravel_index(np.argmax(S), S.shape)[0]
        parts.append(f"largest polymer stress {S.max():.3g} at z = {xi[j]:.3g}")
    if h[-1] < 0.1 and rate < 0:
        if _never_breaks(material):
            parts.append("a local pinch of an Oldroyd-B thread, which thins exponentially "
                         "and never breaks: a defect of resolution (more axial points, "
                         "n_xi / --nxi, or eta points where the thread meets the drop)")
        else:
            parts.append("the thread is pinching: the solution is breaking up")
    return ", ".join(parts)


def _never_breaks(material) -> bool:
    """Oldroyd-B at finite lam (every mode, for a spectrum): the polymer stress grows without
    bound as the thread thins (A_zz ~ 1/(G h)), so the thread thins like exp(-t/(3 lam))
    (Entov & Hinch 1997) and has no finite-time breakup."""
    modes = material.modes if isinstance(material, MultiMode) else (material,)
    return all(isinstance(m, OldroydB) and not math.isinf(float(m.lam)) for m in modes)


def collapse_fixed(material: AbstractMaterial, *, eps, n_xi: int, n_eta: int, dt: float,
              n_steps: int, mesh="fixed", newton: dict | None = None):
    """``n_steps`` BDF2 steps of size ``dt`` from rest, inside ``lax.scan`` with
    ``jax.checkpoint`` per step and implicit-function derivatives at each Newton solve:
    differentiable with respect to the material's parameters and ``eps`` (pass them as
    arrays). Returns the 3-tuple ``(t, h, codes)``: ``t`` (n_steps + 1,), ``h`` of shape
    (n_steps + 1, n_xi) and the Newton result codes of the steps (check them: a failed step
    is not retried). Call it under ``jax.jit``/``jax.grad``. G, Oh and eps may be traced;
    the scene's fields are chosen from the concrete lam and a (a traced lam keeps the
    relaxation terms, a traced a the conformation tensor instead of labels). ``mesh`` as for
    :func:`collapse`; on a moving mesh ``h`` is the radius at the moving xi lines."""
    scene = Scene(material, n_xi=n_xi, n_eta=n_eta, eps=0.0, mesh=mesh)
    res = Residual(scene)
    u0 = scene.initial_state(eps)
    ne = scene.grid.n_eta
    ts, us, _, codes = _bdf.integrate_fixed(res, u0, jnp.zeros((0,)), material, t0=0.0,
                                            dt=dt, n_steps=n_steps,
                                            newton={"chord": False, **(newton or {})})
    h = jnp.concatenate([u0[None, :, 3 * ne - 2], us[:, :, 3 * ne - 2]], axis=0)
    return jnp.concatenate([jnp.zeros(1), ts]), h, codes


def polymer_stress(scene: Scene, u, material) -> np.ndarray:
    """``sigma_p`` (rr, rz, zz, tt) at every node of a state, shape (n_xi, n_eta, 4)."""
    A = scene.conformation(u)
    if A is None:
        return np.zeros((scene.grid.n_xi, scene.grid.n_eta, 4))
    return np.asarray(components(material.stress(tensor(A))))
