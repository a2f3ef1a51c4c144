"""Fitting benchmark: the issue-15 cases, each fitted twice in one process (the first fit
compiles, the second, on data with another noise draw and so the same structure, reuses the
compiled code), with the recovery of the generating parameters in standard errors; and a CLI
fit run twice in new processes against one compilation cache.

    python benchmarks/fitting.py [--out benchmarks/results/fitting.json] [--skip-cli]

Compare two runs as ratios of these numbers on the same machine.
"""

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import merge_json

import jaxvisco as jv
from jaxvisco import rheometry as rh


def _noisy(y, noise, rng):
    y = np.asarray(y)
    return y * (1 + noise * rng.standard_normal(y.shape))


def joint_giesekus(seed):
    truth = jv.Giesekus(2.0, 1.5, 0.3, eta_s=0.1)
    rng = np.random.default_rng(seed)
    ts = np.linspace(0.1, 8, 30)
    exps = []
    for rate in (0.3, 1.0, 3.0):
        r = rh.startup_shear(truth, rate, ts)
        sx, n1 = _noisy(r.sigma_xy, 0.01, rng), _noisy(r.n1, 0.01, rng)
        exps.append(jv.Experiment("startup-shear", ts, {"sigma_xy": sx, "n1": n1},
                                  sigma={"sigma_xy": 0.01 * np.abs(sx) + 1e-4,
                                         "n1": 0.01 * np.abs(n1) + 1e-4}, rate=rate))
    w = np.geomspace(1e-2, 1e2, 25)
    s = rh.saos(truth, w)
    gp, gpp = _noisy(s.g_storage, 0.01, rng), _noisy(s.g_loss, 0.01, rng)
    exps.append(jv.Experiment("saos", w, {"g_storage": gp, "g_loss": gpp},
                              sigma={"g_storage": 0.01 * gp, "g_loss": 0.01 * gpp}))

    def run():
        res = jv.fit(jv.Giesekus(1.0, 1.0, 0.2, eta_s=0.05), exps, ["G", "lam", "alpha", "eta_s"],
                     absolute_sigma=True)
        return res, {"G": 2.0, "lam": 1.5, "alpha": 0.3, "eta_s": 0.1}

    return run


def spectrum(seed, n_modes):
    G, lam = np.array([1e4, 3e3, 1e3, 2e2]), np.array([1e-3, 1e-2, 1e-1, 1.0])
    w = np.geomspace(0.3, 3e3, 41)
    r = rh.saos(jv.maxwell_modes(G, lam), w)
    rng = np.random.default_rng(seed)
    gp, gpp = _noisy(r.g_storage, 0.02, rng), _noisy(r.g_loss, 0.02, rng)
    exp = jv.Experiment("saos", w, {"g_storage": gp, "g_loss": gpp},
                        sigma={"g_storage": 0.02 * gp, "g_loss": 0.02 * gpp})

    def run():
        fit = jv.fit_spectrum(exp, n_modes, absolute_sigma=True)
        truth = {f"G_{k + 1}": g for k, g in enumerate(G)} | {
            f"lam_{k + 1}": t for k, t in enumerate(lam)}
        est = {f"G_{k + 1}": (float(fit.G[k]), float(fit.G_stderr[k])) for k in range(fit.n_modes)}
        est |= {f"lam_{k + 1}": (float(fit.lam[k]), float(fit.lam_stderr[k]))
                for k in range(fit.n_modes)}
        return fit.result, truth, est, fit

    return run


def flow_curve(seed, truth, start, observable):
    rates = np.geomspace(1e-3, 1e2, 30)
    y = _noisy(getattr(rh.steady_shear(truth, rates), observable), 0.02,
               np.random.default_rng(seed))
    exp = jv.Experiment("steady-shear", rates, {observable: y}, sigma={observable: 0.02 * y})
    names = jv.parameter_names(truth)

    def run():
        res = jv.fit(start, exp, names, absolute_sigma=True)
        return res, {n: float(getattr(truth, n)) for n in names}

    return run


def creep_laos(seed, protocol):
    truth = jv.OldroydB(2.0, 1.5, eta_s=0.1)
    rng = np.random.default_rng(seed)
    if protocol == "creep":
        ts = np.linspace(0.0, 6.0, 25)
        J = _noisy(rh.creep(truth, 0.7, ts).compliance, 0.01, rng)
        exp = jv.Experiment("creep", ts[1:], {"compliance": J[1:]},
                            sigma={"compliance": 0.01 * J[1:]}, stress=0.7)
    else:
        ts = np.linspace(0.05, 6.0, 40)
        r = rh.laos(truth, 2.0, 3.0, ts)
        scale = float(np.max(np.abs(r.sigma_xy)))
        sx = np.asarray(r.sigma_xy) + 0.01 * scale * rng.standard_normal(ts.size)
        exp = jv.Experiment("laos", ts, {"sigma_xy": sx},
                            sigma={"sigma_xy": np.full(ts.size, 0.01 * scale)},
                            strain=2.0, omega=3.0)

    def run():
        res = jv.fit(jv.OldroydB(1.0, 1.0, eta_s=0.1), exp, ["G", "lam"], absolute_sigma=True)
        return res, {"G": 2.0, "lam": 1.5}

    return run


def _record(first, second):
    """Times of the two fits and, for the second, the distance of each parameter from the
    truth in standard errors."""
    t0 = time.perf_counter()
    out0 = first()
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = second()
    t_second = time.perf_counter() - t0
    res, truth = out[0], out[1]
    est = out[2] if len(out) > 2 else {n: (float(res.values[n]), float(res.stderr[n]))
                                       for n in truth}
    sigmas = {n: abs(v - truth[n]) / e for n, (v, e) in est.items() if n in truth}
    rec = {"first_fit_s": t_first, "second_fit_s": t_second,
           "compile_s_estimate": max(t_first - t_second, 0.0),
           "converged": bool(res.converged), "chi2_red": float(res.chi2_red),
           "steps": int(res.steps), "error_in_stderr": sigmas,
           "max_error_in_stderr": max(sigmas.values()) if sigmas else None}
    if len(out) > 3:
        rec["n_modes"] = out[3].n_modes
        rec["scores"] = {str(k): v for k, v in out[3].scores.items()}
    del out0
    print(f"  first {t_first:6.2f} s, second {t_second:6.2f} s, max |error| "
          f"{rec['max_error_in_stderr']:.2f} stderr, chi2_red {rec['chi2_red']:.3f}")
    return rec


def cli_cache(tmp):
    """The joint Giesekus CLI fit twice, each in a new process, with one fresh cache."""
    truth = jv.Giesekus(2.0, 1.5, 0.3, eta_s=0.1)
    ts = np.linspace(0.1, 8, 30)
    r = rh.startup_shear(truth, 1.0, ts)
    s1 = Path(tmp) / "s1.csv"
    s1.write_text("t,sigma_xy,n1\n" + "\n".join(
        f"{t:.17g},{a:.17g},{b:.17g}" for t, a, b in zip(ts, r.sigma_xy, r.n1)) + "\n")
    w = np.geomspace(0.1, 100, 20)
    s = rh.saos(truth, w)
    s2 = Path(tmp) / "saos.csv"
    s2.write_text("omega,g_storage,g_loss\n" + "\n".join(
        f"{x:.17g},{a:.17g},{b:.17g}" for x, a, b in zip(w, s.g_storage, s.g_loss)) + "\n")
    runs = []
    for k in range(3):
        out = Path(tmp) / f"o{k}.json"
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "jaxvisco.cli", "fit", "--data",
                        f"{s1}:startup-shear:rate=1", "--data", f"{s2}:saos", "--model",
                        "giesekus", "--fit", "G,lam,alpha", "--fixed", "eta_s=0.1",
                        "--cache-dir", str(Path(tmp) / "cache"), "--json", str(out)],
                       check=True, capture_output=True)
        wall = time.perf_counter() - t0
        runs.append({"process_s": wall, "fit_s": json.loads(out.read_text())["wall_time_s"]})
        print(f"  CLI run {k + 1}: process {wall:.1f} s, fit phase {runs[-1]['fit_s']:.2f} s")
    return {"runs": runs,
            "process_speedup": runs[0]["process_s"] / min(r["process_s"] for r in runs[1:]),
            "fit_phase_speedup": runs[0]["fit_s"] / min(r["fit_s"] for r in runs[1:])}


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "fitting.json"))
    p.add_argument("--skip-cli", action="store_true")
    args = p.parse_args()
    cases = {
        "joint_giesekus_startup3_saos": (joint_giesekus(1), joint_giesekus(2)),
        "spectrum_4_modes": (spectrum(1, 4), spectrum(2, 4)),
        "spectrum_auto_bic": (spectrum(1, "auto"), spectrum(2, "auto")),
        "carreau_yasuda": tuple(flow_curve(s, jv.CarreauYasuda(10.0, 0.05, 2.0, 1.5, 0.35),
                                           jv.CarreauYasuda(5.0, 0.01, 1.0, 2.0, 0.5), "eta")
                                for s in (1, 2)),
        "herschel_bulkley": tuple(flow_curve(s, jv.HerschelBulkley(3.0, 1.2, 0.6),
                                             jv.HerschelBulkley(1.0, 1.0, 0.5), "sigma_xy")
                                  for s in (1, 2)),
        "creep_oldroyd_b": (creep_laos(1, "creep"), creep_laos(2, "creep")),
        "laos_oldroyd_b": (creep_laos(1, "laos"), creep_laos(2, "laos")),
    }
    out = {"machine": platform.processor() or platform.machine(), "cases": {}}
    for name, (a, b) in cases.items():
        print(name)
        out["cases"][name] = _record(a, b)
    if not args.skip_cli:
        print("cli_second_process")
        with tempfile.TemporaryDirectory() as tmp:
            out["cli_second_process"] = cli_cache(tmp)
    merge_json(out, args.out)


if __name__ == "__main__":
    main()
