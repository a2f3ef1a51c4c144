"""Elastic equilibrium of the capillary thread (Section IV.A): the discrete operators it adds,
the structure of its residual, the stiff and soft limits, volume conservation, stationarity
of the total energy, other energies, failure handling and the CLI.

Grids are small (the paper's 11 x 301 runs in benchmarks/equilibrium.py); one thread per
module so the compiled solver is reused."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import compilations

import jaxvisco as jv
from jaxvisco.cli._main import main as cli
from jaxvisco.solver import _banded as bd
from jaxvisco.solver import _grid as gr
from jaxvisco.thread import _axisym as ax
from jaxvisco.thread import _equilibrium as eq

NX, NE = 61, 9


COMPILES = []  # XLA compilations during the fixture's continuation


@pytest.fixture(scope="module")
def soft():
    """Continuation to G = 0.2 and 0.1 on the module's grid (reused by several tests)."""
    with compilations() as seen:
        result = jv.elastic_equilibrium([0.2, 0.1], n_xi=NX, n_eta=NE)
    COMPILES.extend(seen)
    return result


# --------------------------------------------------------------------------- operators


@pytest.mark.parametrize("n", [5, 8, 11, 16])
def test_fejer_rule_exact_on_polynomials(n):
    # an interpolatory rule on n - 2 points is exact to degree n - 3, and a symmetric one
    # with an odd number of points to one degree more
    x = gr.chebyshev_points(n)[1:-1]
    w = ax.fejer2_weights(n)
    for k in range(n - 2 + (n % 2)):
        assert abs(w @ x**k - 1 / (k + 1)) < 1e-14


@pytest.mark.parametrize("n", [5, 9, 12])
@pytest.mark.parametrize("surface", [False, True])
def test_interior_pressure_matrices_exact_on_polynomials(n, surface):
    eta = gr.chebyshev_points(n)
    x = eta[1:] if surface else eta[1:-1]
    D, E = ax.interior_matrices(n, surface=surface)
    assert D.shape == (n - 2, len(x)) and E.shape == (n, len(x))
    for k in range(len(x)):  # degree < m is exact on m points
        np.testing.assert_allclose(D @ x**k, k * eta[1:-1] ** max(k - 1, 0) * (k > 0),
                                   atol=1e-10)
        np.testing.assert_allclose(E @ x**k, eta**k, atol=1e-12)


def test_bad_input_is_rejected_before_compiling():
    with pytest.raises(ValueError, match="eps"):
        jv.elastic_equilibrium(0.1, eps=1.0)
    with pytest.raises(ValueError, match="G"):
        jv.elastic_equilibrium(-0.1)
    with pytest.raises(ValueError, match="G"):
        jv.elastic_equilibrium([0.2, 0.0])
    with pytest.raises(ValueError, match="n_eta"):
        jv.elastic_equilibrium(0.1, n_eta=4)
    with pytest.raises(ValueError, match="n_xi"):
        jv.elastic_equilibrium(0.1, n_xi=5)
    with pytest.raises(TypeError, match="AbstractEnergy"):
        jv.elastic_equilibrium(0.1, energy=lambda B: jnp.trace(B))
    with pytest.raises(ValueError, match="lam = inf"):
        jv.elastic_equilibrium(0.1, material=jv.OldroydB(1.0, 2.0))
    with pytest.raises(ValueError, match="a = 1"):
        jv.elastic_equilibrium(0.1, material=jv.JohnsonSegalman(1.0, jnp.inf, 0.5))
    with pytest.raises(TypeError, match="not both"):
        jv.elastic_equilibrium(0.1, material=jv.UCM(1.0, jnp.inf), energy=jv.NeoHookean(1.0))


def test_shear_modulus_of_the_elastic_materials():
    """``d sigma_xy / d gamma`` at rest: G for neo-Hookean, UCM at lam = inf and the
    lower-convected limit (a = -1), 2 (C1 + C2) for Mooney-Rivlin, G for Gent."""
    for m, G in [(jv.Material(energy=jv.NeoHookean(1.7)), 1.7), (jv.UCM(0.3, jnp.inf), 0.3),
                 (jv.LCM(0.3, jnp.inf), 0.3),
                 (jv.Material(energy=jv.MooneyRivlin(0.4, 0.1)), 1.0),
                 (jv.Material(energy=jv.Gent(2.0, 5.0)), 2.0)]:
        assert abs(float(eq.shear_modulus(m)) - G) < 1e-12 * G


@pytest.mark.slow
def test_residual_is_block_banded():
    """The structured Jacobian equals dense jacfwd (rows reach at most 2 columns away, all
    the mapping, parity and surface terms included) at a deformed, non-equilibrium state."""
    thread = ax.Thread(13, 7, eps=0.2)
    fn = eq.make_residual(thread)
    args = eq._material_args(jv.Material(energy=jv.MooneyRivlin(0.4, 0.1)), 0.3)
    u = eq._initial_guess(thread)
    rng = np.random.default_rng(0)
    u = u * (1 + 0.05 * jnp.asarray(rng.standard_normal(u.shape)))
    g = jnp.zeros((0,))
    J = bd.to_dense(jax.jit(lambda u, args: bd.assemble(fn, u, g, args))(u, args))
    dense = jax.jit(jax.jacfwd(lambda v, args: fn(v.reshape(u.shape), g, args)[0].ravel()))(
        u.ravel(), args)
    assert float(jnp.max(jnp.abs(J - dense)) / jnp.max(jnp.abs(dense))) < 1e-12


# --------------------------------------------------------------------------- physics


@pytest.mark.slow
def test_stiff_limit_is_the_reference_shape_to_order_one_over_G():
    res = jv.elastic_equilibrium([100.0, 50.0], n_xi=NX, n_eta=NE)
    d = [np.max(np.abs(res.at(G).r - res.at(G).R)) for G in (100.0, 50.0)]
    # the displacement is linear in 1/G for G >> 1: halving G doubles it (to O(1/G))
    assert 1.9 < d[1] / d[0] < 2.1
    assert d[0] < 1.0 / 100.0


def test_the_thread_at_g_0_1_matches_the_converged_equilibrium(soft):
    """A nonlinear reference in the default run (issue 38): h_min at G = 0.1 against the
    11 x 2001 value 0.4372268652 (benchmarks/results/equilibrium.json, part convergence:
    FD4 order 4.01 in xi, its own error about 3e-9 from 11 x 1001, 3.4e-9 from 15 eta
    points). The module's 9 x 61 grid is 2.19e-4 above it (measured; FD4 at 61 points:
    (101/61)^4 times the 2.9e-5 of 11 x 101); the bound is 3 times that."""
    converged = 0.4372268652009827
    err = soft.at(0.1).h_min - converged
    assert 0 < err < 3 * 2.19e-4, err


def test_volume_is_conserved_to_roundoff(soft):
    assert soft.status == "completed"
    for st in soft.path:
        assert abs(st.volume / st.volume_reference - 1) < 1e-10
        # the surface integral pi int h^2 dz converges at the quadrature's order instead
        assert abs(st.volume_surface / st.volume_reference - 1) < 1e-5


def test_a_continuation_compiles_a_handful_of_programs(soft):
    """The Newton solve, the fields of a state, the modulus and the initial guess compile as
    wholes (8 programs measured, fewer if an earlier test compiled some); evaluated op by op
    they were about 160 small programs, 7 s of compiling on 61 x 9."""
    assert soft.status == "completed"
    assert len(COMPILES) <= 12, len(COMPILES)


def test_a_thin_thread_forms_below_the_elastic_rayleigh_plateau_threshold(soft):
    """Fig. 4: at G = 0.2 the shape stays close to the sinusoid (the neck deepens a few
    times eps), at G = 0.1 a thread forms at the neck, less than a third of the drop's
    radius (the cylinder is unstable for G < 1/6)."""
    s2, s1 = soft.at(0.2), soft.at(0.1)
    assert s2.h_min > 0.8 and s2.h_max / s2.h_min < 1.5
    assert s1.h_min < 0.5 and s1.h_max / s1.h_min > 3
    # the neck stays at z = 0 (no jump to the mirrored branch)
    assert np.argmin(s1.h) == 0 and np.argmin(s2.h) == 0
    # surface tension lowers the total energy as the thread thins
    assert s1.surface_energy < s2.surface_energy


def _flow(r, z, delta, steps=8):
    """Exact-volume perturbation: RK4 flow of the divergence-free field of the stream function
    psi = r^2 (1 + r^2) s(z) / 2, s = sin(z/2) + 0.5 sin(z), for a time ``delta``."""

    def v(r, z):
        s, ds = jnp.sin(z / 2) + 0.5 * jnp.sin(z), 0.5 * jnp.cos(z / 2) + 0.5 * jnp.cos(z)
        return -0.5 * r * (1 + r**2) * ds, s * (1 + 2 * r**2)

    h = delta / steps
    for _ in range(steps):
        k1 = v(r, z)
        k2 = v(r + h / 2 * k1[0], z + h / 2 * k1[1])
        k3 = v(r + h / 2 * k2[0], z + h / 2 * k2[1])
        k4 = v(r + h * k3[0], z + h * k3[1])
        r = r + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        z = z + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return r, z


@pytest.mark.slow
def test_equilibrium_is_a_constrained_minimum_of_the_discrete_energy(soft):
    """Along a volume-preserving deformation of the equilibrium the total energy (elastic +
    surface) is stationary and convex; at the reference shape it is not stationary."""
    thread = ax.Thread(NX, NE)
    material = jv.Material(energy=jv.NeoHookean(1.0))
    st = soft.at(0.1)
    E = jax.jit(lambda r, z: eq.total_energy(thread, material, 0.1, r, z))
    d = 1e-3
    r, z = jnp.asarray(st.r), jnp.asarray(st.z)
    e0, ep, em = E(r, z), E(*_flow(r, z, d)), E(*_flow(r, z, -d))
    slope = float(ep - em) / (2 * d)
    curv = float(ep + em - 2 * e0) / d**2
    R, Z = (jnp.asarray(a) for a in thread.reference())
    ref_slope = float(E(*_flow(R, Z, d)) - E(*_flow(R, Z, -d))) / (2 * d)
    area_slope = float(gr.surface_area(gr.metric(*_flow(r, z, d), thread.grid), thread.grid)
                       - gr.surface_area(gr.metric(*_flow(r, z, -d), thread.grid),
                                         thread.grid)) / (2 * d)
    # stationary: the elastic and surface parts cancel to the discretization error, which
    # falls at FD4's order under xi refinement (measured 8.3e-4 at 61 points, 1.9e-5 at 121)
    ratio = abs(slope) / abs(area_slope)
    assert ratio < 2e-3
    assert abs(ref_slope) > 0.1 * abs(area_slope)
    assert curv > 0
    fine = ax.Thread(2 * NX - 1, NE)
    st_f = jv.elastic_equilibrium(0.1, n_xi=2 * NX - 1, n_eta=NE).at(0.1)
    E_f = jax.jit(lambda r, z: eq.total_energy(fine, material, 0.1, r, z))
    A_f = jax.jit(lambda r, z: gr.surface_area(gr.metric(r, z, fine.grid), fine.grid))
    r, z = jnp.asarray(st_f.r), jnp.asarray(st_f.z)
    ratio_f = abs(float(E_f(*_flow(r, z, d)) - E_f(*_flow(r, z, -d))) /
                  float(A_f(*_flow(r, z, d)) - A_f(*_flow(r, z, -d))))
    assert ratio_f < ratio / 2**3  # at least third order (FD4 is fourth)


@pytest.mark.slow
def test_other_energies_share_the_path():
    """Mooney-Rivlin with C2 = 0 is neo-Hookean; Gent tends to neo-Hookean as L grows, and
    strain stiffening (small L) resists thinning."""
    G = 0.15
    kw = dict(n_xi=41, n_eta=7, first_step=1.5)
    nh = jv.elastic_equilibrium(G, **kw).at(G)
    mr0 = jv.elastic_equilibrium(G, energy=jv.MooneyRivlin(0.5, 0.0), **kw).at(G)
    np.testing.assert_allclose(mr0.r, nh.r, atol=1e-10)
    mr = jv.elastic_equilibrium(G, energy=jv.MooneyRivlin(0.4, 0.1), **kw)
    assert mr.status == "completed"
    assert abs(mr.at(G).volume / mr.at(G).volume_reference - 1) < 1e-10
    g_big = jv.elastic_equilibrium(G, energy=jv.Gent(1.0, 30.0), **kw).at(G)
    g_small = jv.elastic_equilibrium(G, energy=jv.Gent(1.0, 2.0), **kw).at(G)
    assert abs(g_big.h_min - nh.h_min) < 1e-2 * (1 - nh.h_min)
    assert g_small.h_min > nh.h_min


@pytest.mark.slow
def test_lower_convected_equilibrium_is_the_second_invariant_solid():
    """a = -1 (Oldroyd-A at lam = inf, issue 38: untested): its stress -G F^-T F^-1 is, up to
    the pressure, that of W = G/2 (I2(B) - 3) on B = F F^T with a = 1 (Cayley-Hamilton:
    I1 B - B^2 = I2 I - I3 B^-1 with I3 = det B = 1). The two paths through the equilibrium
    (the a = -1 conformation, the second-invariant energy) give one shape up to where the
    discrete incompressibility enters: det F = 1 is imposed at the pressure's nodes, while
    Cayley-Hamilton's I3 = 1 is used at every stress node. Measured 3.7e-7 on 41 x 7 at
    G = 0.3 (the same with Newton tolerances 1000 times tighter), against 2.0e-3 between
    the two solids' h_min; the bound is 5 times the measured. (Both stall at G = 0.1913 on
    this grid, the same fold.)"""
    G = 0.3
    kw = dict(n_xi=41, n_eta=7, first_step=1.5)
    lcm = jv.elastic_equilibrium(G, material=jv.LCM(1.0, jnp.inf), **kw)
    si = jv.elastic_equilibrium(G, energy=jv.SecondInvariant(1.0), **kw)
    assert lcm.status == si.status == "completed"
    np.testing.assert_allclose(lcm.at(G).r, si.at(G).r, atol=2e-6)
    nh = jv.elastic_equilibrium(G, **kw).at(G)  # a different solid: a different shape
    assert abs(nh.h_min - lcm.at(G).h_min) > 1e-3


@pytest.mark.slow
def test_failed_continuation_keeps_every_converged_state():
    # G = 1e-4 is far below what a 7 x 41 Lagrangian grid resolves: the stretched thread
    # holds too few xi lines and the mesh folds near G = 0.02 (min_step 0.1 gives up after
    # three halvings instead of nine: the same failure, a third of the attempts)
    res = jv.elastic_equilibrium([0.5, 1e-4], n_xi=41, n_eta=7, min_step=0.1)
    assert res.status == "failed"
    assert "last converged" in res.message
    assert "a finer n_xi (now 41)" in res.message
    last = res.path[-1].G
    assert f"{last:g}" in res.message
    assert [s.G for s in res.states] == [0.5]
    assert all(abs(s.volume / s.volume_reference - 1) < 1e-10 for s in res.path)


def test_cli_writes_summary_shapes_fields_and_figure(tmp_path, capsys, soft):
    # on the module's grid, after the fixture: the command reuses its compiled solve
    out = tmp_path / "eq"
    rc = cli(["equilibrium", "--G", "0.5", "--G", "0.3", "--nxi", str(NX), "--neta", str(NE),
              "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "G =" in text and "Newton" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert [s["G"] for s in summary["states"]] == [0.5, 0.3]
    for s in summary["states"]:
        for key in ("h_min", "h_max", "volume", "elastic_energy", "surface_energy",
                    "newton_iterations", "wall_time_s"):
            assert np.isfinite(s[key])
    shape = np.loadtxt(out / "shape_G0.3.csv", delimiter=",", skiprows=1)
    # the neck's mirror plane z = 0 (its row is z - Z = 0, met to Newton's round-off)
    assert shape.shape == (NX, 2) and abs(shape[0, 0]) < 1e-14
    f = np.load(out / "fields_G0.5.npz")
    assert f["sigma"].shape == (NX, NE, 3, 3)
    assert (out / "equilibrium.png").stat().st_size > 10_000


def test_cli_rejects_bad_input(tmp_path, capsys):
    assert cli(["equilibrium", "--G", "-1", "--out", str(tmp_path)]) == 2
    assert "G" in capsys.readouterr().err
    assert cli(["equilibrium", "--model", "hooke", "--out", str(tmp_path)]) == 2


def _sigma_min(n_xi, n_eta, G=100.0):
    """Smallest singular value of the Jacobian at the reference state (Newton's first
    iterate) by inverse iteration on J^T J with a sparse LU."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    thread = ax.Thread(n_xi, n_eta)
    args = eq._material_args(jv.Material(energy=jv.NeoHookean(1.0)), G)
    u = eq._initial_guess(thread)
    rows, cols, vals = bd.coo(bd.assemble(eq.make_residual(thread), u, jnp.zeros((0,)), args))
    n = u.size
    lu = spl.splu(sp.csc_matrix((vals, (rows, cols)), shape=(n, n)))
    x = np.random.default_rng(0).standard_normal(n)
    for _ in range(40):
        y = lu.solve(lu.solve(x, trans="T"))
        lam = np.linalg.norm(y)
        x = y / lam
    return 1 / np.sqrt(lam)


@pytest.mark.slow
def test_pressure_space_has_no_singular_modes_in_xi_or_at_the_surface():
    """Issue 11. With pressure and det F = 1 on the xi nodes the smallest singular value at
    G = 100 fell like h^2 (3.5e-6 on 11 x 301: a pressure sawtooth the centred FD4 gradient
    cannot see); with the interior pressure on the half nodes but the surface pressure
    extrapolated, a surface mode (xi wavenumber 42, a boundary layer below the last
    Chebyshev interval) made it 4.4e-9 on 7 x 401 and zero to round-off on 9 x 601. With the
    surface pressure on the surface nodes it is measured 7.1e-5 on 7 x 401 (and 1.2e-5 on
    11 x 2001, benchmarks/equilibrium.py); 1e-5 is the bound, 2000 times the old value."""
    assert _sigma_min(401, 7) > 1e-5
