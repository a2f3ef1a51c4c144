"""Discrete relaxation spectra: multi-mode Maxwell (or Oldroyd-B) fits with the number of
modes chosen by an information criterion."""

from collections.abc import Sequence

import equinox as eqx
import numpy as np
from jaxtyping import Array

from ..materials._material import maxwell_modes
from ._fit import Experiment, FitResult, fit


class SpectrumFit(eqx.Module, strict=True):
    """A fitted discrete spectrum: ``G[k]``, ``lam[k]`` (ascending in ``lam``) with standard
    errors, the :class:`FitResult` of the chosen number of modes ``n_modes``, and for every
    number of modes tried the criterion values ``scores[N] = {"aic", "bic", "chi2_red",
    "converged", "determined"}``."""

    n_modes: int = eqx.field(static=True)
    G: Array
    lam: Array
    G_stderr: Array
    lam_stderr: Array
    eta_s: Array
    result: FitResult
    criterion: str = eqx.field(static=True)
    scores: dict = eqx.field(static=True)


def _time_window(experiments):
    """The relaxation times the data can see: 1/omega over the SAOS frequencies, the
    sampled times of transient tests."""
    lo, hi = [], []
    for e in experiments:
        x = np.asarray(e.x)
        if e.protocol == "saos":
            lo.append(1.0 / x.max())
            hi.append(1.0 / x.min())
        elif e.protocol in ("steady-shear",):
            lo.append(1.0 / np.abs(x).max())
            hi.append(1.0 / np.abs(x).min())
        else:
            pos = x[x > 0]
            lo.append(pos.min())
            hi.append(pos.max())
    return min(lo), max(hi)


def _start_moduli(experiments, lam):
    """Moduli for fixed times ``lam`` by linear least squares on the SAOS data in relative
    terms (G' and G'' are linear in the G_k), floored at 1e-3 of the largest; without SAOS
    data, equal moduli at the level of the data."""
    rows, rhs = [], []
    for e in experiments:
        if e.protocol != "saos":
            continue
        wl = np.asarray(e.x)[:, None] * lam[None, :]
        for name, basis in (("g_storage", wl**2 / (1 + wl**2)), ("g_loss", wl / (1 + wl**2))):
            if name in e.data:
                y = np.asarray(e.data[name])
                rows.append(basis / np.abs(y)[:, None])
                rhs.append(np.sign(y))
    if not rows:
        level = max(float(np.max(np.abs(np.asarray(y)))) for e in experiments
                    for y in e.data.values())
        return np.full(lam.shape, level / lam.size)
    g = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    floor = 1e-3 * max(float(np.max(np.abs(g))), 1e-300)
    return np.maximum(g, floor)


def fit_spectrum(
    experiments: Experiment | Sequence[Experiment],
    n_modes: int | str = "auto",
    *,
    max_modes: int | None = None,
    criterion: str = "bic",
    eta_s: float | None = 0.0,
    weighting: str = "relative",
    max_steps: int = 400,
    callback=None,
    fixed: dict | None = None,
    init: dict | None = None,
    **fit_options,
) -> SpectrumFit:
    """Fit a discrete spectrum of ``n_modes`` upper-convected Maxwell modes to
    ``experiments`` (SAOS, and any other protocol), or with ``n_modes="auto"`` each
    ``N = 1, 2, ...`` up to ``max_modes`` (default: two per decade of the data's time window,
    at most 10 and at most (n_data - 1) / 2), keeping the ``N`` of the smallest
    ``criterion`` (``"bic"`` or ``"aic"``) among fits that converged with every parameter
    determined. The search stops after two successive increases.

    The moduli and times are fitted in logarithms (positivity); the times start log-spaced
    over the data's window and the moduli from a linear least-squares fit at those times.
    ``eta_s=None`` fits a solvent viscosity as well (Oldroyd-B modes); a number holds it.
    ``weighting="relative"`` (default) weighs every point by its own magnitude, as moduli
    over decades need; data with ``sigma`` use it instead. ``callback(N, score)`` is called
    after each number of modes (progress).

    With a number of modes, ``fixed`` and ``init`` take mode parameters by name: ``G_k``
    and ``lam_k`` for ``k = 1 .. n_modes``, numbered as the starting times, which ascend
    (and which the fit keeps unless two times cross). ``fixed`` holds a parameter at its
    value (None: at its start), ``init`` starts it there; for instance all ``lam_k`` fixed
    on a grid leaves a linear fit of the moduli.
    """
    if isinstance(experiments, Experiment):
        experiments = [experiments]
    experiments = list(experiments)
    if criterion not in ("aic", "bic"):
        raise ValueError(f"criterion must be 'aic' or 'bic', got {criterion!r}")
    n_data = sum(int(y.size) for e in experiments for y in e.data.values())
    lo, hi = _time_window(experiments)
    free = 1 if eta_s is None else 0
    largest = (n_data - 1 - free) // 2
    if n_modes == "auto":
        decades = max(np.log10(hi / lo), 1.0)
        top = min(int(np.ceil(2 * decades)), 10, largest) if max_modes is None else max_modes
        if top < 1:
            raise ValueError(f"{n_data} data points are too few for a spectrum")
        counts = range(1, top + 1)
    else:
        if not isinstance(n_modes, int | np.integer) or n_modes < 1:
            raise ValueError(f"n_modes must be a positive integer or 'auto', got {n_modes!r}")
        if n_modes > largest:
            raise ValueError(f"{n_data} data points cannot determine {n_modes} modes "
                             f"({2 * n_modes + free} parameters)")
        counts = [int(n_modes)]
    fixed, init = dict(fixed or {}), dict(init or {})
    if (fixed or init) and n_modes == "auto":
        raise ValueError("fixed and init name the parameters of a given number of modes: "
                         "not with n_modes='auto'")
    for what, given in (("fixed", fixed), ("init", init)):
        bad = [n for n in given if _mode_index(n, counts[-1]) is None]
        if bad:
            raise ValueError(f"{what}: {', '.join(map(repr, bad))} name no mode parameter "
                             f"(G_k or lam_k with k = 1 .. {counts[-1]})")
    if set(fixed) & set(init):
        raise ValueError(f"{sorted(set(fixed) & set(init))} both fixed and started")
    fits, scores, rising, best = {}, {}, 0, None
    for N in counts:
        lam = np.geomspace(lo, hi, N) if N > 1 else np.array([np.sqrt(lo * hi)])
        start = {**init, **{n: v for n, v in fixed.items() if v is not None}}
        for n, v in start.items():
            if n.startswith("lam_"):
                lam[_mode_index(n, N)] = v
        G = _start_moduli(experiments, lam)
        for n, v in start.items():
            if n.startswith("G_"):
                G[_mode_index(n, N)] = v
        model = maxwell_modes(G, lam, eta_s=0.1 * _viscosity_level(G, lam)
                              if eta_s is None else eta_s)
        held = {f"modes.{_mode_index(n, N)}.{n.partition('_')[0]}" for n in fixed}
        names = [f"modes.{k}.{p}" for k in range(N) for p in ("G", "lam")
                 if f"modes.{k}.{p}" not in held]
        if eta_s is None:
            names.append("eta_s")
        res = fit(model, experiments, names, weighting=weighting, max_steps=max_steps,
                  **fit_options)
        fits[N] = res
        value = float(res.aic if criterion == "aic" else res.bic)
        ok = bool(res.converged) and all(res.determined.values())
        scores[N] = {"aic": float(res.aic), "bic": float(res.bic),
                     "chi2_red": float(res.chi2_red), "converged": bool(res.converged),
                     "determined": all(res.determined.values())}
        if callback is not None:
            callback(N, scores[N])
        if ok and (best is None or value < scores[best][criterion]):
            best, rising = N, 0
        elif best is not None:
            rising += 1
            if rising >= 2:
                break
    if best is None:  # nothing fully determined: the smallest criterion all the same
        best = min(scores, key=lambda N: scores[N][criterion])
    res = fits[best]
    G = np.array([float(res.model.modes[k].G) for k in range(best)])
    lam = np.array([float(res.model.modes[k].lam) for k in range(best)])
    # a held parameter has no standard error: 0
    dG = np.array([float(res.stderr.get(f"modes.{k}.G", 0.0)) for k in range(best)])
    dlam = np.array([float(res.stderr.get(f"modes.{k}.lam", 0.0)) for k in range(best)])
    order = np.argsort(lam)
    return SpectrumFit(n_modes=best, G=G[order], lam=lam[order], G_stderr=dG[order],
                       lam_stderr=dlam[order], eta_s=np.asarray(res.model.eta_s), result=res,
                       criterion=criterion, scores=scores)


def _mode_index(name: str, n_modes: int) -> int | None:
    """The 0-based mode of ``G_k`` or ``lam_k`` (1-based ``k <= n_modes``), else None."""
    base, _, k = str(name).partition("_")
    if base in ("G", "lam") and k.isdigit() and 1 <= int(k) <= n_modes:
        return int(k) - 1
    return None


def _viscosity_level(G, lam):
    return float(np.sum(np.asarray(G) * np.asarray(lam)))
