"""The moving axial mesh (jaxvisco.thread._mesh) and the pinch-off it resolves: the mesh
equations and the chain rule on a mapped mesh against analytic references, the moving mesh
against the fixed one where both resolve the flow, the similarity laws of Newtonian pinch-off,
and the stops that keep a thinning run honest (under-resolved neck, overturning surface)."""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxvisco as jv
from jaxvisco.solver import _grid as gr
from jaxvisco.thread import _eulerian as eu
from jaxvisco.thread import _mesh


def test_bad_mesh_options_are_refused():
    with pytest.raises(ValueError, match="mesh must be one of"):
        eu.Scene(jv.Newtonian(0.79), n_xi=21, n_eta=5, mesh="adaptive")
    with pytest.raises(ValueError, match="q"):
        _mesh.MovingMesh(q=0.0)
    with pytest.raises(ValueError, match="smoothing"):
        _mesh.MovingMesh(smoothing=0.5)
    with pytest.raises(ValueError, match="decade_steps"):
        jv.collapse(jv.Newtonian(0.79), mesh="moving", decade_steps=-1.0)
    with pytest.raises(ValueError, match="max_slope"):
        jv.collapse(jv.Newtonian(0.79), max_slope=0.0)


def test_a_moving_mesh_adds_two_unknowns_per_column():
    fixed = eu.Scene(jv.OldroydB(0.1, float("inf"), 0.79), n_xi=21, n_eta=9)
    moving = eu.Scene(jv.OldroydB(0.1, float("inf"), 0.79), n_xi=21, n_eta=9, mesh="moving")
    assert moving.block == fixed.block + 2
    u = moving.initial_state(0.3)
    st = moving.state(u)
    # the labels start at the positions of the mesh: R = r, Z = z
    assert np.allclose(st.labels[..., 1], st.z) and np.allclose(st.labels[..., 0], st.r)


def test_the_initial_mesh_equidistributes_the_monitor():
    """On the strongly necked eps = 0.5 thread: ends on the mirror planes, the points densest
    at the neck, neighbouring spacings within the smoothing's bound ``exp(1/s)`` (module
    docstring of _mesh), and ``M Z_xi`` constant up to the FD4 truncation of the product
    rule, so its spread falls at 4th order (measured 6.7e-7, 5.3e-8, 3.6e-9 on 41, 81 and
    161 points: orders 3.7 and 3.9)."""
    spread = []
    for n in (41, 81, 161):
        scene = eu.Scene(jv.Newtonian(0.79), n_xi=n, n_eta=5, eps=0.5, mesh="moving")
        u = np.asarray(scene.initial_state())
        z, M = u[:, 3 * 5 - 1], u[:, 3 * 5]
        assert z[0] == pytest.approx(0.0, abs=1e-12) and z[-1] == pytest.approx(2 * math.pi)
        flux = M * np.asarray(gr.d_xi(jnp.asarray(z), scene.grid, parity="odd"))
        spread.append(np.ptp(flux) / flux.mean())
        assert np.argmin(np.diff(z)) == 0  # the neck (h0 = 0.5 at z = 0): the finest cells
        assert 1.0 < _mesh.spacing(z)[1] <= scene.mesh.ratio_bound()
    assert np.all(np.log2(np.asarray(spread[:-1]) / spread[1:]) > 3.5), spread
    # much stronger gathering (measured ratio 1.13), the same bound
    tight = eu.Scene(jv.Newtonian(0.79), n_xi=41, n_eta=5, eps=0.9,
                     mesh=_mesh.MovingMesh(q=1.0, alpha=20.0))
    zt = np.asarray(tight.initial_state())[:, 3 * 5 - 1]
    assert 1.1 < _mesh.spacing(zt)[1] <= tight.mesh.ratio_bound()


def test_the_chain_rule_on_a_mapped_mesh_is_fourth_order():
    """``f_z`` and ``f_zz`` of ``f = cos z`` on the mesh ``z = xi + 0.4 sin xi`` (odd about
    both mirror planes, as the mesh unknown is) from FD4 in xi through
    :func:`_mesh.to_physical`, against ``-sin z`` and ``-cos z``: the error falls as
    dxi^4 (observed order within 0.5 of 4 between 41 and 81 points)."""
    errs = []
    for n in (41, 81):
        grid = gr.Grid(n, 3)
        xi = jnp.asarray(grid.xi)
        Z = xi + 0.4 * jnp.sin(xi)
        f = jnp.cos(Z)
        d = {"f_x": gr.d_xi(f, grid), "f_xx": gr.d2_xi(f, grid)}
        zx, zxx = gr.d_xi(Z, grid, parity="odd"), gr.d2_xi(Z, grid, parity="odd")
        out = _mesh.to_physical(d, zx, zxx, columns=("f",))
        errs.append([float(jnp.max(jnp.abs(out["f_x"] + jnp.sin(Z)))),
                     float(jnp.max(jnp.abs(out["f_xx"] + jnp.cos(Z))))])
    order = np.log2(np.asarray(errs[0]) / np.asarray(errs[1]))
    assert np.all(np.abs(order - 4) < 0.5), order


def _h_min_at(run, t):
    return float(np.interp(t, run.history["t"], run.history["h_min"]))


def test_the_moving_mesh_reproduces_the_fixed_mesh_collapse():
    """Where a uniform mesh resolves the flow (the Newtonian bridge to t = 20, h_min 0.46),
    the moving mesh gives the same h_min(t) within 3 times the fixed mesh's own error at the
    same size (fixed 41 x 7 against 161 x 7: 4.5e-6; moving 41 x 7: 5.9e-8 from it). Volume
    is kept to 1e-4 (measured drift 3.6e-5, the time-step error of dt = 0.1)."""
    kw = dict(n_eta=7, t_end=20.0, dt=0.1, rtol=None, quiet=True, energy_rtol=None)
    mat = jv.Newtonian(0.79)
    fine = _h_min_at(jv.collapse(mat, n_xi=161, **kw), 20.0)
    fixed = _h_min_at(jv.collapse(mat, n_xi=41, **kw), 20.0)
    moving = jv.collapse(mat, n_xi=41, mesh="moving", **kw)
    assert abs(_h_min_at(moving, 20.0) - fine) < 3 * abs(fixed - fine)
    assert abs(moving.history["volume"][-1] / moving.history["volume"][0] - 1) < 1e-4


@pytest.fixture(scope="module")
def stokes_pinch():
    # Oh = 100: the viscous length Oh^2 R0 = 1e4 R0, so inertia stays negligible down to the
    # h_min reached here (Oh = 10 leaves the Stokes law below h ~ 1e-2: benchmarks/pinch.py)
    return jv.collapse(jv.Newtonian(100.0), n_xi=101, n_eta=7, mesh="moving", h_break=1e-3,
                       t_end=3000.0, quiet=True)


def _slope(run, lo, hi, oh):
    H = run.history
    s = (H["h_min"] > lo) & (H["h_min"] < hi)
    assert s.sum() >= 10
    return -oh * np.polyfit(H["t"][s], H["h_min"][s], 1)[0]


def test_the_stokes_pinch_thins_at_papageorgious_rate(stokes_pinch):
    """Papageorgiou (1995): a Stokes thread pinches as ``h_min = 0.0709 (gamma/eta) tau``.
    The slope ``-Oh dh_min/dt`` over each decade 1e-1 .. 1e-3 within 1% of 0.0709 (measured
    on 101 x 7: 0.0707-0.0708, 0.3%; converged in N_xi, see benchmarks/pinch.py)."""
    run = stokes_pinch
    assert run.status == jv.RunStatus.BREAKUP
    for lo, hi in ((1e-2, 1e-1), (1e-3, 1e-2)):
        assert _slope(run, lo, hi, 100.0) == pytest.approx(0.0709, rel=0.01)
    # the extrapolated pinch time lies just beyond the last state: h_min / |dh/dt| ahead
    tp, t = run.pinch_time, run.history["t"][-1]
    assert 0 < tp - t < 1e-3 * 100.0 / 0.0709 * 1.5


def test_a_thinning_run_keeps_its_neck_resolved_and_its_steps_per_decade(stokes_pinch):
    """The moving mesh's run options: every accepted state has at least 5 points in the neck
    (h < 2 h_min), and h_min falls by at most a decade per 20 steps (with 50% slack for the
    rate's growth within a step: the bound uses the last step's rate)."""
    H = stokes_pinch.history
    thin = H["h_min"] < 0.1
    assert H["neck_points"][thin].min() >= 5
    drop = -np.diff(np.log(H["h_min"]))[thin[1:]]
    assert drop.max() <= 1.5 * math.log(10) / 20


def test_an_under_resolved_neck_stops_the_run():
    """A fixed 41-point mesh cannot follow the neck: with ``min_neck_points`` the run stops
    with a message that says so, not with a breakup of a neck one cell wide."""
    run = jv.collapse(jv.Newtonian(0.79), n_xi=41, n_eta=7, t_end=100.0, h_break=1e-3,
                      min_neck_points=5, quiet=True, energy_rtol=None)
    assert run.status == jv.RunStatus.FAILED and "min_neck_points" in run.message
    assert run.history["neck_points"][-1] >= 5 and run.history["h_min"][-1] > 1e-3


def test_an_overturning_surface_stops_with_singular_map():
    """The graph mapping cannot follow a surface steeper than ``max_slope``: the run ends
    with status singular-map (at Oh = 0.1 the interface overturns near h_min = 0.015,
    benchmarks/pinch.py; here the threshold is lowered so that a coarse run meets it)."""
    run = jv.collapse(jv.Newtonian(0.79), n_xi=61, n_eta=7, mesh="moving", max_slope=1.0,
                      t_end=100.0, h_break=1e-3, quiet=True)
    assert run.status == jv.RunStatus.SINGULAR_MAP and "overturning" in run.message
    assert run.history["slope_max"][-1] > 1.0 >= run.history["slope_max"][-2]


@pytest.mark.slow
def test_the_viscous_inertial_pinch_approaches_eggers_rate():
    """Eggers (1993): at Oh = O(1) the neck approaches ``h_min = 0.0304 (gamma/eta) tau``
    through a damped oscillation (Li & Sprittles 2016). On 201 x 9, each half decade of
    h_min between 1e-3 and 1e-4 thins at 0.0304 within 3% (measured 0.0305 and 0.0301);
    the pinch time agrees with 401 x 9 to 1e-4 relative (measured 29.7432 and 29.7429)."""
    runs = {n: jv.collapse(jv.Newtonian(0.79), n_xi=n, n_eta=9, mesh="moving", h_break=1e-4,
                           t_end=100.0, quiet=True) for n in (201, 401)}
    for run in runs.values():
        assert run.status == jv.RunStatus.BREAKUP
        for lo, hi in ((3e-4, 1e-3), (1e-4, 3e-4)):
            assert _slope(run, lo, hi, 0.79) == pytest.approx(0.0304, rel=0.03)
    assert runs[201].pinch_time == pytest.approx(runs[401].pinch_time, rel=1e-4)


def test_the_command_line_runs_a_moving_mesh_to_its_stop(tmp_path, capsys):
    from jaxvisco.cli._main import main as cli

    out = tmp_path / "pinch"
    assert cli(["collapse", "--model", "newtonian", "--mesh", "moving", "--nxi", "41",
                "--neta", "7", "--h-stop", "0.3", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "breakup" and summary["mesh"] == "moving"
    assert summary["pinch_time"] > summary["t_final"] and summary["neck_points_final"] >= 5
    header = (out / "history.csv").read_text().splitlines()[0].split(",")
    assert {"neck_points", "slope_max"} <= set(header)
    capsys.readouterr()
    for argv, match in ((["--decade-steps", "10"], "--decade-steps applies"),):
        assert cli(["collapse", "--model", "newtonian", "--out", str(tmp_path / "x"),
                    *argv]) == 2
        assert match in capsys.readouterr().err


@pytest.mark.slow  # 30 s; the default run checks its Jacobian (tests/solver/test_local.py)
def test_method_ii_on_the_moving_mesh_agrees_with_its_fixed_mesh():
    """Method II with ``z_n = Z(xi, t)``: the Fig. 3 scene's h_min at t = 20 (0.49) on
    41 x 7 with dt = 0.1 moves by less than the time-step error of the fixed-mesh run at that
    dt (its change when dt is halved: measured 4.6e-5; moving against fixed: 7.3e-6, a
    difference of O(dt^2): 1.8e-6 at dt = 0.05, 4.6e-7 at 0.025, on 81 x 7), with the same
    volume kept."""
    mat = jv.OldroydB(0.0119, float("inf"), 0.79)
    kw = dict(n_xi=41, n_eta=7, t_end=20.0, quiet=True)
    fixed = _h_min_at(jv.collapse_mixed(mat, dt=0.1, **kw), 20.0)
    half = _h_min_at(jv.collapse_mixed(mat, dt=0.05, **kw), 20.0)
    moving = jv.collapse_mixed(mat, dt=0.1, mesh="moving", **kw)
    assert moving.state().z_surface[1] != pytest.approx(2 * math.pi / 40, rel=1e-3)
    assert abs(_h_min_at(moving, 20.0) - fixed) < abs(half - fixed)
    assert abs(moving.history["volume"][-1] / moving.history["volume"][0] - 1) < 1e-4
