"""The slender-jet (1D) thread: the level between the filament ODE (0D) and methods I and II
(2D), on the same scene, material core and solver core.

Contract:

- Unknowns per xi column (units R0, gamma/R0, sqrt(rho R0^3/gamma)): the radius ``h``, the
  axial velocity ``v``, twice the mean curvature ``kappa`` (an unknown so that the momentum
  row needs only its first derivative), and, only when the material has a polymer, the
  carried variable of the diagonal conformation ``A = diag(A_rr, A_zz, A_rr)`` (``A`` itself
  or its logarithm, see :func:`jaxvisco.thread._axisym.conformation_of`); with a moving mesh
  the axial position and monitor of every xi line (:mod:`jaxvisco.thread._mesh`).
- Equations (Eggers & Dupont 1994 for the liquid, with the full curvature; Clasen, Eggers,
  Fontelos, Li & McKinley 2006 for the polymer), the leading order of the axisymmetric
  equations in the slenderness of the thread:

  ``h_t + v h_z + h v_z / 2 = 0`` (mass),
  ``v_t + v v_z = -kappa_z + (h^2 T)_z / h^2`` with ``T = 3 Oh v_z + sigma_zz - sigma_rr``
  (momentum: the solvent's Trouton viscosity and the polymer's axial minus radial stress,
  ``sigma_p = 2a W_A . A`` of the material, eq. sigma_A),
  ``kappa = 1 / (h sqrt(1 + h_z^2)) - h_zz / (1 + h_z^2)^(3/2)`` (eq. kappa),
  ``DA/Dt = L_a A + A L_a^T + f(A) / lam`` with the uniaxial ``L = diag(-v_z/2, v_z, -v_z/2)``
  (eq. eq:slipderivative, eq. eq:alambda; no relaxation term at lam = inf).
- The domain and its ends are those of the 2D methods: ``z in [0, 2 pi]`` between mirror
  planes (h, kappa and A even, v odd and zero at both ends), from ``h0 = 1 - eps cos(z/2)``
  (eq. h0) at rest with ``A = I``; the volume is that of the 2D scene.
- FD4 in xi, the residual in local form (:mod:`jaxvisco.solver._local`, one column block), so
  BDF2, Newton and the banded Jacobian are those of the 2D methods.

The free energy ``E = int pi h^2 (v^2 / 2 + W(A)) dz + int 2 pi h sqrt(1 + h_z^2) dz`` falls at
the rate ``int pi h^2 (3 Oh v_z^2 + eps_p) dz`` (the history's dissipation columns).
"""

import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._config import ensure_x64
from .._status import RunStatus
from .._validate import _concrete, check
from ..materials._kinematics import slip_velocity_gradient
from ..materials._material import AbstractMaterial, MultiMode, Newtonian
from ..solver import _grid as gr
from ..solver import _local as lc
from . import _mesh
from ._axisym import (
    components,
    conformation_of,
    conformation_scale,
    conformation_variable,
    graph_curvature,
    scene_structure,
    tensor,
)
from ._defaults import SLENDER as _D
from ._threadrun import HISTORY, Collapse, SceneResidual, check_run_options, drive, pinch_text

__all__ = ["SLENDER_HISTORY", "SlenderBatch", "SlenderScene", "collapse_slender",
           "collapse_slender_batch", "collapse_slender_fixed"]

SLENDER_HISTORY = HISTORY + ("slope_max",)

# what the 1D level may carry for the polymer (labels need a cross-section: not here)
SLENDER_FIELDS = {"auto": None, "conformation": "direct", "log-conformation": "log"}


class SlenderScene(eqx.Module, strict=True):
    """A slender-jet thread scene: ``n_xi`` axial points on the half period, the
    perturbation ``eps`` and what the material needs (no polymer fields for a ``Newtonian``,
    no relaxation terms at ``lam = inf``). ``polymer_field``: ``"conformation"`` carries
    ``A_rr, A_zz``, ``"log-conformation"`` their logarithms (positive, of order one while A
    grows by decades: the default, ``"auto"``); ``mesh`` as for :func:`jaxvisco.collapse`."""

    grid: gr.Grid
    eps: float = eqx.field(static=True)
    polymer: bool = eqx.field(static=True)
    relax: bool = eqx.field(static=True)
    form: str = eqx.field(static=True)
    mesh: _mesh.MovingMesh | None = eqx.field(static=True)

    def __init__(self, material: AbstractMaterial, *, n_xi: int = 201, eps: float = 0.05,
                 polymer_field: str = "auto", mesh="fixed"):
        if isinstance(material, MultiMode) or not isinstance(material, AbstractMaterial):
            raise TypeError(f"the slender-jet level takes a single-mode material, got "
                            f"{type(material).__name__}")
        if polymer_field not in SLENDER_FIELDS:
            raise ValueError(f"polymer_field must be one of {tuple(SLENDER_FIELDS)} for the "
                             f"slender-jet level, got {polymer_field!r}")
        self.grid = gr.Grid(n_xi, 3)
        check("eps", eps, lower=0.0, upper=1.0, upper_open=True)
        self.eps = float(eps)
        self.mesh = _mesh.mesh_of(mesh)
        self.polymer = not isinstance(material, Newtonian)
        lam = _concrete(material.lam)
        self.relax = self.polymer and not (lam is not None and math.isinf(lam))
        self.form = SLENDER_FIELDS[polymer_field] or "log"

    @property
    def polymer_field(self) -> str:
        """``"conformation"``, ``"log-conformation"`` or ``"none"``."""
        if not self.polymer:
            return "none"
        return "log-conformation" if self.form == "log" else "conformation"

    @property
    def n_mesh(self) -> int:
        return 0 if self.mesh is None else 2

    @property
    def block(self) -> int:
        """Unknowns per column: h, v, kappa, the mesh's two and the polymer's two."""
        return 3 + self.n_mesh + (2 if self.polymer else 0)

    def structure(self) -> "SlenderScene":
        return scene_structure(self)

    def split(self, u):
        """``(h, v, kappa, P)``: ``P`` (n_xi, 2) the carried rr and zz variables, or None."""
        P = u[:, 3 + self.n_mesh:] if self.polymer else None
        return u[:, 0], u[:, 1], u[:, 2], P

    def axial(self, u):
        """The axial position of every xi line: the moving mesh's unknown, or xi."""
        if self.mesh is None:
            return jnp.asarray(self.grid.xi) if isinstance(u, jax.Array) else self.grid.xi
        return u[:, 3]

    def initial_state(self, eps=None):
        """Rest, ``A = I``, ``h = h0`` (eq. h0) with its exact curvature; ``eps`` may be
        traced."""
        eps = self.eps if eps is None else eps
        return _initial_state(self.structure(), jnp.asarray(eps, jnp.float64))

    def conformation(self, u):
        """``A`` (rr, rz, zz, tt) at every point, shape (n_xi, 4); None if Newtonian."""
        P = self.split(jnp.asarray(u))[3]
        return None if P is None else _diagonal(P, self.form)

    def state(self, u) -> "SlenderState":
        u = np.asarray(u)
        h, v, kappa, _ = self.split(u)
        A = self.conformation(u)
        return SlenderState(h=h, v=v, kappa=kappa, A=None if A is None else np.asarray(A),
                            z=np.asarray(self.axial(u)))


class SlenderState(eqx.Module, strict=True):
    """One state of a slender-jet scene: ``h``, ``v``, ``kappa`` and ``A`` (rr, rz, zz, tt;
    None if Newtonian) at the axial positions ``z`` (all (n_xi,) but ``A``)."""

    h: np.ndarray
    v: np.ndarray
    kappa: np.ndarray
    A: np.ndarray | None
    z: np.ndarray

    @property
    def z_surface(self) -> np.ndarray:
        return self.z


def _components(P):
    """The carried variable (rr, rz, zz, tt) of a uniaxial state from ``P = (rr, zz)``
    (..., 2): no shear, the hoop component equal to the radial one."""
    rr, zz = P[..., 0], P[..., 1]
    return jnp.stack([rr, jnp.zeros_like(rr), zz, rr], -1)


def _diagonal(P, form):
    """``A`` (..., 4) of the carried diagonal variables ``P = (rr, zz)`` (..., 2)."""
    return conformation_of(_components(P), form)


@eqx.filter_jit
def _initial_state(scene: SlenderScene, eps):
    grid = scene.grid
    if scene.mesh is None:
        z = jnp.asarray(grid.xi)
        h = 1 - eps * jnp.cos(z / 2)
        kappa = graph_curvature(h, 0.5 * eps * jnp.sin(z / 2), 0.25 * eps * jnp.cos(z / 2))
        parts = [h, jnp.zeros_like(h), kappa]
    else:
        zm, M, h, kappa = _mesh.initial_h0(scene.mesh, grid, eps)
        parts = [h, jnp.zeros_like(h), kappa, zm, M]
    if scene.polymer:
        rest = conformation_variable(np.array([1.0, 0.0, 1.0, 1.0]), scene.form)
        parts += [jnp.full_like(h, rest[0]), jnp.full_like(h, rest[2])]
    return jnp.stack(parts, -1)


def make_local(scene: SlenderScene):
    """``(features, local, row_nodes)`` of the scene's residual in local form."""
    grid = scene.grid
    nx = grid.n_xi
    moving, polymer, form = scene.mesh is not None, scene.polymer, scene.form
    end = np.zeros(nx, bool)
    end[[0, -1]] = True
    F = lambda name, col, **kw: lc.Feature(name, (col,), column=True, **kw)  # noqa: E731
    feats = [F("h", 0), F("h_x", 0, xi=1), F("h_xx", 0, xi=2), F("h_t", 0, rate=True),
             F("v", 1, parity="odd"), F("v_x", 1, xi=1, parity="odd"),
             F("v_xx", 1, xi=2, parity="odd"), F("v_t", 1, rate=True),
             F("k", 2), F("k_x", 2, xi=1)]
    P0 = 3 + scene.n_mesh
    if moving:
        feats += _mesh.features(3, 4) + [F("h_xxxx", 0, xi=4)]
    names = ("Prr", "Pzz")
    if polymer:
        for c, n in enumerate(names):
            feats += [F(n, P0 + c), F(n + "_x", P0 + c, xi=1), F(n + "_t", P0 + c, rate=True)]
            if moving:
                feats.append(F(n + "_xxxx", P0 + c, xi=4))
    row_nodes = np.zeros(scene.block, int)

    def local(d, t, material):
        raw = d
        if moving:
            d = _mesh.to_physical(d, d["zm_x"], d["zm_xx"], columns=("h", "v"),
                                  values=("k",) + (names if polymer else ()))
        h, hz, hzz, v, vz = d["h"], d["h_x"], d["h_xx"], d["v"], d["v_x"]
        w = v - d["zm_t"] if moving else v  # relative to the mesh lines (ALE)

        mass = d["h_t"] + w * hz + 0.5 * h * vz
        if moving:
            mass = mass + _mesh.upwinding(scene.mesh, d["h_xxxx"], w, raw["zm_x"], grid)
        curvature = d["k"] - graph_curvature(h, hz, hzz)

        # the axial tension per area T = 3 Oh v_z + N(A), N = sigma_zz - sigma_rr
        T, T_z = 3 * material.eta_s * vz, 3 * material.eta_s * d["v_xx"]
        parts_A = []
        if polymer:
            P = jnp.stack([d["Prr"], d["Pzz"]], -1)
            P_z = jnp.stack([d["Prr_x"], d["Pzz_x"]], -1)

            def normal_stress(P):
                S = material.stress(tensor(_diagonal(P, form)))
                return S[1, 1] - S[0, 0]

            N, N_z = jax.vmap(lambda p, dp: jax.jvp(normal_stress, (p,), (dp,)))(P, P_z)
            T, T_z = T + N, T_z + N_z
            # DA/Dt through the carried variable, A = phi(P), as in method I
            DP = jnp.stack([d["Prr_t"], d["Pzz_t"]], -1) + w[:, None] * P_z
            if moving:
                P_xxxx = jnp.stack([d["Prr_xxxx"], d["Pzz_xxxx"]], -1)
                DP = DP + _mesh.upwinding(scene.mesh, P_xxxx, w[:, None],
                                          raw["zm_x"][:, None], grid)
            A, DA = jax.jvp(lambda p: _diagonal(p, form), (P,), (DP,))
            o = jnp.zeros_like(vz)
            L = tensor(jnp.stack([-0.5 * vz, o, vz, -0.5 * vz], -1))
            La = jax.vmap(lambda L: slip_velocity_gradient(L, material.a))(L)
            A3 = tensor(A)
            rate = La @ A3 + A3 @ jnp.swapaxes(La, -1, -2)
            if scene.relax:
                rate = rate + material.relaxation_rate(A3)
            R = tensor(DA) - rate
            scale = conformation_scale(_components(P), form)
            if scale is not None:
                R = tensor(scale) @ R @ tensor(scale)
            Rc = components(R)
            parts_A = [Rc[:, 0], Rc[:, 2]]
        momentum = d["v_t"] + w * vz + d["k_x"] - T_z - 2 * hz * T / h
        momentum = jnp.where(end, v, momentum)
        parts = [mass, momentum, curvature]
        if moving:
            parts += list(_mesh.rows(scene.mesh, raw, grid, scene.mesh.monitor(h, hz, hzz)))
        return jnp.stack(parts + parts_A, -1)

    return feats, local, row_nodes


def make_residual(scene: SlenderScene):
    """``residual(u_dot, u, g, t, material)`` of the scene's local form."""
    feats, local, _ = make_local(scene)
    return lc.local_residual(feats, local, scene.grid)


def make_jacobian(scene: SlenderScene):
    """Its block-banded Jacobian ``dR/du + c dR/du_dot`` by the chain rule."""
    feats, local, row_nodes = make_local(scene)
    return lc.local_jacobian(feats, local, row_nodes, scene.grid)


def Residual(scene: SlenderScene) -> SceneResidual:
    """The scene's residual with its chain-rule Jacobian, equal for scenes of equal
    structure."""
    return SceneResidual(scene, make_residual, make_jacobian)


def diagnostics(scene: SlenderScene, u, material) -> dict:
    """The history's scalars of a state, as the 2D methods define them (volume, energies and
    dissipation rates integrated over the cross-sections ``pi h^2``)."""
    grid = scene.grid
    h, v, _, P = scene.split(u)
    zx, _ = _mesh.stretch(scene.mesh, scene.axial(u), grid)
    wx = jnp.asarray(gr.xi_weights(grid)) * zx
    hz = gr.d_xi(h, grid, parity="even") / zx
    vz = gr.d_xi(v, grid, parity="odd") / zx
    area = jnp.pi * h**2
    out = {"h_min": jnp.min(h), "h_neck": h[0], "h_bulge": h[-1],
           "volume": jnp.sum(wx * area), "kinetic": jnp.sum(wx * area * 0.5 * v**2),
           "surface": jnp.sum(wx * 2 * jnp.pi * h * jnp.sqrt(1 + hz**2)),
           "viscous_dissipation": jnp.sum(wx * area * 3 * material.eta_s * vz**2),
           "elastic": jnp.asarray(0.0), "polymer_dissipation": jnp.asarray(0.0),
           "max_speed": jnp.max(jnp.abs(v)), "neck_points": _mesh.neck_points(h),
           "slope_max": jnp.max(jnp.abs(hz))}
    if scene.polymer:
        A = tensor(_diagonal(P, scene.form))
        out["elastic"] = jnp.sum(wx * area * jax.vmap(material.energy)(A))
        if scene.relax:
            out["polymer_dissipation"] = jnp.sum(wx * area * jax.vmap(material.dissipation)(A))
    return out


@eqx.filter_jit
def _diagnostics(scene, u, material):
    return diagnostics(scene, u, material)


def _describe(scene, u, material, hist) -> str:
    text, rate = pinch_text(hist)
    h = np.asarray(scene.split(np.asarray(u))[0])
    z = np.asarray(scene.axial(np.asarray(u)))
    return f"{text} at z = {z[int(np.argmin(h))]:.3g}, changing at {rate:.3g} per unit time"


def collapse_slender(material: AbstractMaterial, *, eps: float = _D["eps"],
                     n_xi: int = _D["n_xi"], dt: float = _D["dt"], t_end: float = _D["t_end"],
                     dt_min: float | None = None, dt_max: float | None = None,
                     rtol: float | None = _D["rtol"], atol: float | None = None,
                     h_break: float = _D["h_break"], steady_speed: float = _D["steady_speed"],
                     snapshot_every: int = _D["snapshot_every"], newton: dict | None = None,
                     reuse_factors: bool = True, checkpoint=None,
                     checkpoint_every: float = _D["checkpoint_every"], resume=None,
                     progress=None, polymer_field: str = "auto", mesh="fixed",
                     **run_options) -> Collapse:
    """The thread scene of :func:`jaxvisco.collapse` at the slender-jet level (1D, module
    docstring): the same initial bridge, material, time stepping, statuses, history columns,
    checkpoints and resume, with one column of ``3`` unknowns (plus 2 for a polymer, 2 for a
    moving mesh) per axial point instead of a 2D cross-section. The defaults
    (:mod:`jaxvisco.thread._defaults`, ``SLENDER``) are those of method I but 801 axial points
    (a column costs a few unknowns, not tens). ``mesh="moving"`` or ``"thinning"`` moves the
    points with the thread (:mod:`jaxvisco.thread._mesh`; with the run options
    ``decade_steps`` and ``min_neck_points`` as in method I)."""
    ensure_x64()
    check_run_options(collapse_slender, run_options)
    for name, val in (("dt", dt), ("t_end", t_end), ("h_break", h_break), ("atol", atol),
                      ("rtol", rtol), ("dt_max", dt_max)):
        if val is not None:
            check(name, val, lower=0.0, lower_open=True)
    scene = SlenderScene(material, n_xi=n_xi, eps=eps, polymer_field=polymer_field, mesh=mesh)
    if scene.mesh is not None:
        run_options = {**_mesh.RUN_OPTIONS, **run_options}
    structure = scene.structure()
    return drive(Residual(scene), scene.initial_state(), material,
                 diagnostics=lambda u, m: _diagnostics(structure, u, m),
                 describe=lambda u, hist: _describe(scene, u, material, hist),
                 block=scene.block, columns=SLENDER_HISTORY, events=[
                     (lambda H: H["h_min"][-1] <= 0, RunStatus.FAILED,
                      lambda t: f"the radius reached zero at t = {t:.6g}")],
                 dt=dt, t_end=t_end, dt_min=dt_min, dt_max=dt_max, rtol=rtol, atol=atol,
                 h_break=h_break, steady_speed=steady_speed, snapshot_every=snapshot_every,
                 newton=newton, reuse_factors=reuse_factors, checkpoint=checkpoint,
                 checkpoint_every=checkpoint_every, resume=resume, progress=progress,
                 scene=scene, material=material, reference=scene.initial_state(0.0),
                 **run_options)


def collapse_slender_fixed(material: AbstractMaterial, *, eps, n_xi: int, dt: float,
                           n_steps: int, polymer_field: str = "auto", mesh="fixed",
                           newton: dict | None = None):
    """``n_steps`` BDF2 steps of size ``dt`` of the slender-jet scene from rest, inside
    ``lax.scan`` with ``jax.checkpoint`` per step and implicit-function derivatives at each
    Newton solve, as :func:`jaxvisco.collapse_fixed`: differentiable with respect to the
    material's parameters and ``eps``, and ``jax.vmap``-able over them (a batch of runs in one
    program). Returns the 3-tuple ``(t, h, codes)``: ``t`` (n_steps + 1,), ``h`` (n_steps + 1,
    n_xi) and the Newton result codes of the steps (check them: a failed step is not
    retried). ``mesh`` as for :func:`jaxvisco.collapse`; on a moving mesh ``h`` is the radius
    at the moving xi lines (:func:`collapse_slender_batch` returns their positions)."""
    scene = SlenderScene(material, n_xi=n_xi, eps=0.0, polymer_field=polymer_field, mesh=mesh)
    t, u, codes = _run_fixed(scene.structure(), material, eps, dt=dt, n_steps=n_steps,
                             newton=newton)
    return t, u[:, :, 0], codes


def _run_fixed(scene, material, eps, *, dt, n_steps, newton=None, hold_failed=False):
    """``(t, u, codes)`` of ``n_steps`` fixed BDF2 steps from rest, ``t`` and ``u`` with the
    initial state first."""
    from ..solver import _bdf

    u0 = _initial_state(scene, jnp.asarray(eps, jnp.float64))
    ts, us, _, codes = _bdf.integrate_fixed(Residual(scene), u0, jnp.zeros((0,)), material,
                                            t0=0.0, dt=dt, n_steps=n_steps,
                                            newton={"chord": False, **(newton or {})},
                                            hold_failed=hold_failed)
    return (jnp.concatenate([jnp.zeros(1), ts]), jnp.concatenate([u0[None], us], axis=0),
            codes)


class SlenderBatch(NamedTuple):
    """What :func:`collapse_slender_batch` returns: ``t`` (B, n_steps + 1), the time of each
    member's state (frozen after a failure); ``h`` (B, n_steps + 1, n_xi); ``codes``
    (B, n_steps), the Newton result codes of the steps, nonzero from a member's first failure
    on; ``z`` (B, n_steps + 1, n_xi), the axial positions of ``h`` (xi on the fixed mesh)."""

    t: jax.Array
    h: jax.Array
    codes: jax.Array
    z: jax.Array


def collapse_slender_batch(materials, *, eps, n_xi: int, dt: float, n_steps: int,
                           polymer_field: str = "auto", mesh="fixed",
                           newton: dict | None = None) -> SlenderBatch:
    """A batch of fixed-step slender-jet runs from rest in one program, under ``jax.vmap``
    (as :func:`collapse_slender_fixed`, one member per material): ``materials`` a sequence of
    single-mode materials of one model (equal in everything but their parameters' values,
    and all with ``lam = inf`` or all finite), ``eps`` one value or one per material,
    ``mesh`` as for :func:`jaxvisco.collapse` (the moving meshes follow the thread in these
    fixed steps too). A member whose Newton step fails is held at its last good state
    (:func:`jaxvisco.solver._bdf.integrate_fixed`, ``hold_failed``), so the others go on at
    full speed. Returns a :class:`SlenderBatch` ``(t, h, codes, z)``."""
    ensure_x64()
    materials = list(materials)
    if not materials:
        raise ValueError("collapse_slender_batch needs at least one material")
    eps = np.broadcast_to(np.asarray(eps, np.float64), (len(materials),))
    for e in eps:
        check("eps", float(e), lower=0.0, upper=1.0, upper_open=True)
    scene = SlenderScene(materials[0], n_xi=n_xi, eps=0.0, polymer_field=polymer_field,
                         mesh=mesh)
    first = jax.tree.structure(materials[0])
    for m in materials[1:]:
        same = (jax.tree.structure(m) == first
                and SlenderScene(m, n_xi=n_xi, eps=0.0, polymer_field=polymer_field,
                                 mesh=mesh) == scene)
        if not same:
            raise ValueError(f"collapse_slender_batch: the materials must share one structure "
                             f"(model, static options, lam finite or not); {m!r} differs from "
                             f"{materials[0]!r}")
    stacked = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float64) for v in x]),
                           *materials)
    return SlenderBatch(*_batch(scene.structure(), stacked, jnp.asarray(eps), dt=float(dt),
                                n_steps=int(n_steps),
                                newton=tuple(sorted((newton or {}).items()))))


@eqx.filter_jit
def _batch(scene, materials, eps, *, dt, n_steps, newton):
    def one(material, e):
        t, u, codes = _run_fixed(scene, material, e, dt=dt, n_steps=n_steps,
                                 newton=dict(newton), hold_failed=True)
        z = jax.vmap(scene.axial)(u)  # xi, broadcast over the steps, on the fixed mesh
        return t, u[:, :, 0], codes, z

    return jax.vmap(one)(materials, eps)
