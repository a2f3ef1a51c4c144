"""The run driver shared by the thread methods (method I, :mod:`jaxvisco._eulerian`, and the
mixed method II, :mod:`jaxvisco._mixed`): history, snapshots, checkpoints and resume, the
stopping events (breakup, steady state, method-specific ones) and the run statuses. A method
supplies its residual, its initial state and a diagnostics function; nothing here knows the
unknowns of a method.

Contract of a method's ``diagnostics(u, args) -> dict``: floats for at least ``h_min`` and
``max_speed`` and for every history column the method names; ``describe(u, history) -> str``
says what the last good state looked like when a run fails; ``events`` are
``(predicate(history) -> bool, status, message(t) -> str)`` checked after every step.
"""

import os
import time

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from . import _bdf
from ._status import RunStatus

HISTORY = ("t", "h_min", "h_neck", "h_bulge", "volume", "kinetic", "elastic", "surface",
           "viscous_dissipation", "polymer_dissipation", "max_speed", "newton_iterations",
           "factorizations", "dt")


class SceneResidual(eqx.Module, strict=True):
    """A method's residual ``build(scene)(u_dot, u, g, t, args)`` as a hashable callable,
    equal for scenes of equal structure (eps set to 0, see
    :func:`jaxvisco._axisym.scene_structure`): JAX's compile cache then serves every run of
    that structure, whatever the parameter values and eps."""

    scene: eqx.Module = eqx.field(static=True)
    build: object = eqx.field(static=True)

    def __init__(self, scene, build):
        self.scene = scene.structure()
        self.build = build

    def __call__(self, u_dot, u, g, t, args):
        return self.build(self.scene)(u_dot, u, g, t, args)


class Collapse(eqx.Module, strict=True):
    """A run: ``history`` (dict of arrays, keys ``columns``), ``snapshots`` (times and states
    ``u``), ``status`` (a :class:`RunStatus`: ``STEADY``, ``BREAKUP``, ``COMPLETED``,
    ``SINGULAR_MAP`` or ``FAILED``), ``message``, ``wall_time``, the ``scene`` and the final
    state ``u`` (named fields: :meth:`state`)."""

    history: dict
    snapshot_times: np.ndarray
    snapshots: np.ndarray
    status: RunStatus
    message: str
    wall_time: float
    scene: eqx.Module
    u: np.ndarray
    rejected: int
    columns: tuple = ()

    def state(self, k: int | None = None):
        """The final state, or snapshot ``k``, with named fields (the scene's ``state``)."""
        return self.scene.state(self.u if k is None else self.snapshots[k])


def drive(residual, u_init, args, *, diagnostics, describe, block: int, columns=HISTORY,
          dt: float, t_end: float, dt_min=None, dt_max=None, rtol=None, atol=1e-6,
          h_break: float = 0.02, steady_speed: float = 1e-6, snapshot_every: int = 50,
          newton=None, reuse_factors: bool = True, checkpoint=None,
          checkpoint_every: float = 120.0, resume=None, progress=None, events=(),
          scene=None) -> Collapse:
    """Integrate ``residual`` from ``u_init`` with :func:`jaxvisco._bdf.integrate` and keep
    everything a user needs of the run (see :func:`jaxvisco.collapse` for the options)."""
    hist = {k: [] for k in columns}
    previous, t0 = None, 0.0
    nx = np.shape(u_init)[0]
    if resume is not None:
        ck = np.load(resume)
        if tuple(ck["u"].shape) != (nx, block):
            raise ValueError(f"checkpoint {resume} is for another grid or scene "
                             f"(state {ck['u'].shape}, expected {(nx, block)})")
        u_init = jnp.asarray(ck["u"])
        t0 = float(ck["t"])
        previous = (ck["u_prev"], float(ck["dt_prev"])) if float(ck["dt_prev"]) > 0 else None
        for k in columns:
            # checkpoints from before a history column existed: NaN for that column
            hist[k] = list(ck["history_" + k]) if "history_" + k in ck else \
                [float("nan")] * len(ck["history_t"])
        snaps_t, snaps = list(ck["snapshot_times"]), list(ck["snapshots"])
    else:
        snaps_t, snaps = [t0], [np.asarray(u_init)]
    state = {"t": t0, "u": np.asarray(u_init), "u_prev": None if previous is None else
             np.asarray(previous[0]), "dt_prev": 0.0 if previous is None else previous[1],
             "steps": 0, "saved": time.perf_counter()}

    def record(t, u, it, nf, dtv):
        dg = {k: float(v) for k, v in diagnostics(u, args).items()}
        extra = {"t": t, "newton_iterations": it, "factorizations": nf, "dt": dtv}
        for k in columns:
            hist[k].append(extra.get(k, dg.get(k)))
        return dg

    def save():
        if checkpoint is None:
            return
        extra = {"history_" + k: np.asarray(v, float) for k, v in hist.items()}
        up = state["u_prev"] if state["u_prev"] is not None else state["u"]
        tmp = str(checkpoint) + ".tmp.npz"
        np.savez(tmp, t=state["t"], u=state["u"], u_prev=up, dt_prev=state["dt_prev"],
                 snapshot_times=np.asarray(snaps_t), snapshots=np.stack(snaps), **extra)
        os.replace(tmp, checkpoint)
        state["saved"] = time.perf_counter()

    if resume is None:
        record(t0, u_init, 0, 0, 0.0)

    def on_step(t, u, g, it, nf):
        t = float(t)
        state["u_prev"], state["u"] = state["u"], np.asarray(u)
        state["dt_prev"], state["t"] = t - state["t"], t
        state["steps"] += 1
        dg = record(t, u, it, nf, state["dt_prev"])
        if state["steps"] % snapshot_every == 0:
            snaps_t.append(t)
            snaps.append(np.asarray(u))
        if progress is not None:
            progress(t, dg["h_min"], state["dt_prev"], it, dg["max_speed"])
        if checkpoint is not None and time.perf_counter() - state["saved"] > checkpoint_every:
            save()

    stops = [(lambda H: H["h_min"][-1] < h_break, RunStatus.BREAKUP,
              lambda t: f"h_min < {h_break} at t = {t:.6g}"),
             (lambda H: len(H["max_speed"]) > 10 and H["max_speed"][-1] < steady_speed
              and max(H["max_speed"]) > 100 * steady_speed, RunStatus.STEADY,
              lambda t: f"max speed < {steady_speed} at t = {t:.6g}"), *events]
    predicates = [lambda t, u, g, f=f: bool(f(hist)) for f, _, _ in stops]

    t_start = time.perf_counter()
    # chord Newton inside a step, starting from the last step's factors; no implicit-function
    # step (a run of the driver is not differentiated)
    newton = {"chord": True, "implicit": False, **(newton or {})}
    run = _bdf.integrate(residual, u_init, jnp.zeros((0,)), args, t0=t0, t_end=t_end,
                         dt0=dt, dt_min=dt * 1e-3 if dt_min is None else dt_min,
                         dt_max=dt_max, rtol=rtol, atol=atol, events=predicates,
                         newton=newton, on_step=on_step, reuse_factors=reuse_factors,
                         previous=previous)
    status, message = run.status, run.message
    if status == RunStatus.EVENT:
        _, status, say = stops[run.event]
        message = say(run.t[-1])
    if status == RunStatus.FAILED:
        message = f"{message}; {describe(np.asarray(run.u[-1]), hist)}"
    if snaps_t[-1] != float(run.t[-1]):
        snaps_t.append(float(run.t[-1]))
        snaps.append(np.asarray(run.u[-1]))
    save()
    return Collapse(history={k: np.asarray(v, float) for k, v in hist.items()},
                    snapshot_times=np.asarray(snaps_t), snapshots=np.stack(snaps),
                    status=status, message=message, wall_time=time.perf_counter() - t_start,
                    scene=scene, u=np.asarray(run.u[-1]), rejected=run.rejected,
                    columns=tuple(columns))


def pinch_text(hist) -> tuple[str, float]:
    """The h_min trend of the last few accepted steps: ``(text, rate)``."""
    t, h = np.asarray(hist["t"]), np.asarray(hist["h_min"])
    k = max(0, len(t) - 6)
    rate = (h[-1] - h[k]) / (t[-1] - t[k]) if t[-1] > t[k] else 0.0
    text = f"last good state at t = {t[-1]:.6g}: h_min = {h[-1]:.4g}"
    return text, rate
