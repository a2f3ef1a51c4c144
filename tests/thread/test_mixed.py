"""The mixed Euler-Lagrange method (method II): exactness at rest, the Jacobian, agreement
with method I (the independent Eulerian method) for the Fig. 3 and Newtonian scenes, the
linear growth rate of a purely elastic solid, energy conservation at Oh = 0, gradients,
bad input and the CLI. Small grids; Fig. 8 at the paper's resolution is
benchmarks/mixed.py."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference, linear_growth_rate

import jaxvisco as jv
from jaxvisco.cli._main import main as cli
from jaxvisco.solver import _banded as bd
from jaxvisco.thread import _mixed as mx

INF = float("inf")
FIG3 = jv.OldroydB(0.0119, INF, 0.79)
SOLID = jv.OldroydB(0.0119, INF, 0.0)


def test_scene_unknowns_and_bad_input_before_compiling():
    ne = 7
    sc = mx.MixedScene(FIG3, n_xi=21, n_eta=ne)
    # r_n, Z_n, v_r, v_z on every node, p on the interior ones; R_n and z_n are eliminated
    assert sc.block == 5 * ne - 2 and sc.polymer and sc.solvent and sc.upper
    assert not mx.MixedScene(SOLID, n_xi=21, n_eta=ne).solvent
    assert not mx.MixedScene(jv.Newtonian(0.79), n_xi=21, n_eta=ne).polymer
    assert not mx.MixedScene(jv.OldroydA(0.1, INF, 0.79), n_xi=21, n_eta=ne).upper
    with pytest.raises(ValueError, match="lam = inf"):
        mx.MixedScene(jv.OldroydB(0.1, 5.0, 0.79), n_xi=21, n_eta=ne)
    with pytest.raises(ValueError, match="a = \\+1 or -1"):
        mx.MixedScene(jv.JohnsonSegalman(0.1, INF, 0.5, 0.79), n_xi=21, n_eta=ne)
    with pytest.raises(ValueError, match="eps"):
        jv.collapse_mixed(FIG3, eps=1.0)
    with pytest.raises(ValueError, match="n_eta"):
        jv.collapse_mixed(FIG3, n_eta=4)
    with pytest.raises(ValueError, match="dt"):
        jv.collapse_mixed(FIG3, dt=0.0)
    with pytest.raises(ValueError, match="snapshot_every"):
        jv.collapse_mixed(FIG3, snapshot_every=0)


def test_cylinder_at_rest_is_exact_and_the_jacobian_is_exact():
    """eps = 0: the cylinder at rest with p = 1 solves every equation (round-off); the
    block-banded Jacobian reproduces jax.jvp (round-off of sums of ~30 terms per row)."""
    sc = mx.MixedScene(FIG3, n_xi=11, n_eta=5, eps=0.0)
    res = mx.Residual(sc)
    f = lambda v, g, a: res(jnp.zeros_like(v), v, g, 0.0, a)  # noqa: E731
    # jitted (eagerly the assembly alone dispatched op by op for 18 s)
    residual = jax.jit(lambda v, eps: f(v, jnp.zeros(0), (FIG3, eps))[0])
    R = residual(sc.initial_state(), jnp.asarray(0.0))
    assert float(jnp.max(jnp.abs(R))) < 1e-13
    args = (FIG3, jnp.asarray(0.1))
    u = mx.MixedScene(FIG3, n_xi=11, n_eta=5, eps=0.1).initial_state()
    u = u + 1e-3 * jax.random.normal(jax.random.PRNGKey(0), u.shape)
    J = np.asarray(jax.jit(lambda v, a: bd.to_dense(bd.assemble(f, v, jnp.zeros(0), a)))(u, args))
    # J v against forward-mode products on random directions: a wrong entry of J shows in
    # every such product with probability one
    fv = jax.jit(lambda v, w, a: jax.jvp(lambda x: f(x, jnp.zeros(0), a)[0], (v,), (w,))[1])
    for k in range(3):
        w = jax.random.normal(jax.random.PRNGKey(k + 1), u.shape)
        Jw = np.asarray(fv(u, w, args)).ravel()
        assert np.abs(J @ np.asarray(w).ravel() - Jw).max() < 1e-12 * np.abs(J).max() * 30


@pytest.mark.slow
@pytest.mark.parametrize("material", [FIG3, jv.Newtonian(0.79)], ids=["fig3", "newtonian"])
def test_agrees_with_method_I(material):
    """Two independent discretisations of the same physics (Fig. 8: "virtually identical"):
    method II against method I at the same grid and steps through the collapse to t = 20
    (the Fig. 3 thread is at h = 0.49, the Newtonian one at 0.44): the two methods' spatial
    errors, falling with the grid. Measured on 21 x 7: 4.6e-5 (Fig. 3) and 3.9e-5
    (Newtonian); the bound is 4-5 times that (the issue asked for 1e-3)."""
    kw = dict(eps=0.05, n_xi=21, n_eta=7, dt=0.1, t_end=20.0, rtol=None)
    a, b = jv.collapse_mixed(material, **kw), jv.collapse(material, **kw)
    assert a.status == b.status == "completed"
    np.testing.assert_allclose(a.history["t"], b.history["t"])
    assert np.max(np.abs(a.history["h_min"] - b.history["h_min"])) < 2e-4
    # det F = 1 holds at the collocation nodes, the volume is an FD4 quadrature of pi h^2:
    # their mismatch is a spatial error, not a leak (measured 3.3e-6 for Fig. 3 and 3.8e-6
    # for the Newtonian thread here)
    assert abs(a.history["volume"][-1] / a.history["volume"][0] - 1) < 1e-5
    assert a.history["h_min"][-1] < 0.5  # the collapse happened


@pytest.mark.slow
def test_elastic_solid_growth_rate_matches_linear_theory():
    """Oh = 0, G = 0.0119, k = 1/2: the linearised inviscid elastic cylinder is the viscous
    one with viscosity G / omega (Kelvin-Voigt correspondence, tests/helpers.py), the root of
    the Rayleigh-Chandrasekhar determinant with l^2 = k^2 + omega^2/G: omega = 0.286716
    (the inviscid Rayleigh rate is 0.301558). The amplitude (h_bulge - h_neck)/2 grows as
    exp(omega t) once the neutral elastic waves, excited at O(1) relative to the growing
    mode, are outgrown: by t = 20 they are below e^{-omega t} ~ 3e-3 of it; BDF2's phase
    error (omega dt)^2/3 = 3e-4 at dt = 0.1; FD4 at 21 points (k h)^4 ~ 6e-4 / 30."""
    ref = linear_growth_rate(0.5, 0.0, 0.0119)
    assert abs(ref - 0.286716) < 1e-6
    # eps = 1e-5 grows to 9e-3 by t = 26: nonlinear corrections O(amplitude^2) ~ 1e-4;
    # Newton tolerances far below the amplitude
    run = jv.collapse_mixed(SOLID, eps=1e-5, n_xi=21, n_eta=7, dt=0.1, t_end=26.0,
                            newton={"ftol": 1e-14, "rtol": 1e-13, "atol": 1e-16})
    assert run.status == "completed"
    H = run.history
    t, amp = H["t"], (H["h_bulge"] - H["h_neck"]) / 2
    late = t >= 20
    omega = np.polyfit(t[late], np.log(amp[late]), 1)[0]
    assert abs(omega / ref - 1) < 2e-3, omega


@pytest.mark.slow
def test_elastic_solid_conserves_energy_to_second_order_in_dt():
    """Oh = 0 has no dissipation: kinetic + elastic + surface energy is conserved by the
    equations. Its discrete drift to t = 8 (h_min 0.95 -> 0.48, eps = 0.1) is a spatial part
    (the collocation scheme is not exactly conservative; fixed on a fixed grid) plus BDF2's
    c dt^2: the differences between successive halvings of dt fall by 4 (measured 3.7 for
    dt = 0.2, 0.1, 0.05 and 3.9 for 0.05, 0.025, 0.0125)."""
    drift = []
    for dt in (0.2, 0.1, 0.05):
        H = jv.collapse_mixed(SOLID, eps=0.1, n_xi=21, n_eta=7, dt=dt, t_end=8.0,
                              newton={"ftol": 1e-12}).history
        E = H["kinetic"] + H["elastic"] + H["surface"]
        drift.append(E[-1] - E[0])
        assert H["h_min"][-1] < 0.5 and H["kinetic"][-1] > 2.0  # fast inertial collapse
    order = np.log2((drift[0] - drift[1]) / (drift[1] - drift[2]))
    assert 1.7 < order < 2.4, (drift, order)
    assert abs(drift[-1]) < 1e-3 * 39.48  # E(0) = 39.48: a relative drift below 1e-3


def _h_neck_after(n_xi, n_eta, n_steps):
    """h at the neck after ``n_steps`` method II steps of 0.2 from eps = 0.1, as a jitted
    function of the elastic solid's G (swapped in with eqx.tree_at: lam stays concrete)."""
    def f(G):
        mat = eqx.tree_at(lambda m: m.G, SOLID, G)
        _, h, _ = jv.collapse_mixed_fixed(mat, eps=0.1, n_xi=n_xi, n_eta=n_eta, dt=0.2,
                                          n_steps=n_steps)
        return h[-1, 0]

    return jax.jit(f)


@pytest.mark.slow
def test_gradient_through_a_run_matches_central_differences():
    """d h_neck(t1 = 2)/dG through 10 method II steps (checkpointed scan, implicit-function
    derivatives) against central differences at step 1e-4 (truncation ~1e-8 relative);
    measured 8e-7. Slow: the reverse pass compiles for about a minute."""
    f = _h_neck_after(21, 7, 10)
    G = jnp.asarray(0.0119)
    g = jax.jit(jax.grad(f))(G)
    fd = central_difference(f, G, 1e-4)
    assert abs(float(g) / float(fd) - 1) < 1e-5, (g, fd)


@pytest.mark.slow
def test_forward_derivative_through_a_run_matches_central_differences():
    """The same derivative in forward mode (jax.jvp through the implicit-function step),
    2 steps on 11 x 5: against central differences at step 1e-4 (truncation ~1e-8
    relative). Slow: about a minute of compiling."""
    f = _h_neck_after(11, 5, 2)
    G = jnp.asarray(0.0119)
    _, g = jax.jit(lambda G: jax.jvp(f, (G,), (jnp.ones(()),)))(G)
    fd = central_difference(f, G, 1e-4)
    assert abs(float(g) / float(fd) - 1) < 1e-5, (g, fd)


def test_cli_mixed_writes_the_outputs(tmp_path):
    out = tmp_path / "run"
    rc = cli(["collapse", "--method", "mixed", "--Oh", "0", "--nxi", "21", "--neta", "7",
              "--dt", "0.2", "--t-end", "2", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["method"] == "mixed" and s["status"] == "completed" and s["Oh"] == 0.0
    assert s["rtol"] is None and s["steps"] == 10  # method II's default: fixed steps
    assert s["unknowns_per_column"] == 5 * 7 - 2 and s["polymer_field"] == "map"
    header = (out / "history.csv").read_text().splitlines()[0].split(",")
    assert "mesh_jacobian_min" in header and header[0] == "t"
    for f in ("snapshots.npz", "checkpoint.npz", "h_min.png", "stress.png"):
        assert (out / f).exists()


def test_resume_repeats_an_uninterrupted_run(tmp_path):
    """A run to t = 2 resumed to t = 3 from its checkpoint against one run to t = 3: the
    same BDF2 steps (the saved previous state), so the same states to the Newton
    tolerance (ftol 1e-9 on the residual; measured differences ~1e-10)."""
    kw = dict(eps=0.05, n_xi=21, n_eta=7, dt=0.2)
    ck = tmp_path / "ck.npz"
    jv.collapse_mixed(SOLID, t_end=2.0, checkpoint=ck, **kw)
    more = jv.collapse_mixed(SOLID, t_end=3.0, resume=ck, **kw)
    full = jv.collapse_mixed(SOLID, t_end=3.0, **kw)
    np.testing.assert_allclose(more.history["t"], full.history["t"])
    assert np.max(np.abs(more.history["h_min"] - full.history["h_min"])) < 1e-8
    assert np.max(np.abs(more.u - full.u)) < 1e-7


def test_cli_mixed_rejects_what_it_cannot_model(tmp_path, capsys):
    rc = cli(["collapse", "--method", "mixed", "--lam", "5", "--out", str(tmp_path / "x")])
    assert rc == 2 and "lam = inf" in capsys.readouterr().err
    rc = cli(["collapse", "--method", "mixed", "--polymer-field", "labels",
              "--out", str(tmp_path / "y")])
    assert rc == 2 and "--polymer-field" in capsys.readouterr().err


@pytest.mark.slow
def test_inertial_collapse_ends_in_a_named_singular_map_with_history_kept():
    """Oh = 0, G = 0.0119 on a coarse grid: the inertial collapse drives the mapping of
    eq. mapping1 singular (the paper: "the numerics break down"); the run stops with status
    singular-map, names the cause, and keeps every accepted step (finite data).

    With the energy test on (the default since the run driver checks that the free energy
    of this unforced, undamped scene does not rise), the run stops earlier, as failed, at
    the first step whose energy rises faster than energy_rtol E(0) per unit time: the
    discretisation going unstable on the way to the fold. The singular-map stop is checked
    with the energy test off."""
    run = jv.collapse_mixed(SOLID, eps=0.05, n_xi=101, n_eta=7, dt=0.02, t_end=40.0,
                            energy_rtol=None)
    assert run.status == "singular-map", run.message
    assert "mesh" in run.message or "map" in run.message
    H = run.history
    assert len(H["t"]) > 500 and np.all(np.isfinite(np.column_stack([H[k] for k in H])))
    assert H["h_min"][-1] < 0.3
    guarded = jv.collapse_mixed(SOLID, eps=0.05, n_xi=101, n_eta=7, dt=0.02, t_end=40.0)
    assert guarded.status == "failed" and "free energy rose" in guarded.message
    assert "mesh" in guarded.message
    G = guarded.history
    assert G["t"][-1] < H["t"][-1] and np.all(np.isfinite(G["h_min"]))
    E = G["kinetic"] + G["elastic"] + G["surface"]
    # every kept step passed the energy test: no rise beyond 1e-3 E(0) per unit time
    assert np.all(np.diff(E) <= 1e-3 * E[0] * np.diff(G["t"]) * (1 + 1e-9))


@pytest.mark.slow
def test_adaptive_steps_weigh_only_the_positions():
    """Method II with adaptive steps on the Fig. 3 scene (9 x 201, rtol 1e-4, to t = 60,
    about 30 s): with only the positions in the error estimate (``error_weight``) it runs
    through the collapse in far fewer steps than fixed dt = 0.1 and lands on the same
    plateau; with every unknown weighted it fails at t ~ 20 (the error test rejects ever
    smaller steps on the algebraic v and p of this index-3 system; measured, not rerun here)."""
    mat = jv.OldroydB(0.0119, float("inf"), 0.79)
    kw = dict(eps=0.05, n_xi=201, n_eta=9, t_end=60.0)
    adaptive = jv.collapse_mixed(mat, dt=0.05, rtol=1e-4, **kw)
    fixed = jv.collapse_mixed(mat, dt=0.1, **kw)
    assert adaptive.status == fixed.status == "completed"
    assert len(adaptive.history["t"]) < len(fixed.history["t"]) / 4
    # rtol 1e-4 local errors accumulated through the collapse: method I's plateau is 1.9e-4
    # off at this rtol (benchmarks/eulerian.py, part adaptive); allow 3 times that
    assert abs(adaptive.history["h_min"][-1] - fixed.history["h_min"][-1]) < 6e-4
