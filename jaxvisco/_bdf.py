"""Variable-step BDF2 on top of the structured Newton solver.

The problem is a DAE in residual form, ``residual(u_dot, u, g, t, args) -> (R, Rg)``, with the
column structure of :mod:`jaxvisco._banded` (``g`` are algebraic global unknowns). With step
``dt_n = t_{n+1} - t_n`` and ratio ``w = dt_n / dt_{n-1}``, BDF2 replaces ``u_dot`` by

    u_dot_{n+1} = (a0 u_{n+1} + a1 u_n + a2 u_{n-1}) / dt_n,
    a0 = (1 + 2w)/(1 + w),  a1 = -(1 + w),  a2 = w^2/(1 + w),

which is exact for quadratics in t on any step sequence; the first step is BDF1
(``a0 = 1, a1 = -1, a2 = 0``). Each step is one :func:`newton_solve`.

:func:`integrate` is the run driver (host loop over jitted steps): a step whose Newton solve
fails is rejected and retried with ``dt * shrink`` down to ``dt_min``; with ``rtol`` set, the
local error estimate ``(2/11) |u_{n+1} - u_pred|`` (``u_pred`` the quadratic extrapolation
through the last three accepted states, the Milne device; 2/11 is exact for constant steps)
controls ``dt`` as well, ``dt <- dt * clip(0.9 err^(-1/3), 0.2, 2)``. ``events`` are
predicates ``f(t, u, g) -> bool`` that stop the run. Everything computed before a stop is
kept in the returned history.

:func:`integrate_fixed` runs ``n_steps`` equal steps inside ``lax.scan`` with
``jax.checkpoint`` per step: differentiable end to end (each Newton solve by the implicit
function theorem), with memory that grows like the state size times the number of steps.
"""

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._banded import placeholder
from ._newton import SUCCESS, _factor_at, newton_solve
from ._status import RunStatus


def bdf2_coefficients(dt, dt_prev, first):
    """(a0, a1, a2) of the variable-step BDF2 formula (BDF1 when ``first``)."""
    w = dt / jnp.where(first, dt, dt_prev)
    a0 = jnp.where(first, 1.0, (1 + 2 * w) / (1 + w))
    a1 = jnp.where(first, -1.0, -(1 + w))
    a2 = jnp.where(first, 0.0, w**2 / (1 + w))
    return a0, a1, a2


def _step(residual, u, u_prev, g, t, dt, dt_prev, first, args, periodic, newton_kw,
          factors=None, fresh=True):
    """One BDF2 step. With ``factors`` (of an earlier step's Jacobian) Newton starts from
    them unless ``fresh``, in which case the Jacobian is factored at the predictor first."""
    a0, a1, a2 = bdf2_coefficients(dt, dt_prev, first)
    t1 = t + dt

    def F(un, gn, args):
        u_dot = (a0 * un + a1 * u + a2 * u_prev) / dt
        return residual(u_dot, un, gn, t1, args)

    # predictor: linear extrapolation (constant on the first step)
    w = dt / jnp.where(first, dt, dt_prev)
    guess = jnp.where(first, u, u + w * (u - u_prev))
    if factors is None:
        return newton_solve(F, guess, g, args, periodic=periodic, **newton_kw), guess
    fac = jax.lax.cond(fresh, lambda: _factor_at(F, guess, g, args, periodic), lambda: factors)
    sol = newton_solve(F, guess, g, args, periodic=periodic, factors=fac, **newton_kw)
    sol = eqx.tree_at(lambda s: s.factorizations, sol,
                      sol.factorizations + jnp.asarray(fresh, jnp.int32))
    return sol, guess


class Run(eqx.Module, strict=True):
    """A run: ``t`` (accepted times, t[0] = t0), the states ``u``/``g`` at those times, Newton
    iterations, Jacobian factorizations and the step used for each, counts of rejected
    steps, ``status`` (a :class:`RunStatus`: completed, event or failed), ``event`` (the
    index of the event that stopped the run, -1 if none) and a ``message``."""

    t: np.ndarray
    u: np.ndarray
    g: np.ndarray
    newton_iterations: np.ndarray
    factorizations: np.ndarray
    dt: np.ndarray
    rejected: int
    status: RunStatus
    event: int
    message: str
    wall_time: float


@eqx.filter_jit(donate="all-except-first")
def _jitted_step(keep, fac, fresh):
    """One compiled step per (residual, options), kept by JAX's compile cache: the residual,
    ``periodic`` and ``newton_kw`` (a sorted tuple of items) in ``keep`` are static, so a
    second run of an equal residual (see :class:`jaxvisco._eulerian.Residual`) with other
    ``args`` (parameter values) reuses the compiled code.

    The held factors ``fac`` are donated: the step writes the factors it returns into their
    buffers instead of copying them (0.09 GiB at 22 x 200, 0.94 GiB at 22 x 1000); measured
    5-7% per step at 11 x 301 and 22 x 200. The caller must hold the returned factors."""
    residual, u, up, g, t, dt, dtp, first, args, periodic, newton_kw = keep
    return _step(residual, u, up, g, t, dt, dtp, first, args, periodic, dict(newton_kw), fac,
                 fresh)


def integrate(residual, u0, g0, args, *, t0: float, t_end: float, dt0: float,
              dt_min: float | None = None, dt_max: float | None = None,
              periodic: bool = False, events=(), rtol: float | None = None,
              atol: float = 1e-8, shrink: float = 0.5, grow: float = 1.5,
              newton: dict | None = None, max_steps: int = 100_000,
              reuse_factors: bool = False, reuse_change: float = 0.2,
              on_step=None, previous=None) -> Run:
    """Integrate from ``t0`` to ``t_end`` (see the module docstring).

    Without ``rtol`` the step stays ``dt0`` except after rejections, when it grows back by
    ``grow`` per accepted step. ``newton`` holds options for :func:`newton_solve`.
    ``reuse_factors`` (with ``newton={"chord": True}``) starts each step's Newton iteration
    from the previous step's Jacobian factors instead of refactoring at the predictor; they
    are refreshed when the BDF coefficient ``a0/dt`` changes by more than ``reuse_change``
    (relative), when chord iteration stops contracting, and before a failed step is retried.
    The converged solution meets the same Newton tolerances either way: only the number of
    factorizations (the expensive part at large grids) changes.
    ``on_step(t, u, g, newton_iterations, factorizations)`` is called after every accepted
    step (progress, checkpoints).
    ``previous = (u_prev, dt_prev)`` resumes a run mid-way: the first step is then BDF2 on
    the saved previous state instead of BDF1, so a resumed run repeats an uninterrupted one.
    """
    if not (t_end > t0 and dt0 > 0):
        raise ValueError("need t_end > t0 and dt0 > 0")
    dt_min = dt0 * 1e-6 if dt_min is None else dt_min
    dt_max = (t_end - t0) if dt_max is None else dt_max
    newton_kw = dict(newton or {})
    options = tuple(sorted(newton_kw.items()))

    def step(u, up, g, t, dt, dtp, first, args, fac, fresh):
        return _jitted_step((residual, u, up, g, t, dt, dtp, first, args, periodic, options),
                            fac, fresh)

    ts, us, gs, its, dts = [t0], [np.asarray(u0)], [np.asarray(g0)], [0], [0.0]
    nfs = [0]
    fac = placeholder(*np.shape(u0), np.shape(g0)[0], periodic=periodic,
                      dtype=jnp.asarray(u0).dtype)
    fac_coef = None  # a0/dt of the held factors; None: nothing usable held
    u, g = jnp.asarray(u0), jnp.asarray(g0)
    u_prev, t, dt, dt_prev, first = u, t0, dt0, dt0, True
    if previous is not None:
        u_prev, dt_prev, first = jnp.asarray(previous[0]), float(previous[1]), False
    rejected, status, message, event = 0, RunStatus.COMPLETED, f"reached t_end = {t_end}", -1
    start = time.perf_counter()
    for _ in range(max_steps):
        if t >= t_end - 1e-12 * max(1.0, abs(t_end)):
            break
        dt = min(dt, t_end - t, dt_max)
        # times as arrays: Python floats would be static under filter_jit (one compile per dt)
        f64 = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731
        a0 = float(bdf2_coefficients(dt, dt_prev, first)[0])
        fresh = not (reuse_factors and fac_coef is not None
                     and abs(a0 / dt - fac_coef) <= reuse_change * fac_coef)
        # ``first`` traced too: one compiled step serves the BDF1 start and the BDF2 steps
        sol, _ = step(u, u_prev, g, f64(t), f64(dt), f64(dt_prev), jnp.asarray(first), args,
                      fac, jnp.asarray(fresh))
        # ``fac`` was donated: hold the returned factors (on a rejected or retried step they
        # are refreshed before use, since ``fac_coef`` is cleared)
        fac = sol.factors
        ok = int(sol.result) == SUCCESS and bool(jnp.all(jnp.isfinite(sol.u)))
        if not ok and not fresh:
            fac_coef = None  # retry the same step with a fresh Jacobian before shrinking
            continue
        err = 0.0
        if ok and rtol is not None and len(ts) >= 3:
            # Milne device: quadratic extrapolation through the last three accepted states
            # is O(dt^3) like BDF2; for constant steps the BDF2 local error is then
            # (2/9) / (1 + 2/9) = 2/11 of the corrector-predictor difference.
            tq = np.array(ts[-3:])
            t1 = t + dt
            lag = [np.prod([(t1 - tq[m]) / (tq[i] - tq[m]) for m in range(3) if m != i])
                   for i in range(3)]
            pred = sum(c * jnp.asarray(us[-3 + i]) for i, c in enumerate(lag))
            scale = atol + rtol * jnp.abs(sol.u)
            err = float(jnp.sqrt(jnp.mean((2 / 11 * (sol.u - pred) / scale) ** 2)))
            ok = err <= 1.0
        if not ok:
            fac_coef = None
            rejected += 1
            dt *= shrink
            if dt < dt_min:
                status = RunStatus.FAILED
                message = (f"step rejected at t = {t:.6g} with dt = {dt / shrink:.3g} < dt_min "
                           f"after Newton failure or error test; last good state kept")
                break
            continue
        u_prev, u, g = u, sol.u, sol.g
        t, dt_prev, first = t + dt, dt, False
        ts.append(t)
        us.append(np.asarray(u))
        gs.append(np.asarray(g))
        its.append(int(sol.iterations))
        nfs.append(int(sol.factorizations))
        dts.append(dt)
        fac, fac_coef = sol.factors, a0 / dt
        if on_step is not None:
            on_step(t, u, g, int(sol.iterations), int(sol.factorizations))
        hit = [i for i, ev in enumerate(events) if bool(ev(t, u, g))]
        if hit:
            status, message, event = RunStatus.EVENT, f"event {hit[0]} at t = {t:.6g}", hit[0]
            break
        if rtol is not None:
            dt = dt * float(np.clip(0.9 * max(err, 1e-10) ** (-1 / 3), 0.2, 2.0))
        else:
            dt = min(dt * grow, dt0)
    else:
        status, message = RunStatus.FAILED, f"max_steps = {max_steps} reached at t = {t:.6g}"
    return Run(t=np.array(ts), u=np.stack(us), g=np.stack(gs), newton_iterations=np.array(its),
               factorizations=np.array(nfs), dt=np.array(dts), rejected=rejected,
               status=status, event=event, message=message,
               wall_time=time.perf_counter() - start)


def integrate_fixed(residual, u0, g0, args, *, t0, dt, n_steps: int, periodic: bool = False,
                    newton: dict | None = None):
    """``n_steps`` BDF2 steps of size ``dt`` in ``lax.scan``, ``jax.checkpoint`` per step.

    Returns ``(ts, us, gs, results)``; differentiable with respect to ``u0``, ``g0`` and
    ``args``. Check ``results`` (Newton result codes): a failed step is not retried here.
    """
    newton_kw = dict(newton or {})

    @jax.checkpoint
    def body(carry, k):
        u, u_prev, g, t = carry
        first = k == 0
        sol, _ = _step(residual, u, u_prev, g, t, dt, dt, first, args, periodic, newton_kw)
        return (sol.u, u, sol.g, t + dt), (t + dt, sol.u, sol.g, sol.result)

    init = (u0, u0, g0, jnp.asarray(t0, jnp.float64))
    _, (ts, us, gs, res) = jax.lax.scan(body, init, jnp.arange(n_steps))
    return ts, us, gs, res
