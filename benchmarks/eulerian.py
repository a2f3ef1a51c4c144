"""Eulerian thread benchmark (method I): cost per step at the paper's grids, and the Fig. 3
scene to steady state against resolution.

    python benchmarks/eulerian.py [--parts steps scene minimal] [--out FILE]

- steps: compile time, wall time per step, Newton iterations per step for the Fig. 3 scene
  (Oldroyd-B, lam = inf, G = 0.0119, Oh = 0.79, eps = 0.05, dt = 0.05) at 11 x 301, 11 x 801
  and 22 x 1000 (a few steps each; peak memory after each);
- scene: the Fig. 3 scene to steady state (or t_end) at a ladder of resolutions; h_min(t)
  of each against the finest on common times, wall time, so that a user can pick the
  cheapest resolution within a tolerance;
- minimal: the Newtonian thread with and without (passive) polymer fields: what carrying
  only what the scene needs saves per step.

Printed and saved as JSON; compare two runs as ratios on the same machine.
"""

import argparse
import platform
import time

import numpy as np
from _common import peak_gib, write_json

import jaxvisco as jv
from jaxvisco import _eulerian as eu

FIG3 = dict(G=0.0119, Oh=0.79, eps=0.05)


def fig3():
    return jv.OldroydB(FIG3["G"], float("inf"), FIG3["Oh"])


def per_step(material, n_xi, n_eta, dt, n_steps):
    t0 = time.perf_counter()
    run = eu.collapse(material, eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, dt=dt,
                      t_end=dt * n_steps)
    wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    run2 = eu.collapse(material, eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, dt=dt,
                       t_end=dt * n_steps)
    wall2 = time.perf_counter() - t0
    steps = len(run2.history["t"]) - 1
    return {"grid": f"{n_eta}x{n_xi}", "unknowns_per_column": run.scene.block,
            "unknowns": run.scene.block * n_xi, "dt": dt, "steps": steps,
            "compile_s": max(wall - wall2, 0.0), "step_s": wall2 / steps,
            "newton_per_step": float(np.mean(run2.history["newton_iterations"][1:])),
            "status": run2.status, "peak_rss_gib": peak_gib()}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--parts", nargs="+", default=["steps", "minimal", "scene"])
    p.add_argument("--grids", nargs="+", default=["11x301", "11x801", "22x1000"])
    p.add_argument("--ladder", nargs="+", default=["7x51:0.5", "9x101:0.5", "9x101:0.25",
                                                   "11x201:0.25"],
                   help="n_eta x n_xi : dt, coarsest first, the last is the reference")
    p.add_argument("--t-end", type=float, default=200.0)
    p.add_argument("--out", default="benchmarks/results/eulerian.json")
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor(), "scene": FIG3}

    if "steps" in args.parts:
        out["steps"] = []
        for g in args.grids:
            ne, nx = (int(v) for v in g.split("x"))
            rec = per_step(fig3(), nx, ne, 0.05, 3)
            out["steps"].append(rec)
            print(f"steps {rec['grid']:>8}: {rec['unknowns']} unknowns, compile "
                  f"{rec['compile_s']:.1f} s, {rec['step_s']:.2f} s/step, Newton "
                  f"{rec['newton_per_step']:.1f}/step, peak {rec['peak_rss_gib']:.1f} GiB",
                  flush=True)

    if "minimal" in args.parts:
        a = per_step(jv.Newtonian(FIG3["Oh"]), 101, 9, 0.1, 10)
        b = per_step(jv.OldroydB(1e-12, float("inf"), FIG3["Oh"]), 101, 9, 0.1, 10)
        out["minimal"] = {"newtonian": a, "with_polymer_fields": b,
                          "speedup": b["step_s"] / a["step_s"]}
        print(f"minimal 9x101: Newtonian {a['step_s']*1e3:.0f} ms/step ({a['unknowns']} "
              f"unknowns) vs with polymer fields {b['step_s']*1e3:.0f} ms/step "
              f"({b['unknowns']}): {out['minimal']['speedup']:.2f}x", flush=True)

    if "scene" in args.parts:
        runs = []
        for item in args.ladder:
            g, dt = item.split(":")
            ne, nx = (int(v) for v in g.split("x"))
            t0 = time.perf_counter()
            run = eu.collapse(fig3(), eps=FIG3["eps"], n_xi=nx, n_eta=ne, dt=float(dt),
                              t_end=args.t_end, steady_speed=1e-6)
            wall = time.perf_counter() - t0
            runs.append((item, run, wall))
            print(f"scene {item:>12}: {run.status} ({run.message}), h_min final "
                  f"{run.history['h_min'][-1]:.6f}, wall {wall:.0f} s", flush=True)
        ref_t, ref_h = runs[-1][1].history["t"], runs[-1][1].history["h_min"]
        recs = []
        for item, run, wall in runs:
            t, h = run.history["t"], run.history["h_min"]
            tc = t[(t <= min(t[-1], ref_t[-1]))]
            err = float(np.max(np.abs(np.interp(tc, t, h) - np.interp(tc, ref_t, ref_h))))
            recs.append({"run": item, "status": run.status, "message": run.message,
                         "t_final": float(t[-1]), "h_min_final": float(h[-1]),
                         "max_h_min_difference_to_finest": err, "wall_s": wall,
                         "steps": int(len(t) - 1),
                         "volume_drift": float(run.history["volume"][-1] /
                                               run.history["volume"][0] - 1)})
        out["scene"] = recs
        for r in recs:
            print(f"  {r['run']:>12}: |h_min - finest| <= {r['max_h_min_difference_to_finest']:.2e}"
                  f"  wall {r['wall_s']:.0f} s  {r['status']}", flush=True)

    write_json(out, args.out)


if __name__ == "__main__":
    main()
