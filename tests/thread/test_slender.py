"""The slender-jet (1D) level: its Jacobian, its linear theory, its energy budget and the
elasto-capillary thread it follows over decades, and the CLI's ``--fidelity 1d``."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvisco as jv
from jaxvisco.solver import _banded as bd
from jaxvisco.thread import _slender as sl


def test_bad_input_is_refused():
    with pytest.raises(TypeError, match="single-mode"):
        sl.SlenderScene(jv.MultiMode([jv.OldroydB(0.1, 1.0)], eta_s=0.5))
    with pytest.raises(ValueError, match="polymer_field must be one of"):
        sl.SlenderScene(jv.OldroydB(0.1, 1.0, 0.5), polymer_field="labels")
    with pytest.raises(ValueError, match="n_xi"):
        sl.SlenderScene(jv.Newtonian(0.5), n_xi=4)
    with pytest.raises(ValueError, match="eps"):
        sl.SlenderScene(jv.Newtonian(0.5), eps=1.0)
    with pytest.raises(ValueError, match="h_break"):
        sl.collapse_slender(jv.Newtonian(0.5), h_break=-1.0)


@pytest.mark.parametrize("material, kw", [
    (jv.Newtonian(0.79), {}),
    (jv.OldroydB(0.0395, 60.0, 0.79), {"mesh": "thinning"}),
    (jv.FENEP(0.1, 5.0, 10.0, 0.5), {"polymer_field": "conformation"}),
    (jv.JohnsonSegalman(0.1, 5.0, 0.8, 0.5), {})])
def test_the_chain_rule_jacobian_is_exact(material, kw):
    """Against a dense jacfwd of the residual at a random state: round-off (measured 1e-16
    to 2.5e-16 relative)."""
    scene = sl.SlenderScene(material, n_xi=11, eps=0.2, **kw)
    rng = np.random.default_rng(0)
    u0 = scene.initial_state()
    u = u0 + 0.05 * jnp.asarray(rng.standard_normal(u0.shape))
    ud = 0.1 * jnp.asarray(rng.standard_normal(u0.shape))
    res, jac = sl.make_residual(scene), sl.make_jacobian(scene)
    g, c = jnp.zeros((0,)), 12.5
    J = np.asarray(bd.to_dense(jac(ud, u, g, 0.0, material, c)))
    dense = np.asarray(jax.jacfwd(lambda v: res(ud + c * (v - u), v, g, 0.0, material)[0]
                                  .ravel())(u)).reshape(u.size, u.size)
    assert np.max(np.abs(J - dense)) < 1e-13 * np.max(np.abs(dense))


def _growth(dt, n_xi=41, oh=0.79):
    run = sl.collapse_slender(jv.Newtonian(oh), eps=1e-5, n_xi=n_xi, t_end=20.0, rtol=None,
                              dt=dt, quiet=True)
    assert run.status == "completed", run.message
    t, a = run.history["t"], 1 - run.history["h_neck"]
    i, j = np.searchsorted(t, [10 - 1e-9, 20 - 1e-9])
    return np.log(a[j] / a[i]) / (t[j] - t[i]), run


def test_linear_growth_follows_the_slender_jet_dispersion_relation():
    """The 1D model linearised about the cylinder (Eggers & Dupont 1994, full curvature):
    ``omega^2 + 3 Oh k^2 omega = k^2 (1 - k^2) / 2``; at k = 1/2 (the bridge's mode) and
    Oh = 0.79, omega = 0.1297947. Measured from the neck's growth over 10 < t < 20 at eps =
    1e-5 on 41 points: errors 2.0e-4, 3.2e-5 and 1.0e-5 at dt = 0.2, 0.1, 0.05 (BDF2: the
    first halving gains 6.2x; what is left at dt = 0.05 is the grid's 8e-6 and the
    amplitude's nonlinearity); the bound is 5e-5 at dt = 0.05. The volume moves by 3e-13."""
    oh, k = 0.79, 0.5
    omega = (-3 * oh * k**2 + np.sqrt(9 * oh**2 * k**4 + 2 * k**2 * (1 - k**2))) / 2
    (s1, _), (s2, _), (s3, run) = (_growth(dt) for dt in (0.2, 0.1, 0.05))
    assert abs(s3 / omega - 1) < 5e-5
    assert abs(s1 / omega - 1) > 4 * abs(s2 / omega - 1)
    H = run.history
    assert abs(H["volume"][-1] / H["volume"][0] - 1) < 1e-10


def test_the_elasto_capillary_thread_thins_over_four_decades():
    """The De = 60 scene of method I's test (eta_s = 0.79, G = 0.0395, lam = 60, eps = 0.05)
    on 401 axial points with the thinning mesh, to h_min = 1e-4 (status breakup at t = 1430,
    about 20 s). The thinning rate approaches the Entov & Hinch 1/(3 lam) from above:
    measured 1.0121, 1.0044 and 1.0019 times it over the decades below 0.1, 0.01 and 1e-3;
    the bound is 1% on the last. The free energy falls by what viscosity and relaxation
    dissipate, to 0.06% of the energy released (trapezoid rule in time over adaptive steps;
    bound 1%), and the volume moves by 3.4e-5 (the non-conservative mass equation on the
    moving mesh; bound 1e-4)."""
    lam = 60.0
    run = sl.collapse_slender(jv.OldroydB(0.0395, lam, 0.79), n_xi=401, mesh="thinning",
                              t_end=3000.0, h_break=1e-4, energy_rtol=None, quiet=True)
    assert run.status == "breakup", run.message
    H = run.history
    t, h = H["t"], H["h_min"]
    rates = []
    for lo, hi in ((1e-2, 1e-1), (1e-3, 1e-2), (1e-4, 1e-3)):
        s = (h > lo) & (h < hi)
        assert s.sum() > 20
        rates.append(-np.polyfit(t[s], np.log(h[s]), 1)[0] * 3 * lam)
    assert rates[0] > rates[1] > rates[2] > 1.0
    assert rates[2] < 1.01
    E = H["kinetic"] + H["elastic"] + H["surface"]
    D = H["viscous_dissipation"] + H["polymer_dissipation"]
    spent = np.sum(0.5 * (D[1:] + D[:-1]) * np.diff(t))
    assert abs(E[-1] - E[0] + spent) < 1e-2 * (E[0] - E[-1])
    assert abs(H["volume"][-1] / H["volume"][0] - 1) < 1e-4
    # the conformation of the thread: A_zz grows like 1/h (Entov & Hinch), positive
    st = run.state()
    assert np.all(st.A[:, [0, 2, 3]] > 0) and st.A[0, 2] > 1e4


def test_cli_fidelity_1d(tmp_path, capsys):
    from jaxvisco.cli._main import main

    out = tmp_path / "run"
    assert main(["collapse", "--fidelity", "1d", "--model", "oldroyd-b", "--lam", "5",
                 "--G", "0.1", "--nxi", "41", "--t-end", "5", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["fidelity"] == "1d" and s["method"] == "slender" and s["n_eta"] is None
    assert s["polymer_field"] == "log-conformation" and s["unknowns_per_column"] == 5
    assert s["status"] == "completed" and (out / "history.csv").is_file()
    for argv, match in ((["--neta", "7"], "--neta applies to --fidelity 2d"),
                        (["--method", "mixed"], "--method applies to --fidelity 2d"),
                        (["--polymer-field", "labels"], "applies to --fidelity 2d")):
        capsys.readouterr()
        assert main(["collapse", "--fidelity", "1d", *argv, "--out",
                     str(tmp_path / "x")]) == 2
        assert match in capsys.readouterr().err


def _rate(H, oh, lo, hi):
    s = (H["h_min"] > lo) & (H["h_min"] <= hi)
    assert s.sum() >= 4
    return -oh * np.polyfit(H["t"][s], H["h_min"][s], 1)[0]


def _bins(k0, k1):
    """Half decades of h_min: ``(10^-(k/2 + 1/2), 10^-(k/2))`` for k0 <= k < k1."""
    return [(10 ** -(k / 2 + 0.5), 10 ** -(k / 2)) for k in range(k0, k1)]


def test_newtonian_pinch_follows_the_similarity_laws_to_1e6():
    """The Newtonian bridge at the slender-jet level on the moving mesh to h_min = 1e-6
    (the 1D similarity solutions are solutions of these very equations); ``-Oh dh_min/dt``
    fitted over each half decade of h_min.

    Oh = 100 (201 points, 8 s): the Stokes law 0.0709 (Papageorgiou 1995), measured
    0.0703-0.0708 from h = 0.1 to 10^-4.5 (the same on 401 points); bound 1%. Below that it
    drifts down (0.0698, 0.0685, 0.0659; also the same on 401 points), the start of the
    crossover to the viscous-inertial law that holds as h -> 0 at any finite Oh.
    Oh = 0.79 (401 points, 2 s): the viscous-inertial law 0.0304 (Eggers 1993), approached
    in a damped oscillation: measured 0.0311, 0.0307, 0.0302, 0.0306, 0.0303, 0.0304, 0.0304
    over the half decades from 10^-2.5 down (on 201 points the last falls to 0.0289, with 24
    points in the neck against 45); bounds 3%, and 1% on the last three."""
    stokes = sl.collapse_slender(jv.Newtonian(100.0), n_xi=201, mesh="moving", h_break=1e-6,
                                 t_end=4000.0, energy_rtol=None, quiet=True)
    assert stokes.status == "breakup", stokes.message
    for lo, hi in _bins(2, 9):
        assert _rate(stokes.history, 100.0, lo, hi) == pytest.approx(0.0709, rel=0.01)
    inertial = sl.collapse_slender(jv.Newtonian(0.79), n_xi=401, mesh="moving", h_break=1e-6,
                                   t_end=100.0, energy_rtol=None, quiet=True)
    assert inertial.status == "breakup", inertial.message
    rates = [_rate(inertial.history, 0.79, lo, hi) for lo, hi in _bins(5, 12)]
    assert all(r == pytest.approx(0.0304, rel=0.03) for r in rates), rates
    assert all(r == pytest.approx(0.0304, rel=0.01) for r in rates[-3:]), rates


def test_a_batch_of_runs_is_one_vmapped_program():
    """``collapse_slender_fixed`` under ``jax.vmap`` over the modulus (three Oldroyd-B threads,
    31 points, 20 steps): the batch equals the runs one by one to round-off, every Newton
    solve converged, and the threads differ (the stiffer thins less)."""
    def neck(G):
        t, h, codes = jv.collapse_slender_fixed(jv.OldroydB(G, 60.0, 0.79), eps=0.05,
                                                n_xi=31, dt=0.5, n_steps=20)
        return h[:, 0], codes

    Gs = jnp.asarray([0.02, 0.05, 0.1])
    hb, cb = jax.jit(jax.vmap(neck))(Gs)
    one = jax.jit(neck)
    hs = jnp.stack([one(G)[0] for G in Gs])
    assert bool(jnp.all(cb == 0))
    np.testing.assert_allclose(hb, hs, rtol=0, atol=1e-12)
    assert float(hb[0, -1]) < float(hb[1, -1]) < float(hb[2, -1]) < 0.95


@pytest.mark.slow
def test_a_batch_on_the_thinning_mesh():
    """``collapse_slender_batch(mesh="thinning")``: two eps of one Oldroyd-B thread (41
    points, 30 steps of 0.5) in one program on the moving mesh (40 s, two programs). Its
    points stay ordered between the mirror planes 0 and 2 pi and move (by 0.029); the volume
    int pi h^2 dz (trapezoid on the moving points) stays that of the start to the
    trapezoid rule's error on 41 points (bound 1e-3; measured 4.0e-4, the fixed mesh's own
    3.7e-4); h_min agrees with the fixed mesh's batch within their grid errors (bound 1e-5,
    measured 1.6e-6); the larger eps thins faster."""
    mats = [jv.OldroydB(0.0395, 30.0, 0.79)] * 2
    kw = dict(eps=[0.05, 0.1], n_xi=41, dt=0.5, n_steps=30)
    moving = jv.collapse_slender_batch(mats, mesh="thinning", **kw)
    fixed = jv.collapse_slender_batch(mats, **kw)
    assert bool(jnp.all(moving.codes == 0)) and bool(jnp.all(fixed.codes == 0))
    z, h = np.asarray(moving.z), np.asarray(moving.h)
    np.testing.assert_allclose(z[:, :, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(z[:, :, -1], 2 * np.pi, rtol=1e-12)
    assert np.all(np.diff(z, axis=-1) > 0)
    assert np.abs(z[:, -1] - np.asarray(fixed.z)[:, -1]).max() > 0.01  # it moved
    volume = np.trapezoid(np.pi * h**2, z, axis=-1)
    drift = np.abs(volume / volume[:, :1] - 1).max()
    assert drift < 1e-3, drift
    diff = np.abs(h.min(-1) - np.asarray(fixed.h).min(-1)).max()
    assert diff < 1e-5, diff
    assert h[1, -1].min() < h[0, -1].min() < 0.95


def test_a_batch_takes_materials_of_one_structure():
    """``collapse_slender_batch`` refuses, before compiling, materials that one program cannot
    carry (another model, lam = inf beside a finite lam) and an eps outside [0, 1)."""
    kw = dict(n_xi=31, dt=0.5, n_steps=4)
    with pytest.raises(ValueError, match="share one structure"):
        jv.collapse_slender_batch([jv.OldroydB(0.1, 10.0, 0.5), jv.Giesekus(0.1, 10.0, 0.2, 0.5)],
                                  eps=0.05, **kw)
    with pytest.raises(ValueError, match="share one structure"):
        jv.collapse_slender_batch([jv.OldroydB(0.1, 10.0, 0.5),
                                   jv.OldroydB(0.1, float("inf"), 0.5)], eps=0.05, **kw)
    with pytest.raises(ValueError, match="eps"):
        jv.collapse_slender_batch([jv.OldroydB(0.1, 10.0, 0.5)], eps=[1.2], **kw)
    with pytest.raises(ValueError, match="at least one"):
        jv.collapse_slender_batch([], eps=0.05, **kw)


def test_cli_fidelity_0d(tmp_path, capsys):
    """The filament ODE from the neck: a Newtonian filament thins linearly at
    ``R' = -1 / (6 Oh)`` (:func:`jaxvisco.rheometry.caber`), so from R0 = 0.95 it breaks at
    h = 1e-3 at t = 6 Oh (0.95 - 1e-3)."""
    from jaxvisco.cli._main import main

    out = tmp_path / "f"
    assert main(["collapse", "--fidelity", "0d", "--model", "newtonian", "--Oh", "0.5",
                 "--h-stop", "1e-3", "--t-end", "5", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["fidelity"] == "0d" and s["status"] == "breakup"
    assert s["pinch_time"] == pytest.approx(6 * 0.5 * (0.95 - 1e-3), rel=1e-6)
    H = np.loadtxt(out / "history.csv", delimiter=",", skiprows=1)
    assert H.shape[1] == 2 and H[0, 1] == pytest.approx(0.95)
    capsys.readouterr()
    assert main(["collapse", "--fidelity", "0d", "--nxi", "5", "--out",
                 str(tmp_path / "x")]) == 2
    assert "--nxi does not apply to --fidelity 0d" in capsys.readouterr().err


def test_the_grid_error_falls_at_fourth_order():
    """A strongly deformed Oldroyd-B bridge (lam = 5, G = 0.1, eps = 0.2, to t = 8 with the
    same fixed steps of 0.02 on every grid, so that the time error cancels in the
    differences) on 21, 41, 81 and 161 points: the distance of h_min and h_bulge from the
    161-point run falls at the FD4 order (measured orders 3.99, 4.08 and 4.00, 4.09); the
    bound is 3.5."""
    mat = jv.OldroydB(0.1, 5.0, 0.79)
    out = {}
    for n in (21, 41, 81, 161):
        run = sl.collapse_slender(mat, eps=0.2, n_xi=n, t_end=8.0, rtol=None, dt=0.02,
                                  quiet=True)
        assert run.status == "completed", run.message
        out[n] = np.array([run.history["h_min"][-1], run.history["h_bulge"][-1]])
    e = np.array([np.abs(out[n] - out[161]) for n in (21, 41, 81)])
    orders = np.log2(e[:-1] / e[1:])
    assert np.all(orders > 3.5), orders
