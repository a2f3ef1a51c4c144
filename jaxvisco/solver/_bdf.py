"""Variable-step BDF2 on top of the structured Newton solver.

The problem is a DAE in residual form, ``residual(u_dot, u, g, t, args) -> (R, Rg)``, with the
column structure of :mod:`jaxvisco.solver._banded` (``g`` are algebraic global unknowns). With step
``dt_n = t_{n+1} - t_n`` and ratio ``w = dt_n / dt_{n-1}``, BDF2 replaces ``u_dot`` by

    u_dot_{n+1} = (a0 u_{n+1} + a1 u_n + a2 u_{n-1}) / dt_n,
    a0 = (1 + 2w)/(1 + w),  a1 = -(1 + w),  a2 = w^2/(1 + w),

which is exact for quadratics in t on any step sequence; the first step is BDF1
(``a0 = 1, a1 = -1, a2 = 0``). Each step is one :func:`newton_solve`. A residual with a
``jacobian(u_dot, u, g, t, args, c)`` attribute (not None) that returns the banded
``dR/du + c dR/du_dot`` is assembled by it (``c = a0/dt``) instead of by colouring.

:func:`integrate` is the run driver, a host loop over compiled steps. Each step is Newton's
iteration in three programs (:func:`jaxvisco.solver._newton.host_solve`: the assembly with the
factorization, the first residual, the iteration on held factors), the decision to refactor
taken between them; apart, they compile side by side on two cores before the first step
(what that and this stop's other changes gave the main job's launch: README). A step
whose Newton solve fails is rejected and retried with ``dt * shrink`` down to ``dt_min``;
with ``rtol`` set, the local error estimate ``(2/11) |u_{n+1} - u_pred|`` (``u_pred`` the
quadratic extrapolation through the last three accepted states, the Milne device; 2/11 is
exact for constant steps) controls ``dt`` as well,
``dt <- dt * clip(0.9 err^(-1/3), 0.2, 2)``. ``events`` are predicates
``f(t, u, g) -> bool`` that stop the run. Everything computed before a stop is kept in the
returned history.

:func:`integrate_fixed` runs ``n_steps`` equal steps inside ``lax.scan`` with
``jax.checkpoint`` per step: differentiable end to end (each Newton solve by the implicit
function theorem), with memory that grows like the state size times the number of steps.
"""

import functools
import os
import time
from concurrent.futures import ThreadPoolExecutor

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._config import solver_jit
from .._status import RunStatus
from . import _banded as bd
from . import _newton as nw
from ._newton import SUCCESS, newton_solve


def bdf2_coefficients(dt, dt_prev, first, *, xp=jnp):
    """(a0, a1, a2) of the variable-step BDF2 formula (BDF1 when ``first``); ``xp=np`` on
    the host, where jnp would compile every operation on its own."""
    w = dt / xp.where(first, dt, dt_prev)
    a0 = xp.where(first, 1.0, (1 + 2 * w) / (1 + w))
    a1 = xp.where(first, -1.0, -(1 + w))
    a2 = xp.where(first, 0.0, w**2 / (1 + w))
    return a0, a1, a2


def _controller(err, most):
    """The step factor of the local error control, ``0.9 err^(-1/3)`` clipped to
    ``[0.2, most]`` (BDF2's local error is O(dt^3))."""
    return float(np.clip(0.9 * max(err, 1e-10) ** (-1 / 3), 0.2, most))


def _system(residual, u, u_prev, g, t, dt, dt_prev, first):
    """The step's nonlinear system ``F(u_{n+1}, g, args) = 0`` and its banded Jacobian
    function (None where the residual has none: colouring)."""
    a0, a1, a2 = bdf2_coefficients(dt, dt_prev, first)
    t1 = t + dt

    rate = lambda un: (a0 * un + a1 * u + a2 * u_prev) / dt

    def F(un, gn, args):
        return residual(rate(un), un, gn, t1, args)

    jac = None
    if getattr(residual, "jacobian", None) is not None:
        def jac(un, gn, args):
            return residual.jacobian(rate(un), un, gn, t1, args, a0 / dt)

    return F, jac


def _step(residual, u, u_prev, g, t, dt, dt_prev, first, args, periodic, newton_kw,
          factors=None, fresh=True, guess=None):
    """One BDF2 step. With ``factors`` (of an earlier step's Jacobian) Newton starts from
    them unless ``fresh``, in which case the Jacobian is factored at the predictor first.
    ``guess`` is Newton's starting point (default: the linear extrapolation through ``u_prev``
    and ``u``, constant on the first step)."""
    F, jac = _system(residual, u, u_prev, g, t, dt, dt_prev, first)
    if guess is None:
        w = dt / jnp.where(first, dt, dt_prev)
        guess = jnp.where(first, u, u + w * (u - u_prev))
    if factors is None:
        return newton_solve(F, guess, g, args, periodic=periodic, jacobian=jac,
                            **newton_kw), guess
    sol = newton_solve(F, guess, g, args, periodic=periodic, factors=factors, fresh=fresh,
                       jacobian=jac, **newton_kw)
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


# The host driver's step, in three programs (:func:`jaxvisco.solver._newton.host_solve`): the
# assembly and factorization, the start (one residual) and the iteration. ``ctx`` is
# ``(residual, u, u_prev, g, t, dt, dt_prev, first, args, periodic, options, tol_u)`` with the
# residual, ``periodic`` and the Newton options (a sorted tuple of items) static (``tol_u``,
# Newton's tolerance per unknown, an array or None: see :func:`integrate`), so that a
# second run of an equal residual (see :class:`jaxvisco.thread._eulerian.Residual`) with other
# ``args`` (parameter values) reuses the compiled code.

def _context(ctx):
    residual, u, up, g, t, dt, dtp, first, args, periodic, options, tol_u = ctx
    F, jac = _system(residual, u, up, g, t, dt, dtp, first)
    return F, jac, g, args, periodic, {**nw.iteration_options(dict(options)), "tol_u": tol_u}


@solver_jit
def _start_program(ctx, guess, fresh):
    F, _, g, args, _, opts = _context(ctx)
    return nw.host_start(F, guess, g, args, max_steps=opts["max_steps"], fresh=fresh)


@functools.partial(solver_jit, donate="all-except-first", keep_unused=True)
def _refactor_program(ctx_s, fac):
    """The held factors ``fac`` are donated: the new ones are written into their buffers
    instead of beside them (0.09 GiB at 22 x 200, 0.94 GiB at 22 x 1000). The caller must
    hold the returned factors. ``keep_unused``: jit drops unused arguments, and their
    donation with them."""
    ctx, s = ctx_s
    F, jac, _, args, periodic, _ = _context(ctx)
    return nw.host_refactor(F, s, args, periodic=periodic, jacobian=jac)


def _jacobian(ctx, s):
    F, jac, _, args, periodic, _ = _context(ctx)
    return nw.host_jacobian(F, s, args, periodic=periodic, jacobian=jac)


_jacobian_program = solver_jit(_jacobian)


@solver_jit
def _iterate_program(ctx, s, fac):
    F, _, _, args, _, opts = _context(ctx)
    return nw.host_iterate(F, s, fac, args, **opts)


def _refactor(ctx, s, fac, pool):
    """The step's factorization at ``s``: by :func:`jaxvisco.solver._banded.factor_parallel` on
    ``pool`` (two-ended factors), else in one program."""
    if pool is not None:
        J = _jacobian_program(ctx, s)
        return nw.host_counted(s), bd.factor_parallel(J, pool, old=fac)
    return _refactor_program((ctx, s), fac)


def _host_step(ctx, fac, fresh, guess, max_steps, pool):
    """``(solution, at)``: the Newton solution of the step and the iterate ``(u, g)`` of its
    last factorization (None if it factored nothing), with which :func:`_refactor_at`
    repeats that factorization."""
    at = []

    def refactor(s, f):
        at.append((s.u, s.g))
        return _refactor(ctx, s, f, pool)

    sol = nw.host_solve(lambda: _start_program(ctx, guess, fresh), refactor,
                        lambda s, f: _iterate_program(ctx, s, f), fac, max_steps=max_steps)
    return sol, (at[-1] if at else None)


def _refactor_at(ctx, at, fac, max_steps, pool):
    """The factors that a step of context ``ctx`` computed at the iterate ``at = (u, g)``,
    computed again (the same programs on the same inputs: the same bits)."""
    s = nw.example_state(ctx[1], ctx[3], max_steps=max_steps)
    s = s._replace(u=jnp.asarray(at[0]), g=jnp.asarray(at[1]))
    return _refactor(ctx, s, fac, pool)[1]


@functools.cache
def _side_pool() -> ThreadPoolExecutor:
    """The thread that runs one sweep of a two-ended factorization (one for the process)."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="jaxvisco-factor")


# n b^3 above which a thread run factors two-ended on two cores: a factorization of about
# 0.2 s here (12.7 n b^3 flops at 12-16 GFLOP/s), where the second core saves more than the
# extra programs cost (measured: at 9 x 201, b = 44, the main job steps 0.15 s slower with
# it; at 22 x 1000 each factorization is 0.5 s faster)
TWO_ENDED_WORK = 2e8


def factor_method(method: str | None, n: int = 0, b: int = 0) -> str:
    """The thread step's factorization for (n, b) unknowns: ``method`` if given, else
    ``"two-ended"`` on a CPU with two or more cores for this process when the band is large
    enough to pay (``n b^3 >= TWO_ENDED_WORK``), else
    :func:`jaxvisco.solver._banded.default_method`."""
    if method is not None:
        return bd._check_method(method)
    if jax.default_backend() == "cpu" and n * b**3 >= TWO_ENDED_WORK:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
            os.cpu_count() or 1)
        if cores >= 2:
            return "two-ended"
    return bd.default_method()


def _compile_side_by_side(ctx, fac, fresh, guess, max_steps, parallel) -> None:
    """Compile the step's programs before the first step, side by side (the factorization, or
    with ``parallel`` the Jacobian and :func:`jaxvisco.solver._banded.factor_parallel`'s pieces;
    the start; the iteration): XLA compiles
    without holding Python's lock, so the assembly (the largest program) compiles on one core
    while the start and the iteration are traced and compiled on the other. Each is traced
    here in turn, largest first (tracing needs the lock), and compiled in a thread. A
    program already compiled (in this process or JAX's persistent cache) costs a lookup."""
    s = nw.example_state(ctx[1], ctx[3], max_steps=max_steps)
    if parallel:
        # the Jacobian's shapes from the unknowns' (tracing the assembly for them costs 0.5 s)
        (n, b), m = np.shape(ctx[1]), np.shape(ctx[3])[0]
        J = bd.jacobian_spec(n, b, m, periodic=ctx[9], dtype=np.asarray(ctx[1]).dtype)
        jobs = [(_jacobian_program, (ctx, s)), *bd.parallel_programs(J, fac)]
    else:
        jobs = [(_refactor_program, ((ctx, s), fac))]
    jobs += [(_start_program, (ctx, guess, fresh)), (_iterate_program, (ctx, s, fac))]
    with ThreadPoolExecutor(max_workers=2) as pool:
        done = [pool.submit(f.lower(*a).compile) for f, a in jobs]
        for d in done:
            d.result()


ERROR_SCALES = ("state", "deviation")


class Stepper(eqx.Module, strict=True):
    """The driver's state after an accepted step: what a resumed run needs to repeat the
    uninterrupted one step for step. ``times``/``states`` are the last (up to three)
    accepted times and states (the predictor's and the interpolant's nodes), ``g`` the
    last global unknowns, ``dt_prev`` the last step, ``dt_next`` the step the run takes
    next (before the clip to ``t_end``), ``first`` whether no step has been taken;
    ``reference`` and ``deviation`` the error scale's reference state and the largest
    deviation from it so far, per state column (``error_scale="deviation"``, else None);
    ``fac_coef`` the ``a0/dt`` of the held Jacobian factors (NaN: none usable) and
    ``fac_at`` the step context and iterate they were computed at (a dict of arrays, or
    None), from which a resumed run computes the same factors again."""

    times: np.ndarray
    states: np.ndarray
    g: np.ndarray
    dt_prev: float
    dt_next: float
    first: bool
    reference: np.ndarray | None
    deviation: np.ndarray | None
    fac_coef: float
    fac_at: dict | None

    FIELDS = ("times", "states", "g", "dt_prev", "dt_next", "first", "reference",
              "deviation", "fac_coef")
    AT = ("u", "u_prev", "g", "t", "dt", "dt_prev", "first", "s_u", "s_g")

    def arrays(self, prefix: str = "stepper_") -> dict:
        """The state as named numpy arrays (for ``np.savez``); :meth:`from_arrays` reads
        them back."""
        out = {prefix + k: np.asarray(getattr(self, k)) for k in self.FIELDS
               if getattr(self, k) is not None}
        if self.fac_at is not None:
            out.update({f"{prefix}at_{k}": np.asarray(v) for k, v in self.fac_at.items()})
        return out

    @classmethod
    def from_arrays(cls, data, prefix: str = "stepper_") -> "Stepper | None":
        """The state saved by :meth:`arrays` in ``data`` (a mapping), or None if it holds
        none."""
        if prefix + "times" not in data:
            return None
        get = lambda k: data[prefix + k] if prefix + k in data else None  # noqa: E731
        at = None
        if all(f"{prefix}at_{k}" in data for k in cls.AT):
            at = {k: np.asarray(data[f"{prefix}at_{k}"]) for k in cls.AT}
        return cls(times=np.asarray(get("times"), float), states=np.asarray(get("states")),
                   g=np.asarray(get("g")), dt_prev=float(get("dt_prev")),
                   dt_next=float(get("dt_next")), first=bool(get("first")),
                   reference=get("reference"), deviation=get("deviation"),
                   fac_coef=float(get("fac_coef")), fac_at=at)


def interpolate(times, states, t):
    """The state at ``t`` on the Lagrange polynomial through ``states`` at ``times`` (host
    numpy): through the last three accepted states, BDF2's interpolant (the run's output
    rows) and, beyond the last, its predictor."""
    times = np.asarray(times, float)
    out = 0.0
    for i in range(len(times)):
        c = np.prod([(t - times[m]) / (times[i] - times[m]) for m in range(len(times))
                     if m != i])
        out = out + c * np.asarray(states[i])
    return out


def _predictor(ts, us, t1, w, first):
    """The state at ``t1`` extrapolated from the accepted ``us`` at ``ts``: quadratic through
    the last three (the Newton guess, and the Milne predictor of the error estimate, O(dt^3)
    like BDF2), linear (step ratio ``w``) through the last two, constant on the first step."""
    if len(ts) >= 3:
        return interpolate(ts[-3:], us[-3:], t1)
    return us[-1] if first else us[-1] + w * (us[-1] - us[-2])


def deviation_scale(deviation, atol: float, rtol: float) -> np.ndarray:
    """``atol + rtol D_j`` for each state column ``j``: the error scale of
    ``error_scale="deviation"``, with ``D_j`` the largest ``|u - reference|`` of column ``j``
    over the axial nodes and the accepted states so far."""
    return atol + rtol * np.asarray(deviation)


def _column_deviation(u, reference):
    d = np.abs(np.asarray(u) - reference)
    return d.reshape(-1, d.shape[-1]).max(axis=0) if d.ndim > 1 else d


def integrate(residual, u0, g0, args, *, t0: float, t_end: float, dt0: float,
              dt_min: float | None = None, dt_max: float | None = None,
              periodic: bool = False, events=(), rtol: float | None = None,
              atol: float = 1e-8, shrink: float = 0.5, grow: float = 1.5,
              hold: tuple[float, float] = (0.95, 2.0), newton_safety: float | None = 0.1,
              newton: dict | None = None, max_steps: int = 100_000,
              reuse_factors: bool = False, reuse_change: float | None = None,
              on_step=None, previous=None, error_weight=None,
              factor: str | None = None, error_scale: str = "state",
              reference=None, deviation_floor: float = 0.0, dt_limit=None) -> Run:
    """Integrate from ``t0`` to ``t_end`` (see the module docstring).

    Newton starts each step from the quadratic extrapolation through the last three accepted
    states (linear until there are three).

    Without ``rtol`` the step stays ``dt0`` except after rejections, when it grows back by
    ``grow`` per accepted step. With ``rtol`` the controller's factor
    ``f = clip(0.9 err^(-1/3), 0.2, 2)`` is applied only outside the ``hold`` band
    ``[hold[0], hold[1])``: the step is held unless the change is worth a refactorization
    (growth by at least ``hold[1]``) or the error is close to the tolerance (``f < hold[0]``,
    i.e. ``err > (0.9/hold[0])^3``); a step that fails the error test is retried with ``dt f``
    (at most ``0.9 dt``) on the same factors, a step whose Newton solve fails with ``dt shrink``.

    ``error_scale`` says what the error is measured against. ``"state"``: each unknown's
    local error against ``atol + rtol |u|``. ``"deviation"``: against
    ``atol + rtol D_j`` (:func:`deviation_scale`), ``D_j`` the largest deviation
    ``|u - reference|`` (``reference`` default ``u0``) of state column ``j`` seen so far
    over all rows: the error relative to what has changed since the start, so that a
    perturbation of size eps is followed to ``rtol`` of itself, not of the O(1) state it
    sits on. ``deviation_floor`` is the least ``D_j`` (a thread: the size of its initial
    perturbation, so that the first steps, before anything has moved, are not held to
    ``atol``).

    ``newton`` holds the iteration options of :func:`newton_solve` (a run is not
    differentiated: ``implicit`` and ``throw`` do not apply). With ``rtol`` and
    ``newton_safety``, the Newton tolerance follows the error tolerance unless ``newton``
    sets it: the iteration stops when its step is below ``newton_safety`` times the error
    scale (RMS; ``newton_safety (atol + rtol |u|)`` for ``"state"``), with no separate
    residual test (``ftol = inf``), and the chord iteration
    refactors only when the residual contracts by less than ``contraction = 0.7`` per
    iteration. It is then within ``rho / (1 - rho) newton_safety`` of its limit (``rho`` the
    contraction), at the default 0.1 at most 0.23 of the local error allowed per step and
    usually far less (``rho`` is below 0.1 on most steps): the error control, not Newton,
    sets the accuracy. Fixed steps keep Newton's own tolerances (there is no error estimate
    to tie them to).

    ``reuse_factors`` (with ``newton={"chord": True}``) starts each step's Newton iteration
    from the previous step's Jacobian factors instead of refactoring at the predictor; they
    are refreshed when the BDF coefficient ``a0/dt`` differs by more than ``reuse_change``
    (relative; default 0.2 for fixed steps, 0.7 with ``rtol``, so that a doubled step keeps
    its factors) from the one they were factored at, when chord iteration stops contracting,
    and before a step whose Newton solve failed is retried. One factorization costs as much
    as 40-120 chord iterations at the Fig. 3 grids, so a slower contraction on stale factors
    is the cheaper trade.
    The converged solution meets the same Newton tolerances either way: only the number of
    factorizations (the expensive part at large grids) changes.
    ``on_step(t, u, g, newton_iterations, factorizations, dt_next, stepper)`` is called
    after every accepted step (progress, checkpoints; ``dt_next`` is the step the run takes
    next, before the clip to ``t_end``; ``stepper`` the :class:`Stepper` after it).
    ``error_weight`` (broadcastable to ``u``) weights the unknowns in the error estimate's
    mean: 0 leaves out algebraic unknowns of a higher-index system, on which the Milne
    estimate is not O(dt^3).
    ``factor`` picks the Jacobian's factorization (:data:`jaxvisco.solver._banded.METHODS`; default
    :func:`factor_method`: on a CPU with two cores and a large band the two-ended block LU,
    whose top and bottom sweeps run side by side).
    ``dt_limit(t) -> float`` (or None), if given, bounds each step from the accepted states
    so far (a thinning thread: a number of steps per decade of h_min).
    ``previous`` (a :class:`Stepper`, as ``on_step`` received it) resumes a run mid-way from
    its last state (``u0``, ``g0`` and ``t0`` are then taken from it): the same predictor,
    error scale, step and Jacobian factors as the uninterrupted run had, so that it repeats
    that run step for step.
    """
    if not (t_end > t0 and dt0 > 0):
        raise ValueError("need t_end > t0 and dt0 > 0")
    if not 0 < hold[0] <= 1 <= hold[1]:
        raise ValueError(f"hold must be (lo, hi) with 0 < lo <= 1 <= hi, got {hold}")
    if newton_safety is not None and not newton_safety > 0:
        raise ValueError(f"newton_safety must be positive (or None), got {newton_safety}")
    if reuse_change is not None and not reuse_change >= 0:
        raise ValueError(f"reuse_change must be >= 0, got {reuse_change}")
    if error_scale not in ERROR_SCALES:
        raise ValueError(f"error_scale must be one of {ERROR_SCALES}, got {error_scale!r}")
    if previous is not None and not isinstance(previous, Stepper):
        raise TypeError(f"previous must be a Stepper (from on_step), got {type(previous)}")
    weight = None  # error_weight broadcast to u and normalised to sum 1
    if error_weight is not None:
        w = np.broadcast_to(np.asarray(error_weight, float), np.shape(u0))
        if not (np.all(np.isfinite(w)) and np.all(w >= 0) and np.any(w > 0)):
            raise ValueError("error_weight must be finite, >= 0 and positive somewhere")
        weight = w / w.sum()
    dt_min = dt0 * 1e-6 if dt_min is None else dt_min
    dt_max = (t_end - t0) if dt_max is None else dt_max
    newton_kw = dict(newton or {})
    weighted_newton = False  # Newton's step test per unknown on the deviation scale
    if rtol is not None and newton_safety is not None:
        weighted_newton = error_scale == "deviation" and not {"rtol", "atol"} & set(newton_kw)
        newton_kw = {"rtol": newton_safety * rtol, "atol": newton_safety * atol,
                     "ftol": float("inf"), "contraction": 0.7, **newton_kw}
    if reuse_change is None:
        reuse_change = 0.2 if rtol is None else 0.7
    options = tuple(sorted(newton_kw.items()))
    # unknown options fail here, before compiling
    max_iterations = nw.iteration_options(newton_kw)["max_steps"]
    compiled = []
    method = factor_method(factor, *np.shape(u0))
    pool = _side_pool() if method == "two-ended" else None
    f64 = lambda x: jnp.asarray(x, jnp.float64)  # noqa: E731

    def context(u, up, g, t, dt, dtp, first, tol_u):
        # times as arrays: Python floats would be static under filter_jit (one compile per dt)
        return (residual, u, up, g, f64(t), f64(dt), f64(dtp), jnp.asarray(first), args,
                periodic, options, tol_u)

    def step(ctx, fac, fresh, guess):
        if not compiled:
            _compile_side_by_side(ctx, fac, fresh, guess, max_iterations, pool is not None)
            compiled.append(True)
        return _host_step(ctx, fac, fresh, guess, max_iterations, pool)

    fac = bd.placeholder(*np.shape(u0), np.shape(g0)[0], periodic=periodic,
                         dtype=jnp.asarray(u0).dtype, method=method)
    fac_coef, fac_at = None, None  # a0/dt of the held factors (None: nothing usable held)
    deviation = ref = None
    if previous is None:
        ts, us, gs = [t0], [np.asarray(u0)], [np.asarray(g0)]
        dt, dt_prev, first = dt0, dt0, True
        if error_scale == "deviation":
            ref = np.asarray(u0 if reference is None else reference)
            deviation = np.maximum(_column_deviation(u0, ref), deviation_floor)
    else:
        ts, us = [float(x) for x in previous.times], list(np.asarray(previous.states))
        gs = [np.asarray(previous.g)] * len(ts)
        t0, dt, dt_prev, first = ts[-1], previous.dt_next, previous.dt_prev, previous.first
        if not t_end > t0:
            raise ValueError(f"the saved state is at t = {t0:.6g}: t_end = {t_end} is not later")
        if error_scale == "deviation":
            if previous.reference is None or previous.deviation is None:
                raise ValueError("previous holds no deviation scale (it is of a run with "
                                 "error_scale='state')")
            ref, deviation = np.asarray(previous.reference), np.asarray(previous.deviation)
        if np.isfinite(previous.fac_coef) and previous.fac_at is not None:
            a = previous.fac_at
            fac_ctx = context(jnp.asarray(a["u"]), jnp.asarray(a["u_prev"]),
                              jnp.asarray(a["g"]), a["t"], a["dt"], a["dt_prev"],
                              bool(a["first"]), None)
            fac = _refactor_at(fac_ctx, (a["s_u"], a["s_g"]), fac, max_iterations, pool)
            fac_coef, fac_at = previous.fac_coef, dict(a)
    n_hist = len(ts)  # the entries before this run's first step (kept out of its Run)
    its, dts, nfs = [0] * n_hist, [0.0] * n_hist, [0] * n_hist
    # strongly typed (through numpy): a weakly typed u0 (``jnp.full(shape, 1.0)``) would give
    # the step's programs a signature the later steps do not share (one more compile each)
    u, g = jnp.asarray(us[-1]), jnp.asarray(gs[-1])
    u_prev = jnp.asarray(us[-2]) if len(us) >= 2 else u
    rejected, status, message, event = 0, RunStatus.COMPLETED, f"reached t_end = {t_end}", -1

    def stepper():
        return Stepper(times=np.array(ts[-3:]), states=np.stack(us[-3:]), g=gs[-1],
                       dt_prev=float(dt_prev), dt_next=float(dt), first=first,
                       reference=ref, deviation=deviation,
                       fac_coef=np.nan if fac_coef is None else float(fac_coef),
                       fac_at=fac_at)

    start = time.perf_counter()
    for _ in range(max_steps):
        if t0 >= t_end - 1e-12 * max(1.0, abs(t_end)):
            break
        t = t0
        dt = min(dt, t_end - t, dt_max)
        if dt_limit is not None:
            bound = dt_limit(t)
            if bound is not None and bound < dt:
                dt = max(bound, dt_min)
        a0 = float(bdf2_coefficients(dt, dt_prev, first, xp=np)[0])
        fresh = not (reuse_factors and fac_coef is not None
                     and abs(a0 / dt - fac_coef) <= reuse_change * fac_coef)
        pred = _predictor(ts, us, t + dt, dt / dt_prev, first)
        scale = None
        if deviation is not None and rtol is not None:
            scale = np.broadcast_to(deviation_scale(deviation, atol, rtol), np.shape(u))
        # Newton to a fraction of the largest column's scale: its error then stays below
        # the error test's on that column, where the perturbation lives (per column, the
        # chord iteration would chase columns that barely move: 30% more factorizations
        # in the main job)
        tol_u = jnp.asarray(newton_safety * float(np.max(scale))) if weighted_newton else None
        # ``first`` traced too: one compiled step serves the BDF1 start and the BDF2 steps
        ctx = context(u, u_prev, g, t, dt, dt_prev, first, tol_u)
        sol, at = step(ctx, fac, jnp.asarray(fresh), pred)
        # ``fac`` was donated: hold the returned factors; they belong to this step's a0/dt
        # when the step factored (at the start or inside Newton)
        fac = sol.factors
        # host-side checks in numpy: eager jnp would compile each operation on its own
        u_new = np.asarray(sol.u)
        converged = int(sol.result) == SUCCESS and bool(np.all(np.isfinite(u_new)))
        if converged and at is not None:
            fac_coef = a0 / dt
            fac_at = {"u": np.asarray(u), "u_prev": np.asarray(u_prev), "g": np.asarray(g),
                      "t": t, "dt": dt, "dt_prev": dt_prev, "first": first,
                      "s_u": np.asarray(at[0]), "s_g": np.asarray(at[1])}
        if not converged and not fresh:
            fac_coef = None  # retry the same step with a fresh Jacobian before shrinking
            continue
        err, ok = 0.0, converged
        if ok and rtol is not None and len(ts) >= 3:
            # Milne device: for constant steps the BDF2 local error is
            # (2/9) / (1 + 2/9) = 2/11 of the corrector-predictor difference.
            if scale is None:
                scale = atol + rtol * np.abs(u_new)
            e2 = (2 / 11 * (u_new - pred) / scale) ** 2
            err = float(np.sqrt(np.mean(e2) if weight is None else np.sum(weight * e2)))
            ok = err <= 1.0
        if not ok:
            rejected += 1
            if converged:  # error test failed: the factors stay usable
                factor = _controller(err, 0.9)
            else:
                fac_coef, factor = None, shrink
            dt *= factor
            if dt < dt_min:
                status = RunStatus.FAILED
                message = (f"step rejected at t = {t:.6g} with dt = {dt / factor:.3g} < dt_min "
                           f"after Newton failure or error test; last good state kept")
                break
            continue
        u_prev, u, g = u, sol.u, sol.g
        t0, dt_prev, first = t + dt, dt, False
        if deviation is not None:
            deviation = np.maximum(deviation, _column_deviation(u_new, ref))
        ts.append(t0)
        us.append(u_new)
        gs.append(np.asarray(g))
        its.append(int(sol.iterations))
        nfs.append(int(sol.factorizations))
        dts.append(dt)
        if rtol is not None:
            factor = _controller(err, 2.0)
            if not hold[0] <= factor < hold[1]:
                dt *= factor
        else:
            dt = min(dt * grow, dt0)
        if on_step is not None:
            on_step(t0, u, g, int(sol.iterations), int(sol.factorizations), dt, stepper())
        hit = [i for i, ev in enumerate(events) if bool(ev(t0, u, g))]
        if hit:
            status, message, event = RunStatus.EVENT, f"event {hit[0]} at t = {t0:.6g}", hit[0]
            break
    else:
        status, message = RunStatus.FAILED, f"max_steps = {max_steps} reached at t = {t0:.6g}"
    k = n_hist - 1  # the run's own entries, from its start state on
    return Run(t=np.array(ts[k:]), u=np.stack(us[k:]), g=np.stack(gs[k:]),
               newton_iterations=np.array(its[k:]), factorizations=np.array(nfs[k:]),
               dt=np.array(dts[k:]), rejected=rejected, status=status, event=event,
               message=message, wall_time=time.perf_counter() - start)


def integrate_fixed(residual, u0, g0, args, *, t0, dt, n_steps: int, periodic: bool = False,
                    newton: dict | None = None, hold_failed: bool = False):
    """``n_steps`` BDF2 steps of size ``dt`` in ``lax.scan``, ``jax.checkpoint`` per step.

    Returns ``(ts, us, gs, results)``; differentiable with respect to ``u0``, ``g0`` and
    ``args``. Check ``results`` (Newton result codes): a failed step is not retried here.

    ``hold_failed``: after the first failed step the run stays at its last good state (its
    time, state and the failure's code repeat to the end) instead of stepping on from the
    failed iterate. Each held step solves the last good step again from its own solution
    (one Newton iteration), so that under ``jax.vmap``, where every member's Newton loop runs
    as long as the slowest member's, a failed member does not spend the batch's iterations.
    """
    newton_kw = dict(newton or {})
    if not hold_failed:
        @jax.checkpoint
        def body(carry, k):
            u, u_prev, g, t = carry
            first = k == 0
            sol, _ = _step(residual, u, u_prev, g, t, dt, dt, first, args, periodic, newton_kw)
            return (sol.u, u, sol.g, t + dt), (t + dt, sol.u, sol.g, sol.result)

        init = (u0, u0, g0, jnp.asarray(t0, jnp.float64))
        _, (ts, us, gs, res) = jax.lax.scan(body, init, jnp.arange(n_steps))
        return ts, us, gs, res

    @jax.checkpoint
    def held_body(carry, k):
        # (u, u_prev, u_prev2): the last good state and the two before it; k_good the
        # number of good steps; code the first failure's (SUCCESS while alive)
        u, u_prev, u_prev2, g, g_prev, t, k_good, code = carry
        alive = code == SUCCESS
        pick = lambda live, held: jnp.where(alive, live, held)  # noqa: E731
        held_first = k_good <= 1
        guess = jnp.where(k == 0, u, u + (u - u_prev))
        sol, _ = _step(residual, pick(u, u_prev), pick(u_prev, u_prev2), pick(g, g_prev),
                       pick(t, t - dt), dt, dt, pick(k == 0, held_first), args, periodic,
                       newton_kw, guess=pick(guess, u))
        ok = alive & (sol.result == SUCCESS)
        new = (jnp.where(ok, sol.u, u), jnp.where(ok, u, u_prev), jnp.where(ok, u_prev, u_prev2),
               jnp.where(ok, sol.g, g), jnp.where(ok, g, g_prev), jnp.where(ok, t + dt, t),
               k_good + ok, jnp.where(alive, sol.result, code).astype(jnp.int32))
        return new, (new[5], new[0], new[3], new[7])

    t_start = jnp.asarray(t0, jnp.float64)
    init = (u0, u0, u0, g0, g0, t_start, jnp.asarray(0, jnp.int32),
            jnp.asarray(SUCCESS, jnp.int32))
    _, (ts, us, gs, res) = jax.lax.scan(held_body, init, jnp.arange(n_steps))
    return ts, us, gs, res
