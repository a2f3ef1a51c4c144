"""Fitting material parameters to rheometric data.

A fit minimises ``sum r_i^2`` over a subset ``theta`` of a material's parameters, with the
residuals ``r = (prediction - data) / scale`` stacked over experiments and observables.
``scale`` is the user's ``sigma`` (measurement standard deviations) where given, and otherwise
the root-mean-square of that observable's data, so that observables of different units count
alike. Positivity and bounds are enforced by reparametrisation (``theta = exp(u)``,
``theta = lo + (hi - lo) sigmoid(u)``, ...); the optimiser works on the unconstrained ``u``.

Standard errors come from the curvature at the optimum (Gauss-Newton):
``cov = s^2 (J^T J)^{-1}`` with ``J = dr/dtheta`` in the physical parameters and
``s^2 = RSS / (n - p)``; with ``absolute_sigma=True`` (and ``sigma`` given) ``s^2 = 1``.
"""

from collections.abc import Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
from jaxtyping import Array

from .. import _compile_cache
from .._config import ensure_x64
from ..materials._material import AbstractMaterial, get_parameter, replace_parameters
from ..rheometry import _protocols as rh
from . import _thinning as th

# protocol name -> (x name, function, required options, observables)
PROTOCOLS = {
    "steady-shear": ("rate", rh.steady_shear, (), ("sigma_xy", "n1", "n2", "eta")),
    "startup-shear": ("t", rh.startup_shear, ("rate",), ("sigma_xy", "n1", "n2")),
    "saos": ("omega", rh.saos, (), ("g_storage", "g_loss")),
    "startup-extension": ("t", rh.startup_extension, ("rate",), ("eta_e",)),
    "steady-extension": ("rate", rh.steady_extension, (), ("eta_e",)),
    "step-strain": ("t", rh.step_strain, ("strain",), ("sigma_xy", "n1", "n2", "modulus")),
    "caber": ("t", rh.caber, (), ("radius",)),
    "creep": ("t", rh.creep, ("stress",), ("strain", "compliance", "rate")),
    "laos": ("t", rh.laos, ("strain", "omega"), ("sigma_xy", "n1", "n2")),
    "thinning": ("t", th.thinning_h_min, (), ("h_min",)),
}
_OPTIONAL = {"caber": ("gamma", "R0", "capillary_factor")}
_TIME_PROTOCOLS = {"startup-shear", "startup-extension", "step-strain", "caber", "creep",
                   "laos", "thinning"}


class Experiment(eqx.Module, strict=True):
    """One rheometric experiment: a protocol, its abscissa ``x`` (times, rates or
    frequencies), observed values by name and optional standard deviations ``sigma``.

    ``options`` holds the protocol's settings: ``rate`` for start-up tests, ``strain`` for a
    step strain, ``stress`` for creep, ``strain`` (amplitude) and ``omega`` for LAOS,
    ``gamma``/``R0``/``capillary_factor`` for CaBER.

    ``"thinning"``: the minimum radius ``h_min`` (``data`` may be the array itself) of the
    thread scene of :func:`jaxvisco.collapse` at times ``t``, in the scene's units, predicted
    by a run of the scene at ``fidelity="0d"``, ``"1d"`` (the default) or ``"2d"``; options
    ``eps``, ``t0`` (the data time at which the scene starts; both may be fitted by naming
    them in :func:`fit`), ``t_end``, ``n_xi``, ``n_eta`` and ``dt``
    (:mod:`jaxvisco.fitting._thinning`).
    """

    protocol: str = eqx.field(static=True)
    x: Array
    data: dict
    sigma: dict | None
    options: dict = eqx.field(static=True)

    def __init__(self, protocol: str, x, data: dict, *, sigma: dict | None = None, **options):
        if protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {protocol!r}; choose from {', '.join(PROTOCOLS)}")
        xname, _, required, observables = PROTOCOLS[protocol]
        for opt in required:
            if opt not in options:
                raise ValueError(f"protocol {protocol!r} needs the option {opt}=...")
        allowed = set(required) | set(_OPTIONAL.get(protocol, ()))
        for opt in options:
            if opt not in allowed and protocol != "thinning":
                raise ValueError(f"protocol {protocol!r} takes no option {opt!r}")
        if not isinstance(data, dict) and len(observables) == 1:
            data = {observables[0]: data}
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 1 or x.size == 0:
            raise ValueError(f"{xname} must be a non-empty 1D array")
        _check_abscissa(protocol, xname, x)
        for opt in ("rate", "strain", "stress") if protocol != "thinning" else ():
            if opt in options:
                v = float(options[opt])
                if not np.isfinite(v) or v == 0:
                    raise ValueError(f"{opt} must be finite and non-zero for {protocol!r}, "
                                     f"got {v} (a test at {opt} 0 measures nothing)")
        for opt in ("gamma", "R0", "omega") if protocol != "thinning" else ():
            if opt in options and not (np.isfinite(float(options[opt]))
                                       and float(options[opt]) > 0):
                raise ValueError(f"{opt} must be positive and finite, got {options[opt]}")
        if not data:
            raise ValueError("an experiment needs at least one observable")
        clean = {}
        for name, y in data.items():
            if name not in observables:
                raise ValueError(
                    f"protocol {protocol!r} has no observable {name!r}; "
                    f"it has {', '.join(observables)}"
                )
            y = np.asarray(y, dtype=np.float64)
            if y.shape != x.shape:
                raise ValueError(f"{name} has shape {y.shape}, but {xname} has {x.shape}")
            if not np.all(np.isfinite(y)):
                raise ValueError(f"{name} contains non-finite values")
            if np.max(np.abs(y)) > _LARGEST:
                raise ValueError(f"{name} has values beyond {_LARGEST:g} in magnitude: their "
                                 f"squares overflow float64; express the data in other units")
            clean[name] = jnp.asarray(y)
        if sigma is not None:
            sigma = {k: jnp.asarray(np.broadcast_to(np.asarray(v, np.float64), x.shape))
                     for k, v in sigma.items()}
            if set(sigma) - set(clean):
                raise ValueError("sigma names observables that are not in data")
            for k, v in sigma.items():
                if not np.all(np.asarray(v) > 0):
                    raise ValueError(f"sigma[{k!r}] must be positive")
        if protocol == "thinning":
            h = np.asarray(clean["h_min"]) if "h_min" in clean else None
            self.options = th.thinning_options(options, x, h)
        else:
            self.options = {k: float(v) for k, v in options.items()}
        self.protocol = protocol
        self.x = jnp.asarray(x)
        self.data = clean
        self.sigma = sigma


# data beyond this magnitude cannot be fitted: squared residuals of the optimiser overflow
_LARGEST = 1e100


def _check_abscissa(protocol, xname, x):
    """Times start at 0 or later and increase strictly; rates and frequencies are finite,
    non-zero (frequencies positive) and distinct."""
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{xname} contains non-finite values")
    if protocol in _TIME_PROTOCOLS:
        if x[0] < 0:
            raise ValueError(f"t must be >= 0 (the test starts at t = 0), got t = {x[0]:g}")
        bad = np.flatnonzero(np.diff(x) <= 0)
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"t must increase strictly: data point {k + 2} (t = {x[k + 1]:g}) "
                             f"follows t = {x[k]:g}")
    else:
        if protocol == "saos" and np.any(x <= 0):
            raise ValueError("omega must be positive")
        if np.any(x == 0):
            raise ValueError(f"{xname} = 0 measures nothing in {protocol!r}")
        if np.unique(x).size != x.size:
            raise ValueError(f"{xname} has repeated values")


def predict(model: AbstractMaterial, experiment: Experiment, *, adjoint=None,
            solver=None, scene: dict | None = None) -> dict:
    """The model's prediction of each observable of ``experiment``; for a thinning
    experiment ``scene`` may set its ``eps`` and ``t0`` (traced values)."""
    _, fn, _, _ = PROTOCOLS[experiment.protocol]
    if experiment.protocol == "thinning":
        h = fn(model, experiment.x, options=experiment.options, adjoint=adjoint,
               **(scene or {}))
        return {"h_min": h}
    kw = dict(experiment.options)
    if experiment.protocol != "saos" and solver is not None:
        kw["solver"] = solver
    if experiment.protocol in _TIME_PROTOCOLS and adjoint is not None:
        kw["adjoint"] = adjoint
    if experiment.protocol in _TIME_PROTOCOLS and experiment.protocol != "caber":
        kw["throw"] = False  # a failed solve is a missing prediction (see the residuals)
    if experiment.protocol in ("startup-shear", "startup-extension"):
        res = fn(model, kw.pop("rate"), experiment.x, **kw)
    elif experiment.protocol == "step-strain":
        res = fn(model, kw.pop("strain"), experiment.x, **kw)
    elif experiment.protocol == "creep":
        res = fn(model, kw.pop("stress"), experiment.x, **kw)
    elif experiment.protocol == "laos":
        res = fn(model, kw.pop("strain"), kw.pop("omega"), experiment.x, **kw)
    else:
        res = fn(model, experiment.x, **kw)
    return {name: getattr(res, name) for name in experiment.data}


# --------------------------------------------------------------------------- transforms


class _Transform(eqx.Module, strict=True):
    kind: str = eqx.field(static=True)
    lo: float
    hi: float

    def forward(self, u):  # unconstrained -> physical
        if self.kind == "exp":
            return self.lo + jnp.exp(u)
        if self.kind == "sigmoid":
            return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(u)
        return u

    def inverse(self, theta):
        if self.kind == "exp":
            return jnp.log(theta - self.lo)
        if self.kind == "sigmoid":
            p = (theta - self.lo) / (self.hi - self.lo)
            return jnp.log(p) - jnp.log1p(-p)
        return theta


_DEFAULT_BOUNDS = {
    "G": (0.0, None), "lam": (0.0, None), "eta_s": (0.0, None), "C1": (0.0, None),
    "C2": (0.0, None), "alpha": (0.0, 1.0), "a": (-1.0, 1.0), "L": (np.sqrt(3.0), None),
    "epsilon": (0.0, None), "xi": (0.0, 2.0), "tau_R": (0.0, None), "beta": (0.0, None),
}


def _default_bounds(model, name):
    """The bounds a model class declares for its parameter (``_bounds``), else the table."""
    *path, last = name.split(".")
    owner = model
    for part in path:
        owner = owner[int(part)] if isinstance(owner, tuple) else getattr(owner, part)
    declared = getattr(type(owner), "_bounds", {})
    return declared.get(last, _DEFAULT_BOUNDS.get(last, (None, None)))


def _transform(name, bounds, model):
    base = _split(name)[0]
    default = (th.SCENE_PARAMETERS[base] if base in th.SCENE_PARAMETERS
               else _default_bounds(model, base))
    lo, hi = bounds.get(name, bounds.get(base, default))
    if lo is None and hi is None:
        return _Transform("identity", 0.0, 0.0)
    if hi is None:
        return _Transform("exp", float(lo), 0.0)
    if lo is None:
        raise ValueError(f"bounds for {name}: an upper bound needs a lower bound")
    if not hi > lo:
        raise ValueError(f"bounds for {name}: need lo < hi, got ({lo}, {hi})")
    return _Transform("sigmoid", float(lo), float(hi))


def _inside(name, t, v):
    """A start ``v`` that lies on its bound (``eta_s = 0`` with the default bound 0, say) moved
    just inside, where the transform is finite: ``lo + 1e-3 max(1, |lo|)`` (in the logarithm
    the optimiser then moves decades in a few steps), or by 1e-3 of the interval; a warning
    says so. Other starts are returned as they are."""
    if t.kind == "identity" or not np.ndim(v) == 0:
        return v
    x = float(v)
    if x == t.lo:
        new = t.lo + (1e-3 * max(1.0, abs(t.lo)) if t.kind == "exp" else 1e-3 * (t.hi - t.lo))
    elif t.kind == "sigmoid" and x == t.hi:
        new = t.hi - 1e-3 * (t.hi - t.lo)
    else:
        return v
    import warnings

    warnings.warn(f"jaxvisco.fit: the starting value {name} = {x:g} lies on its bound; "
                  f"starting at {new:g} instead (give the model another value to choose)",
                  stacklevel=3)
    return jnp.asarray(new, jnp.asarray(v).dtype)


# --------------------------------------------------------------------------- fit


class FitResult(eqx.Module, strict=True):
    """The outcome of :func:`fit`.

    ``model`` carries the fitted shared values and ``models`` the material of each
    experiment (with its own ``NAME@k`` values); ``values`` and ``stderr`` map each fitted name to
    its estimate and standard error (plain floats; ``print(result)`` shows
    :meth:`summary`, the command line's table); ``covariance`` is in the order of ``names``;
    ``cost`` is ``sum r^2 / 2`` at the optimum; ``converged`` says whether the optimiser met
    its tolerance and every data point has a prediction; ``message`` says why not.
    ``determined[name]`` is False for a parameter the data do not fix (infinite standard
    error). ``correlation`` is
    the correlation matrix (NaN in the rows of undetermined parameters); ``chi2_red`` is
    ``RSS / (n - p)``; ``aic = n ln(RSS/n) + 2p`` and ``bic = n ln(RSS/n) + p ln n``
    (Gaussian errors of unknown variance) or, with ``absolute_sigma``, ``RSS + 2p`` and
    ``RSS + p ln n`` (-2 ln L up to a constant): the smaller, the better the trade of fit
    against parameters, for models fitted to the same data.
    """

    model: AbstractMaterial
    models: tuple
    names: tuple = eqx.field(static=True)
    values: dict
    stderr: dict
    covariance: Array
    determined: dict
    correlation: Array
    chi2_red: Array
    aic: Array
    bic: Array
    cost: Array
    residuals: Array
    n_data: int = eqx.field(static=True)
    steps: Array
    converged: Array
    method: str = eqx.field(static=True)
    message: str = eqx.field(static=True)

    @property
    def poorly_determined(self) -> tuple:
        """The fitted names whose standard error exceeds their value: determined in the
        strict sense (a finite error), but not by these data to even one significant digit."""
        return tuple(n for n in self.names if self.determined[n]
                     and not abs(self.stderr[n]) <= abs(self.values[n]))

    def summary(self) -> str:
        """The fit as the command line reports it: the outcome, the statistics and one row per
        parameter (value, standard error, relative error, or why it is not determined)."""
        head = (f"{self.method}: {self.message}; {self.n_data} data points, "
                f"{int(self.steps)} steps, chi2_red {float(self.chi2_red):.4g}, "
                f"AIC {float(self.aic):.5g}, BIC {float(self.bic):.5g}")
        rows = [head, f"  {'parameter':<12} {'value':>14} {'std. error':>12} {'rel.':>8}"]
        for n in self.names:
            v, e = self.values[n], self.stderr[n]
            if not self.determined[n]:
                rows.append(f"  {n:<12} {v:>14.6g} {'undetermined':>12}")
            else:
                rel = f"{abs(e / v):.2%}" if v != 0 else "-"
                poor = "  error > value" if n in self.poorly_determined else ""
                rows.append(f"  {n:<12} {v:>14.6g} {e:>12.3g} {rel:>8}{poor}")
        if self.poorly_determined:
            rows.append(f"  the data do not determine {', '.join(self.poorly_determined)}: "
                        f"standard error above the value")
        return "\n".join(rows)

    def __str__(self) -> str:
        return self.summary()


def _split(name):
    """``"lam@2"`` -> ``("lam", 1)``: the parameter of the second experiment only (1-based,
    as the experiments are numbered in reports); ``"lam"`` -> ``("lam", None)``, shared."""
    base, at, k = name.partition("@")
    return (base, int(k) - 1) if at else (base, None)


def _is_scene(name):
    return _split(name)[0] in th.SCENE_PARAMETERS


def experiment_scenes(names, theta, experiments):
    """The scene parameters (``t0``, ``eps``) of each experiment: a shared one in every
    thinning experiment, a ``NAME@k`` one in experiment ``k`` only; ``{}`` for the others."""
    out = [{} for _ in experiments]
    for n, v in zip(names, theta):
        base, k = _split(n)
        if base not in th.SCENE_PARAMETERS:
            continue
        for i, e in enumerate(experiments):
            if e.protocol == "thinning" and k in (None, i):
                out[i][base] = v
    return out


def experiment_models(model, names, theta, n_experiments):
    """The material of each experiment: the shared parameters ``names`` (values ``theta``)
    replaced in all, a ``NAME@k`` one in experiment ``k`` only (scene parameters, ``t0`` and
    ``eps``, are not the material's and are left out)."""
    kept = [(n, v) for n, v in zip(names, theta) if not _is_scene(n)]
    names, theta = [n for n, _ in kept], [v for _, v in kept]
    shared = {n: v for n, v in zip(names, theta) if _split(n)[1] is None}
    base = replace_parameters(model, shared) if shared else model
    own = [{} for _ in range(n_experiments)]
    for n, v in zip(names, theta):
        b, k = _split(n)
        if k is not None:
            own[k][b] = v
    return [replace_parameters(base, o) if o else base for o in own]


# "auto" weighs an observable relative when its data have one sign and span more than this
# factor (a decade): rheometer data over decades of rate or frequency, whose noise grows with
# the signal; data that change sign (LAOS) or stay within a decade keep their RMS
AUTO_SPAN = 10.0
WEIGHTINGS = ("auto", "rms", "relative")


def _residual_fn(model, names, transforms, experiments, adjoint, solver=None,
                 weighting="auto"):
    scales = []
    for exp in experiments:
        for name, y in exp.data.items():
            if exp.sigma is not None and name in exp.sigma:
                scales.append(exp.sigma[name])
                continue
            # the RMS through the largest value: no square of a large value overflows
            big = jnp.max(jnp.abs(y))
            rms = big * jnp.sqrt(jnp.mean((y / jnp.where(big > 0, big, 1.0)) ** 2))
            rms = jnp.where(rms > 0, rms, 1.0) * jnp.ones_like(y)
            one_sign = jnp.all(y > 0) | jnp.all(y < 0)
            if weighting == "relative":
                scales.append(jnp.where(jnp.all(y != 0), jnp.abs(y), rms))
            elif weighting == "auto":
                spans = jnp.max(jnp.abs(y)) > AUTO_SPAN * jnp.min(jnp.abs(y))
                scales.append(jnp.where(one_sign & spans, jnp.abs(y), rms))
            else:
                scales.append(rms)

    def from_theta(theta, count_missing=False):
        out, missing = [], 0
        for m, scene, exp in zip(experiment_models(model, names, theta, len(experiments)),
                                 experiment_scenes(names, theta, experiments), experiments):
            pred = predict(m, exp, adjoint=adjoint, solver=solver, scene=scene)
            # A trial point without a prediction (no steady state, breakup) costs as if the
            # prediction were 0, with zero gradient, so the optimiser backs away from it.
            out.extend(jnp.where(jnp.isfinite(pred[n]), pred[n], 0.0) - exp.data[n]
                       for n in exp.data)
            missing += sum(jnp.sum(~jnp.isfinite(pred[n])) for n in exp.data)
        r = jnp.concatenate(out) / jnp.concatenate(scales)
        return (r, missing) if count_missing else r

    def from_u(u, args=None):
        theta = [t.forward(ui) for t, ui in zip(transforms, u)]
        return from_theta(theta)

    return from_u, from_theta


# The solves below are filter_jit-ed with the model and the experiments as arguments, so a
# second fit with the same structure (model type, protocols, data sizes, fitted names) reuses
# the compiled code instead of compiling again.


@eqx.filter_jit
def _lm_solve(model, experiments, u0, names, transforms, solver, rtol, atol, max_steps,
              weighting):
    res_u, _ = _residual_fn(model, names, transforms, experiments, diffrax.ForwardMode(), solver,
                            weighting)
    sol = optx.least_squares(res_u, optx.LevenbergMarquardt(rtol=rtol, atol=atol), u0,
                             max_steps=max_steps, throw=False, options={"jac": "fwd"})
    # Levenberg-Marquardt stops only on an accepted step that changes y and f by less than
    # the tolerances. At a minimum reached to round-off every further trial raises the loss
    # in its last digits, is rejected, and the run ends at max_steps although it has
    # converged. Then the Gauss-Newton step from the last point is the test: within the
    # same tolerances (optimistix's max norm), the point is the least-squares minimum.
    u = sol.value
    dx = jnp.linalg.lstsq(jax.jacfwd(res_u)(u), res_u(u))[0]
    stationary = jnp.max(jnp.abs(dx)) <= atol + rtol * jnp.max(jnp.abs(u))
    return u, sol.stats["num_steps"], (sol.result == optx.RESULTS.successful) | stationary


def _optax(method, learning_rate):
    return optax.adam(learning_rate) if method == "adam" else optax.lbfgs()


@eqx.filter_jit
def _optax_step(u, state, model, experiments, names, transforms, solver, method, learning_rate,
                weighting):
    res_u, _ = _residual_fn(model, names, transforms, experiments, None, solver, weighting)

    def loss(u):
        return 0.5 * jnp.sum(res_u(u) ** 2)

    value, grad = jax.value_and_grad(loss)(u)
    opt = _optax(method, learning_rate)
    if method == "lbfgs":
        updates, state = opt.update(grad, state, u, value=value, grad=grad, value_fn=loss)
    else:
        updates, state = opt.update(grad, state, u)
    return optax.apply_updates(u, updates), state, value, grad


@eqx.filter_jit
def _residual_and_jacobian(model, experiments, theta, names, solver, weighting):
    identity = tuple(_Transform("identity", 0.0, 0.0) for _ in names)
    _, res_theta = _residual_fn(model, names, identity, experiments, diffrax.ForwardMode(), solver,
                                weighting)
    def with_aux(th):
        r, missing = res_theta(list(th), count_missing=True)
        return r, (r, missing)

    # one pass of the solves: the residual and the count of missing predictions come with J
    J, (r, missing) = jax.jacfwd(with_aux, has_aux=True)(theta)
    return r, J, missing


def fit(
    model: AbstractMaterial,
    experiments: Experiment | Sequence[Experiment],
    params: Sequence[str],
    *,
    method: str = "levenberg-marquardt",
    bounds: dict | None = None,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    max_steps: int = 200,
    learning_rate: float = 0.05,
    absolute_sigma: bool = False,
    solver=None,
    rank_rtol: float = 1e-8,
    weighting: str = "auto",
) -> FitResult:
    """Fit the parameters ``params`` of ``model`` to ``experiments``.

    A name is shared by all experiments (``"lam"``) or belongs to one (``"lam@2"``: the
    relaxation time of the second experiment, numbered from 1, e.g. a temperature series
    with one modulus and a time per temperature); a parameter is either shared or per
    experiment.

    ``method`` is ``"levenberg-marquardt"`` (optimistix, forward-mode Jacobians through the
    diffrax solves; the default and the fastest for a handful of parameters), ``"adam"`` or
    ``"lbfgs"`` (optax, reverse-mode gradients, ``max_steps`` iterations). ``bounds`` maps a
    name to ``(lo, hi)`` (``hi`` may be None); defaults keep moduli, times and viscosities
    positive, ``alpha`` in (0, 1), ``a`` in (-1, 1) and ``L > sqrt(3)``. The starting point is
    the value in ``model``, which must lie strictly inside the bounds. ``solver`` is the
    diffrax solver of the predictions (default: each protocol's own, Tsit5 except CaBER).
    Standard errors come from the singular value decomposition of ``J`` scaled by the
    parameter values (relative sensitivities): directions with a singular value below
    ``rank_rtol`` times the largest are not determined by the data (1e-8: about the relative
    accuracy of ``J`` through the ODE solves); a parameter with a component along such a
    direction is reported with ``determined[name] = False`` and an infinite standard error,
    never as ``+- 0``.
    ``weighting`` sets the scale of observables without ``sigma``: ``"rms"`` (the data's
    root-mean-square), ``"relative"`` (each point's own magnitude: relative errors, as for
    moduli spanning decades; data with zeros fall back to the RMS) or ``"auto"`` (the
    default: relative for an observable whose data have one sign and span more than a
    decade, ``AUTO_SPAN``, else the RMS). With ``"rms"`` on a flow curve over five decades
    of rate the high-viscosity plateau is fitted by a handful of points and the shear
    thinning not at all: Carreau-Yasuda eta0 came out 33 +- 54 for a true 10.
    Prefer explicit solvers here: under forward-mode differentiation an implicit solver
    differentiates its per-step Newton solves, which fails at a rejected step whose Newton
    iteration diverged.
    """
    ensure_x64()
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    if isinstance(experiments, Experiment):
        experiments = [experiments]
    experiments = list(experiments)
    if not experiments:
        raise ValueError("no experiments to fit")
    names = tuple(params)
    if not names:
        raise ValueError("no parameters to fit")
    if len(set(names)) != len(names):
        raise ValueError("a parameter is named twice")
    bounds = {} if bounds is None else dict(bounds)
    for n in names:
        b, k = _split(n)
        if k is not None and not 0 <= k < len(experiments):
            raise ValueError(f"{n}: there is no experiment {k + 1} (experiments are numbered "
                             f"1 to {len(experiments)})")
        if k is not None and b in names:
            raise ValueError(f"{b} is fitted both shared and per experiment ({n})")
    theta0 = [_start(model, experiments, n) for n in names]
    transforms = [_transform(n, bounds, model) for n in names]
    u0 = []
    for n, t, v in zip(names, transforms, theta0):
        u = t.inverse(_inside(n, t, v))
        if not np.isfinite(np.asarray(u)):
            span = f"({t.lo:g}, {t.hi:g})" if t.kind == "sigmoid" else f"> {t.lo:g}"
            raise ValueError(f"the starting value {n} = {float(v)} is not inside its bounds "
                             f"{span}: start the model there (or pass bounds=)")
        u0.append(u)
    u0 = jnp.stack(u0)
    n_data = sum(int(y.size) for e in experiments for y in e.data.values())
    if n_data <= len(names):
        raise ValueError(f"{n_data} data points cannot determine {len(names)} parameters")

    transforms = tuple(transforms)
    if method == "levenberg-marquardt":
        u_opt, steps, converged = _compile_cache.call(
            _lm_solve, model, experiments, u0, names, transforms, solver, rtol, atol,
            max_steps, weighting)
    elif method in ("adam", "lbfgs"):
        state = _optax(method, learning_rate).init(u0)
        u = u0
        gnorm, value, k = np.inf, np.inf, 0
        for k in range(1, max_steps + 1):  # noqa: B007  (k is the step count after the loop)
            u, state, value, grad = _optax_step(u, state, model, experiments, names, transforms,
                                                solver, method, learning_rate, weighting)
            gnorm, value = float(jnp.max(jnp.abs(grad))), float(value)
            if gnorm < atol + rtol * abs(value):
                break
        u_opt, steps = u, jnp.asarray(k)
        converged = jnp.asarray(gnorm < atol + rtol * abs(value))
    else:
        raise ValueError(f"unknown method {method!r}: use levenberg-marquardt, adam or lbfgs")

    theta = jnp.stack([t.forward(ui) for t, ui in zip(transforms, u_opt)])
    r, J, missing = _compile_cache.call(_residual_and_jacobian, model, experiments, theta,
                                        names, solver, weighting)
    models = experiment_models(model, names, theta, len(experiments))
    shared = {n: v for n, v in zip(names, theta)
              if _split(n)[1] is None and not _is_scene(n)}
    fitted = replace_parameters(model, shared) if shared else model
    missing = int(missing)
    message = "converged" if bool(converged) else "did not converge within max_steps"
    if missing:
        converged = jnp.asarray(False)
        message = (f"{missing} data points have no model prediction at the optimum "
                   "(no steady state or breakup): the fit is not valid")
    rss = jnp.sum(r**2)
    has_sigma = all(e.sigma is not None and set(e.sigma) >= set(e.data) for e in experiments)
    s2 = 1.0 if (absolute_sigma and has_sigma) else rss / (n_data - len(names))
    cov, determined = _covariance(J, theta, s2, rank_rtol)
    stderr = jnp.sqrt(jnp.diag(cov))
    with np.errstate(divide="ignore", invalid="ignore"):
        sd = np.sqrt(np.diag(np.asarray(cov)))
        correlation = np.asarray(cov) / np.outer(sd, sd)
    n_p = len(names)
    if absolute_sigma and has_sigma:
        aic, bic = rss + 2 * n_p, rss + n_p * np.log(n_data)
    else:
        aic = n_data * jnp.log(rss / n_data) + 2 * n_p
        bic = n_data * jnp.log(rss / n_data) + n_p * np.log(n_data)
    lost = [n for n, d in zip(names, determined) if not d]
    if lost:
        message += (f"; the data do not determine {', '.join(lost)} (standard error "
                    "infinite)")
    return FitResult(
        model=fitted,
        models=tuple(models),
        names=names,
        values={n: float(theta[i]) for i, n in enumerate(names)},
        stderr={n: float(stderr[i]) for i, n in enumerate(names)},
        covariance=cov,
        determined={n: bool(d) for n, d in zip(names, determined)},
        correlation=jnp.asarray(correlation),
        chi2_red=rss / (n_data - n_p),
        aic=jnp.asarray(aic),
        bic=jnp.asarray(bic),
        cost=0.5 * rss,
        residuals=r,
        n_data=n_data,
        steps=jnp.asarray(steps),
        converged=jnp.asarray(converged),
        method=method,
        message=message,
    )


def _start(model, experiments, name):
    """The starting value of a fitted name: the material's parameter, or a thinning
    experiment's scene parameter (``t0``, ``eps``: the first thinning experiment's for a shared
    one)."""
    base, k = _split(name)
    if base not in th.SCENE_PARAMETERS:
        return get_parameter(model, base)
    which = range(len(experiments)) if k is None else [k]
    for i in which:
        if experiments[i].protocol == "thinning":
            return jnp.asarray(experiments[i].options[base], jnp.float64)
    where = ("no experiment is" if k is None
             else f"experiment {k + 1} is {experiments[k].protocol}, not")
    raise ValueError(f"{name} is a parameter of the thinning scene, and {where} a thinning "
                     f"experiment")


def _covariance(J, theta, s2, rank_rtol):
    """``s^2 (J^T J)^+`` on the determined subspace, infinite variance along the rest."""
    scale = np.where(np.asarray(theta) != 0, np.abs(np.asarray(theta)), 1.0)
    Js = np.asarray(J) * scale
    if not np.all(np.isfinite(Js)):
        p = Js.shape[1]
        return jnp.full((p, p), jnp.inf), [False] * p
    _, sv, vt = np.linalg.svd(Js, full_matrices=False)
    keep = sv > rank_rtol * (sv[0] if sv.size and sv[0] > 0 else 1.0)
    null = vt[~keep]
    # a parameter is undetermined if a null direction moves it by more than round-off
    determined = [bool(np.all(np.abs(null[:, i]) < 1e-6)) for i in range(Js.shape[1])]
    v = vt[keep].T
    cov = (v / sv[keep] ** 2) @ v.T * float(s2)
    cov = cov * np.outer(scale, scale)
    for i, d in enumerate(determined):
        if not d:
            cov[i, :] = cov[:, i] = np.nan  # no correlation with an undetermined one
            cov[i, i] = np.inf
    return jnp.asarray(cov), determined


def fit_loss(model: AbstractMaterial, experiments, params: Sequence[str], values, *,
         solver=None, weighting: str = "auto") -> Array:
    """``sum r^2 / 2`` at physical parameter ``values`` (differentiable, reverse mode), with
    the residuals weighted as :func:`fit` weighs them."""
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
    if isinstance(experiments, Experiment):
        experiments = [experiments]
    names = tuple(params)
    _, res_theta = _residual_fn(model, names, [_transform(n, {}, model) for n in names],
                                list(experiments), None, solver, weighting)
    return 0.5 * jnp.sum(res_theta(list(values)) ** 2)
