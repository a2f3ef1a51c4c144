"""Material parameters from a thinning thread, fitted through the thread solvers (issue 34).

    python benchmarks/thinning_fit.py [--parts data fits fast elastic] [--levels 0d 1d 2d]
        [--rtol R]

- data: the synthetic measurement. The De = 60 elasto-capillary thread (Oldroyd-B, G = 0.0395,
  lam = 60, eta_s = 0.79, eps = 0.05) by method I on 9 x 201 (log-conformation, moving mesh),
  h_min at 60 times in [5, T], T = 300; its convergence: the same on 9 x 401 (the largest
  relative difference at the data times); then 1% multiplicative Gaussian noise (seed 0);
- fits: G, lam and eta_s fitted to those data through each level (0d: the filament ODE; 1d:
  the slender-jet level, 201 points, dt = 1; 2d: method I, 9 x 101, dt = 1, data to t = 200,
  where its fixed mesh still holds), started 20% off (G, eta_s low, lam high), by
  Levenberg-Marquardt; per level: values, standard errors, the error against the truth in
  standard errors and in per cent, LM steps, wall time (with compilation, and, but for 2D,
  of a second fit from the same start: compiled); beside it the classical window line fit's
  lambda_E;
- fast: the 1D fit's cost against its knobs on the same data: the default (201 fixed points,
  LM tolerance 1e-10), the tolerance 1e-6 (far below the standard errors of about 1e-2), and
  101 points on the moving mesh at 1e-6; each fitted twice (with compilation, compiled);
- elastic: a lam = inf (elastic) bridge, the Fig. 3 scene (G = 0.0119, Oh = 0.79): h_min of
  method I (9 x 201) to t = 80 with 1% noise, G and eta_s (the Ohnesorge number) fitted
  through the 1D level.

Printed and saved as JSON (benchmarks/results/thinning_fit.json); compare runs as ratios on
one machine.
"""

import argparse
import platform
import time

import numpy as np
from _common import merge_json

import jaxvisco as jv

TRUE = {"G": 0.0395, "lam": 60.0, "eta_s": 0.79}
EPS = 0.05
T_DATA = 300.0
LEVELS = {"0d": {}, "1d": {"n_xi": 201, "dt": 1.0}, "2d": {"n_xi": 101, "n_eta": 9, "dt": 1.0}}
T_LEVEL = {"0d": T_DATA, "1d": T_DATA, "2d": 200.0}
START = {"G": 0.8 * TRUE["G"], "lam": 1.2 * TRUE["lam"], "eta_s": 0.8 * TRUE["eta_s"]}


def reference(material, t, n_xi, t_end):
    r = jv.collapse(material, n_xi=n_xi, n_eta=9, eps=EPS, mesh="moving", t_end=t_end,
                    quiet=True, energy_rtol=None)
    H = r.history
    return np.interp(t, H["t"], H["h_min"]), r


def part_data():
    t = np.linspace(5.0, T_DATA, 60)
    m = jv.OldroydB(**TRUE)
    t0 = time.perf_counter()
    h201, r201 = reference(m, t, 201, T_DATA + 1.0)
    w201 = time.perf_counter() - t0
    h401, r401 = reference(m, t, 401, T_DATA + 1.0)
    rng = np.random.default_rng(0)
    noisy = h201 * (1 + 0.01 * rng.standard_normal(t.size))
    out = {"t": t.tolist(), "h_min_201": h201.tolist(), "h_min_401": h401.tolist(),
           "h_min_noisy": noisy.tolist(), "status_201": str(r201.status),
           "status_401": str(r401.status), "wall_201_s": w201,
           "grid_difference": float(np.max(np.abs(h201 / h401 - 1)))}
    print(f"data: 9x201 vs 9x401 largest relative difference {out['grid_difference']:.2e}; "
          f"h_min {h201[0]:.3f} -> {h201[-1]:.4f}")
    return out


def fit_level(level, t, h, model_start, names, truth, *, resolution=None, rtol=None):
    keep = t <= T_LEVEL[level]
    resolution = LEVELS[level] if resolution is None else resolution
    exp = jv.Experiment("thinning", t[keep], h[keep], fidelity=level, eps=EPS, **resolution)
    tol = {} if rtol is None else {"rtol": rtol, "atol": rtol}
    t0 = time.perf_counter()
    res = jv.fit(model_start, exp, names, **tol)
    first = time.perf_counter() - t0
    second = None
    if level != "2d":  # a 2D fit takes many minutes: timed once, with its compilation
        t0 = time.perf_counter()
        jv.fit(model_start, exp, names, **tol)
        second = time.perf_counter() - t0
    row = {"level": level, "resolution": resolution, "rtol": rtol or 1e-10,
           "points": int(keep.sum()), "t_max": float(t[keep][-1]),
           "converged": bool(res.converged), "message": res.message, "steps": int(res.steps),
           "wall_first_s": first, "wall_compiled_s": second, "wall_per_step_s":
           (second or first) / max(int(res.steps), 1), "chi2_red": float(res.chi2_red),
           "values": res.values, "stderr": res.stderr,
           "error_percent": {n: 100 * (res.values[n] / truth[n] - 1) for n in names},
           "error_in_stderr": {n: (res.values[n] - truth[n]) / res.stderr[n] for n in names}}
    print(f"{level}: " + ", ".join(f"{n} {res.values[n]:.5g} +- {res.stderr[n]:.2g} "
                                   f"({row['error_percent'][n]:+.2f}%)" for n in names)
          + f"; {row['steps']} steps, {first:.1f} s ({second or float('nan'):.1f} s "
            f"compiled), "
            f"{res.message}")
    return row


def part_fits(data, levels, rtol=None):
    t, h = np.asarray(data["t"]), np.asarray(data["h_min_noisy"])
    rows = [fit_level(lv, t, h, jv.OldroydB(**START), list(TRUE), TRUE, rtol=rtol)
            for lv in levels]
    w = jv.window_fit(t, h)
    window = {"lambda_E": w.lambda_E, "stderr": w.stderr, "window": list(w.window),
              "points": w.points, "rule": w.rule,
              "error_percent": 100 * (w.lambda_E / TRUE["lam"] - 1)}
    print(f"window line fit: lambda_E {w.lambda_E:.4g} +- {w.stderr:.2g} "
          f"({window['error_percent']:+.2f}%) over t in {w.window}")
    return rows, window


# the 1D fit's cost against its knobs, on the same data and machine: the optimiser's
# tolerance (LM stops when a step changes the parameters by less than rtol relative; the
# standard errors are about 1e-2) and the mesh (101 moving points for 201 fixed ones)
FAST = [({"n_xi": 201, "dt": 1.0}, None), ({"n_xi": 201, "dt": 1.0}, 1e-6),
        ({"n_xi": 101, "dt": 1.0, "mesh": "moving"}, 1e-6)]


def part_fast(data):
    t, h = np.asarray(data["t"]), np.asarray(data["h_min_noisy"])
    return [fit_level("1d", t, h, jv.OldroydB(**START), list(TRUE), TRUE, resolution=res,
                      rtol=rtol) for res, rtol in FAST]


def part_elastic():
    truth = {"G": 0.0119, "eta_s": 0.79}
    m = jv.OldroydB(G=truth["G"], lam=float("inf"), eta_s=truth["eta_s"])
    t = np.linspace(2.0, 80.0, 40)
    r = jv.collapse(m, n_xi=201, n_eta=9, eps=EPS, t_end=81.0, quiet=True)
    h = np.interp(t, r.history["t"], r.history["h_min"])
    rng = np.random.default_rng(1)
    noisy = h * (1 + 0.01 * rng.standard_normal(t.size))
    start = jv.OldroydB(G=0.8 * truth["G"], lam=float("inf"), eta_s=1.2 * truth["eta_s"])
    row = fit_level("1d", t, noisy, start, list(truth), truth)
    row["plateau_data"] = float(h[-1])
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", nargs="+", default=["data", "fits", "fast", "elastic"])
    ap.add_argument("--levels", nargs="+", default=["0d", "1d", "2d"])
    ap.add_argument("--out", default="benchmarks/results/thinning_fit.json")
    ap.add_argument("--rtol", type=float, default=None,
                    help="the fits part's LM tolerance (default: fit's, 1e-10)")
    a = ap.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor(),
           "truth": TRUE, "start": START, "eps": EPS}
    if "data" in a.parts:
        out["data"] = part_data()
        merge_json(out, a.out)
    if "fits" in a.parts:
        import json
        from pathlib import Path

        data = out.get("data") or json.loads(Path(a.out).read_text())["data"]
        rows, window = part_fits(data, a.levels, a.rtol)
        try:
            old = {r["level"]: r for r in json.loads(Path(a.out).read_text()).get("fits", [])}
        except (OSError, ValueError):
            old = {}
        old.update({r["level"]: r for r in rows})
        out["fits"] = [old[lv] for lv in ("0d", "1d", "2d") if lv in old]
        out["window"] = window
        merge_json(out, a.out)
    if "fast" in a.parts:
        import json
        from pathlib import Path

        data = out.get("data") or json.loads(Path(a.out).read_text())["data"]
        out["fast"] = part_fast(data)
        merge_json(out, a.out)
    if "elastic" in a.parts:
        out["elastic"] = part_elastic()
        merge_json(out, a.out)


if __name__ == "__main__":
    main()
