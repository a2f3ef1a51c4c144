"""Newton's method on block-banded residuals, differentiable by the implicit function theorem.

``newton_solve(fn, u0, g0, args)`` solves ``fn(u, g, args) = (0, 0)`` where ``fn`` has the
column structure of :mod:`jaxvisco.solver._banded`. Each iteration solves ``J delta = -F`` with the
block LU of the structured Jacobian, then takes the largest step ``alpha`` in ``1, 1/2, ...``
that reduces ``|F|`` (backtracking damping, up to ``max_halvings``).

- ``chord=False``: full Newton, refactor every iteration (quadratic convergence).
- ``chord=True``: modified Newton that keeps the factors while the residual contracts,
  ``|F_k| / |F_{k-1}| < contraction``, and refactors otherwise (linear convergence, far fewer
  factorizations). Factors may also be passed in (``factors=``) to reuse them across calls.

Convergence: ``|delta| <= atol + rtol |u|`` (RMS norms over all unknowns) and
``|F| <= ftol``. The result is a code (``RESULTS``), never an exception inside jit;
``throw=True`` raises a clear error outside jit.

Derivatives: the returned solution is ``u* - J^{-1} F(u*, args)`` with ``u*`` and the factors
of ``J`` held constant. Its value is ``u*`` to round-off and its derivative with respect to
``args`` is ``-J^{-1} dF/dargs``: the implicit function theorem; in reverse mode JAX
transposes the block solve, i.e. a transpose solve with the same factors. ``J`` is factored
afresh at the solution for this (one factorization more than ``factorizations`` counts).
Newton's iterations are never differentiated.
"""

import inspect
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .._status import NewtonResult
from . import _banded as bd

# integer codes for use inside jit; NewtonResult(code) names them outside
SUCCESS, MAX_STEPS, DIVERGED, LINESEARCH = (int(r) for r in NewtonResult)
RESULTS = {int(r): r.message for r in NewtonResult}


class NewtonSolution(eqx.Module, strict=True):
    """``u``, ``g``; ``result`` (a :class:`NewtonResult` code); ``iterations``;
    ``factorizations``; the RMS residual after each iteration in ``history`` (NaN past the
    last); ``factors`` of the last Jacobian (for reuse)."""

    u: Array
    g: Array
    result: Array
    iterations: Array
    factorizations: Array
    history: Array
    factors: bd.Factorization


def _rms(a, b):
    n = a.size + b.size
    return jnp.sqrt((jnp.sum(a**2) + jnp.sum(b**2)) / n)


def _jacobian_at(fn, u, g, args, periodic, jacobian=None):
    if jacobian is not None:
        return jacobian(u, g, args)
    return bd.assemble(fn, u, g, args, periodic=periodic)


def _factor_at(fn, u, g, args, periodic, jacobian=None):
    return bd.factor(_jacobian_at(fn, u, g, args, periodic, jacobian))


class _State(NamedTuple):
    """The iteration's carry: ``k`` iterations done, the iterate ``(u, g)``, its residual
    ``R`` and RMS ``fnorm``, ``nfac`` factorizations, ``done``, the result ``code``, the
    residual ``hist``ory and ``need`` (factor at ``(u, g)`` before the next iteration)."""

    k: Array
    u: Array
    g: Array
    R: tuple
    fnorm: Array
    nfac: Array
    done: Array
    code: Array
    hist: Array
    need: Array


# strongly typed counters: a weakly typed carry would make while_loop trace the body twice
# (the body's int32 outputs differ from a weak init), and the body holds the assembly
_i32 = lambda v: jnp.asarray(v, jnp.int32)  # noqa: E731


def _start(fn, u0, g0, args, max_steps, nfac, need) -> _State:
    F0 = fn(u0, g0, args)
    return _State(_i32(0), u0, g0, F0, jnp.asarray(_rms(*F0), u0.dtype), _i32(nfac),
                  jnp.asarray(False), _i32(MAX_STEPS),
                  jnp.full((max_steps,), jnp.nan, u0.dtype), jnp.asarray(need, bool))


def _running(s: _State, max_steps):
    return (s.k < max_steps) & ~s.done


def _step_small(dx, dy, u, g, alpha, rtol, atol, tol_u):
    """Newton's step test: ``|alpha delta| <= atol + rtol |(u, g)|`` (RMS norms), or with
    ``tol_u`` (broadcastable to ``u``: a tolerance per unknown, or one for all) the weighted RMS
    ``|alpha delta / tol| <= 1``, the global unknowns weighted by ``atol + rtol |g|``."""
    if tol_u is None:
        return alpha * _rms(dx, dy) <= atol + rtol * _rms(u, g)
    n = dx.size + dy.size
    w2 = jnp.sum((dx / tol_u) ** 2) + jnp.sum((dy / (atol + rtol * jnp.abs(g))) ** 2)
    return alpha * jnp.sqrt(w2 / n) <= 1.0


def _iteration(fn, s: _State, fac, args, rtol, atol, ftol, chord, contraction,
               max_halvings, tol_u=None) -> _State:
    """One Newton (or chord) iteration on the factors ``fac``, with backtracking
    (``tol_u``: see :func:`_step_small`)."""
    u, g, R, fnorm = s.u, s.g, s.R, s.fnorm
    dx, dy = bd.solve(fac, -R[0], -R[1])
    finite = jnp.all(jnp.isfinite(dx)) & jnp.all(jnp.isfinite(dy))

    def trial(alpha):
        un, gn = u + alpha * dx, g + alpha * dy
        Rn = fn(un, gn, args)
        return un, gn, Rn, _rms(*Rn)

    # ``j`` trials so far: the full step first, then up to max_halvings halvings. The first
    # trial runs inside the loop too, so that the residual appears once in the loop rather
    # than twice (less for XLA to compile)
    def ls_cond(c):
        j, alpha, _, _, _, fn_new = c
        shorter = ~(fn_new < (1 - 1e-4 * alpha) * fnorm) & ~(fnorm == 0)
        return (j == 0) | ((j <= max_halvings) & shorter)

    def ls_body(c):
        j, alpha, _, _, _, _ = c
        alpha = alpha / 2  # the first trial halves the initial 2: the full step
        return (j + 1, alpha) + trial(alpha)

    no_trial = (_i32(0), jnp.asarray(2.0, u.dtype), u, g, R, fnorm)
    _, alpha, un, gn, Rn, fnew = jax.lax.while_loop(ls_cond, ls_body, no_trial)
    reduced = (fnew < (1 - 1e-4 * alpha) * fnorm) | (fnorm == 0)
    # a full step that does not reduce |F| is still taken when it is tiny (round-off)
    small = _step_small(dx, dy, u, g, alpha, rtol, atol, tol_u)
    ok = finite & jnp.isfinite(fnew)
    accept = ok & (reduced | small)
    u1 = jnp.where(accept, un, u)
    g1 = jnp.where(accept, gn, g)
    R1 = jax.tree_util.tree_map(lambda a, b: jnp.where(accept, a, b), Rn, R)
    f1 = jnp.where(accept, fnew, fnorm)
    converged = accept & small & (f1 <= ftol)
    failed = ~ok | (~accept & ~small)
    code1 = jnp.where(converged, SUCCESS, jnp.where(~ok, DIVERGED,
                                                    jnp.where(failed, LINESEARCH, s.code)))
    refactor = ~converged & ~failed & ((not chord) | (f1 > contraction * fnorm))
    return _State(s.k + 1, u1, g1, R1, f1, s.nfac, converged | failed, code1,
                  s.hist.at[s.k].set(f1), refactor)


def _iterate(fn, u0, g0, args, periodic, rtol, atol, ftol, max_steps, chord, contraction,
             max_halvings, factors, jacobian, fresh):
    have = factors is not None
    fac0 = factors if have else _factor_at(fn, u0, g0, args, periodic, jacobian)
    s0 = _start(fn, u0, g0, args, max_steps, 0 if have else 1,
                jnp.asarray(fresh, bool) & have)

    def body(c):
        s, fac = c
        # the only place the loop factors (a refactorization decided by the last iteration,
        # or a fresh start): one copy of the assembly in the compiled program
        fac = jax.lax.cond(s.need, lambda: _factor_at(fn, s.u, s.g, args, periodic, jacobian),
                           lambda: fac)
        s = s._replace(nfac=s.nfac + s.need.astype(jnp.int32))
        return _iteration(fn, s, fac, args, rtol, atol, ftol, chord, contraction,
                          max_halvings), fac

    s, fac = jax.lax.while_loop(lambda c: _running(c[0], max_steps), body, (s0, fac0))
    return s.u, s.g, s.code, s.k, s.nfac, s.hist, fac


def newton_solve(fn, u0: Array, g0: Array, args=None, *, periodic: bool = False,
                 rtol: float = 1e-10, atol: float = 1e-12, ftol: float = 1e-9,
                 max_steps: int = 30, chord: bool = False, contraction: float = 0.3,
                 max_halvings: int = 8, factors: bd.Factorization | None = None,
                 throw: bool = False, implicit: bool = True,
                 jacobian=None, fresh=False) -> NewtonSolution:
    """Solve ``fn(u, g, args) = 0`` (see the module docstring for the options).

    ``jacobian(u, g, args)``, if given, returns the
    :class:`jaxvisco.solver._banded.BandedJacobian` of
    ``fn`` (for instance by the chain rule, :func:`jaxvisco.solver._local.assemble`) in place of the
    coloured assembly. With ``factors``, ``fresh`` (a bool, may be traced) factors afresh at
    ``u0`` before the first iteration instead of using them.

    ``implicit=False`` skips the implicit-function step (and its extra factorization): the
    solution then carries no derivative with respect to ``args``."""
    frozen_args = jax.lax.stop_gradient(args)
    u_s, g_s, code, k, nfac, hist, fac = _iterate(
        fn, jax.lax.stop_gradient(u0), jax.lax.stop_gradient(g0), frozen_args, periodic,
        rtol, atol, ftol, max_steps, chord, contraction, max_halvings,
        None if factors is None else jax.lax.stop_gradient(factors), jacobian, fresh)
    if throw:
        code = eqx.error_if(code, code != SUCCESS,
                            "Newton's method failed: diverged, stalled or out of iterations "
                            "(see jaxvisco.solver._newton.RESULTS for the result code)")
    if implicit:
        u, g = _implicit_step(fn, u_s, g_s, args, periodic, jacobian)
    else:
        u, g = u_s, g_s
    return NewtonSolution(u=u, g=g, result=code, iterations=k, factorizations=nfac,
                          history=hist, factors=fac)


def _implicit_step(fn, u_s, g_s, args, periodic, jacobian=None):
    """``x* - J^{-1} F(x*, args)`` with x* and J constant: value x*, derivative by the IFT."""
    # Fresh factors at the solution: the iteration's last factors belong to an earlier
    # iterate (and are stale in chord mode), which would make the derivative inexact.
    u_s, g_s = jax.lax.stop_gradient((u_s, g_s))
    fac = jax.lax.stop_gradient(_factor_at(fn, u_s, g_s, args, periodic, jacobian))
    R = fn(u_s, g_s, args)
    # The solve is linear in R with constant factors: forward mode differentiates it
    # directly, reverse mode transposes the same triangular solves on the same factors.
    du, dg = bd.solve(fac, R[0], R[1])
    return u_s - du, g_s - dg


# ---- the same iteration in three compiled pieces, driven from the host

_ITERATION = ("rtol", "atol", "ftol", "max_steps", "chord", "contraction", "max_halvings")


def iteration_options(newton_kw: dict) -> dict:
    """:func:`newton_solve`'s iteration options with its defaults, updated by ``newton_kw``
    (``throw`` and ``implicit`` do not apply to :func:`host_solve`)."""
    sig = inspect.signature(newton_solve).parameters
    unknown = set(newton_kw) - set(_ITERATION) - {"throw", "implicit"}
    if unknown:
        raise TypeError(f"unknown Newton options {sorted(unknown)}")
    return {k: newton_kw.get(k, sig[k].default) for k in _ITERATION}


def host_start(fn, u0: Array, g0: Array, args, *, max_steps: int, fresh) -> _State:
    """The state before the first iteration at ``(u0, g0)``; ``fresh`` asks for a
    factorization there first."""
    return _start(fn, u0, g0, args, max_steps, 0, fresh)


def host_refactor(fn, s: _State, args, *, periodic: bool = False, jacobian=None):
    """``(s, factors)`` with the Jacobian factored at the state's iterate."""
    return host_counted(s), _factor_at(fn, s.u, s.g, args, periodic, jacobian)


def host_jacobian(fn, s: _State, args, *, periodic: bool = False, jacobian=None):
    """The banded Jacobian at the state's iterate, for a factorization outside the program
    (:func:`jaxvisco.solver._banded.factor_parallel`); :func:`host_counted` then counts it."""
    return _jacobian_at(fn, s.u, s.g, args, periodic, jacobian)


def host_counted(s: _State) -> _State:
    """``s`` after a factorization at its iterate."""
    return s._replace(nfac=s.nfac + 1, need=jnp.asarray(False))


def host_iterate(fn, s: _State, fac, args, *, rtol, atol, ftol, max_steps, chord,
                 contraction, max_halvings, tol_u=None) -> _State:
    """Iterations on the factors ``fac`` until convergence, failure, ``max_steps`` or a
    requested refactorization (``need``); ``tol_u`` (broadcastable to ``u``, may be
    traced) replaces the step test's ``atol + rtol |u|`` by a tolerance per unknown (or one
    for all)."""
    return jax.lax.while_loop(
        lambda s: _running(s, max_steps) & ~s.need,
        lambda s: _iteration(fn, s, fac, args, rtol, atol, ftol, chord, contraction,
                             max_halvings, tol_u), s)


def host_solve(start, refactor, iterate, factors, *, max_steps: int) -> NewtonSolution:
    """:func:`newton_solve`'s iteration (same iterates, same codes) from three compiled
    pieces: ``start() -> s`` (:func:`host_start`), ``refactor(s, fac) -> (s, fac)``
    (:func:`host_refactor`) and ``iterate(s, fac) -> s`` (:func:`host_iterate`), with the
    decision to refactor taken here. Compiled apart, the assembly and the iteration compile
    side by side (:mod:`jaxvisco.solver._bdf`); the price is one host round trip per call. Not
    differentiable (no implicit-function step)."""
    s, fac = start(), factors
    while True:
        need, done, k = jax.device_get((s.need, s.done, s.k))
        if done or k >= max_steps:
            break
        if need:
            s, fac = refactor(s, fac)
        s = iterate(s, fac)
    return NewtonSolution(u=s.u, g=s.g, result=s.code, iterations=s.k, factorizations=s.nfac,
                          history=s.hist, factors=fac)


def example_state(u: Array, g: Array, *, max_steps: int) -> _State:
    """A :class:`_State` of zeros shaped like the iteration's at ``(u, g)``: an argument for
    compiling the pieces ahead of their first call."""
    dtype = np.asarray(u).dtype
    z = lambda shape, dt=dtype: np.zeros(shape, dt)  # noqa: E731
    return _State(z((), np.int32), z(np.shape(u)), z(np.shape(g)),
                  (z(np.shape(u)), z(np.shape(g))), z(()), z((), np.int32), z((), bool),
                  z((), np.int32), z((max_steps,)), z((), bool))
