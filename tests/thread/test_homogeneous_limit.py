"""The homogeneous-flow limit inside the thread (issue 38): every relaxation law carried by
the thread solvers, checked against physics rather than against another run.

Where the axis meets the mirror plane z = 0 the velocity vanishes, so the fluid element
there stays there, and by symmetry it is stretched uniaxially, ``L = diag(L_rr, L_zz,
L_rr)``. Its conformation must follow the material's homogeneous ODE

    dA/dt = L_a A + A L_a^T + f(A) / lam,    L_a = a L for a diagonal L

(eq. eq:slipderivative, eq:alambda, eq:slip), driven by the L the thread computes at that
node. The reference integrates this ODE by RK4 on four substeps per thread step, L
interpolated by cubics through the thread's values: none of the thread's transport, carried
variable (log-conformation), slip or time stepping is shared. What is left between the two
is the thread's BDF2 error, O(dt^2): the tests require that order under halving dt, so a
law, a slip or a relaxation term that the thread carries wrongly (an O(1) difference that
does not converge) fails. Each law is also shown to matter: the same L through the linear
law of Oldroyd-B lands at least 10 times farther away than the thread's own error.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvisco as jv
from jaxvisco.solver import _bdf
from jaxvisco.solver import _grid as gr
from jaxvisco.thread import _eulerian as eu
from jaxvisco.thread import _slender as sl

G, LAM, OH, EPS = 0.02, 10.0, 0.5, 0.3
N_STEPS, DTS = 40, (0.2, 0.1)  # both runs compared on [0, N_STEPS * DTS[1]] = [0, 4]
# the node is stretched to A_zz ~ 2.1-3.1 by t = 4 (Weissenberg number lam L_zz up to 3)
DEFAULT_LAWS = {
    "fene-p": jv.FENEP(G, LAM, 3.0),
    "ptt-slip": jv.PTT(G, LAM, 0.3, 0.1),
    "rolie-poly": jv.RoliePoly(G, LAM, 2.0, 0.5, -0.5),
}
SLOW_LAWS = {
    "giesekus": jv.Giesekus(G, LAM, 0.3),
    "johnson-segalman-a0.7": jv.JohnsonSegalman(G, LAM, 0.7),
    "fene-cr": jv.FENECR(G, LAM, 2.5),
}


def _homogeneous(mode, t, L, substeps=4):
    """A (rr, zz, tt) at the times ``t`` of the homogeneous ODE from ``A = I``, driven by
    the diagonal ``L`` (n, 2: rr = tt, zz) given at ``t``: RK4 on ``substeps`` per interval,
    L at the stages by the cubic through the four nearest samples (O(dt^4))."""
    t, L = np.asarray(t), np.asarray(L)
    n = len(t)
    q = 2 * substeps
    stages = []
    for k in range(n - 1):
        j = min(max(k - 1, 0), n - 4)
        x, y = t[j:j + 4], L[j:j + 4]
        for tt in t[k] + (t[k + 1] - t[k]) * np.arange(q + 1) / q:
            w = [np.prod([(tt - x[m]) / (x[i] - x[m]) for m in range(4) if m != i])
                 for i in range(4)]
            stages.append(np.dot(w, y))
    stages = np.asarray(stages).reshape(n - 1, q + 1, 2)
    starts, mids, ends = stages[:, 0:q:2], stages[:, 1:q:2], stages[:, 2::2]
    h = np.repeat(np.diff(t) / substeps, substeps)

    def rhs(A, l):
        La = mode.a * jnp.diag(jnp.stack([l[0], l[1], l[0]]))
        return La @ A + A @ La + mode.relaxation_rate(A)

    @eqx.filter_jit
    def integrate(xs):
        def step(A, x):
            l0, lm, l1, h = x
            k1 = rhs(A, l0)
            k2 = rhs(A + 0.5 * h * k1, lm)
            k3 = rhs(A + 0.5 * h * k2, lm)
            k4 = rhs(A + h * k3, l1)
            A = A + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return A, A

        return jax.lax.scan(step, jnp.eye(3), xs)[1]

    As = integrate(tuple(jnp.asarray(a.reshape(-1, 2)) for a in (starts, mids, ends))
                   + (jnp.asarray(h),))
    As = np.concatenate([np.eye(3)[None], np.asarray(As)[substeps - 1::substeps]])
    return np.stack([As[:, 0, 0], As[:, 1, 1], As[:, 2, 2]], -1)  # (r, z, theta) order


def _check(laws, histories):
    """Each law's node history at both steps against the homogeneous ODE (see the module
    docstring)."""
    report = {}
    for k, (name, mode) in enumerate(laws.items()):
        errs = []
        for dt in DTS:
            t, L, A = histories[dt]
            n = int(round(N_STEPS * DTS[1] / dt)) + 1
            thread = A[:n, k][:, [0, 2, 3]]
            errs.append(np.max(np.abs(thread - _homogeneous(mode, t[:n], L[:n]))))
        order = np.log2(errs[0] / errs[1])
        linear = jv.OldroydB(G, LAM)
        t, L, A = histories[DTS[1]]
        law_matters = np.max(np.abs(A[:, k][:, [0, 2, 3]] - _homogeneous(linear, t, L)))
        report[name] = (errs, order, law_matters, A[-1, k, 2])
    for name, (errs, order, law_matters, Azz) in report.items():
        # BDF2 is second order: measured 1.83-1.94 (2D and 1D, every law; the error at
        # dt = 0.1 is 1.5e-3 to 3.3e-3 of A_zz ~ 2.1-3.1)
        assert 1.7 < order < 2.3, (name, errs, order, report)
        # the law is visible: Oldroyd-B's lands 16 (FENE-P) to 545 (JS) times farther away
        assert law_matters > 10 * errs[1], (name, errs, law_matters)
        assert Azz > 2.0, (name, Azz)  # stretched beyond the linear regime


def _histories(run):
    """``{dt: (t, L, A)}`` of ``run(dt)`` at each step of ``DTS``, every Newton step
    converged."""
    out = {}
    for dt in DTS:
        t, L, A, codes = run(jnp.asarray(dt))
        assert np.all(np.asarray(codes) == 0)
        out[dt] = (np.asarray(t), np.asarray(L), np.asarray(A))
    return out


def _run_2d(laws):
    """Method I (log-conformation, every law as one mode of a MultiMode, so one program
    serves them all) on 11 x 5; L and A at the node on the axis at z = 0."""
    material = jv.MultiMode(list(laws.values()), eta_s=OH)
    scene = eu.Scene(material, n_xi=11, n_eta=5, eps=0.0)
    assert scene.polymer_field == "log-conformation"
    grid = scene.grid
    axis = int(np.argmin(np.abs(np.asarray(grid.mesh()[1])[0])))
    res, u0 = eu.Residual(scene), scene.initial_state(EPS)

    @eqx.filter_jit
    def run(dt):
        ts, us, _, codes = _bdf.integrate_fixed(res, u0, jnp.zeros((0,)), material, t0=0.0,
                                                dt=dt, n_steps=N_STEPS,
                                                newton={"chord": False})

        def node(u):
            ur, uz, _, h, _ = scene.split(u)
            L = jnp.stack([gr.d_eta(ur, grid)[0, axis] / h[0],
                           gr.d_xi(uz, grid, parity="odd")[0, axis]])
            return L, scene.conformation(u)[0, axis]

        L, A = jax.vmap(node)(jnp.concatenate([u0[None], us]))
        return jnp.concatenate([jnp.zeros(1), ts]), L, A, codes

    return _histories(run)


def _run_1d(mode):
    """The slender-jet level (single-mode), 41 points: L = diag(-v_z/2, v_z, -v_z/2) and A
    at z = 0."""
    material = eqx.tree_at(lambda m: m.eta_s, mode, jnp.asarray(OH))
    scene = sl.SlenderScene(material, n_xi=41, eps=0.0)
    grid = scene.grid

    @eqx.filter_jit
    def run(dt):
        t, u, codes = sl._run_fixed(scene.structure(), material, EPS, dt=dt, n_steps=N_STEPS)

        def node(u):
            vz = gr.d_xi(scene.split(u)[1], grid, parity="odd")[0]
            return jnp.stack([-0.5 * vz, vz]), scene.conformation(u)[:1]

        L, A = jax.vmap(node)(u)
        return t, L, A, codes

    return _histories(run)


def test_method_one_carries_fene_p_ptt_and_rolie_poly_as_their_homogeneous_flow():
    _check(DEFAULT_LAWS, _run_2d(DEFAULT_LAWS))


@pytest.mark.slow
def test_method_one_carries_giesekus_js_and_fene_cr_as_their_homogeneous_flow():
    _check(SLOW_LAWS, _run_2d(SLOW_LAWS))


# one law with slip in the default run (a compile of about 13 s); the others are slow
@pytest.mark.parametrize("name", [
    name if name == "ptt-slip" else pytest.param(name, marks=pytest.mark.slow)
    for name in (*DEFAULT_LAWS, *SLOW_LAWS)])
def test_the_slender_level_carries_each_law_as_its_homogeneous_flow(name):
    law = {**DEFAULT_LAWS, **SLOW_LAWS}[name]
    _check({name: law}, _run_1d(law))
