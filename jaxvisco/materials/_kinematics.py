"""Kinematics of Section II.C and homogeneous flows integrated with diffrax.

Conventions: ``L_ij = d v_i / d x_j`` is the velocity gradient (the paper's ``(grad v)^T``),
``gammadot = L + L^T`` the rate of deformation. The deformation gradient obeys
``dF/dt = L F`` (eq. F_der). For a homogeneous flow the material derivative of A is an ordinary
time derivative, so the convected derivatives of eq. ucd, eq. lcd and eq. slipderivative read

    upper:  dA/dt - L A - A L^T
    lower:  dA/dt + L^T A + A L
    slip a: dA/dt - L_a A - A L_a^T,   L_a = (1+a)/2 L - (1-a)/2 L^T   (eq. eq:slip)

and a material evolves by ``dA/dt = L_a A + A L_a^T + f(A)/lam``.
"""

from collections.abc import Callable
from typing import TYPE_CHECKING

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._config import ensure_x64
from ._material import AbstractMaterial, MultiMode

if TYPE_CHECKING:  # diffrax is imported where it is used: the thread methods need this
    import diffrax  # module's kinematics, not its ODE solves (0.7 s of import)


def slip_velocity_gradient(L: Float[Array, "3 3"], a) -> Float[Array, "3 3"]:
    """``L_a = (1+a)/2 L - (1-a)/2 L^T``, the polymer's velocity gradient (eq. eq:slip)."""
    return 0.5 * (1.0 + a) * L - 0.5 * (1.0 - a) * L.T


def upper_convected(A, dA_dt, L):
    """Upper-convected derivative ``dA/dt - L A - A L^T`` (eq. ucd)."""
    return dA_dt - L @ A - A @ L.T


def lower_convected(A, dA_dt, L):
    """Lower-convected derivative ``dA/dt + L^T A + A L`` (eq. lcd)."""
    return dA_dt + L.T @ A + A @ L


def slip_convected(A, dA_dt, L, a):
    """Johnson-Segalman derivative ``(1+a)/2 upper + (1-a)/2 lower`` (eq. slipderivative)."""
    La = slip_velocity_gradient(L, a)
    return dA_dt - La @ A - A @ La.T


def conformation_rate(model: AbstractMaterial, A, L):
    """``dA/dt = L_a A + A L_a^T + f(A)/lam`` in a homogeneous flow with gradient ``L``
    (for a :class:`MultiMode`, mode by mode on ``A`` of shape ``(n_modes, 3, 3)``)."""
    if isinstance(model, MultiMode):
        return jnp.stack([conformation_rate(m, A[k], L) for k, m in enumerate(model.modes)])
    La = slip_velocity_gradient(L, model.a)
    return La @ A + A @ La.T + model.relaxation_rate(A)


def rest_state(model) -> Array:
    """``A = I`` (one mode) or ``(n_modes, 3, 3)`` identities."""
    if isinstance(model, MultiMode):
        return jnp.broadcast_to(jnp.eye(3), (model.n_modes, 3, 3))
    return jnp.eye(3)


def shear_gradient(rate) -> Float[Array, "3 3"]:
    """``L`` of simple shear ``v = rate * y e_x``."""
    return jnp.zeros((3, 3)).at[0, 1].set(rate)


def extension_gradient(rate) -> Float[Array, "3 3"]:
    """``L`` of uniaxial extension ``v = rate * (-x/2, -y/2, z)``."""
    return jnp.diag(jnp.array([-0.5, -0.5, 1.0]) * rate)


class FlowSolution(eqx.Module, strict=True):
    """``A(t)`` and ``F(t)`` at the requested times, with diffrax's result code."""

    ts: Array
    A: Array
    F: Array
    result: "diffrax.RESULTS"
    stats: dict


def default_solver():
    """Tsit5, explicit 5(4): the default for homogeneous flows.

    Measured on Giesekus start-up shear at rtol 1e-9 (benchmarks/rheometry.py): Tsit5 needs
    70 steps and about 1 ms, Kvaerno4 (an L-stable ESDIRK) 338 steps and about 40 ms, at the
    same error. Rheometric flows are stiff only when ``lam`` is far below the experiment's
    duration T (the explicit step is bounded by ~3 lam, so ~T/(3 lam) steps); for
    ``T / lam > 1e4`` pass ``solver=diffrax.Kvaerno4()``.
    """
    import diffrax

    return diffrax.Tsit5()


def stiff_solver():
    """Kvaerno4, L-stable ESDIRK 4(3); Kvaerno5 rejected half its steps in our tests."""
    import diffrax

    return diffrax.Kvaerno4()


def solve_flow(
    model: AbstractMaterial,
    velocity_gradient: Callable,
    ts,
    *,
    t0=None,
    A0=None,
    F0=None,
    args=None,
    solver=None,
    rtol: float = 1e-9,
    atol: float = 1e-11,
    dt0: float | None = None,
    max_steps: int = 100_000,
    adjoint=None,
    throw: bool = True,
) -> FlowSolution:
    """Integrate ``dA/dt`` (see :func:`conformation_rate`) and ``dF/dt = L F`` (eq. F_der)
    in the homogeneous flow ``L = velocity_gradient(t, args)`` up to ``ts[-1]``.

    The solve starts at ``t0`` (default ``ts[0]``) from ``A0`` and ``F0`` (default the
    identity). ``solver`` defaults to
    :func:`default_solver`; ``rtol``/``atol`` set the PID step-size controller. Pass
    ``adjoint=diffrax.ForwardMode()`` for forward-mode derivatives (``jax.jacfwd``).
    """
    import diffrax

    ensure_x64()
    ts = jnp.asarray(ts, jnp.float64)
    eye = jnp.eye(3)
    A0 = rest_state(model) if A0 is None else jnp.asarray(A0, jnp.float64)
    F0 = eye if F0 is None else jnp.asarray(F0, jnp.float64)

    def rhs(t, y, args):
        A, F = y
        L = velocity_gradient(t, args)
        return conformation_rate(model, A, L), L @ F

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs),
        default_solver() if solver is None else solver,
        ts[0] if t0 is None else t0,
        ts[-1],
        dt0,
        (A0, F0),
        args=args,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        throw=throw,
    )
    A, F = sol.ys
    return FlowSolution(ts=ts, A=A, F=F, result=sol.result, stats=sol.stats)


def finger_tensor(F):
    """``B = F F^T``."""
    return F @ jnp.swapaxes(F, -1, -2)


