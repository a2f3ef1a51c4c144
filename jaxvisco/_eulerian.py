"""Eulerian dynamics of the capillary thread (method I of the paper, Section IV), for any
material of the material core.

Contract:

- Mapping ``r = h(xi, t) eta``, ``z = xi`` on ``xi in [0, 2 pi]`` (mirror planes at both ends)
  and ``eta in [0, 1]`` (Chebyshev); so ``d_r = (1/h) d_eta``, ``d_z = d_xi - s d_eta`` with
  ``s = eta h_xi / h``, and ``d_t|_(r,z) = d_t|_(xi,eta) - (eta h_t / h) d_eta``.
- Unknowns per xi column: ``u_r``, ``u_z`` on every eta node, the pressure on the interior
  eta nodes (the P_N - P_{N-2} pairing of :mod:`jaxvisco._equilibrium`), the surface height
  ``h``, and, only when the material has a polymer (``G > 0``), the conformation tensor
  ``A_rr, A_rz, A_zz, A_tt`` on every node.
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
"""

import math
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _bdf
from . import _grid as gr
from ._config import ensure_x64
from ._equilibrium import Thread, graph_curvature, interior_matrices
from ._kinematics import slip_velocity_gradient
from ._material import AbstractMaterial, Newtonian
from ._validate import _concrete, check


class Scene(eqx.Module, strict=True):
    """A thread scene: grid, perturbation and the material (its ``eta_s`` is ``Oh``).

    What the scene carries is decided here, from concrete parameter values: no polymer fields
    when the material has no elastic energy (``Newtonian``), no relaxation terms when
    ``lam = inf``, no solvent stress when ``Oh = 0``."""

    grid: gr.Grid
    eps: float = eqx.field(static=True)
    polymer: bool = eqx.field(static=True)
    relax: bool = eqx.field(static=True)
    solvent: bool = eqx.field(static=True)

    def __init__(self, material: AbstractMaterial, *, n_xi: int = 301, n_eta: int = 11,
                 eps: float = 0.05):
        if not isinstance(material, AbstractMaterial):
            raise TypeError(f"material must be an AbstractMaterial, got {type(material)}")
        thread = Thread(n_xi, n_eta, eps=eps)  # the same grid and validation as the solid
        self.grid = thread.grid
        self.eps = thread.eps
        self.polymer = not isinstance(material, Newtonian)
        # traced values (under jax.grad) cannot drop terms: keep them
        lam, oh = _concrete(material.lam), _concrete(material.eta_s)
        self.relax = self.polymer and not (lam is not None and math.isinf(lam))
        self.solvent = oh is None or oh > 0.0

    @property
    def block(self) -> int:
        ne = self.grid.n_eta
        return 3 * ne - 1 + (4 * ne if self.polymer else 0)

    def split(self, u):
        """``(u_r, u_z, p, h, A)`` with ``A`` (n_xi, n_eta, 4) or None."""
        ne = self.grid.n_eta
        ur, uz, p = u[:, :ne], u[:, ne:2 * ne], u[:, 2 * ne:3 * ne - 2]
        h = u[:, 3 * ne - 2]
        A = None
        if self.polymer:
            A = u[:, 3 * ne - 1:].reshape(u.shape[0], 4, ne).transpose(0, 2, 1)
        return ur, uz, p, h, A

    def join(self, ur, uz, p, h, A=None):
        parts = [ur, uz, p, h[:, None]]
        if self.polymer:
            parts.append(A.transpose(0, 2, 1).reshape(A.shape[0], -1))
        return jnp.concatenate(parts, axis=1)

    def initial_state(self, eps=None):
        """Rest, ``A = I``, ``h = h0`` (eq. h0) and ``p = kappa(h0)``; ``eps`` (default the
        scene's) may be traced."""
        grid = self.grid
        nx, ne = grid.n_xi, grid.n_eta
        eps = self.eps if eps is None else eps
        h = 1 - eps * jnp.cos(jnp.asarray(grid.xi) / 2)
        z = jnp.zeros((nx, ne))
        kappa = graph_curvature(h, gr.d_xi(h, grid), gr.d2_xi(h, grid))
        p = jnp.broadcast_to(kappa[:, None], (nx, ne - 2))
        A = None
        if self.polymer:
            A = jnp.broadcast_to(jnp.asarray([1.0, 0.0, 1.0, 1.0]), (nx, ne, 4))
        return self.join(z, z, p, h, A)


_PAR_A = ("even", "odd", "even", "even")
TRACES = [0]


def _tensor(v):
    """(rr, rz, zz, tt) -> 3x3 in (r, z, theta) order."""
    rr, rz, zz, tt = v[..., 0], v[..., 1], v[..., 2], v[..., 3]
    o = jnp.zeros_like(rr)
    return jnp.stack([jnp.stack([rr, rz, o], -1), jnp.stack([rz, zz, o], -1),
                      jnp.stack([o, o, tt], -1)], -2)


def _components(T):
    return jnp.stack([T[..., 0, 0], T[..., 0, 1], T[..., 1, 1], T[..., 2, 2]], -1)


def _gradient(ur, urx, ure, uzx, uze, h, hx, eta, axis):
    """The velocity gradient L_ij = d v_i/d x_j in (r, z, theta) at one node."""
    s = eta * hx / h
    urr, urz = ure / h, urx - s * ure
    uzr, uzz = uze / h, uzx - s * uze
    hoop = jnp.where(axis, urr, ur / jnp.where(axis, 1.0, h * eta))
    o = jnp.zeros_like(ur)
    return jnp.stack([jnp.stack([urr, urz, o]), jnp.stack([uzr, uzz, o]),
                      jnp.stack([o, o, hoop])])


def make_residual(scene: Scene):
    """``residual(u_dot, u, g, t, material)`` of the scene for :func:`jaxvisco._bdf.integrate`
    (see the module docstring); no global unknowns."""
    grid = scene.grid
    nx, ne = grid.n_xi, grid.n_eta
    # numpy constants: the residual may be built inside a trace and cached (no tracers kept)
    eta = np.asarray(grid.eta)
    Dp, Ep = interior_matrices(ne)
    end = np.zeros(nx, bool)
    end[[0, -1]] = True
    I = slice(1, ne - 1)
    polymer, solvent = scene.polymer, scene.solvent

    def stress(q, k, material):
        """Total stress (rr, rz, zz, tt) at a node from local values
        ``q = (u_r, u_r_xi, u_r_eta, u_z_xi, u_z_eta, p, h, h_xi, A_rr, A_rz, A_zz, A_tt)``."""
        ur, urx, ure, uzx, uze, p, h, hx = (q[i] for i in range(8))
        etak = k[0]
        T = -p * jnp.eye(3)
        if solvent:
            L = _gradient(ur, urx, ure, uzx, uze, h, hx, etak, etak <= 0)
            T = T + material.eta_s * (L + L.T)
        if polymer:
            T = T + material.stress(_tensor(q[8:12]))
        return _components(T)

    def residual(u_dot, u, g, t, material):
        TRACES[0] += 1  # runs only while JAX traces: counts compilations, not calls
        ur, uz, p, h, A = scene.split(u)
        urt, uzt, _, ht, At = scene.split(u_dot)
        hb = h[:, None]
        hx = gr.d_xi(h, grid, parity="even")
        hxx = gr.d2_xi(h, grid, parity="even")
        hxb, htb = hx[:, None], ht[:, None]
        s = eta[None, :] * hxb / hb
        d = {}
        for name, f, par in (("ur", ur, "even"), ("uz", uz, "odd")):
            d[name] = f
            d[name + "_x"] = gr.d_xi(f, grid, parity=par)
            d[name + "_e"] = gr.d_eta(f, grid)
            d[name + "_xx"] = gr.d2_xi(f, grid, parity=par)
            d[name + "_xe"] = gr.d_xi(d[name + "_e"], grid, parity=par)
            d[name + "_ee"] = gr.d2_eta(f, grid)
        p_x, p_e = gr.d_xi(p, grid, parity="even"), p @ Dp.T

        # ---- momentum and continuity at interior nodes
        bc = lambda a: jnp.broadcast_to(a, (nx, ne))[:, I]
        cols = [bc(d["ur"]), bc(d["ur_x"]), bc(d["ur_e"]), bc(d["uz_x"]), bc(d["uz_e"]), p,
                bc(hb), bc(hxb)]
        cols_x = [bc(d["ur_x"]), bc(d["ur_xx"]), bc(d["ur_xe"]), bc(d["uz_xx"]),
                  bc(d["uz_xe"]), p_x, bc(hxb), bc(hxx[:, None])]
        cols_e = [bc(d["ur_e"]), bc(d["ur_xe"]), bc(d["ur_ee"]), bc(d["uz_xe"]),
                  bc(d["uz_ee"]), p_e, jnp.zeros_like(p), jnp.zeros_like(p)]
        if polymer:
            A_x = jnp.stack([gr.d_xi(A[..., c], grid, parity=_PAR_A[c]) for c in range(4)], -1)
            A_e = gr.d_eta(A, grid)
            cols += [A[:, I, c] for c in range(4)]
            cols_x += [A_x[:, I, c] for c in range(4)]
            cols_e += [A_e[:, I, c] for c in range(4)]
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
        mesh = (eta[None, :] * htb / hb)[:, I]  # d_t|_(r,z) = d_t|_(xi,eta) - mesh d_eta

        def material_rate(f, ft):
            f_r = d[f + "_e"][:, I] / hI
            f_z = d[f + "_x"][:, I] - sI * d[f + "_e"][:, I]
            return ft[:, I] - mesh * d[f + "_e"][:, I] + ur[:, I] * f_r + uz[:, I] * f_z

        mom_r = material_rate("ur", urt) - div_r
        mom_z = material_rate("uz", uzt) - div_z
        cont = (d["ur_e"][:, I] / hI + ur[:, I] / rI + d["uz_x"][:, I]
                - sI * d["uz_e"][:, I])

        # ---- surface: stress balance with kappa (eq. kappa) and the kinematic condition
        S = ne - 1
        p_s = p @ Ep[S]
        qs = jnp.stack([d["ur"][:, S], d["ur_x"][:, S], d["ur_e"][:, S], d["uz_x"][:, S],
                        d["uz_e"][:, S], p_s, h, hx] + ([A[:, S, c] for c in range(4)]
                                                         if polymer else []), -1)
        Ts = jax.vmap(st)(qs, jnp.ones((nx, 1)))
        ell = jnp.sqrt(1 + hx**2)
        nr, nz = 1 / ell, -hx / ell
        kappa = graph_curvature(h, hx, hxx)
        t_r = Ts[:, 0] * nr + Ts[:, 1] * nz
        t_z = Ts[:, 1] * nr + Ts[:, 2] * nz
        normal = t_r * nr + t_z * nz + kappa
        tangential = t_r * (-nz) + t_z * nr
        kinematic = ht + uz[:, S] * hx - ur[:, S]

        R_ur = jnp.concatenate([ur[:, :1], mom_r, normal[:, None]], axis=1)
        R_uz = jnp.concatenate([d["uz_e"][:, :1], mom_z, tangential[:, None]], axis=1)
        R_uz = jnp.where(end[:, None], uz, R_uz)
        parts = [R_ur, R_uz, cont, kinematic[:, None]]

        # ---- conformation tensor at every node (axis limit for u_r/r)
        if polymer:
            axis = (eta <= 0)[None, :]
            L = jax.vmap(jax.vmap(_gradient))(
                d["ur"], d["ur_x"], d["ur_e"], d["uz_x"], d["uz_e"],
                jnp.broadcast_to(hb, (nx, ne)), jnp.broadcast_to(hxb, (nx, ne)),
                jnp.broadcast_to(eta[None, :], (nx, ne)), jnp.broadcast_to(axis, (nx, ne)))
            La = jax.vmap(jax.vmap(lambda L: slip_velocity_gradient(L, material.a)))(L)
            At3 = _tensor(A)
            rate = La @ At3 + At3 @ jnp.swapaxes(La, -1, -2)
            if scene.relax:
                rate = rate + material.relaxation_rate(At3)
            A_r = A_e / hb[..., None]
            A_z = A_x - s[..., None] * A_e
            adv = (At - (eta[None, :] * htb / hb)[..., None] * A_e + ur[..., None] * A_r
                   + uz[..., None] * A_z)
            R_A = adv - _components(rate)
            parts.append(R_A.transpose(0, 2, 1).reshape(nx, -1))
        return jnp.concatenate(parts, axis=1), jnp.zeros((0,), u.dtype)

    return residual


# --------------------------------------------------------------------------- diagnostics


def diagnostics(scene: Scene, u, material) -> dict:
    """Scalars of a state: h_min, h at both ends, volume ``int pi h^2 dz``, kinetic,
    elastic (``int W(A) dV``) and surface energy (area), viscous dissipation rate
    ``int 2 Oh D:D dV`` and polymer dissipation rate ``int eps_p dV`` (eq. P)."""
    grid = scene.grid
    ur, uz, p, h, A = scene.split(u)
    eta = jnp.asarray(grid.eta)[None, :]
    hb = h[:, None]
    hx = gr.d_xi(h, grid, parity="even")
    wx = jnp.asarray(gr.xi_weights(grid))
    wc = jnp.asarray(gr.clenshaw_curtis_weights(grid.n_eta))
    dV = lambda f: jnp.einsum("i,j,ij->", wx, wc, f * 2 * jnp.pi * hb**2 * eta)
    ur_x, uz_x = gr.d_xi(ur, grid, parity="even"), gr.d_xi(uz, grid, parity="odd")
    ur_e, uz_e = gr.d_eta(ur, grid), gr.d_eta(uz, grid)
    nx, ne = ur.shape
    axis = jnp.broadcast_to(eta <= 0, (nx, ne))
    L = jax.vmap(jax.vmap(_gradient))(ur, ur_x, ur_e, uz_x, uz_e, jnp.broadcast_to(hb, (nx, ne)),
                                      jnp.broadcast_to(hx[:, None], (nx, ne)),
                                      jnp.broadcast_to(eta, (nx, ne)), axis)
    D = 0.5 * (L + jnp.swapaxes(L, -1, -2))
    out = {
        "h_min": jnp.min(h), "h_neck": h[0], "h_bulge": h[-1],
        "volume": jnp.sum(wx * jnp.pi * h**2),
        "kinetic": dV(0.5 * (ur**2 + uz**2)),
        "surface": jnp.sum(wx * 2 * jnp.pi * h * jnp.sqrt(1 + hx**2)),
        "viscous_dissipation": dV(2 * material.eta_s * jnp.sum(D * D, axis=(-2, -1))),
        "elastic": jnp.asarray(0.0), "polymer_dissipation": jnp.asarray(0.0),
        "max_speed": jnp.max(jnp.sqrt(ur**2 + uz**2)),
    }
    if scene.polymer:
        At = _tensor(A)
        out["elastic"] = dV(material.energy(At))
        if scene.relax:
            out["polymer_dissipation"] = dV(material.dissipation(At))
    return out


HISTORY = ("t", "h_min", "h_neck", "h_bulge", "volume", "kinetic", "elastic", "surface",
           "viscous_dissipation", "polymer_dissipation", "max_speed", "newton_iterations",
           "factorizations", "dt")


class Collapse(eqx.Module, strict=True):
    """A run: ``history`` (dict of arrays, keys ``HISTORY``), ``snapshots`` (times and states
    ``u``), ``status`` (``steady``, ``breakup``, ``completed`` or ``failed``), ``message``,
    ``wall_time``, the ``scene`` and the final state ``u``."""

    history: dict
    snapshot_times: np.ndarray
    snapshots: np.ndarray
    status: str
    message: str
    wall_time: float
    scene: Scene
    u: np.ndarray
    rejected: int


_COMPILED: dict = {}


def _compiled(scene: Scene):
    """The residual and the jitted diagnostics of a scene, built once per scene so that
    runs with other parameter values reuse the compiled code."""
    key = (scene.grid, scene.polymer, scene.relax, scene.solvent)  # eps: initial state only
    if key not in _COMPILED:
        _COMPILED[key] = (make_residual(scene),
                          eqx.filter_jit(lambda u, m: diagnostics(scene, u, m)))
    return _COMPILED[key]


def collapse(material: AbstractMaterial, *, eps: float = 0.05, n_xi: int = 301,
             n_eta: int = 11, dt: float = 0.05, t_end: float = 200.0,
             dt_min: float | None = None, dt_max: float | None = None,
             rtol: float | None = None, atol: float = 1e-6, h_break: float = 0.02,
             steady_speed: float = 1e-6, snapshot_every: int = 50, newton: dict | None = None,
             reuse_factors: bool = True, checkpoint=None, checkpoint_every: float = 120.0,
             resume=None, progress=None) -> Collapse:
    """Run the thread scene from rest (eq. h0) with ``material`` (``eta_s`` is Oh).

    BDF2 with step ``dt`` (halved on Newton failure down to ``dt_min``, grown back after).
    With ``rtol`` the step follows the local error estimate instead (Milne device, RMS of the
    components weighted by ``atol + rtol |u|``; ``dt`` is then the first step and ``dt_max``
    the largest). With ``lam = inf`` the conformation tensor remembers the whole history, so
    the time-step error of the fast collapse stays in the final shape: choose ``dt`` for the
    collapse, not for the plateau. ``reuse_factors`` starts each step's chord Newton iteration
    from the previous step's Jacobian factors (see :func:`jaxvisco._bdf.integrate`): same
    tolerances, far fewer factorizations; ``history["factorizations"]`` counts them per step.

    Stops with status ``breakup`` when ``h_min < h_break``, ``steady`` when the largest speed
    falls below ``steady_speed`` after the thread has moved, ``failed`` when Newton cannot
    converge at ``dt_min`` or the state stops being finite (every accepted step kept, and the
    message describes the last good state), ``completed`` at ``t_end``.
    ``progress(t, h_min, dt, newton_iterations, max_speed)`` is called after each step. With
    ``checkpoint`` (a file path) the run state is written there every ``checkpoint_every``
    seconds of wall time and at the end; ``resume`` (such a file) continues a run where its
    checkpoint left it: for fixed steps the same steps, with the same result to the Newton
    tolerance (the resumed run refactors at its first step; with ``rtol`` the step restarts
    at ``dt``).
    """
    ensure_x64()
    for name, v in (("dt", dt), ("t_end", t_end), ("h_break", h_break), ("atol", atol),
                    ("rtol", rtol), ("dt_max", dt_max)):
        if v is not None:
            check(name, v, lower=0.0, lower_open=True)
    scene = Scene(material, n_xi=n_xi, n_eta=n_eta, eps=eps)
    res, diag = _compiled(scene)
    hist = {k: [] for k in HISTORY}
    previous, t0 = None, 0.0
    if resume is not None:
        ck = np.load(resume)
        if tuple(ck["u"].shape) != (scene.grid.n_xi, scene.block):
            raise ValueError(f"checkpoint {resume} is for another grid or scene "
                             f"(state {ck['u'].shape}, expected {(scene.grid.n_xi, scene.block)})")
        u_init = jnp.asarray(ck["u"])
        t0 = float(ck["t"])
        previous = (ck["u_prev"], float(ck["dt_prev"])) if float(ck["dt_prev"]) > 0 else None
        for k in HISTORY:
            # checkpoints from before a history column existed: NaN for that column
            hist[k] = list(ck["history_" + k]) if "history_" + k in ck else \
                [float("nan")] * len(ck["history_t"])
        snaps_t, snaps = list(ck["snapshot_times"]), list(ck["snapshots"])
    else:
        u_init = scene.initial_state()
        snaps_t, snaps = [t0], [np.asarray(u_init)]
    state = {"t": t0, "u": np.asarray(u_init), "u_prev": None if previous is None else
             np.asarray(previous[0]), "dt_prev": 0.0 if previous is None else previous[1],
             "steps": 0, "saved": time.perf_counter()}

    def record(t, u, it, nf, dtv):
        dg = {k: float(v) for k, v in diag(u, material).items()}
        extra = {"t": t, "newton_iterations": it, "factorizations": nf, "dt": dtv}
        for k in HISTORY:
            hist[k].append(extra.get(k, dg.get(k)))
        return dg

    def save():
        if checkpoint is None:
            return
        extra = {"history_" + k: np.asarray(v, float) for k, v in hist.items()}
        up = state["u_prev"] if state["u_prev"] is not None else state["u"]
        tmp = str(checkpoint) + ".tmp.npz"
        np.savez(tmp, t=state["t"], u=state["u"], u_prev=up, dt_prev=state["dt_prev"],
                 snapshot_times=np.asarray(snaps_t), snapshots=np.stack(snaps), **extra)
        os.replace(tmp, checkpoint)
        state["saved"] = time.perf_counter()

    if resume is None:
        record(t0, u_init, 0, 0, 0.0)

    def on_step(t, u, g, it, nf):
        t = float(t)
        state["u_prev"], state["u"] = state["u"], np.asarray(u)
        state["dt_prev"], state["t"] = t - state["t"], t
        state["steps"] += 1
        dg = record(t, u, it, nf, state["dt_prev"])
        if state["steps"] % snapshot_every == 0:
            snaps_t.append(t)
            snaps.append(np.asarray(u))
        if progress is not None:
            progress(t, dg["h_min"], state["dt_prev"], it, dg["max_speed"])
        if checkpoint is not None and time.perf_counter() - state["saved"] > checkpoint_every:
            save()

    def breakup(t, u, g):
        return hist["h_min"][-1] < h_break

    def steady(t, u, g):
        return len(hist["max_speed"]) > 10 and hist["max_speed"][-1] < steady_speed and \
            max(hist["max_speed"]) > 100 * steady_speed

    t_start = time.perf_counter()
    # chord Newton inside a step, starting from the last step's factors; no implicit-function
    # step (collapse is not differentiated)
    newton = {"chord": True, "implicit": False, **(newton or {})}
    run = _bdf.integrate(res, u_init, jnp.zeros((0,)), material, t0=t0, t_end=t_end,
                         dt0=dt, dt_min=dt * 1e-3 if dt_min is None else dt_min,
                         dt_max=dt_max, rtol=rtol, atol=atol,
                         events=(breakup, steady), newton=newton, on_step=on_step,
                         reuse_factors=reuse_factors,
                         previous=previous)
    status, message = run.status, run.message
    if status == "event":
        status = "breakup" if "event 0" in message else "steady"
        message = (f"h_min < {h_break} at t = {run.t[-1]:.6g}" if status == "breakup" else
                   f"max speed < {steady_speed} at t = {run.t[-1]:.6g}")
    if status == "failed":
        message = f"{message}; {_diagnosis(scene, np.asarray(run.u[-1]), material, hist)}"
    if snaps_t[-1] != float(run.t[-1]):
        snaps_t.append(float(run.t[-1]))
        snaps.append(np.asarray(run.u[-1]))
    save()
    return Collapse(history={k: np.asarray(v, float) for k, v in hist.items()},
                    snapshot_times=np.asarray(snaps_t), snapshots=np.stack(snaps),
                    status=status, message=message, wall_time=time.perf_counter() - t_start,
                    scene=scene, u=np.asarray(run.u[-1]), rejected=run.rejected)


def _diagnosis(scene: Scene, u, material, hist) -> str:
    """What the last good state looked like when a run failed: how thin and how fast the
    thread was getting, where the largest speed and polymer stress sit."""
    t, h = np.asarray(hist["t"]), np.asarray(hist["h_min"])
    k = max(0, len(t) - 6)
    rate = (h[-1] - h[k]) / (t[-1] - t[k]) if t[-1] > t[k] else 0.0
    ur, uz, _, hs, A = scene.split(jnp.asarray(u))
    xi = scene.grid.xi
    speed = np.asarray(jnp.sqrt(ur**2 + uz**2))
    i = np.unravel_index(np.argmax(speed), speed.shape)[0]
    parts = [f"last good state at t = {t[-1]:.6g}: h_min = {h[-1]:.4g} at z = "
             f"{xi[int(np.argmin(np.asarray(hs)))]:.3g}, changing at {rate:.3g} per unit "
             f"time; largest speed {speed.max():.3g} at z = {xi[i]:.3g}"]
    if A is not None:
        S = np.abs(polymer_stress(scene, u, material))
        j = np.unravel_index(np.argmax(S), S.shape)[0]
        parts.append(f"largest polymer stress {S.max():.3g} at z = {xi[j]:.3g}")
    if h[-1] < 0.1 and rate < 0:
        parts.append("the thread is pinching: the solution is breaking up")
    return ", ".join(parts)


def run_fixed(material: AbstractMaterial, *, eps, n_xi: int, n_eta: int, dt: float,
              n_steps: int, newton: dict | None = None):
    """``n_steps`` BDF2 steps of size ``dt`` from rest, inside ``lax.scan`` with
    ``jax.checkpoint`` per step and implicit-function derivatives at each Newton solve:
    differentiable with respect to the material's parameters and ``eps`` (pass them as
    arrays). Returns ``(t, h)`` with ``h`` of shape (n_steps + 1, n_xi) and the Newton result
    codes. Call it under ``jax.jit``/``jax.grad``; ``Scene`` flags come from concrete
    values, so build the material outside the traced function or keep lam/G concrete."""
    scene = Scene(material, n_xi=n_xi, n_eta=n_eta, eps=0.0)
    res = _compiled(scene)[0]
    u0 = scene.initial_state(eps)
    ne = scene.grid.n_eta
    ts, us, _, codes = _bdf.integrate_fixed(res, u0, jnp.zeros((0,)), material, t0=0.0,
                                            dt=dt, n_steps=n_steps,
                                            newton={"chord": False, **(newton or {})})
    h = jnp.concatenate([u0[None, :, 3 * ne - 2], us[:, :, 3 * ne - 2]], axis=0)
    return jnp.concatenate([jnp.zeros(1), ts]), h, codes


def polymer_stress(scene: Scene, u, material) -> np.ndarray:
    """``sigma_p`` (rr, rz, zz, tt) at every node of a state, shape (n_xi, n_eta, 4)."""
    A = scene.split(jnp.asarray(u))[4]
    if A is None:
        return np.zeros((scene.grid.n_xi, scene.grid.n_eta, 4))
    return np.asarray(_components(material.stress(_tensor(A))))


def figures(run: Collapse, material, out) -> list:
    """Fig. 3a (h_min against t) and Figs. 3b-e (the polymer stress components on the final
    shape); returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    from pathlib import Path

    import matplotlib.pyplot as plt

    out = Path(out)
    H = run.history
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(H["t"], H["h_min"])
    ax.set_xlabel("t")
    ax.set_ylabel("h_min")
    ax.set_title(f"{type(material).__name__}: {run.status}")
    fig.tight_layout()
    paths = [out / "h_min.png"]
    fig.savefig(paths[0], dpi=120)
    plt.close(fig)
    if run.scene.polymer:
        grid = run.scene.grid
        h = run.scene.split(jnp.asarray(run.u))[3]
        Zm = np.broadcast_to(grid.xi[:, None], (grid.n_xi, grid.n_eta))
        Rm = np.asarray(h)[:, None] * grid.eta[None, :]
        S = polymer_stress(run.scene, run.u, material)
        fig, axes = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
        for ax, c, name in zip(axes, (2, 1, 0, 3), ("zz", "zr", "rr", "thetatheta")):
            m = ax.pcolormesh(Zm, Rm, S[..., c], shading="gouraud", cmap="viridis")
            ax.set_aspect("equal")
            ax.set_ylabel("r")
            ax.set_title(f"sigma_p,{name}", fontsize=9)
            fig.colorbar(m, ax=ax, fraction=0.03)
        axes[-1].set_xlabel("z")
        fig.tight_layout()
        paths.append(out / "stress.png")
        fig.savefig(paths[1], dpi=120)
        plt.close(fig)
    return paths
