"""Fig. 5 of the paper at its resolution: the elastic equilibrium at G = 0.0119 on
11 x 2001 against the lam = inf Oldroyd-B steady state of method I (the Fig. 3 scene).

Parts (``--parts``):

- equilibrium: continuation from G = 100 to 0.0119 on 11 x 2001 (chord Newton), then one
  full-Newton solve at G = 0.0119 from the secant predictor of the last two states, whose
  residual history shows the quadratic convergence; wall time, h_min, volume error.
- method1: the Fig. 3 run (G = 0.0119, Oh = 0.79, lam = inf, eps = 0.05) on 11 x N_xi
  (default 1001, the paper's 1000 points for method I) with dt = 0.1 to t = T; its shape
  against the equilibrium (cubic spline through the Lagrangian surface points), and
  ``fig5.png``.

Results are printed and saved as JSON (parts merge into the existing file); compare two
runs as ratios on the same machine.
"""

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
from _common import peak_gib, write_json

import jaxvisco as jv
from jaxvisco.thread import _eulerian as eu
from jaxvisco.thread._plots import comparison_figure

G = 0.0119
HERE = Path(__file__).parent / "results"


def equilibrium(n_xi, n_eta):
    t0 = time.perf_counter()
    res = jv.elastic_equilibrium([0.1, G], n_xi=n_xi, n_eta=n_eta,
                                 progress=lambda m: print("  " + m, flush=True))
    wall = time.perf_counter() - t0
    if res.status != "completed":
        return res, None, {"status": res.status, "message": res.message, "wall_s": wall}
    a, b = res.path[-3], res.path[-2]
    w = np.log(G / b.G) / np.log(b.G / a.G)
    guess = b.u + w * (b.u - a.u)  # the secant predictor of the continuation
    t1 = time.perf_counter()
    full = jv.elastic_equilibrium(G, n_xi=n_xi, n_eta=n_eta, G_start=G, guess=guess,
                                  chord=False)
    st = full.at(G)
    rec = {"grid": f"{n_eta}x{n_xi}", "status": res.status, "message": res.message,
           "continuation_wall_s": wall, "attempts": len(res.steps),
           "rejected": sum(not s.converged for s in res.steps),
           "h_min": res.at(G).h_min, "h_min_full_newton": st.h_min,
           "volume_error": abs(st.volume / st.volume_reference - 1),
           "full_newton_wall_s": time.perf_counter() - t1,
           "full_newton_residuals": [float(r) for r in st.residuals],
           "chord_newton_residuals_last_step": [float(r) for r in res.at(G).residuals],
           "peak_rss_gib": peak_gib()}
    return res, st, rec


def method1(n_xi, n_eta, t_end, dt, st):
    from scipy.interpolate import CubicSpline

    t0 = time.perf_counter()
    run = eu.collapse(jv.OldroydB(G, float("inf"), 0.79), eps=0.05, n_xi=n_xi, n_eta=n_eta,
                      dt=dt, t_end=t_end, rtol=None, steady_speed=1e-6)
    wall = time.perf_counter() - t0
    s = run.state()
    z, h = np.asarray(s.z[:, -1]), np.asarray(s.h)
    rec = {"grid": f"{n_eta}x{n_xi}", "dt": dt, "t_end": float(run.history["t"][-1]),
           "status": run.status, "message": run.message, "wall_s": wall,
           "h_min": float(h.min()), "max_speed_end": float(run.history["max_speed"][-1]),
           "steps": len(run.history["t"]) - 1, "peak_rss_gib": peak_gib()}
    if st is not None:
        h_eq = CubicSpline(st.z_surface, st.h, bc_type="clamped")
        d = h - h_eq(z)
        rec.update(shape_max_difference=float(np.max(np.abs(d))),
                   shape_max_difference_at_z=float(z[np.argmax(np.abs(d))]),
                   h_min_difference=float(h.min() - st.h_min))
    return run, rec


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--parts", nargs="+", default=["equilibrium", "method1"])
    p.add_argument("--eq-grid", default="11x2001")
    p.add_argument("--m1-grid", default="11x1001")
    p.add_argument("--t-end", type=float, default=100.0)
    p.add_argument("--dt", type=float, default=0.1)
    p.add_argument("--out", default=str(HERE / "fig5.json"))
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor()}
    ne, nx = (int(v) for v in args.eq_grid.split("x"))
    st = None
    if "equilibrium" in args.parts or "method1" in args.parts:
        _, st, rec = equilibrium(nx, ne)
        if "equilibrium" in args.parts:
            out["equilibrium"] = rec
        print("equilibrium", json.dumps(rec), flush=True)
    if "method1" in args.parts:
        ne1, nx1 = (int(v) for v in args.m1_grid.split("x"))
        run, rec = method1(nx1, ne1, args.t_end, args.dt, st)
        out["method1"] = rec
        print("method1", json.dumps(rec), flush=True)
        if st is not None:
            comparison_figure(st, run, HERE / "fig5.png")
            print("wrote", HERE / "fig5.png")
    try:
        old = json.loads(Path(args.out).read_text())
    except (OSError, ValueError):
        old = {}
    write_json({**old, **out}, args.out)


if __name__ == "__main__":
    main()
