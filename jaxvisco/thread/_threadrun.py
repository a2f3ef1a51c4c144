"""The run driver shared by the thread methods (method I, :mod:`jaxvisco.thread._eulerian`, and the
mixed method II, :mod:`jaxvisco.thread._mixed`): history, snapshots, checkpoints and resume, the
stopping events (breakup, steady state, method-specific ones) and the run statuses. A method
supplies its residual, its initial state and a diagnostics function; nothing here knows the
unknowns of a method.

Contract of a method's ``diagnostics(u, args) -> dict``: floats for at least ``h_min`` and
``max_speed`` and for every history column the method names; ``describe(u, history) -> str``
says what the last good state looked like when a run fails; ``events`` are
``(predicate(history) -> bool, status, message(t) -> str)`` checked after every step.
"""

import dataclasses
import json
import math
import os
import signal
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._status import RunStatus
from .._validate import check
from ..solver import _bdf
from ._defaults import DRIVE

HISTORY = ("t", "h_min", "h_neck", "h_bulge", "volume", "kinetic", "elastic", "surface",
           "viscous_dissipation", "polymer_dissipation", "max_speed", "neck_points",
           "newton_iterations", "factorizations", "dt")
# the history's columns of the time stepping itself, not of a state (absent from ``output``)
SOLVER_COLUMNS = ("newton_iterations", "factorizations", "dt")


def _old_stepper(ck, rtol) -> "_bdf.Stepper | None":
    """The step controller's state from a checkpoint written before it was saved whole (the
    last two states and steps only): no held factors, so the resumed run refactors first."""
    dt_prev = float(ck["dt_prev"])
    if not dt_prev > 0:
        return None
    t = float(ck["t"])
    dt_next = float(ck["dt_next"]) if rtol is not None and "dt_next" in ck else dt_prev
    return _bdf.Stepper(times=np.array([t - dt_prev, t]),
                        states=np.stack([ck["u_prev"], ck["u"]]), g=np.zeros((0,)),
                        dt_prev=dt_prev, dt_next=dt_next, first=False, reference=None,
                        deviation=None, fac_coef=np.nan, fac_at=None)


class SceneResidual(eqx.Module, strict=True):
    """A method's residual ``build(scene)(u_dot, u, g, t, args)`` as a hashable callable (with
    its banded Jacobian ``build_jacobian(scene)``, if the method has one),
    equal for scenes of equal structure (eps set to 0, see
    :func:`jaxvisco.thread._axisym.scene_structure`): JAX's compile cache then serves every run of
    that structure, whatever the parameter values and eps."""

    scene: eqx.Module = eqx.field(static=True)
    build: object = eqx.field(static=True)
    build_jacobian: object = eqx.field(static=True)

    def __init__(self, scene, build, build_jacobian=None):
        self.scene = scene.structure()
        self.build = build
        self.build_jacobian = build_jacobian

    def __call__(self, u_dot, u, g, t, args):
        return _evaluate(self, u_dot, u, g, jnp.asarray(t), args)

    @property
    def jacobian(self):
        """``jacobian(u_dot, u, g, t, args, c) -> dR/du + c dR/du_dot`` (banded) when the
        method supplies one (see :mod:`jaxvisco.solver._bdf`), else None."""
        if self.build_jacobian is None:
            return None
        return self.build_jacobian(self.scene)


@eqx.filter_jit
def _evaluate(residual, u_dot, u, g, t, args):
    """The residual behind its own jit: the several places a compiled step evaluates it (the
    first residual, Newton's line search) then share one trace instead of tracing the
    physics anew at each (about 0.6 s each for a labels scene)."""
    return residual.build(residual.scene)(u_dot, u, g, t, args)


class Collapse(eqx.Module, strict=True):
    """A run: ``history`` (dict of arrays, keys ``columns``, a row per accepted step),
    ``output`` (the same diagnostics at the multiples of ``output_dt``, when asked for),
    ``snapshots`` (times and states ``u``), ``status`` (a :class:`RunStatus`: ``STEADY``,
    ``BREAKUP``, ``COMPLETED``, ``SINGULAR_MAP`` or ``FAILED``), ``message``,
    ``wall_time``, the ``scene`` and the final state ``u`` (named fields: :meth:`state`)."""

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
    record: dict | None = None
    output: dict | None = None

    def state(self, k: int | None = None):
        """The final state, or snapshot ``k``, with named fields (the scene's ``state``:
        ``h``, ``z_surface``, the velocity, pressure and polymer fields, the mesh)."""
        return self.scene.state(self.u if k is None else self.snapshots[k])

    @property
    def t(self) -> np.ndarray:
        """The accepted times (``history["t"]``)."""
        return self.history["t"]

    @property
    def h_min(self) -> np.ndarray:
        """The thinnest radius at each accepted time (``history["h_min"]``)."""
        return self.history["h_min"]

    @property
    def pinch_time(self) -> float:
        """The breakup time extrapolated from the last two accepted states (NaN unless the
        run ended in ``breakup``): see :func:`pinch_time`."""
        if self.status != RunStatus.BREAKUP:
            return float("nan")
        return pinch_time(self.history)


class _Stop(Exception):
    pass


def _number(v):
    v = float(v)
    return v if np.isfinite(v) else str(v)  # JSON has no inf/nan


def describe_object(obj):
    """A JSON-ready description of a material or scene: its type and its parameters (scalar
    arrays as numbers, inf as the string "inf", nested modules as nested descriptions; a
    scene's grid by its sizes). Two runs of the same physics have equal descriptions."""
    if isinstance(obj, eqx.Module):
        out = {"type": type(obj).__name__}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if f.name == "grid":
                out["n_xi"], out["n_eta"] = int(v.n_xi), int(v.n_eta)
            elif isinstance(v, (eqx.Module, bool, int, float, str)) or np.ndim(v) == 0:
                out[f.name] = describe_object(v)
            elif isinstance(v, tuple) and all(isinstance(x, eqx.Module) for x in v):
                out[f.name] = [describe_object(x) for x in v]  # the modes of a MultiMode
        return out
    if isinstance(obj, (bool, int, str)) or obj is None:
        return obj
    return _number(obj)


def run_record(scene, material, **numerics) -> dict:
    """What a checkpoint must match to be resumed: the package version, the scene (method,
    grid, eps, carried fields), the material and the time-stepping numerics."""
    from .. import __version__

    return {"version": __version__, "scene": describe_object(scene),
            "material": describe_object(material),
            "numerics": {k: describe_object(v) for k, v in sorted(numerics.items())}}


def record_mismatch(saved: dict, now: dict) -> list[str]:
    """The entries (dotted names) in which two run records differ."""
    out = []
    for k in sorted(set(saved) | set(now)):
        a, b = saved.get(k), now.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{k}.{m}" for m in record_mismatch(a, b)]
        elif a != b:
            out.append(k)
    return out


def _lookup(record, dotted):
    for part in dotted.split("."):
        record = record.get(part) if isinstance(record, dict) else None
    return record


def read_checkpoint(path, keys=None) -> dict:
    """Load a checkpoint into plain arrays (only ``keys`` and the record, if given: the
    snapshots need not be read to learn ``t``); a clear ``ValueError`` if it is unreadable."""
    try:
        with np.load(path, allow_pickle=False) as ck:
            for k in ("t", "u", "u_prev", "dt_prev", "history_t", "snapshots", "snapshot_times"):
                if k not in ck.files:
                    raise KeyError(k)
            wanted = ck.files if keys is None else [*keys, *(["record"] if "record" in
                                                             ck.files else [])]
            data = {k: ck[k] for k in wanted}
        record = json.loads(str(data["record"])) if "record" in data else None
    except FileNotFoundError:
        raise ValueError(f"checkpoint {path} does not exist") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"checkpoint {path} is unreadable (truncated or not a jaxvisco "
                         f"checkpoint: {type(e).__name__}: {e})") from None
    data["record"] = record
    return data


def _write_atomic(path: Path, write) -> None:
    """Write through a uniquely named temporary file in the same folder, then rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


class _History:
    """history.csv written as the run goes: header and the rows so far at the start
    (atomically), then one appended, flushed row per accepted step."""

    def __init__(self, path, columns, hist):
        self.path, self.columns = Path(path), columns
        rows = np.column_stack([np.asarray(hist[k], float) for k in columns]) \
            if len(hist[columns[0]]) else np.zeros((0, len(columns)))

        def write(tmp):
            np.savetxt(tmp, rows[np.all(np.isfinite(rows), axis=1)], delimiter=",",
                       header=",".join(columns), comments="")

        _write_atomic(self.path, write)
        self.file = open(self.path, "a")  # noqa: SIM115 (held open for the run)

    def append(self, row: dict):
        vals = [float(row[k]) for k in self.columns]
        if all(np.isfinite(vals)):
            self.file.write(",".join(f"{v:.18e}" for v in vals) + "\n")
            self.file.flush()

    def close(self):
        self.file.close()


# The default absolute tolerance of each error scale: with "state" the floor of
# ``rtol |u|`` for unknowns near zero (velocities at rest); with "deviation" only a guard
# against a zero scale (a run started at its base state), since ``rtol D`` already has the
# perturbation's size: 1e-6 there would be a tenth of the velocities of an eps = 1e-4 scene.
ATOL = {"state": 1e-6, "deviation": 1e-12}

# The default largest step with ``rtol``: the slowest relaxation of the thread scenes (the
# viscoelastic creep onto the Fig. 3 plateau decays over about 40 time units, Oh/G = 66) is
# still followed by several steps, so ``steady`` (5 steps below the speed) ends within about
# 50 time units of the flow falling below ``steady_speed``. Unbounded, the controller grows
# the step to hundreds of time units on the plateau and the decay is skipped.
DT_MAX = 10.0


def _resumed(resume, record, shape, t_end, rtol, columns, output_columns):
    """What a run resumed from the checkpoint ``resume`` starts from: ``(u, t, stepper,
    history, snapshot times, snapshots, output)``; refuses a checkpoint of another grid,
    scene or run (naming what differs) and one that is already at ``t_end``."""
    ck = read_checkpoint(resume)
    if tuple(ck["u"].shape) != shape:
        raise ValueError(f"checkpoint {resume} is for another grid or scene "
                         f"(state {ck['u'].shape}, expected {shape})")
    if ck["record"] is not None:
        diff = record_mismatch(ck["record"], record)
        if diff:
            raise ValueError(f"checkpoint {resume} is from another run: " + "; ".join(
                f"{k} was {_lookup(ck['record'], k)!r}, now {_lookup(record, k)!r}"
                for k in diff))
    t0 = float(ck["t"])
    if not t_end > t0:
        raise ValueError(f"the checkpoint is at t = {t0:.6g}: t_end = {t_end} is not later")
    stepper = _bdf.Stepper.from_arrays(ck)
    if stepper is None:  # a checkpoint of before the stepper state was saved
        stepper = _old_stepper(ck, rtol)
    # checkpoints from before a history column existed: NaN for that column
    hist = {k: list(ck["history_" + k]) if "history_" + k in ck else
            [float("nan")] * len(ck["history_t"]) for k in columns}
    output = {k: list(ck["output_" + k]) if "output_" + k in ck else []
              for k in output_columns}
    return (jnp.asarray(ck["u"]), t0, stepper, hist, list(ck["snapshot_times"]),
            list(ck["snapshots"]), output)


# the options of :func:`drive` a method passes through (``collapse(..., **run_options)``)
RUN_OPTIONS = ("checkpoint_steps", "checkpoint_dt", "history_file", "steady_window",
               "integrator", "energy_rtol", "max_steps", "handle_signals", "error_scale",
               "output_dt", "quiet", "decade_steps", "min_neck_points")

# the step programs this process has compiled (or loaded): (residual, adaptive)
_ANNOUNCED: set = set()


def _announce(residual, scene, rtol) -> None:
    """One line on stderr before a run compiles its step programs, the first time this
    process meets the scene's structure (a second run with other parameter values or eps
    reuses them); ``quiet=True`` leaves it out."""
    key = (residual, rtol is None)
    if key in _ANNOUNCED:
        return
    _ANNOUNCED.add(key)
    where = ""
    if scene is not None and hasattr(scene, "grid"):
        where = (f" ({scene.grid.n_eta} x {scene.grid.n_xi}, {scene.block} unknowns per "
                 f"column)")
    print(f"jaxvisco: compiling the time step of this scene{where}; later runs of the same "
          f"structure reuse it (quiet=True: no notice; "
          f"jaxvisco.enable_compilation_cache() keeps it across processes)",
          file=sys.stderr, flush=True)


def check_run_options(fn, run_options: dict, hints: dict | None = None) -> None:
    """A clear ``TypeError`` for a keyword that ``fn`` (a method's run function, whose own
    keywords and :data:`RUN_OPTIONS` it takes) does not take: it names ``fn``, the nearest
    option and, from ``hints``, where the keyword belongs instead; before anything compiles."""
    import difflib
    import inspect

    own = [k for k, p in inspect.signature(fn).parameters.items()
           if p.kind is p.KEYWORD_ONLY]
    known = [*own, *RUN_OPTIONS]
    for k in run_options:
        if k in RUN_OPTIONS:
            continue
        near = difflib.get_close_matches(k, known, n=1, cutoff=0.6)
        why = (hints or {}).get(k) or (f"did you mean {near[0]!r}?" if near else
                                       "options: " + ", ".join(known))
        raise TypeError(f"{fn.__name__}() got an unexpected keyword argument {k!r}: {why}")


def drive(residual, u_init, args, *, diagnostics, describe, block: int, columns=HISTORY,
          dt: float, t_end: float, dt_min=None, dt_max=None, rtol=None, atol=None,
          h_break: float = 0.02, steady_speed: float = 1e-5,
          steady_window: float = DRIVE["steady_window"],
          energy_rtol: float | None = DRIVE["energy_rtol"], snapshot_every: int = 50,
          newton=None, reuse_factors: bool = True, checkpoint=None,
          checkpoint_every: float = 30.0, checkpoint_steps: int | None = None,
          checkpoint_dt: float | None = None, resume=None, history_file=None,
          max_steps: int = DRIVE["max_steps"],
          handle_signals: bool = False, progress=None, events=(), scene=None, quiet=False,
          material=None, integrator: dict | None = None, error_weight=None,
          error_scale: str = "deviation", output_dt: float | None = None,
          reference=None, decade_steps: float | None = None,
          min_neck_points: int | None = None) -> Collapse:
    """Integrate ``residual`` from ``u_init`` with :func:`jaxvisco.solver._bdf.integrate` and keep
    everything a user needs of the run (see :func:`jaxvisco.collapse` for the options).

    Work is never lost: with ``checkpoint`` (a path) the state, the history and the
    snapshots are written there at the start, every ``checkpoint_every`` seconds of wall
    time, every ``checkpoint_steps`` steps, every ``checkpoint_dt`` of simulated time, on an
    interrupt and at the end, each time atomically; ``history_file`` (a path) receives each
    accepted step's history row as it is computed. The checkpoint records the run (see
    :func:`run_record`); ``resume`` refuses a checkpoint of another run and names what
    differs; only ``t_end`` and the output options may change. ``integrator`` holds further
    options of :func:`jaxvisco.solver._bdf.integrate` (``hold``, ``newton_safety``,
    ``reuse_change``, ``grow``, ``shrink``: the step control's knobs, for studies of what
    each buys). With ``quiet`` no line announces the first compilation of a scene's step.
    ``error_weight`` (the shape of a state) weights the unknowns in the
    time-step error estimate (a method's algebraic unknowns get 0); ``error_scale`` (see
    :func:`jaxvisco.solver._bdf.integrate`) measures it against the deviation from the initial
    state by default, so that a small perturbation is followed to ``rtol`` of its own size.
    ``decade_steps`` bounds the step so that ``h_min`` falls by at most a decade in that many
    steps (``dt <= ln 10 / (decade_steps |d ln h_min / dt|)``, the rate from the last two
    accepted states): a thinning thread approaches its singularity in steps of equal
    ``ln(t_p - t)``, whatever the error estimate says of the states so far.
    ``min_neck_points`` stops the run (status ``failed``) when fewer axial points than that
    lie in the neck (``h < 2 h_min``, the history's ``neck_points``): the state is no longer
    resolved, and the step to it is not kept.
    The checkpoint holds the step controller's whole state (:class:`jaxvisco.solver._bdf.Stepper`):
    a resumed run, fixed or adaptive, repeats the uninterrupted one step for step. With
    ``output_dt`` the run also records ``output``: the history's diagnostics at
    ``t = output_dt, 2 output_dt, ...``, of the state interpolated by the quadratic through
    the last three accepted states (BDF2's own interpolant, O(dt^3) like its local error),
    not by forcing steps onto those times. With ``handle_signals`` (the
    CLI) SIGINT and SIGTERM end the run after the current step with status ``interrupted``
    (a second SIGINT aborts at once); without it a ``KeyboardInterrupt`` still saves the
    checkpoint before it propagates.

    A step is kept only if it passes the time-step error test and, with ``energy_rtol``, the
    energy test: the free energy ``E = kinetic + elastic + surface`` of a thread with no
    forcing can only fall (eq. energy balance: dissipation >= 0), so ``E`` rising faster than
    ``energy_rtol * E(0)`` per unit time stops the run with status ``failed`` at the last
    state that passed. The default 1e-3 is 4 times the fastest rise of the undamped (Oh = 0)
    method II collapse at dt = 0.2 on 21 x 7, which is discretisation error; the instability
    of method I at Oh = 1e-3 crosses it 0.08 time units before the step size collapses
    (measured rises 4e-3, then 1e-2 to 70 per unit time). ``steady`` needs the largest
    speed below ``steady_speed`` for
    ``steady_window`` time units (and at least 5 steps), after it has been 100 times larger.
    """
    check("snapshot_every", snapshot_every, lower=1)
    if int(snapshot_every) != snapshot_every:
        raise ValueError(f"snapshot_every must be a whole number of steps, got {snapshot_every}")
    check("checkpoint_every", checkpoint_every, lower=0.0, lower_open=True, allow_inf=True)
    check("steady_window", steady_window, lower=0.0)
    check("steady_speed", steady_speed, lower=0.0, lower_open=True)
    check("max_steps", max_steps, lower=1)
    if error_scale not in _bdf.ERROR_SCALES:
        raise ValueError(f"error_scale must be one of {_bdf.ERROR_SCALES}, got {error_scale!r}")
    atol = ATOL[error_scale] if atol is None else atol
    if output_dt is not None:
        check("output_dt", output_dt, lower=0.0, lower_open=True)
    if decade_steps is not None:
        check("decade_steps", decade_steps, lower=0.0, lower_open=True)
    if min_neck_points is not None:
        check("min_neck_points", min_neck_points, lower=1)
    for name, v in (("checkpoint_steps", checkpoint_steps), ("checkpoint_dt", checkpoint_dt),
                    ("energy_rtol", energy_rtol)):
        if v is not None:
            check(name, v, lower=0.0, lower_open=True)
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be positive and finite, got {t_end}")
    record = run_record(scene, material, dt=dt, rtol=rtol, atol=atol, dt_min=dt_min,
                        dt_max=dt_max, h_break=h_break, newton=json.dumps(newton or {},
                        sort_keys=True), reuse_factors=reuse_factors,
                        **({"integrator": json.dumps(integrator, sort_keys=True)}
                           if integrator else {}),
                        snapshot_every=int(snapshot_every), error_scale=error_scale,
                        decade_steps=decade_steps, min_neck_points=min_neck_points)
    hist = {k: [] for k in columns}
    output_columns = [k for k in columns if k not in SOLVER_COLUMNS]
    previous, t0, dt_first = None, 0.0, dt
    nx = np.shape(u_init)[0]
    if resume is not None:
        u_init, t0, previous, hist, snaps_t, snaps, output = _resumed(
            resume, record, (nx, block), t_end, rtol, columns, output_columns)
    else:
        snaps_t, snaps = [t0], [np.asarray(u_init)]
        output = {k: [] for k in output_columns}
    if rtol is not None and dt_max is None:
        dt_max = DT_MAX
    bound = dt if rtol is None else dt_max
    if bound is not None and (t_end - t0) / bound > max_steps * (1 + 1e-12):
        raise ValueError(f"t_end = {t_end:g} needs {math.ceil((t_end - t0) / bound)} steps of "
                         f"{bound:g} from t = {t0:g}, more than max_steps = {max_steps}")
    state = {"t": t0, "u": np.asarray(u_init), "steps": 0, "saved": time.perf_counter(),
             "saved_t": t0, "saved_step": 0, "stop": None, "below_since": None,
             "stepper": previous}

    def row_of(t, u, it, nf, dtv):
        dg = {k: float(v) for k, v in diagnostics(u, args).items()}
        extra = {"t": t, "newton_iterations": it, "factorizations": nf, "dt": dtv}
        return {k: extra.get(k, dg.get(k)) for k in columns}, dg

    def save():
        if checkpoint is None:
            return
        extra = {"history_" + k: np.asarray(v, float) for k, v in hist.items()}
        extra.update({"output_" + k: np.asarray(v, float) for k, v in output.items()})
        st = state["stepper"]
        if st is not None:
            extra.update(st.arrays())
        up = st.states[-2] if st is not None and len(st.states) >= 2 else state["u"]
        dt_prev = st.dt_prev if st is not None and not st.first else 0.0

        def write(tmp):
            with open(tmp, "wb") as fh:
                np.savez(fh, t=state["t"], u=state["u"], u_prev=up, dt_prev=dt_prev,
                         dt_next=dt if st is None else st.dt_next,
                         snapshot_times=np.asarray(snaps_t), snapshots=np.stack(snaps),
                         record=np.asarray(json.dumps(record)), **extra)

        _write_atomic(Path(checkpoint), write)
        state["saved"], state["saved_t"] = time.perf_counter(), state["t"]
        state["saved_step"] = state["steps"]

    def record_output(t_from, t_to, stepper):
        """The output rows at the multiples of ``output_dt`` in ``(t_from, t_to]``."""
        k = math.floor(t_from / output_dt * (1 + 1e-12)) + 1
        while k * output_dt <= t_to * (1 + 1e-12):
            tk = k * output_dt
            dg = diagnostics(jnp.asarray(_bdf.interpolate(stepper.times, stepper.states, tk)),
                             args)
            for c in output_columns:
                output[c].append(tk if c == "t" else float(dg[c]))
            k += 1

    energy = lambda r: r["kinetic"] + r["elastic"] + r["surface"]  # noqa: E731
    if resume is None:
        row, _ = row_of(t0, u_init, 0, 0, 0.0)
        for k in columns:
            hist[k].append(row[k])
        if output_dt is not None:
            for k in output_columns:
                output[k].append(row[k])
    e_ref = abs(energy({k: hist[k][0] for k in ("kinetic", "elastic", "surface")}))
    writer = None if history_file is None else _History(history_file, columns, hist)
    save()

    def on_step(t, u, g, it, nf, dt_next, stepper):
        t = float(t)
        row, dg = row_of(t, u, it, nf, t - state["t"])
        if energy_rtol is not None:
            rise = energy(row) - energy({k: hist[k][-1] for k in row})
            if rise > energy_rtol * e_ref * row["dt"]:
                state["stop"] = (RunStatus.FAILED,
                                 f"the free energy rose at {rise / row['dt']:.3g} per unit time "
                                 f"(more than energy_rtol = {energy_rtol:g} of E(0) = "
                                 f"{e_ref:.4g}) in the step to t = {t:.6g}: the discretisation "
                                 f"is going unstable, and that step was not kept")
                return
        if min_neck_points is not None and row["neck_points"] < min_neck_points \
                and row["h_min"] < hist["h_min"][0]:
            state["stop"] = (RunStatus.FAILED,
                             f"only {row['neck_points']:.0f} axial points in the neck (h < 2 "
                             f"h_min, h_min = {row['h_min']:.3g}) at t = {t:.6g}, fewer than "
                             f"min_neck_points = {min_neck_points}: the neck is no longer "
                             f"resolved, and that step was not kept")
            return
        for k in columns:
            hist[k].append(row[k])
        if writer is not None:
            writer.append(row)
        if output_dt is not None:
            record_output(state["t"], t, stepper)
        state["u"], state["t"], state["stepper"] = np.asarray(u), t, stepper
        state["steps"] += 1
        if state["steps"] % snapshot_every == 0:
            snaps_t.append(t)
            snaps.append(np.asarray(u))
        if progress is not None:
            progress(t, dg["h_min"], row["dt"], it, dg["max_speed"])
        if checkpoint is not None and (
                time.perf_counter() - state["saved"] > checkpoint_every
                or (checkpoint_steps and state["steps"] - state["saved_step"] >= checkpoint_steps)
                or (checkpoint_dt and t - state["saved_t"] >= checkpoint_dt * (1 - 1e-9))):
            save()
        if interrupted["signal"] is not None:
            state["stop"] = (RunStatus.INTERRUPTED,
                             f"interrupted by {interrupted['signal']} at t = {t:.6g}")

    def steady(H):
        v, t = H["max_speed"], H["t"]
        if v[-1] >= steady_speed:
            state["below_since"] = None
            return False
        if state["below_since"] is None:
            # the first time below the threshold since the last time above it
            k = len(v) - 1
            while k > 0 and v[k - 1] < steady_speed:
                k -= 1
            state["below_since"] = k
        k = state["below_since"]
        return (len(v) - k >= 5 and t[-1] - t[k] >= steady_window
                and max(v) > 100 * steady_speed)

    stops = [(lambda H: H["h_min"][-1] < h_break, RunStatus.BREAKUP,
              lambda t: f"h_min < {h_break} at t = {t:.6g} (extrapolated pinch time "
                        f"{pinch_time(hist):.6g})"),
             (steady, RunStatus.STEADY,
              lambda t: f"max speed < {steady_speed} since t = "
                        f"{hist['t'][state['below_since']]:.6g} (window {steady_window:g}) "
                        f"at t = {t:.6g}"), *events]
    predicates = [lambda t, u, g: state["stop"] is not None]
    predicates += [lambda t, u, g, f=f: state["stop"] is None and bool(f(hist))
                   for f, _, _ in stops]

    interrupted = {"signal": None}
    old = {}
    if handle_signals and threading.current_thread() is threading.main_thread():
        def handler(signum, frame):
            if interrupted["signal"] is not None:
                raise KeyboardInterrupt
            interrupted["signal"] = signal.Signals(signum).name
            print(f"  {interrupted['signal']}: stopping after this step and saving "
                  f"(again to abort)", file=sys.stderr, flush=True)

        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, handler)

    floor = 0.0 if reference is None else float(np.max(np.abs(np.asarray(u_init) -
                                                              np.asarray(reference))))
    if not quiet:
        _announce(residual, scene, rtol)
    t_start = time.perf_counter()
    # chord Newton inside a step, starting from the last step's factors; no implicit-function
    # step (a run of the driver is not differentiated)
    newton = {"chord": True, "implicit": False, **(newton or {})}
    def dt_limit(t):
        if decade_steps is None or len(hist["t"]) < 2:
            return None
        (ta, tb), (ha, hb) = hist["t"][-2:], hist["h_min"][-2:]
        rate = abs(math.log(hb / ha)) / (tb - ta) if tb > ta and ha > 0 and hb > 0 else 0.0
        return math.log(10) / (decade_steps * rate) if rate > 0 else None

    try:
        run = _bdf.integrate(residual, u_init, jnp.zeros((0,)), args, t0=t0, t_end=t_end,
                             dt0=dt_first, dt_min=dt * 1e-3 if dt_min is None else dt_min,
                             dt_max=dt_max, rtol=rtol, atol=atol, events=predicates,
                             newton=newton, on_step=on_step, reuse_factors=reuse_factors,
                             previous=previous, max_steps=max_steps,
                             error_weight=None if error_weight is None else
                             jnp.asarray(error_weight), error_scale=error_scale,
                             deviation_floor=floor, dt_limit=dt_limit, **(integrator or {}))
    except KeyboardInterrupt:
        save()
        raise
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        if writer is not None:
            writer.close()
    status, message = run.status, run.message
    if status == RunStatus.EVENT:
        if run.event == 0:
            status, message = state["stop"]
        else:
            _, status, say = stops[run.event - 1]
            message = say(state["t"])
    if status == RunStatus.FAILED:
        message = f"{message}; {describe(state['u'], hist)}"
    if snaps_t[-1] != state["t"]:
        snaps_t.append(state["t"])
        snaps.append(state["u"])
    save()
    return Collapse(history={k: np.asarray(v, float) for k, v in hist.items()},
                    snapshot_times=np.asarray(snaps_t), snapshots=np.stack(snaps),
                    status=status, message=message, wall_time=time.perf_counter() - t_start,
                    scene=scene, u=state["u"], rejected=run.rejected,
                    columns=tuple(columns), record=record,
                    output=None if output_dt is None else
                    {k: np.asarray(v, float) for k, v in output.items()})


def pinch_time(hist) -> float:
    """``t + h_min / |dh_min/dt|`` at the last accepted state, the rate from the last two:
    the time at which ``h_min`` reaches 0 if it keeps thinning linearly, as the viscous
    similarity solutions do (``h_min = c (t_p - t)``, Papageorgiou 1995, Eggers 1993)."""
    t, h = np.asarray(hist["t"], float), np.asarray(hist["h_min"], float)
    if len(t) < 2 or not h[-1] < h[-2]:
        return float("nan")
    rate = (h[-2] - h[-1]) / (t[-1] - t[-2])
    return float(t[-1] + h[-1] / rate)


def pinch_text(hist) -> tuple[str, float]:
    """The h_min trend of the last few accepted steps: ``(text, rate)``."""
    t, h = np.asarray(hist["t"]), np.asarray(hist["h_min"])
    k = max(0, len(t) - 6)
    rate = (h[-1] - h[k]) / (t[-1] - t[k]) if t[-1] > t[k] else 0.0
    text = f"last good state at t = {t[-1]:.6g}: h_min = {h[-1]:.4g}"
    return text, rate
