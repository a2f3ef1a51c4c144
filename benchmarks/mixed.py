"""Mixed Euler-Lagrange benchmark (method II) against method I: Fig. 8 of the paper.

    python benchmarks/mixed.py [--parts steps fig8 solid convergence] [--out FILE]

- steps: compile time, wall time per step, Newton iterations and peak memory for the Fig. 3
  scene (Oldroyd-B, lam = inf, G = 0.0119, Oh = 0.79, eps = 0.05, dt = 0.01) at 11 x 301
  and 11 x 801, method II against method I on the same scene (a few steps each);
- fig8: the three materials of Fig. 8 with both methods on one grid: (i) the Fig. 3 scene to
  its steady state, (iii) the Newtonian thread (G = 0, Oh = 0.79) to breakup, with
  h_min(t), the largest difference between the methods, statuses and wall times; for the
  Newtonian pinch the slope d h_min/dt near breakup in units of gamma/eta_s (times Oh);
- solid: (ii) the purely elastic solid (Oh = 0, G = 0.0119) with method II against method I
  at Oh = 0.1, 0.03, 0.01: where each stops and why, and how close they are until then;
- convergence: the elastic solid's h_min at t = 8 (fast inertial collapse, h 0.95 -> 0.73)
  and its energy drift under refinement in xi, in eta and in dt separately: observed orders
  from three-level ratios and wall times (the speed/accuracy table).

Printed and saved as JSON; compare two runs as ratios on the same machine.
"""

import argparse
import json
import platform
import time

import numpy as np
from _common import merge_json, peak_gib

import jaxvisco as jv

INF = float("inf")
FIG3 = dict(G=0.0119, Oh=0.79, eps=0.05)


def run(method, material, **kw):
    """Both methods with fixed steps and the steady test at 1e-6, as this JSON was made (the
    library's defaults since: adaptive method I, steady at 1e-5)."""
    fn = jv.collapse_mixed if method == "mixed" else jv.collapse
    return fn(material, **{"rtol": None, "steady_speed": 1e-6, **kw})


def per_step(method, material, n_xi, n_eta, dt, n_steps):
    kw = dict(eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, dt=dt, t_end=dt * n_steps)
    t0 = time.perf_counter()
    r = run(method, material, **kw)
    wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    r2 = run(method, material, **kw)
    wall2 = time.perf_counter() - t0
    steps = len(r2.history["t"]) - 1
    return {"method": method, "grid": f"{n_eta}x{n_xi}", "unknowns_per_column": r.scene.block,
            "dt": dt, "steps": steps, "compile_s": max(wall - wall2, 0.0),
            "step_s": wall2 / steps,
            "newton_per_step": float(np.mean(r2.history["newton_iterations"][1:])),
            "factorizations_per_step": float(np.mean(r2.history["factorizations"][1:])),
            "status": r2.status, "peak_rss_gib": peak_gib()}


def summary(r, every=1):
    H = r.history
    return {"status": str(r.status), "message": r.message, "wall_s": r.wall_time,
            "steps": int(len(H["t"]) - 1), "t_final": float(H["t"][-1]),
            "h_min_final": float(H["h_min"][-1]),
            "t": H["t"][::every].tolist(), "h_min": H["h_min"][::every].tolist()}


def difference(a, b):
    """Largest |h_min| difference up to the earlier of the two final times (b interpolated
    linearly onto a's accepted times where their steps differ, after rejections)."""
    ta, tb = a.history["t"], b.history["t"]
    t1 = min(ta[-1], tb[-1])
    s = ta <= t1
    hb = np.interp(ta[s], tb, b.history["h_min"])
    return float(np.max(np.abs(a.history["h_min"][s] - hb))), float(t1)


def pinch_slope(r, Oh, window=(0.03, 0.08)):
    """d h_min/dt fitted where window[0] < h_min < window[1], in units of gamma/eta_s."""
    H = r.history
    s = (H["h_min"] > window[0]) & (H["h_min"] < window[1])
    if s.sum() < 3:
        return None
    return float(np.polyfit(H["t"][s], H["h_min"][s], 1)[0] * Oh)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--parts", nargs="+", default=["steps", "fig8", "solid", "convergence"])
    p.add_argument("--grids", nargs="+", default=["11x301", "11x801"])
    p.add_argument("--fig8-grid", default="9x201", help="grid of the Newtonian pinch and solid")
    p.add_argument("--fig3-grid", default="9x101", help="grid of the Fig. 3 scene to steady")
    p.add_argument("--out", default="benchmarks/results/mixed.json")
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor(), "scene": FIG3}
    fig3 = jv.OldroydB(FIG3["G"], INF, FIG3["Oh"])
    solid = jv.OldroydB(FIG3["G"], INF, 0.0)

    if "steps" in args.parts:
        out["steps"] = []
        for g in args.grids:
            ne, nx = (int(v) for v in g.split("x"))
            for method in ("eulerian", "mixed"):
                r = per_step(method, fig3, nx, ne, 0.01, 8)
                out["steps"].append(r)
                print(json.dumps(r))

    ne, nx = (int(v) for v in args.fig8_grid.split("x"))
    if "fig8" in args.parts:
        out["fig8"] = {"grid": args.fig8_grid}
        ne3, nx3 = (int(v) for v in args.fig3_grid.split("x"))
        kw = dict(eps=FIG3["eps"], n_xi=nx3, n_eta=ne3, dt=0.1, t_end=200.0)
        a, b = run("mixed", fig3, **kw), run("eulerian", fig3, **kw)
        d, t_common = difference(a, b)
        out["fig8"]["fig3_scene"] = {"dt": 0.1, "grid": args.fig3_grid, "mixed": summary(a, 10),
                                     "eulerian": summary(b, 10),
                                     "max_h_min_difference": d, "compared_to_t": t_common}
        print("fig3 scene:", a.status, a.message, "|", b.status, b.message, "diff", d)
        newt = jv.Newtonian(FIG3["Oh"])
        kw = dict(eps=FIG3["eps"], n_xi=nx, n_eta=ne, dt=0.05, t_end=300.0, h_break=0.02)
        a, b = run("mixed", newt, **kw), run("eulerian", newt, **kw)
        d, t_common = difference(a, b)
        out["fig8"]["newtonian"] = {
            "dt": 0.05, "mixed": summary(a, 10), "eulerian": summary(b, 10),
            "max_h_min_difference": d, "compared_to_t": t_common,
            "pinch_slope_gamma_over_eta_mixed": pinch_slope(a, FIG3["Oh"]),
            "pinch_slope_gamma_over_eta_eulerian": pinch_slope(b, FIG3["Oh"]),
            "similarity_theory": {"stokes_papageorgiou_1995": 0.0709,
                                  "navier_stokes_eggers_1993": 0.0304}}
        print("newtonian:", a.status, a.message, "|", b.status, b.message, "diff", d,
              "slopes", out["fig8"]["newtonian"]["pinch_slope_gamma_over_eta_mixed"],
              out["fig8"]["newtonian"]["pinch_slope_gamma_over_eta_eulerian"])

    if "solid" in args.parts:
        kw = dict(eps=FIG3["eps"], n_xi=nx, n_eta=ne, dt=0.02, t_end=40.0)
        a = run("mixed", solid, **kw)
        H = a.history
        E = H["kinetic"] + H["elastic"] + H["surface"]
        res = {"grid": args.fig8_grid, "dt": 0.02, "mixed": summary(a, 20),
               "energy_drift_max": float(np.max(np.abs(E - E[0]))),
               "energy_initial": float(E[0]),
               "z_of_h_min_final": float(np.asarray(a.state().z)[np.argmin(a.state().h), 0]),
               "eulerian": {}}
        print("solid, method II:", a.status, a.message)
        for oh in (0.1, 0.03, 0.01):
            b = run("eulerian", jv.OldroydB(FIG3["G"], INF, oh), **kw)
            d, t_common = difference(a, b)
            res["eulerian"][str(oh)] = {**summary(b, 20), "max_h_min_difference": d,
                                        "compared_to_t": t_common}
            print(f"solid, method I at Oh = {oh}:", b.status, b.message[:160], "diff", d)
        out["solid"] = res

    if "convergence" in args.parts:
        t1 = 8.0
        base = dict(n_xi=51, n_eta=7, dt=0.02)
        ladders = {"xi": [dict(base, n_xi=n) for n in (26, 51, 101)],
                   "eta": [dict(base, n_eta=n) for n in (5, 7, 9)],
                   "dt": [dict(base, dt=d) for d in (0.08, 0.04, 0.02)]}
        out["convergence"] = {"t1": t1, "quantity": "h_min(t1) and energy drift E(t1)-E(0)"}
        for name, ladder in ladders.items():
            rows = []
            for kw in ladder:
                t0 = time.perf_counter()
                r = jv.collapse_mixed(solid, eps=0.05, t_end=t1, newton={"ftol": 1e-12}, **kw)
                wall = time.perf_counter() - t0
                H = r.history
                E = H["kinetic"] + H["elastic"] + H["surface"]
                rows.append({**kw, "h_min": float(H["h_min"][-1]),
                             "energy_drift": float(E[-1] - E[0]), "wall_s": wall,
                             "status": str(r.status)})
                print(name, rows[-1])
            h = [r_["h_min"] for r_ in rows]
            e = [r_["energy_drift"] for r_ in rows]
            ratio = lambda v: (v[0] - v[1]) / (v[1] - v[2])  # noqa: E731
            out["convergence"][name] = {
                "rows": rows,
                "observed_order_h_min": float(np.log2(abs(ratio(h)))) if name != "eta" else None,
                "richardson_ratio_h_min": float(ratio(h)),
                "observed_order_energy": float(np.log2(abs(ratio(e)))) if name != "eta" else None,
                "error_estimate_finest_h_min": float(abs(h[1] - h[2]))}

    merge_json(out, args.out)


if __name__ == "__main__":
    main()
