"""BDF2: coefficients, second order in time on a manufactured nonlinear diffusion problem on
a moving mapped domain, rejection after Newton failure, events, gradients through a run."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference, compilations

from jaxvisco import _config
from jaxvisco.solver import _bdf
from jaxvisco.solver import _grid as g


def test_coefficients_exact_on_quadratics():
    rng = np.random.default_rng(0)
    for _ in range(5):
        dt, dtp = rng.uniform(0.1, 1.0, 2)
        a0, a1, a2 = (float(c) for c in _bdf.bdf2_coefficients(dt, dtp, False))
        p = lambda t: 1.0 + 2 * t - 3 * t**2
        t1, t0, tm = 1.0 + dt, 1.0, 1.0 - dtp
        assert (a0 * p(t1) + a1 * p(t0) + a2 * p(tm)) / dt == pytest.approx(2 - 6 * t1, rel=1e-12)


GRID = g.Grid(11, 6)
XI = jnp.asarray(GRID.mesh()[0])
ETA = jnp.asarray(GRID.mesh()[1])


def height(t):
    return 1.0 + 0.2 * jnp.sin(t) * jnp.cos(XI / 2)


def exact(t, r, z):
    return jnp.exp(-t) * (1 + 0.5 * jnp.cos(z / 2) * jnp.cos(r))


def source(t, r, z):
    """S = u_t - d_r(D u_r) - d_z(D u_z), D = 1 + u^2, by autodiff of the exact solution."""
    D = lambda u: 1 + u**2

    def one(t, r, z):
        ut = jax.grad(exact, 0)(t, r, z)
        flux_r = lambda r: D(exact(t, r, z)) * jax.grad(exact, 1)(t, r, z)
        flux_z = lambda z: D(exact(t, r, z)) * jax.grad(exact, 2)(t, r, z)
        return ut - jax.grad(flux_r)(r) - jax.grad(flux_z)(z)

    return jax.vmap(jax.vmap(one, (None, 0, 0)), (None, 0, 0))(t, r, z)


def diffusion_residual(u_dot, u, gl, t, args):
    h = height(t)
    h_t = 0.2 * jnp.cos(t) * jnp.cos(XI / 2)
    r, z = h * ETA, XI
    m = g.metric(r, z, GRID)
    D = 1 + u**2
    div = g.d_r(D * g.d_r(u, m, GRID), m, GRID) + g.d_z(D * g.d_z(u, m, GRID), m, GRID,
                                                          parity="odd")
    R = u_dot - ETA * h_t / h * g.d_eta(u, GRID) - div - source(t, r, z)
    wall = u[:, -1] - exact(t, h[:, -1], XI[:, -1])
    R = R.at[:, 0].set(g.d_eta(u, GRID)[:, 0]).at[:, -1].set(wall)
    return R, gl


def _run(dt, t_end=0.8):
    u0 = exact(0.0, height(0.0) * ETA, XI)
    run = _bdf.integrate(diffusion_residual, u0, jnp.zeros(0), None, t0=0.0, t_end=t_end, dt0=dt)
    assert run.status == "completed", run.message
    return run


@pytest.mark.slow
def test_second_order_on_moving_mapped_domain():
    # Against the same spatial discretisation at dt/8 of the finest step, so only the time
    # error is measured. The asymptotic range: at dt = 0.1 the error ratio is still 2.85
    # (BDF1 start, pre-asymptotic); from 0.05 down the ratios are 3.71 and 3.93.
    ref = _run(0.8 / 512).u[-1]
    dts = [0.8 / 16, 0.8 / 32, 0.8 / 64]
    errs = [np.max(np.abs(_run(dt).u[-1] - ref)) for dt in dts]
    order = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert order == pytest.approx(2.0, abs=0.2)
    # and the discrete solution tracks the manufactured one (spatial error, FD4 on 11 points)
    exact_end = exact(0.8, height(0.8) * ETA, XI)
    assert np.max(np.abs(ref - np.asarray(exact_end))) < 1e-2


def test_reused_factors_give_the_same_solution_with_fewer_factorizations():
    """Chord Newton from the previous step's factors converges to the same tolerances as
    Newton from fresh factors: the runs agree to the Newton tolerance (rtol 1e-10), and the
    Jacobian is factored on far fewer steps."""
    u0 = exact(0.0, height(0.0) * ETA, XI)
    kw = dict(t0=0.0, t_end=0.8, dt0=0.8 / 32, newton={"chord": True})
    fresh = _bdf.integrate(diffusion_residual, u0, jnp.zeros(0), None, **kw)
    reused = _bdf.integrate(diffusion_residual, u0, jnp.zeros(0), None, reuse_factors=True,
                            **kw)
    assert reused.status == fresh.status == "completed"
    np.testing.assert_allclose(reused.u, fresh.u, rtol=0, atol=1e-9)
    assert fresh.factorizations[1:].min() >= 1  # every step factors at its predictor
    # the first two steps differ in a0/dt (BDF1 then BDF2): both factor; later ones reuse
    assert reused.factorizations[1:].sum() < fresh.factorizations[1:].sum() / 4
    assert reused.rejected == 0


def test_two_ended_factors_give_the_same_run_as_the_scan():
    """The step's two-ended factorization (two sweeps side by side, the default on a CPU with
    two cores) against the scan LU: Newton converges to the same tolerances on other round-off
    of the factors, so the runs agree to the Newton tolerance (rtol 1e-10, as above) with the
    same number of factorizations."""
    u0 = exact(0.0, height(0.0) * ETA, XI)
    kw = dict(t0=0.0, t_end=0.4, dt0=0.4 / 8, newton={"chord": True}, reuse_factors=True)
    runs = [_bdf.integrate(diffusion_residual, u0, jnp.zeros(0), None, factor=f, **kw)
            for f in ("scan", "two-ended")]
    assert runs[0].status == runs[1].status == "completed"
    np.testing.assert_allclose(runs[1].u, runs[0].u, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(runs[1].factorizations, runs[0].factorizations)
    with pytest.raises(ValueError, match="method must be one of"):
        _bdf.integrate(diffusion_residual, u0, jnp.zeros(0), None, factor="qr", **kw)


def cubic_decay(u_dot, u, gl, t, k):
    """u' = -k u^3 on every node (stiff for large k u^2): u = u0 / sqrt(1 + 2 k u0^2 t)."""
    return u_dot + k * u**3 + 0.0 * g.d2_xi(u, g.Grid(5, 3)), gl


@pytest.mark.parametrize("factor, programs", [
    ("scan", ("_refactor_program",)),
    ("two-ended", ("(_jacobian)", "_top_program", "_bottom_program", "_join_program"))])
def test_a_run_compiles_the_step_programs_once(factor, programs):
    """The host driver compiles the step's programs (the factorization: one program, or the
    Jacobian and the two-ended factor's two sweeps and join; then the start and the
    iteration), before its first step and side by side; a second run of the same residual
    compiles none."""
    # a shape no other test here steps (one per factor); weakly typed
    u0 = jnp.full((7 if factor == "scan" else 8, 3), 1.0)
    kw = dict(t0=0.0, t_end=0.5, dt0=0.1, reuse_factors=True, newton={"chord": True},
              factor=factor)
    with compilations() as seen:
        # k as arrays: a Python float would be a static argument (a compile per value)
        first = _bdf.integrate(cubic_decay, u0, jnp.zeros(0), jnp.asarray(2.0), **kw)
        names = list(seen.names)
        again = _bdf.integrate(cubic_decay, u0, jnp.zeros(0), jnp.asarray(3.0), **kw)
    assert first.status == again.status == "completed"
    for program in programs + ("_start_program", "_iterate_program"):
        assert sum(program in n for n in names) == 1, names
    assert len(seen) == len(names)  # k changed: nothing compiled again
    exact_end = 1.0 / np.sqrt(1 + 2 * 2.0 * 0.5)
    assert float(first.u[-1][0, 0]) == pytest.approx(exact_end, rel=0.05)  # BDF2, 5 steps


@pytest.mark.slow
def test_rejection_recovers_from_newton_failure():
    u0 = jnp.full((5, 3), 3.0)
    k = 50.0
    run = _bdf.integrate(cubic_decay, u0, jnp.zeros(0), k, t0=0.0, t_end=1.0, dt0=0.5,
                         newton={"max_steps": 3})
    assert run.rejected >= 1 and run.status == "completed"
    assert run.dt[1] < 0.5  # the first attempt was rejected
    exact_end = 3.0 / np.sqrt(1 + 2 * k * 9.0 * 1.0)
    assert float(run.u[-1][0, 0]) == pytest.approx(exact_end, rel=0.05)


def test_failure_below_dt_min_keeps_history():
    u0 = jnp.full((5, 3), 3.0)
    run = _bdf.integrate(cubic_decay, u0, jnp.zeros(0), 50.0, t0=0.0, t_end=1.0, dt0=0.5,
                         dt_min=0.2, newton={"max_steps": 2})
    assert run.status == "failed" and "dt_min" in run.message
    assert run.t[0] == 0.0 and len(run.t) == len(run.u) >= 1


@pytest.mark.slow
def test_event_stops_the_run_and_keeps_history():
    u0 = jnp.full((5, 3), 1.0)
    run = _bdf.integrate(cubic_decay, u0, jnp.zeros(0), 1.0, t0=0.0, t_end=10.0, dt0=0.05,
                         events=[lambda t, u, gl: jnp.max(u) < 0.5])
    assert run.status == "event"
    assert float(np.max(run.u[-1])) < 0.5 <= float(np.max(run.u[-2]))
    assert run.t[-1] == pytest.approx(1.5, abs=0.1)  # exact crossing: 1/(2 t + 1) = 1/4 -> t = 1.5
    assert np.all(np.diff(run.t) > 0)


@pytest.mark.slow
def test_adaptive_steps_follow_the_tolerance():
    """Local error control: the global error falls with rtol (it accumulates ~20 local
    errors here) and the steps scale like rtol^(-1/3) (local error O(dt^3))."""
    u0 = jnp.full((5, 3), 3.0)
    exact_end = 3.0 / np.sqrt(1 + 2 * 5.0 * 9.0 * 2.0)
    errs, steps = [], []
    for rtol in (1e-4, 1e-6):
        run = _bdf.integrate(cubic_decay, u0, jnp.zeros(0), 5.0, t0=0.0, t_end=2.0, dt0=1e-3,
                             rtol=rtol, atol=1e-8)
        assert run.status == "completed"
        errs.append(abs(float(run.u[-1][0, 0]) / exact_end - 1))
        steps.append(len(run.t))
        assert run.dt.max() > 10 * run.dt[1]  # the step grew as the solution slowed
    assert errs[1] < errs[0] / 10 and errs[0] < 50 * 1e-4
    assert 100 ** (1 / 3) / 1.5 < steps[1] / steps[0] < 100 ** (1 / 3) * 1.5


@pytest.mark.slow
def test_gradient_through_a_checkpointed_run():
    u0 = jnp.full((5, 3), 1.0)

    def final(k):
        _, us, _, res = _bdf.integrate_fixed(cubic_decay, u0, jnp.zeros(0), k, t0=0.0,
                                             dt=0.05, n_steps=20)
        return jnp.sum(us[-1])

    fd = central_difference(lambda s: float(final(2.0 + s)), 0.0, 1e-5)
    assert float(jax.grad(final)(2.0)) == pytest.approx(fd, rel=1e-6)
    assert float(jax.jacfwd(final)(2.0)) == pytest.approx(fd, rel=1e-6)


def test_a_held_run_stays_at_its_last_good_state():
    """``hold_failed``: a member of a vmapped batch whose residual turns NaN after t = 0.52
    keeps the state, time and failure code of its last good step (t = 0.5) to the end, with
    no NaN; the other member equals its run without holding to round-off (the held member
    changes nothing of it), and so does the held member up to its failure."""
    u0 = jnp.full((5, 3), 1.0)

    def failing(u_dot, u, gl, t, args):
        k, t_fail = args
        R, gl = cubic_decay(u_dot, u, gl, t, k)
        return R + jnp.where(t > t_fail, jnp.nan, 0.0), gl

    def run(args, hold):
        return _bdf.integrate_fixed(failing, u0, jnp.zeros(0), args, t0=0.0, dt=0.1,
                                    n_steps=12, hold_failed=hold)

    ks, fails = jnp.asarray([2.0, 3.0]), jnp.asarray([jnp.inf, 0.52])
    ts, us, _, codes = jax.jit(jax.vmap(lambda a: run(a, True)))((ks, fails))
    codes = np.asarray(codes)
    assert np.all(codes[0] == 0) and np.all(codes[1, :5] == 0) and np.all(codes[1, 5:] != 0)
    np.testing.assert_allclose(ts[1], [0.1, 0.2, 0.3, 0.4] + [0.5] * 8, rtol=1e-14)
    assert np.all(np.isfinite(us)) and bool(jnp.all(us[1, 4:] == us[1, 4]))
    for m in range(2):
        _, free, _, _ = run((ks[m], jnp.asarray(jnp.inf)), False)
        last = 12 if m == 0 else 5
        np.testing.assert_allclose(us[m, :last], free[:last], rtol=1e-13, atol=0)


def _adaptive(**kw):
    u0 = exact(0.0, height(0.0) * ETA, XI)
    opts = dict(t0=0.0, t_end=3.0, dt0=0.01, rtol=1e-5, atol=1e-8, reuse_factors=True,
                newton={"chord": True})
    return _bdf.integrate(diffusion_residual, u0, jnp.zeros(0), None, **{**opts, **kw})


def test_hold_band_keeps_the_step_and_the_factors():
    """With the hold band the step changes only by a factor of 2 or on a near-failing
    error, so most steps repeat the last one (and may keep its factors); without it
    (hold = (1, 1)) nearly every step takes a new dt. Both meet the error tolerance: they
    agree within the time-step error of rtol 1e-5 over ~90 steps. (What the hold saves in
    factorizations on the thread: ``benchmarks/eulerian.py``, part ``adaptive``.)"""
    held, free = _adaptive(), _adaptive(hold=(1.0, 1.0))
    assert held.status == free.status == "completed"
    ratios = held.dt[3:-1] / held.dt[2:-2]  # accepted steps (the last one ends at t_end)
    assert np.mean(np.isclose(ratios, 1.0, rtol=1e-12)) > 0.5
    assert np.mean(np.isclose(free.dt[3:-1] / free.dt[2:-2], 1.0, rtol=1e-12)) < 0.2
    np.testing.assert_allclose(held.u[-1], free.u[-1], atol=2e-4)


def test_newton_tolerance_follows_the_error_tolerance():
    """Newton stopped at a tenth of the error tolerance (the default) against Newton to
    1e-10: the two runs agree far below the time-step error (the difference between
    rtol 1e-5 and 1e-6 runs), with fewer Newton iterations."""
    tied, tight = _adaptive(), _adaptive(newton_safety=None)
    finer = _adaptive(rtol=1e-6)
    time_error = np.max(np.abs(tight.u[-1] - finer.u[-1]))
    assert np.max(np.abs(np.interp(1.5, tied.t, tied.u[:, 0, 0])
                         - np.interp(1.5, tight.t, tight.u[:, 0, 0]))) < 0.2 * time_error
    np.testing.assert_allclose(tied.u[-1], tight.u[-1], atol=0.2 * time_error)
    assert tied.newton_iterations.sum() < 0.7 * tight.newton_iterations.sum()


@pytest.mark.parametrize("bad, match", [({"hold": (1.2, 2.0)}, "hold"),
                                        ({"newton_safety": 0.0}, "newton_safety"),
                                        ({"reuse_change": -0.1}, "reuse_change"),
                                        ({"error_weight": np.zeros((11, 6))}, "error_weight")])
def test_step_control_options_are_checked_before_compiling(bad, match):
    u0 = exact(0.0, height(0.0) * ETA, XI)
    with pytest.raises(ValueError, match=match):
        _bdf.integrate(diffusion_residual, u0, jnp.zeros(0), None, t0=0.0, t_end=1.0, dt0=0.1,
                       rtol=1e-4, **bad)


def test_step_compile_options_are_probed_not_assumed():
    """The step's XLA options (the LLVM fusion emitters on the CPU) are used only where the
    jaxlib knows them: an unknown option falls back to none instead of failing the run."""
    assert _config._if_known({"xla_cpu_option_that_does_not_exist": True}) == {}
    options = _config.solver_compile_options()
    if jax.default_backend() == "cpu":
        assert options in ({}, {"xla_cpu_use_fusion_emitters": False})
    else:
        assert options == {}
