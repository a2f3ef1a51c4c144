"""Eulerian thread dynamics (method I): linear theory, conservation, the elastic limit against
the independent Lagrangian equilibrium, scene-minimal unknowns, failure handling, resume and
compile reuse. Small grids; the paper's resolutions are in benchmarks/eulerian.py."""

import json

import jax
import numpy as np
import pytest
from helpers import compilations, linear_growth_rate

import jaxvisco as jv
from jaxvisco.cli._main import main as cli
from jaxvisco.thread import _eulerian as eu


def test_scene_carries_only_what_it_needs():
    ne = 9
    assert eu.Scene(jv.Newtonian(0.79), n_xi=21, n_eta=ne).block == 3 * ne - 1
    ob = eu.Scene(jv.OldroydB(0.1, float("inf"), 0.79), n_xi=21, n_eta=ne)
    # lam = inf, a = 1: the labels (R, Z) instead of the four components of A
    assert ob.block == 5 * ne - 1 and ob.polymer and ob.labels and not ob.relax and ob.solvent
    oa = eu.Scene(jv.OldroydA(0.1, float("inf"), 0.79), n_xi=21, n_eta=ne)
    assert oa.labels and not oa.upper
    ca = eu.Scene(jv.OldroydB(0.1, float("inf"), 0.79), n_xi=21, n_eta=ne,
                  polymer_field="conformation")
    assert ca.block == 7 * ne - 1 and not ca.labels
    js = eu.Scene(jv.JohnsonSegalman(0.1, float("inf"), 0.9, 0.79), n_xi=21, n_eta=ne)
    assert js.block == 7 * ne - 1 and not js.labels  # |a| < 1: A is no function of F
    fin = eu.Scene(jv.OldroydB(0.1, 5.0, 0.79), n_xi=21, n_eta=ne)
    assert fin.relax and not fin.labels
    with pytest.raises(ValueError, match="labels"):
        eu.Scene(jv.OldroydB(0.1, 5.0, 0.79), n_xi=21, n_eta=ne, polymer_field="labels")
    assert not eu.Scene(jv.OldroydB(0.1, 5.0, 0.0), n_xi=21, n_eta=ne).solvent


def test_bad_input_is_rejected_before_compiling():
    with pytest.raises(ValueError, match="eps"):
        eu.collapse(jv.Newtonian(0.79), eps=1.2)
    with pytest.raises(ValueError, match="n_eta"):
        eu.collapse(jv.Newtonian(0.79), n_eta=3)
    with pytest.raises(ValueError, match="dt"):
        eu.collapse(jv.Newtonian(0.79), dt=-0.1)
    with pytest.raises(ValueError, match="eta_s"):
        jv.Newtonian(-0.1)


@pytest.mark.parametrize("fn, kw, says", [
    (jv.collapse, {"nxi": 21}, "collapse() got an unexpected keyword argument 'nxi': did you "
                               "mean 'n_xi'?"),
    (jv.collapse, {"method": "mixed"}, "method II is jaxvisco.collapse_mixed"),
    (jv.collapse_mixed, {"polymer_field": "labels"}, "method II carries the map"),
    (jv.collapse_mixed, {"t_ned": 5.0}, "collapse_mixed() got an unexpected keyword argument "
                                        "'t_ned': did you mean 't_end'?"),
])
def test_a_wrong_keyword_names_the_function_and_the_nearest_option(fn, kw, says):
    """Not ``drive() got an unexpected keyword argument``: the function the user called, and
    the option they probably meant (before anything compiles)."""
    with pytest.raises(TypeError) as e:
        fn(jv.OldroydB(0.1, float("inf"), 0.79), **kw)
    assert says in str(e.value)


def test_newtonian_growth_rate_matches_linear_theory():
    """Section 3 of the design brief: omega = 0.1291 at k = 0.5, Oh = 0.79. The neck
    amplitude 1 - h(0, t) grows as exp(omega t) once the decaying mode has died out."""
    run = eu.collapse(jv.Newtonian(0.79), eps=1e-4, n_xi=41, n_eta=9, dt=0.2, t_end=30.0,
                      rtol=None)
    assert run.status == "completed"
    H = run.history
    t, a = H["t"], 1 - H["h_neck"]
    late = t >= 15
    omega = np.polyfit(t[late], np.log(a[late]), 1)[0]
    ref = linear_growth_rate(0.5, 0.79)
    assert abs(ref - 0.1291) < 5e-5  # the brief's four digits (measured 2.7e-5)
    # BDF2's phase error (omega dt)^2 / 3 ~ 2e-4 and FD4 at 41 points ~ 1e-5 set the scale
    # (measured 3.4e-4)
    assert abs(omega / ref - 1) < 2e-3
    # the volume's quadrature of an exactly conserved quantity (measured 5.3e-9)
    assert np.max(np.abs(H["volume"] / H["volume"][0] - 1)) < 1e-8


@pytest.fixture(scope="module")
def elastic_run():
    mat = jv.OldroydB(0.2, float("inf"), 0.79)
    return mat, eu.collapse(mat, eps=0.05, n_xi=41, n_eta=9, dt=0.5, t_end=150.0,
                            steady_speed=1e-7, rtol=None)


@pytest.mark.slow
def test_oldroyd_b_elastic_limit_settles_on_the_elastic_equilibrium(elastic_run):
    """Fig. 5: lam = inf Oldroyd-B settles on the neo-Hookean equilibrium of the same
    reference shape (two independent methods: Eulerian dynamics, Lagrangian statics)."""
    from scipy.interpolate import CubicSpline

    _, run = elastic_run
    assert run.status == "steady", run.message
    h = run.scene.split(run.u)[3]
    st = jv.elastic_equilibrium(0.2, n_xi=41, n_eta=9).at(0.2)
    # the equilibrium's surface nodes are material points; interpolate it to z = xi
    h_eq = CubicSpline(st.z_surface, st.h, bc_type="clamped")(run.scene.grid.xi)
    # both methods' spatial errors (FD4 at 41 points, spectral in eta) and the spline:
    # measured 2.2e-6 on this grid; the bound is 4.5 times that (Fig. 5 asks 1e-3)
    assert np.max(np.abs(np.asarray(h) - h_eq)) < 1e-5


@pytest.mark.slow
def test_energy_budget_closes(elastic_run):
    """d/dt (kinetic + elastic + surface) = -(viscous + polymer dissipation) (eq.
    NS_energy_elas plus surface energy): the time-integrated budget closes to the scheme's
    error (trapezoid and BDF2 are both second order)."""
    _, run = elastic_run
    H = run.history
    E = H["kinetic"] + H["elastic"] + H["surface"]
    D = H["viscous_dissipation"] + H["polymer_dissipation"]
    spent = np.concatenate([[0.0], np.cumsum(0.5 * (D[1:] + D[:-1]) * np.diff(H["t"]))])
    drop = E[0] - E[-1]
    assert drop > 0
    # measured 1.48% of the energy released at dt = 0.5 (the error falls as dt^2: next test)
    assert np.max(np.abs(E - E[0] + spent)) < 3e-2 * drop


@pytest.mark.slow
def test_energy_budget_residual_falls_as_dt_squared():
    mat = jv.OldroydB(0.2, float("inf"), 0.79)
    res = []
    for dt in (0.4, 0.2, 0.1):
        H = eu.collapse(mat, eps=0.2, n_xi=21, n_eta=7, dt=dt, t_end=4.0, rtol=None).history
        E = H["kinetic"] + H["elastic"] + H["surface"]
        D = H["viscous_dissipation"] + H["polymer_dissipation"]
        res.append(abs(E[-1] - E[0] + np.sum(0.5 * (D[1:] + D[:-1]) * np.diff(H["t"]))))
    # r(dt) = C dt^2 + S (S the spatial part, independent of dt): Richardson ratio 4
    ratio = (res[0] - res[1]) / (res[1] - res[2])
    assert 3.0 < ratio < 5.0, res


@pytest.mark.slow
def test_second_run_with_other_parameters_reuses_the_compiled_step():
    kw = dict(n_xi=23, n_eta=7, dt=0.2, t_end=0.6, rtol=None)  # a grid no other test compiles
    with compilations() as compiles:
        eu.collapse(jv.OldroydB(0.05, float("inf"), 0.5), eps=0.05, **kw)
        first = len(compiles)
        assert first > 0  # the listener sees compilations
        # whole functions only (the step, the diagnostics, the initial state, the xi
        # stencils, a few parameter checks: 8 here); with the setup and the host loop run op
        # by op, each operation compiled on its own: 77 (commit 8f15c6d)
        assert first <= 12, first
        run = eu.collapse(jv.OldroydB(0.08, float("inf"), 0.7), eps=0.03, **kw)
        assert run.status == "completed"
        assert len(compiles) == first  # G, Oh and eps changed: nothing was compiled again
        eu.collapse(jv.OldroydB(0.08, 3.0, 0.7), eps=0.03, **kw)  # finite lam: relaxation
        assert len(compiles) > first


def test_cli_collapse_writes_outputs_and_resumes(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["collapse", "--model", "oldroyd-b", "--G", "0.1", "--Oh", "0.79", "--nxi", "21",
            "--neta", "7", "--rtol", "off", "--dt", "0.2", "--t-end", "1.0", "--out", str(out)]
    assert cli(args) == 0
    text = capsys.readouterr().out
    assert "h_min" in text and "[" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and "reason" in summary
    hist = np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)
    assert hist.shape[0] == 6 and np.all(np.isfinite(hist))
    assert (out / "h_min.png").exists() and (out / "stress.png").exists()
    # resume to a later time: the continued history extends the saved one exactly
    assert cli(["collapse", "--resume", str(out), "--t-end", "2.0"]) == 0
    hist2 = np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(hist2[:6], hist)
    full = tmp_path / "full"
    assert cli(args[:-4] + ["--t-end", "2.0", "--out", str(full)]) == 0
    hist_full = np.loadtxt(full / "history.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(hist2[:, 1], hist_full[:, 1], rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_gradients_through_a_run_match_finite_differences():
    """d h_min(t1)/dG and d h_min(t1)/dOh through a run to t1 = 10 (checkpointed scan,
    implicit-function derivatives at every Newton solve) against central differences."""
    import jax
    import jax.numpy as jnp

    def h_neck(G, Oh, eps):
        mat = jv.OldroydB(G, float("inf"), Oh)
        _, h, codes = jv.collapse_fixed(mat, eps=eps, n_xi=21, n_eta=7, dt=0.5, n_steps=20)
        return h[-1, 0], codes

    f = jax.jit(lambda *p: h_neck(*p)[0])
    p0 = (jnp.asarray(0.05), jnp.asarray(0.79), jnp.asarray(0.1))
    _, codes = jax.jit(h_neck)(*p0)
    assert np.all(np.asarray(codes) == 0)
    grads = jax.jit(jax.grad(f, argnums=(0, 1, 2)))(*p0)
    for k, grad in enumerate(grads):  # G, Oh and the amplitude eps (issue 38)
        step = [1e-4 if j == k else 0.0 for j in range(3)]
        fd = (f(*(p + d for p, d in zip(p0, step))) - f(*(p - d for p, d in zip(p0, step))))
        fd = fd / 2e-4
        # central differences at step 1e-4: truncation ~1e-8 relative, round-off ~1e-10
        assert abs(float(grad) / float(fd) - 1) < 1e-5, (k, grad, fd)


def test_a_pinching_thread_ends_with_status_breakup():
    """A Newtonian thread (Oh = 0.79, eps = 0.25) pinches; the run stops at the first step
    with h_min below h_break, with status breakup, the message saying so, and every step
    before kept (issue 38: no test reached this status). 21 x 7 as in test_references."""
    run = eu.collapse(jv.Newtonian(0.79), eps=0.25, n_xi=21, n_eta=7, dt=0.2, t_end=60.0,
                      h_break=0.2, rtol=None, quiet=True)
    assert run.status == "breakup", run.message
    h = run.history["h_min"]
    assert h[-1] < 0.2 <= h[-2] and np.all(np.diff(h) < 0)
    assert "h_min < 0.2" in run.message


@pytest.mark.slow
def test_adaptive_steps_converge_with_the_tolerance():
    """With ``rtol`` the step follows the Milne local error estimate: the step varies, and the
    error against a fixed fine-step run falls with the tolerance like tol^(2/3), the
    tolerance proportionality of a second-order method with error-per-step control."""
    mat = jv.Newtonian(0.79)
    kw = dict(eps=0.05, n_xi=41, n_eta=7, t_end=20.0)
    ref = eu.collapse(mat, dt=0.025, rtol=None, **kw).history
    errs, steps = [], []
    for rtol in (1e-3, 1e-4):
        # the default error scale (the deviation; atol only a guard against zero). With
        # atol = rtol, once used here to make the |u| scale relative, the floor dominates
        # the deviation scale and the ratio below falls to 2.4
        H = eu.collapse(mat, dt=0.05, rtol=rtol, **kw).history
        assert np.ptp(H["dt"][2:]) > 0.1 * np.max(H["dt"])  # the step really adapts
        errs.append(abs(H["h_min"][-1] - ref["h_min"][-1]))
        steps.append(len(H["t"]) - 1)
    assert steps[0] < steps[1] < len(ref["t"]) - 1
    # 10^(2/3) = 4.6 (measured 6.4, errors 2.1e-3 and 3.3e-4; the next decade to 1e-5
    # gives 4.2); the fixed-step reference's own error is 7e-6 (a third of its difference
    # to dt = 0.05), far below both
    assert 2.5 < errs[0] / errs[1] < 10, errs


@pytest.mark.slow
def test_failed_run_keeps_its_history_and_describes_the_last_state():
    # Newton allowed one iteration at an unreachable tolerance: every step is rejected
    newton = {"max_steps": 1, "rtol": 1e-15, "atol": 1e-300, "ftol": 1e-300}
    run = eu.collapse(jv.OldroydB(0.1, float("inf"), 0.79), n_xi=21, n_eta=7, dt=0.5,
                      t_end=5.0, newton=newton, rtol=None)
    assert run.status == "failed"
    assert "dt_min" in run.message and "last good state at t = 0" in run.message
    assert "largest polymer stress" in run.message
    assert all(np.all(np.isfinite(v)) for v in run.history.values())


@pytest.mark.slow
def test_fig3_thread_rests_on_the_elastic_equilibrium():
    """Fig. 3a / Fig. 5 at G = 0.0119 (9 x 201, dt = 0.1 and 0.05 to t = 60; about 4 minutes
    with the equilibrium): the thread collapses onto a plateau that stays flat and has the
    shape of the converged Lagrangian equilibrium (1001 points). With lam = inf the
    time-step error of the collapse stays in the final shape, so the comparison is made at
    the smaller dt and, for h_min, after removing the dt^2 error by Richardson extrapolation.
    The "measured" values below were recorded with A advected against the collocated
    equilibrium; with labels (the default now) and the half-node equilibrium the bounds hold
    (on 9 x 201 at dt = 0.1 alone: 1.1e-3 in shape, at the junction)."""
    mat = jv.OldroydB(0.0119, float("inf"), 0.79)
    runs = [eu.collapse(mat, eps=0.05, n_xi=201, n_eta=9, dt=dt, t_end=60.0, rtol=None)
            for dt in (0.1, 0.05)]
    for run in runs:
        assert run.status == "completed", run.message
        t, h = run.history["t"], run.history["h_min"]
        assert abs(h[-1] - np.interp(50.0, t, h)) < 1e-4  # measured 2.5e-5 (still settling)
    st = jv.elastic_equilibrium(0.0119, n_xi=1001, n_eta=11).at(0.0119)
    from scipy.interpolate import CubicSpline

    h_eq = CubicSpline(st.z_surface, st.h, bc_type="clamped")
    fine = runs[1]
    h = np.asarray(fine.scene.split(fine.u)[3])
    # Fig. 5, "identical": 1e-3 everywhere (measured 7.1e-4, at the thread/drop junction,
    # where the 1001-point equilibrium itself still moves by 7.5e-4 from 801 points)
    assert np.max(np.abs(h - h_eq(fine.scene.grid.xi))) < 1e-3
    h1, h2 = (r.history["h_min"][-1] for r in runs)
    # dt^2 extrapolation: measured 5e-6 from the equilibrium's 0.180208 (the 801- and
    # 1001-point equilibria agree to 1e-6 there); what is left is the O(dt^3) error and
    # the last of the settling (2.5e-5 over the last 10 time units, decaying)
    assert abs(h2 + (h2 - h1) / 3 - st.h.min()) < 5e-5
    assert abs(h2 - st.h.min()) < 2e-4  # dt = 0.05 alone: measured 9.3e-5


@pytest.mark.slow
def test_finite_lam_thread_thins_at_the_elasto_capillary_rate():
    """Oldroyd-B with lam = 60, Oh = 3.16, G = 0.0395 (9 x 201, dt = 0.5, about 5 minutes):
    once the thread has formed, h_min decays like exp(-t / (3 lam)) (the paper's section
    "Collapse of a cylinder"). The local rate approaches 1/(3 lam) from above: measured
    1.04 at h = 0.18 and 1.02 at h = 0.1, times 1/(3 lam); the fit below gives 1.02."""
    lam = 60.0
    run = eu.collapse(jv.OldroydB(0.0395, lam, 3.16), eps=0.05, n_xi=201, n_eta=9, dt=0.5,
                      t_end=320.0, h_break=0.01, rtol=None)
    assert run.status == "completed", run.message
    t, h = run.history["t"], run.history["h_min"]
    sel = (h < 0.15) & (h > 0.07)  # after the thread forms, before it pinches at the drop
    assert sel.sum() > 100
    rate = -np.polyfit(t[sel], np.log(h[sel]), 1)[0]
    assert rate * 3 * lam == pytest.approx(1.0, abs=0.05)


def _rest_spectrum(field):
    """Eigenvalues of the Fig. 3 scene's rest state (7 x 51 at t = 45, once the thread has
    formed; velocity set to zero), all of them (dense QZ on 34 x 51 or 48 x 51 unknowns)."""
    import scipy.linalg as sl

    from jaxvisco.solver import _banded as bd

    mat = jv.OldroydB(0.0119, float("inf"), 0.79)
    run = eu.collapse(mat, eps=0.05, n_xi=51, n_eta=7, dt=0.5, t_end=45.0,
                      steady_speed=1e-30, polymer_field=field, rtol=None)
    assert run.status == "completed", run.message
    u = np.asarray(run.u).copy()
    u[:, :14] = 0.0
    K, M = (np.asarray(bd.to_dense(J)) for J in eu.linearise(run.scene, u, mat))
    s = sl.eig(K, -M, right=False)
    # the algebraic rows (continuity, boundary conditions) give infinite eigenvalues, which
    # QZ returns as inf or as round-off quotients beyond 1e10
    return s[np.isfinite(s) & (np.abs(s) < 1e10)]


@pytest.mark.slow
def test_rest_state_is_stable_with_labels_and_not_with_the_conformation():
    """Method I at rest (issue 11): advecting A, the linearised semi-discrete rest state has
    growing modes (measured max Re s = 0.14, surface modes of A at the thread/drop
    junction); advecting the labels, every mode decays or is neutral (measured max Re s =
    8e-11, round-off of the QZ on a cluster of neutral modes)."""
    s_A = _rest_spectrum("conformation")
    s_X = _rest_spectrum("labels")
    assert s_A.real.max() > 0.05
    # a growth rate below 1e-6 would amplify by less than 0.1% over t = 1000
    assert s_X.real.max() < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("model", [jv.OldroydB, jv.OldroydA])
def test_labels_and_conformation_agree_during_the_collapse(model):
    """lam = inf with a = +-1: advecting the labels and advecting A discretise one problem
    (A = F F^T or F^-T F^-1). During the collapse (21 x 7, t = 10) they agree to better than
    the time-step error either carries (the change from dt = 0.5 to 0.25)."""
    mat = model(0.2, float("inf"), 0.79)

    def h(field, dt):
        run = eu.collapse(mat, eps=0.05, n_xi=21, n_eta=7, dt=dt, t_end=10.0,
                          polymer_field=field, rtol=None)
        assert run.status == "completed", run.message
        return np.asarray(run.scene.split(run.u)[3])

    hX, hA, hA2 = h("labels", 0.25), h("conformation", 0.25), h("conformation", 0.5)
    assert np.max(np.abs(hX - hA)) < np.max(np.abs(hA2 - hA))


@pytest.mark.slow
def test_fig3_thread_reaches_rest_and_stays_there_to_t_1000(tmp_path):
    """Issue 11: the Fig. 3 scene (11 x 201, dt = 0.1, labels; about 5 minutes) reaches status
    steady (largest speed below 1e-6) and, resumed from its checkpoint with the steady stop
    off, stays at rest to t = 1000 (measured: steady at t = 558, largest speed 5.7e-7 at
    t = 1000, h_min moving by 1e-6 between t = 500 and 1000)."""
    mat = jv.OldroydB(0.0119, float("inf"), 0.79)
    ck = tmp_path / "checkpoint.npz"
    kw = dict(eps=0.05, n_xi=201, n_eta=11, dt=0.1, snapshot_every=10**9, rtol=None)
    run = eu.collapse(mat, t_end=1000.0, checkpoint=ck, steady_speed=1e-6, **kw)
    assert run.status == "steady", run.message
    t_steady = run.history["t"][-1]
    assert t_steady < 800
    more = eu.collapse(mat, t_end=1000.0, steady_speed=1e-30, resume=ck, **kw)
    assert more.status == "completed", more.message
    H = more.history
    after = H["t"] >= t_steady
    assert np.max(H["max_speed"][after]) < 1e-6
    h = H["h_min"][after]
    # at rest h_min is fixed; 1e-5 is ten times the measured drift
    assert np.max(h) - np.min(h) < 1e-5


def test_run_state_has_named_fields():
    run = eu.collapse(jv.OldroydB(0.2, float("inf"), 0.79), eps=0.05, n_xi=21, n_eta=7,
                      dt=0.5, t_end=2.0, snapshot_every=2, rtol=None)
    st = run.state()
    ur, uz, p, h, X = (np.asarray(a) for a in run.scene.split(run.u))
    np.testing.assert_array_equal(st.h, h)
    np.testing.assert_array_equal(st.u_z, uz)
    np.testing.assert_array_equal(st.labels, X)
    assert st.A.shape == (21, 7, 4) and st.p.shape == (21, 5)
    np.testing.assert_allclose(st.r[:, -1], h)
    # A from the labels is unimodular (incompressible deformation) to the scheme's accuracy:
    # det F = 1 holds at the pressure's nodes only (measured 1.3e-5 on 21 x 7; bound 4 times)
    A = np.asarray(eu.tensor(st.A))
    assert np.max(np.abs(np.linalg.det(A) - 1)) < 5e-5
    assert run.state(0).u_r.shape == (21, 7) and np.all(run.state(0).u_r == 0)
    # the names a user reaches for first
    np.testing.assert_array_equal(run.t, run.history["t"])
    np.testing.assert_array_equal(run.h_min, run.history["h_min"])
    assert run.h_min[-1] == np.min(st.h)
    np.testing.assert_array_equal(st.z_surface, st.z[:, -1])


@pytest.mark.slow
def test_accelerator_factorization_runs_the_thread_to_the_same_states(monkeypatch):
    """The partitioned factorization (the default on a GPU) through a whole run on CPU: the
    same states as the scan LU to the Newton tolerance (measured 1e-13)."""
    from jaxvisco.solver import _banded

    mat = jv.OldroydB(0.1, float("inf"), 0.79)
    kw = dict(n_xi=61, n_eta=7, dt=0.1, t_end=2.0, rtol=None)
    scan = eu.collapse(mat, **kw)
    monkeypatch.setattr(_banded, "default_method", lambda: "partitioned")
    part = eu.collapse(mat, **kw)
    assert scan.status == part.status == "completed"
    assert np.max(np.abs(scan.u - part.u)) < 1e-9


def test_a_first_compilation_is_announced_once(monkeypatch, capsys):
    """A run from Python says, once per scene structure and process, that it compiles (the
    CLI says so itself); ``quiet=True`` says nothing."""
    from jaxvisco.thread import _threadrun

    monkeypatch.setattr(_threadrun, "_ANNOUNCED", set())
    kw = dict(eps=0.05, n_xi=21, n_eta=7, dt=0.5, t_end=1.0, rtol=None)
    mat = jv.OldroydB(0.1, float("inf"), 0.79)
    eu.collapse(mat, **kw)
    first = capsys.readouterr().err
    assert first.count("jaxvisco: compiling the time step of this scene (7 x 21") == 1
    eu.collapse(jv.OldroydB(0.3, float("inf"), 0.5), **kw)  # other values: the same programs
    assert "compiling" not in capsys.readouterr().err
    monkeypatch.setattr(_threadrun, "_ANNOUNCED", set())
    eu.collapse(mat, quiet=True, **kw)
    assert "compiling" not in capsys.readouterr().err


def test_enable_compilation_cache_points_jax_at_the_folder(tmp_path):
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    previous = {n: getattr(jax.config, n) for n in names}  # the suite's own cache settings
    try:
        assert jv.enable_compilation_cache(tmp_path / "cc") == str(tmp_path / "cc")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "cc")
    finally:
        for n, v in previous.items():
            jax.config.update(n, v)
