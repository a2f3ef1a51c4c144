"""The thinning experiment: the minimum radius ``h_min(t)`` of the thread scene, predicted by a
run of the scene at one level of the fidelity ladder, and the classical window line fit beside it.

The scene is that of :func:`jaxvisco.collapse` (the bridge ``h0 = 1 - eps cos(z/2)`` of eq. h0
between mirror planes, at rest with ``A = I``), in its units: lengths in R0, times in
``sqrt(rho R0^3 / gamma)``, stresses in ``gamma / R0`` (so the solvent viscosity ``eta_s`` is
the Ohnesorge number). The data's time origin need not be the scene's: the scene starts at the
data time ``t0`` (a parameter that may be fitted, like ``eps``), so the prediction at a data time
``t`` is ``h_min`` of the scene at ``s = t - t0``.

Levels (``fidelity``):

- ``"0d"``: the filament balance of :func:`jaxvisco.rheometry.caber` from the neck,
  ``R(0) = 1 - eps`` (no bridge, no drops: a thinning cylinder);
- ``"1d"``: the slender-jet equations, :func:`jaxvisco.thread.collapse_slender_fixed`;
- ``"2d"``: method I, :func:`jaxvisco.collapse_fixed`.

The 1D and 2D runs take ``n_steps = ceil(t_end / dt)`` fixed BDF2 steps inside one compiled
program, each Newton solve differentiated by the implicit function theorem, so the residuals
have forward- and reverse-mode derivatives with respect to the material's parameters, ``eps``
and ``t0``. ``h_min`` between the steps is linear in time. A data time beyond the run's end
(``s > t_end``), after a failed Newton step, or once the radius is no longer positive has no
prediction (NaN): :func:`jaxvisco.fit` counts it as missing and says so.
"""

import math

import jax.numpy as jnp
import numpy as np

from ..rheometry import _protocols as rh
from ..thread._defaults import MESHES

FIDELITIES = ("0d", "1d", "2d")
# per level: axial points, eta points, time step (scene units); 0D: points of its time grid
RESOLUTION = {"0d": {"n_t": 2001}, "1d": {"n_xi": 201, "dt": 1.0, "mesh": "fixed"},
              "2d": {"n_xi": 101, "n_eta": 9, "dt": 1.0, "mesh": "fixed"}}
# the options a thinning experiment takes (beside the data), with their defaults
OPTIONS = {"fidelity": "1d", "eps": 0.05, "t0": 0.0, "t_end": None, "n_xi": None,
           "n_eta": None, "dt": None, "mesh": None}
# the scene parameters that fit() may fit, with their bounds
SCENE_PARAMETERS = {"t0": (None, None), "eps": (0.0, 1.0)}
# a rise of h_min between two samples by more than this fraction is no thinning (noise of a
# few per cent is not refused)
RISE = 0.2
MIN_POINTS = 4
# chord Newton in the runs (fewer factorizations per step): the derivatives are exact all the
# same, since the implicit-function step factors afresh at each solution
NEWTON = {"chord": True}


def thinning_options(options: dict, t: np.ndarray, h: np.ndarray | None) -> dict:
    """The checked options of a thinning experiment, defaults filled in: ``fidelity``,
    ``eps`` in (0, 1), ``t0`` (the data time of the scene's start, at most the first data
    time), ``t_end`` (the scene's run length, by default 1.25 times the data's span after
    ``t0``), and the level's resolution (``n_xi``, ``n_eta``, ``dt`` and ``mesh``: fixed,
    moving or thinning, as for :func:`jaxvisco.collapse`; defaults ``RESOLUTION``). Bad data
    (fewer than ``MIN_POINTS`` points, radii that are not positive or that rise by more than
    ``RISE``) are refused with one line."""
    unknown = set(options) - set(OPTIONS)
    if unknown:
        raise ValueError(f"protocol 'thinning' takes no option {sorted(unknown)[0]!r}; it takes "
                         f"{', '.join(OPTIONS)}")
    o = {**OPTIONS, **{k: v for k, v in options.items() if v is not None}}
    level = str(o["fidelity"]).lower()
    if level not in FIDELITIES:
        raise ValueError(f"fidelity must be one of {', '.join(FIDELITIES)}, got {o['fidelity']!r}")
    o["fidelity"] = level
    for k in ("eps", "t0"):
        o[k] = float(o[k])
        if not math.isfinite(o[k]):
            raise ValueError(f"{k} must be finite, got {o[k]}")
    if not 0.0 < o["eps"] < 1.0:
        raise ValueError(f"eps must lie in (0, 1) (the bridge's neck is 1 - eps), got {o['eps']}")
    if t.size < MIN_POINTS:
        raise ValueError(f"a thinning experiment needs at least {MIN_POINTS} data points, "
                         f"got {t.size}")
    if o["t0"] > t[0]:
        raise ValueError(f"t0 = {o['t0']:g} lies after the first data time {t[0]:g}: the scene "
                         f"must start before the data")
    if h is not None:
        bad = np.flatnonzero(~(h > 0))
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"h_min must be positive: data point {k + 1} (t = {t[k]:g}) has "
                             f"h_min = {h[k]:g}")
        rise = np.flatnonzero(h[1:] > (1 + RISE) * h[:-1])
        if rise.size:
            k = int(rise[0])
            raise ValueError(f"h_min rises from {h[k]:g} (t = {t[k]:g}) to {h[k + 1]:g} "
                             f"(t = {t[k + 1]:g}), by more than {RISE:.0%}: a thinning thread's "
                             f"minimum radius falls")
    span = t[-1] - o["t0"]
    t_end = float(1.25 * span if o["t_end"] is None else o["t_end"])
    if not (math.isfinite(t_end) and t_end > 0):
        raise ValueError(f"t_end must be positive and finite, got {t_end}")
    if t_end < span:
        raise ValueError(f"t_end = {t_end:g} does not reach the last data time "
                         f"({t[-1]:g} - t0 = {span:g})")
    o["t_end"] = t_end
    res = RESOLUTION[level]
    for k in ("n_xi", "n_eta", "dt", "mesh"):
        if k not in res:
            if options.get(k) is not None:
                raise ValueError(f"{k} does not apply to fidelity {level}")
            o.pop(k)
            continue
        v = res[k] if o[k] is None else o[k]
        if k == "mesh":
            if v not in MESHES:
                raise ValueError(f"mesh must be one of {', '.join(MESHES)} for fidelity "
                                 f"{level}, got {v!r}")
        elif k == "dt":
            v = float(v)
            if not (math.isfinite(v) and 0 < v <= t_end):
                raise ValueError(f"dt must be positive and at most t_end, got {v}")
        else:
            if float(v) != int(v):
                raise ValueError(f"{k} must be an integer, got {v}")
            v = int(v)
        o[k] = v
    return o


def _level_run(model, eps, options):
    """``(s, h_min, ok)`` of the scene at the experiment's level: the run's times, its
    minimum radius and whether it is valid there."""
    level = options["fidelity"]
    t_end = options["t_end"]
    if level == "0d":
        s = jnp.linspace(0.0, t_end, RESOLUTION["0d"]["n_t"])
        radius, _, _, _, success = rh._caber(model, s, 1.0, 1.0 - eps, 1.0, 1e-6, 1e-9, 1e-9,
                                             100_000, options.get("adjoint"), None)
        return s, radius, success & (radius > 0)
    n_steps = int(math.ceil(t_end / options["dt"] - 1e-9))
    if level == "1d":
        from ..thread._slender import collapse_slender_fixed

        s, h, codes = collapse_slender_fixed(model, eps=eps, n_xi=options["n_xi"],
                                             dt=options["dt"], n_steps=n_steps,
                                             mesh=options["mesh"], newton=NEWTON)
    else:
        from ..thread._eulerian import collapse_fixed

        s, h, codes = collapse_fixed(model, eps=eps, n_xi=options["n_xi"],
                                     n_eta=options["n_eta"], dt=options["dt"],
                                     n_steps=n_steps, mesh=options["mesh"], newton=NEWTON)
    h_min = jnp.min(h, axis=1)
    ok = jnp.concatenate([jnp.ones(1, bool), jnp.cumprod(codes == 0) > 0])
    return s, h_min, ok & jnp.isfinite(h_min) & (jnp.cumprod(h_min > 0) > 0)


def thinning_h_min(model, t, *, options: dict, eps=None, t0=None, adjoint=None):
    """``h_min`` at the data times ``t``: the scene run at ``options["fidelity"]`` (module
    docstring), shifted by ``t0``; NaN where there is no prediction. ``eps`` and ``t0``
    (default: the options') may be traced."""
    eps = options["eps"] if eps is None else eps
    t0 = options["t0"] if t0 is None else t0
    s, h_min, ok = _level_run(model, jnp.asarray(eps, jnp.float64),
                              {**options, "adjoint": adjoint})
    q = jnp.asarray(t) - t0
    # a point is predicted where both run states around it are valid
    valid = jnp.interp(q, s, ok.astype(jnp.float64)) == 1.0
    safe = jnp.where(ok, h_min, 1.0)
    value = jnp.interp(q, s, safe)
    inside = (q >= 0) & (q <= s[-1])
    return jnp.where(valid & inside, value, jnp.nan)


# --------------------------------------------------------------------------- the line fit


class WindowFit(dict):
    """The classical analysis of a thinning curve: ``lambda_E = -1 / (3 slope)`` from the line
    fit of ``ln h_min`` against ``t`` in the exponential (elasto-capillary) window. Keys:
    ``lambda_E``, ``stderr`` (its standard error from the regression), ``slope``,
    ``window`` ``(t_start, t_end)``, ``points`` and ``rule`` (how the window was chosen)."""

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


# the window rule: the local rate -d ln h/dt (a line fit over a sixth of the points, at least
# WINDOW_POINTS: with 1% noise on 61 points its scatter is about 4% of the rate) stays within
# RATE_SPREAD of the window's median, over the longest time, with h falling by MIN_DROP in ln h
WINDOW_POINTS = 7
RATE_SPREAD = 0.15
MIN_DROP = math.log(2.0)
SEARCH_POINTS = 300


def window_fit(t, h_min, *, window=None) -> WindowFit:
    """``lambda_E`` of a thinning curve by the classical line fit (Entov & Hinch 1997:
    ``h ~ exp(-t / (3 lambda))`` in the elasto-capillary stage of an Oldroyd-B thread).

    With ``window=(t_start, t_end)`` the line is fitted there; otherwise the window is the
    longest run of points (in time) whose local rate ``-d ln h/dt`` (line fits over a sixth
    of the points, at least ``WINDOW_POINTS``) lies within ``RATE_SPREAD`` (15%) of the run's
    median and over which ``h_min`` falls by at least ``MIN_DROP`` (a factor 2, between the
    centres of the first and the last local fit); the line is fitted on all points of these
    local fits. Raises ``ValueError`` where
    there is no exponential stage (no such run, or a window whose rate is not positive)."""
    t = np.asarray(t, np.float64)
    h = np.asarray(h_min, np.float64)
    if t.shape != h.shape or t.ndim != 1:
        raise ValueError("t and h_min must be 1D arrays of one length")
    if not np.all(h > 0):
        raise ValueError("h_min must be positive for the line fit of ln h_min")
    y = np.log(h)
    if window is not None:
        lo, hi = (float(w) for w in window)
        sel = np.flatnonzero((t >= lo) & (t <= hi))
        if sel.size < 3:
            raise ValueError(f"the window ({lo:g}, {hi:g}) holds {sel.size} data points; the "
                             f"line fit needs 3")
        i, j, rule = int(sel[0]), int(sel[-1]), "given"
    else:
        m = max(WINDOW_POINTS, min(t.size, SEARCH_POINTS) // 6)
        if t.size < m + 2:
            raise ValueError(f"the window search needs at least {m + 2} data points")
        # the search is quadratic in the points: on long records it runs on every k-th one
        # and the line is fitted on all points of the window found
        every = max(1, t.size // SEARCH_POINTS)
        ts, ys = t[::every], y[::every]
        rate = np.array([-np.polyfit(ts[a:a + m], ys[a:a + m], 1)[0]
                         for a in range(ts.size - m + 1)])
        best = None
        for a in range(rate.size):
            for b in range(rate.size - 1, a, -1):
                r = rate[a:b + 1]
                med = np.median(r)
                if med <= 0 or np.max(np.abs(r - med)) > RATE_SPREAD * med:
                    continue
                # the fall between the centres of the first and the last local fit
                c, d = a + m // 2, b + m // 2
                if ys[c] - ys[d] >= MIN_DROP and (best is None or ts[d] - ts[c] > best[0]):
                    best = (ts[d] - ts[c], a * every, min((b + m - 1) * every, t.size - 1))
                break
        if best is None:
            raise ValueError(f"no exponential stage: nowhere does the rate -d ln h_min/dt stay "
                             f"within {RATE_SPREAD:.0%} of its median while h_min falls by a "
                             f"factor {math.exp(MIN_DROP):g}")
        _, i, j = best
        rule = (f"longest run in time with the local rate (line fits over {m} points) within "
                f"{RATE_SPREAD:.0%} of its median, h_min falling at least a factor "
                f"{math.exp(MIN_DROP):g}")
    tw, yw = t[i:j + 1], y[i:j + 1]
    A = np.column_stack([tw, np.ones_like(tw)])
    coef, *_ = np.linalg.lstsq(A, yw, rcond=None)
    slope = float(coef[0])
    if not slope < 0:
        raise ValueError(f"no exponential stage in the window ({t[i]:g}, {t[j]:g}): ln h_min "
                         f"does not fall there (slope {slope:g})")
    dof = max(tw.size - 2, 1)
    s2 = float(np.sum((A @ coef - yw) ** 2)) / dof
    se_slope = math.sqrt(s2 * np.linalg.inv(A.T @ A)[0, 0])
    lam = -1.0 / (3.0 * slope)
    return WindowFit(lambda_E=lam, stderr=lam * se_slope / abs(slope), slope=slope,
                     window=(float(t[i]), float(t[j])), points=int(tw.size), rule=rule)

