"""Eulerian thread benchmark (method I): cost per step at the paper's grids, and the Fig. 3
scene to steady state against resolution.

    python benchmarks/eulerian.py [--parts assembly steps minimal adaptive fig3 scene
                                          convergence models extremes]
                                  [--out FILE]

- assembly: one BDF step's Jacobian on the Fig. 3 scene at each grid, coloured (5 b JVPs of
  the residual) against the chain rule on the local form, with the factor and a solve;
- steps: compile time, wall time per step, Newton iterations per step for the Fig. 3 scene
  (Oldroyd-B, lam = inf, G = 0.0119, Oh = 0.79, eps = 0.05, dt = 0.05) at 11 x 301, 11 x 801
  and 22 x 1000 (a few steps each; peak memory after each);
- linear: the growth rate of an eps = 1e-4 thread with the default steps under each error
  scale, against fixed steps and linear theory;
- adaptive: the main job's scene (9 x 201) to steady with fixed steps and with adaptive
  steps, each change of the step control switched on in turn: steps, factorizations, Newton
  iterations, wall time and the time-step error of h_min(60) against dt -> 0;
- fig3: the paper's 22 x 1000 Fig. 3 run to t = 100 with adaptive steps (rtol 1e-4), wall
  time with compilation, against the converged elastic equilibrium; fig3-fixed (not in the
  default parts: 15 minutes) the same with the fixed dt = 0.05 of before; fig3-coloured the
  adaptive run with the coloured assembly of before (the chain rule's gain in one run);
  fig3-scan the adaptive run with the one-scan block LU instead of the two-ended one;
- scene: the Fig. 3 scene to steady state (or t_end) at a ladder of resolutions; h_min(t)
  of each against the finest on common times, wall time, so that a user can pick the
  cheapest resolution within a tolerance;
- minimal: the Newtonian thread with and without (passive) polymer fields: what carrying
  only what the scene needs saves per step;
- convergence: h_min at fixed times (t = 16 and 22, during the collapse) under refinement in
  xi, in eta and in dt separately, with observed orders from three-level Richardson ratios,
  and wall time per run (the speed/accuracy table);
- models: Johnson-Segalman (lam = inf, a = 1, 0.9, 0.7; Figs. 6-7), Oldroyd-B with a finite
  lam in the elasto-capillary regime (the exponential thinning rate against 1/(3 lam)),
  FENE-P and Giesekus threads, each with its status and what it did;
- extremes: small Oh (0.1, 0.01), large Oh (10) and a tiny eps at G = 0.0119: status,
  message and how far each got.

Printed and saved as JSON; compare two runs as ratios on the same machine.
"""

import argparse
import platform
import time
from pathlib import Path

import jax
import numpy as np
from _common import merge_json, peak_gib, timed

import jaxvisco as jv
from jaxvisco.solver import _bdf
from jaxvisco.thread import _eulerian as eu

FIG3 = dict(G=0.0119, Oh=0.79, eps=0.05)


def fig3():
    return jv.OldroydB(FIG3["G"], float("inf"), FIG3["Oh"])


def per_step(material, n_xi, n_eta, dt, n_steps):
    t0 = time.perf_counter()
    run = eu.collapse(material, eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, dt=dt,
                      t_end=dt * n_steps, rtol=None)
    wall = time.perf_counter() - t0
    stamps = []
    t0 = time.perf_counter()
    run2 = eu.collapse(material, eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, dt=dt, rtol=None,
                       t_end=dt * n_steps, progress=lambda *a: stamps.append(time.perf_counter()))
    wall2 = time.perf_counter() - t0
    steps = len(run2.history["t"]) - 1
    # wall time of the steps that reused the factors (no factorization) and of those that
    # factored: what a long run costs per step once the Jacobian settles, and at worst
    each = np.diff(np.concatenate([[t0], stamps]))
    nf = run2.history["factorizations"][1:]
    reuse = each[nf == 0]
    fresh = each[nf > 0]
    return {"grid": f"{n_eta}x{n_xi}", "unknowns_per_column": run.scene.block,
            "unknowns": run.scene.block * n_xi, "dt": dt, "steps": steps,
            "compile_s": max(wall - wall2, 0.0), "step_s": wall2 / steps,
            "step_s_reusing_factors": float(np.median(reuse)) if reuse.size else float("nan"),
            "step_s_factoring": float(np.median(fresh)) if fresh.size else float("nan"),
            "newton_per_step": float(np.mean(run2.history["newton_iterations"][1:])),
            "factorizations_per_step": float(np.mean(nf)),
            "status": run2.status, "peak_rss_gib": peak_gib()}


def assembly(grids):
    """The Jacobian of a BDF step on the Fig. 3 scene at rest-plus-perturbation: coloured
    assembly (5 b JVPs of the residual, the method before) against the chain rule on the local
    form, each jitted, median of 3 after compilation; with the scan LU factor and one solve for
    scale, and the largest difference between the two Jacobians."""
    import jax.numpy as jnp

    from jaxvisco.solver import _banded as bd

    recs = []
    for g in grids:
        ne, nx = (int(v) for v in g.split("x"))
        scene = eu.Scene(fig3(), n_xi=nx, n_eta=ne, eps=FIG3["eps"])
        u = scene.initial_state()
        u_dot = jnp.zeros_like(u)
        z, c, mat = jnp.zeros((0,)), 30.0, fig3()  # c = a0/dt of BDF2 at dt = 0.05
        res, jac = eu.make_residual(scene), eu.make_jacobian(scene)
        F = lambda v, g, a: res(u_dot + c * (v - u), v, g, 0.0, a)
        coloured = jax.jit(lambda u, m: bd.assemble(F, u, z, m))
        chain = jax.jit(lambda u, m: jac(u_dot, u, z, 0.0, m, c))
        fac = jax.jit(bd.factor)
        sol = jax.jit(lambda F_, r: bd.solve(F_, r, z)[0])
        rec = {"grid": g, "unknowns_per_column": scene.block}
        for name, f in (("coloured", lambda: coloured(u, mat)), ("chain", lambda: chain(u, mat))):
            first, rec[f"{name}_s"] = timed(f, repeats=3)
            rec[f"{name}_compile_s"] = max(first - rec[f"{name}_s"], 0.0)
        Jc, Jr = coloured(u, mat), chain(u, mat)
        rec["max_relative_difference"] = float(jnp.max(jnp.abs(Jc.bands - Jr.bands))
                                               / jnp.max(jnp.abs(Jc.bands)))
        del Jc
        _, rec["factor_s"] = timed(lambda: fac(Jr), repeats=3)
        F_ = fac(Jr)
        _, rec["solve_s"] = timed(lambda: sol(F_, u), repeats=3)
        rec["speedup"] = rec["coloured_s"] / rec["chain_s"]
        rec["peak_rss_gib"] = peak_gib()
        recs.append(rec)
        print(f"assembly {g:>8} (b = {scene.block}): coloured {rec['coloured_s']:.3f} s, chain "
              f"{rec['chain_s']:.3f} s ({rec['speedup']:.1f}x), factor {rec['factor_s']:.3f} s, "
              f"solve {rec['solve_s']*1e3:.0f} ms, difference {rec['max_relative_difference']:.1e}",
              flush=True)
    return recs


# The step control's changes of issues 13 and 29, switched on one at a time (each row keeps
# the ones above it): integrator options of jaxvisco.solver._bdf.integrate and the error scale
STATE = {"error_scale": "state"}
ADAPTIVE_STAGES = (
    ("error control only (before)", {"newton_safety": None, "hold": (1.0, 1.0),
                                      "reuse_change": 0.2}, STATE),
    ("+ Newton tolerance from the error", {"hold": (1.0, 1.0), "reuse_change": 0.2}, STATE),
    ("+ hold band", {"reuse_change": 0.2}, STATE),
    ("+ factors kept across a doubled step", {}, STATE),
    ("+ error relative to the deviation (defaults)", {}, {}),
)


def _steady_run(n_xi, n_eta, **kw):
    """The Fig. 3 scene as the CLI runs it (to steady at 1e-5 or t = 1000), twice in this
    process: the second run's wall time is the stepping alone (compiled code cached)."""
    kw = {"t_end": 1000.0, "steady_speed": 1e-5, "dt": 0.05, "rtol": None, **kw}
    walls = []
    for _ in range(2):
        t0 = time.perf_counter()
        run = eu.collapse(fig3(), eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, **kw)
        walls.append(time.perf_counter() - t0)
    rec = _summary(run, walls[1])
    rec.update(first_run_s=walls[0], newton_iterations=int(np.sum(run.history[
        "newton_iterations"][1:])), h_min_60=_h_at(run, [60.0])[0])
    return rec


def linear(n_xi=61, n_eta=9, t_end=24.0, window=(12.0, 24.0)):
    """The growth rate of a small (eps = 1e-4) perturbation with the default steps (rtol
    1e-4 from dt = 0.05) under each error scale, against fixed dt = 0.05 and linear theory
    (Newtonian: the Rayleigh-Chandrasekhar root 0.129127; Oldroyd-B lam = inf: the
    Kelvin-Voigt 0.11860, which the window does not reach yet: a slower mode remains)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from helpers import linear_growth_rate

    recs = []
    for name, mat, G in (("newtonian", jv.Newtonian(0.79), 0.0),
                         ("oldroyd-b lam=inf", fig3(), 0.0119)):
        theory = linear_growth_rate(0.5, 0.79, G)
        rates = {}
        for label, kw in (("fixed dt 0.05", {"rtol": None}),
                          ("rtol 1e-4, |u| scale (before)", {"rtol": 1e-4, **STATE}),
                          ("rtol 1e-4, deviation scale (default)", {"rtol": 1e-4})):
            t0 = time.perf_counter()
            run = eu.collapse(mat, eps=1e-4, n_xi=n_xi, n_eta=n_eta, dt=0.05, t_end=t_end,
                              steady_speed=1e-5, output_dt=0.5, **kw)
            wall = time.perf_counter() - t0
            O = run.output
            m = (O["t"] >= window[0]) & (O["t"] <= window[1])
            rate = float(np.polyfit(O["t"][m], np.log(1 - O["h_min"][m]), 1)[0])
            rates[label] = rate
            recs.append({"material": name, "steps": label, "rate": rate, "theory": theory,
                         "error_vs_theory": rate / theory - 1,
                         "error_vs_fixed": rate / rates["fixed dt 0.05"] - 1,
                         "accepted_steps": int(len(run.history["t"]) - 1),
                         "rejected": run.rejected, "wall_s_with_compile": wall})
            r = recs[-1]
            print(f"linear {name:<18} {label:<38} rate {rate:.6f}: {r['error_vs_theory']:+.2e} "
                  f"vs theory, {r['error_vs_fixed']:+.2e} vs fixed, {r['accepted_steps']} "
                  f"steps", flush=True)
    return {"grid": f"{n_eta}x{n_xi}", "eps": 1e-4, "t_end": t_end, "window": list(window),
            "runs": recs}


def adaptive(n_xi=201, n_eta=9, rtols=(1e-4, 1e-5)):
    """What each change of the step control buys on the main job's scene (to steady), and
    the time-step error of h_min(60): against the dt -> 0 value from fixed steps 0.05 and
    0.025 (Richardson, second order; their own difference 1e-5 says how well)."""
    refs = {}
    for dt in (0.05, 0.025):
        run = eu.collapse(fig3(), eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, dt=dt, t_end=60.0,
                          rtol=None)
        refs[dt] = _h_at(run, [60.0])[0]
    h0 = refs[0.025] + (refs[0.025] - refs[0.05]) / 3
    rows = []
    fixed = _steady_run(n_xi, n_eta, dt=0.1)
    rows.append({"config": "fixed dt = 0.1 (the main job before)", "rtol": None, **fixed})
    for name, opts, kw in ADAPTIVE_STAGES:
        rows.append({"config": name, "rtol": 1e-4,
                     **_steady_run(n_xi, n_eta, rtol=1e-4, integrator=dict(opts), **kw)})
    for rtol in rtols[1:]:
        rows.append({"config": "defaults", "rtol": rtol, **_steady_run(n_xi, n_eta, rtol=rtol)})
    for r in rows:
        r["h_min_60_error"] = r["h_min_60"] - h0
        print(f"adaptive {n_eta}x{n_xi} {r['config']:<50} rtol {r['rtol']}: {r['status']} at "
              f"t = {r['t_final']:.0f}, {r['steps']} steps, {r['factorizations']} factorizations,"
              f" {r['newton_iterations']} Newton, {r['wall_s']:.1f} s (first run "
              f"{r['first_run_s']:.1f} s), h_min(60) error {r['h_min_60_error']:+.1e}",
              flush=True)
    return {"grid": f"{n_eta}x{n_xi}", "h_min_60_dt_to_0": h0,
            "h_min_60_fixed": {str(k): v for k, v in refs.items()}, "runs": rows}


def fig3_paper(n_xi=1000, n_eta=22, t_end=100.0, rtol=1e-4, assembly="chain", factor=None):
    """The paper's Fig. 3 run (22 x 1000) to t = 100 with adaptive steps (or, rtol None, the
    fixed dt = 0.05 of before), from a cold start (compilation included), and its plateau
    against the converged elastic equilibrium; ``assembly="colouring"`` builds the Jacobian
    as before the chain rule; ``factor`` the factorization (None: the run's default, at this
    grid the two-ended one on two cores)."""
    jax.clear_caches()
    t0 = time.perf_counter()
    run = eu.collapse(fig3(), eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, dt=0.05, t_end=t_end,
                      rtol=rtol, assembly=assembly, integrator={"factor": factor})
    wall = time.perf_counter() - t0
    rec = {"grid": f"{n_eta}x{n_xi}", "rtol": rtol, "assembly": assembly,
           "factor": _bdf.factor_method(factor, n_xi, run.scene.block),
           "block": run.scene.block,
           **_summary(run, wall),
           "newton_iterations": int(np.sum(run.history["newton_iterations"][1:])),
           "h_min_60": _h_at(run, [60.0])[0], "peak_rss_gib": peak_gib()}
    eq = jv.elastic_equilibrium(FIG3["G"], n_xi=1001, n_eta=11).at(FIG3["G"])
    rec["h_min_difference_to_equilibrium"] = rec["h_min_final"] - float(np.min(eq.h))
    print(f"fig3 {rec['grid']} rtol {rtol} ({assembly}, {rec['factor']} factor) to "
          f"t = {t_end:g}: {rec['status']}, "
          f"{rec['steps']} steps, {rec['factorizations']} factorizations, "
          f"{rec['newton_iterations']} Newton, "
          f"{wall:.0f} s with compilation, h_min {rec['h_min_final']:.6f} "
          f"({rec['h_min_difference_to_equilibrium']:+.1e} from the equilibrium), peak "
          f"{rec['peak_rss_gib']:.1f} GiB", flush=True)
    return rec


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--parts", nargs="+", default=["assembly", "steps", "minimal", "linear",
                                                  "adaptive", "fig3", "fig3-scan",
                                                  "fig3-coloured",
                                                  "scene", "convergence", "models", "extremes"])
    p.add_argument("--grids", nargs="+", default=["11x301", "11x801", "22x1000"])
    p.add_argument("--ladder", nargs="+",
                   default=["9x101:0.25", "9x101:0.1", "9x201:0.1", "9x201:0.05"],
                   help="n_eta x n_xi : dt, coarsest first, the last is the reference")
    p.add_argument("--t-end", type=float, default=60.0)
    p.add_argument("--ladders", nargs="+", default=["xi", "eta", "dt"],
                   help="which convergence ladders to run")
    p.add_argument("--out", default="benchmarks/results/eulerian.json")
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor(), "scene": FIG3}

    if "steps" in args.parts:
        out["steps"] = []
        for g in args.grids:
            ne, nx = (int(v) for v in g.split("x"))
            # 5 steps: the first two always factor (BDF1, then BDF2's a0), later ones reuse
            rec = per_step(fig3(), nx, ne, 0.05, 5)
            out["steps"].append(rec)
            print(f"steps {rec['grid']:>8}: {rec['unknowns']} unknowns, compile "
                  f"{rec['compile_s']:.1f} s, {rec['step_s']:.2f} s/step (reusing factors "
                  f"{rec['step_s_reusing_factors']:.2f}, factoring {rec['step_s_factoring']:.2f}),"
                  f" Newton "
                  f"{rec['newton_per_step']:.1f}/step, factorizations "
                  f"{rec['factorizations_per_step']:.2f}/step, peak {rec['peak_rss_gib']:.1f} GiB",
                  flush=True)

    if "assembly" in args.parts:
        out["assembly"] = assembly(args.grids)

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
            # each rung's wall time includes its compilation, as from a fresh process
            jax.clear_caches()
            t0 = time.perf_counter()
            run = eu.collapse(fig3(), eps=FIG3["eps"], n_xi=nx, n_eta=ne, dt=float(dt),
                              t_end=args.t_end, steady_speed=1e-6, rtol=None)
            wall = time.perf_counter() - t0
            runs.append((item, run, wall))
            print(f"scene {item:>12}: {run.status} ({run.message}), h_min final "
                  f"{run.history['h_min'][-1]:.6f}, wall {wall:.0f} s", flush=True)
        ref_t, ref_h = runs[-1][1].history["t"], runs[-1][1].history["h_min"]
        # Fig. 5: the final shape against the converged elastic equilibrium (11 x 1001; at the
        # thread/drop junction 601 points are still 3.6e-3 off, 801 points 7.5e-4)
        from scipy.interpolate import CubicSpline

        eq = jv.elastic_equilibrium(FIG3["G"], n_xi=1001, n_eta=11).at(FIG3["G"])
        h_eq = CubicSpline(eq.z_surface, eq.h, bc_type="clamped")
        recs = []
        for item, run, wall in runs:
            t, h = run.history["t"], run.history["h_min"]
            tc = t[(t <= min(t[-1], ref_t[-1]))]
            err = float(np.max(np.abs(np.interp(tc, t, h) - np.interp(tc, ref_t, ref_h))))
            rec = {"run": item, **_summary(run, wall),
                   "max_h_min_difference_to_finest": err,
                   "h_min_change_last_10": float(h[-1] - np.interp(t[-1] - 10, t, h)),
                   "max_h_difference_to_equilibrium": float(np.max(np.abs(
                       np.asarray(run.scene.split(run.u)[3]) - h_eq(run.scene.grid.xi)))),
                   "neck_difference_to_equilibrium": float(run.history["h_neck"][-1] - eq.h[0]),
                   "h_min_difference_to_equilibrium": float(h[-1] - np.min(eq.h))}
            recs.append(rec)
        out["fig3_ladder"] = recs
        for r in recs:
            print(f"  {r['run']:>12}: |h_min - finest| <= {r['max_h_min_difference_to_finest']:.2e}"
                  f"  |h - h_eq| <= {r['max_h_difference_to_equilibrium']:.2e}  wall "
                  f"{r['wall_s']:.0f} s  {r['status']}", flush=True)

    if "adaptive" in args.parts:
        out["adaptive"] = adaptive()
    if "linear" in args.parts:
        out["linear"] = linear()
    if "fig3" in args.parts:
        out["fig3_paper"] = fig3_paper()
    if "fig3-scan" in args.parts:
        out["fig3_paper_scan"] = fig3_paper(factor="scan")
    if "fig3-coloured" in args.parts:
        out["fig3_paper_coloured"] = fig3_paper(assembly="colouring")
    if "fig3-fixed" in args.parts:
        out["fig3_paper_fixed_dt"] = fig3_paper(rtol=None)
    if "convergence" in args.parts:
        out["convergence"] = convergence(which=args.ladders)
    if "models" in args.parts:
        out["models"] = models()
    if "extremes" in args.parts:
        out["extremes"] = extremes()

    merge_json(out, args.out)


def _h_at(run, times):
    t, h = run.history["t"], run.history["h_min"]
    # t accumulates dt in floating point: the last time may fall 1e-14 short of t_end
    return [float(np.interp(tt, t, h)) if t[-1] >= tt - 1e-9 * max(1.0, tt) else float("nan")
            for tt in times]


def convergence(times=(16.0, 22.0), which=("xi", "eta", "dt")):
    """Three separate ladders (xi, eta, dt), each refining one parameter with the others fixed;
    observed order p = log2(|e1 - e2| / |e2 - e3|) on each triple of successive halvings of
    the xi spacing or of dt. The eta ladder is Chebyshev (spectral): read its differences,
    not its "orders". Up to t = 22 the thread is still smooth."""
    t_end = max(times)
    ladders = {
        "xi": [(9, nx, 0.1) for nx in (26, 51, 101, 201)],
        # at a fixed grid the spatial error cancels in the differences: 51 points suffice
        "eta": [(ne, 51, 0.1) for ne in (5, 7, 9, 13)],
        "dt": [(9, 51, dt) for dt in (0.8, 0.4, 0.2, 0.1)],
    }
    ladders = {k: v for k, v in ladders.items() if k in which}
    res = {}
    for name, ladder in ladders.items():
        rows = []
        for ne, nx, dt in ladder:
            t0 = time.perf_counter()
            run = eu.collapse(fig3(), eps=FIG3["eps"], n_xi=nx, n_eta=ne, dt=dt, t_end=t_end,
                              rtol=None)
            wall = time.perf_counter() - t0
            rows.append({"grid": f"{ne}x{nx}", "dt": dt, "h_min": _h_at(run, times),
                         "wall_s": wall, "status": run.status})
        H = np.array([r["h_min"] for r in rows])
        diffs = np.abs(np.diff(H, axis=0))
        orders = [list(np.log2(diffs[i] / diffs[i + 1])) for i in range(len(diffs) - 1)]
        for i, r in enumerate(rows):
            r["difference_to_finest"] = list(np.abs(H[i] - H[-1]))
        res[name] = {"times": list(times), "runs": rows, "observed_orders": orders}
        print(f"convergence in {name}:", flush=True)
        for r in rows:
            print(f"  {r['grid']:>7} dt {r['dt']:<5}: h_min {r['h_min']}  |diff to finest| "
                  f"{['%.1e' % v for v in r['difference_to_finest']]}  wall {r['wall_s']:.0f} s",
                  flush=True)
        print(f"  observed orders {orders}", flush=True)
    return res


def _summary(run, wall):
    H = run.history
    return {"status": run.status, "message": run.message, "t_final": float(H["t"][-1]),
            "h_min_final": float(H["h_min"][-1]), "h_neck_final": float(H["h_neck"][-1]),
            "max_speed_final": float(H["max_speed"][-1]), "wall_s": wall,
            "steps": int(len(H["t"]) - 1), "rejected": int(run.rejected),
            "factorizations": int(np.sum(H["factorizations"][1:])),
            "volume_drift": float(H["volume"][-1] / H["volume"][0] - 1)}


def _run(material, **kw):
    t0 = time.perf_counter()
    # fixed steps and the steady test at 1e-6 unless a case asks otherwise, as this JSON's
    # parts were made (the library's defaults since: adaptive, steady at 1e-5)
    kw.setdefault("rtol", None)
    kw.setdefault("steady_speed", 1e-6)
    run = eu.collapse(material, eps=kw.pop("eps", FIG3["eps"]), **kw)
    return run, _summary(run, time.perf_counter() - t0)


def thinning_rate(t, h, lo=0.5, hi=0.05):
    """Rate of exponential thinning, a least-squares fit of log h_min over the part of the run
    where h_min is between ``hi`` (thin) and ``lo`` (after the linear phase)."""
    sel = (h < lo) & (h > hi)
    if sel.sum() < 5:
        return float("nan"), (float("nan"), float("nan"))
    c = np.polyfit(t[sel], np.log(h[sel]), 1)
    return float(-c[0]), (float(t[sel][0]), float(t[sel][-1]))


def models(n_xi=201, n_eta=9, dt=0.5):
    res = {}
    for a in (1.0, 0.9, 0.7):
        run, rec = _run(jv.JohnsonSegalman(FIG3["G"], float("inf"), a, FIG3["Oh"]),
                        n_xi=n_xi, n_eta=n_eta, dt=dt, t_end=200.0)
        h = np.asarray(run.scene.split(run.u)[3])
        rec["h_profile_final"] = h[::10].tolist()
        res[f"johnson_segalman_a{a}"] = rec
        print(f"JS a = {a}: {rec['status']} ({rec['message']}), h_min {rec['h_min_final']:.4f}",
              flush=True)
    # the elasto-capillary regime of issue 5 (lam = 60, Oh = 3.16, G = 0.0395): 1/(3 lam)
    lam = 60.0
    for name, mat in (("oldroyd_b", jv.OldroydB(0.0395, lam, 3.16)),
                      ("fene_p_L10", jv.FENEP(0.0395, lam, 10.0, 3.16)),
                      ("giesekus_alpha0.2", jv.Giesekus(0.0395, lam, 0.2, 3.16))):
        run, rec = _run(mat, n_xi=n_xi, n_eta=n_eta, dt=dt, t_end=600.0, h_break=0.01)
        t, h = run.history["t"], run.history["h_min"]
        # the elasto-capillary window: the thread has formed (the local rate of the Oldroyd-B
        # run varies by < 2% per 10 time units below h = 0.15) and not yet pinched at the
        # junction with the drop (from h ~ 0.06 on 9 x 201)
        rate, window = thinning_rate(t, h, lo=0.15, hi=0.07)
        tk = np.arange(0.0, t[-1], 10.0)
        hk = np.interp(tk, t, h)
        rec.update({"lam": lam, "thinning_rate": rate, "fit_window": window,
                    "elasto_capillary_rate": 1 / (3 * lam), "t_every_10": tk.tolist(),
                    "h_min_every_10": hk.tolist(),
                    "local_rate_every_10": (-np.gradient(np.log(hk), tk)).tolist()})
        res[name] = rec
        print(f"{name}: {rec['status']} ({rec['message']}); thinning rate {rate:.5f} vs "
              f"1/(3 lam) = {1 / (3 * lam):.5f} over t in {window}", flush=True)
    return res


def extremes(n_xi=201, n_eta=9):
    res = {}
    cases = [("Oh0.1", jv.OldroydB(FIG3["G"], float("inf"), 0.1), dict(dt=0.1, t_end=80.0)),
             ("Oh0.01", jv.OldroydB(FIG3["G"], float("inf"), 0.01), dict(dt=0.1, t_end=80.0)),
             ("Oh10", jv.OldroydB(FIG3["G"], float("inf"), 10.0), dict(dt=1.0, t_end=400.0)),
             ("eps1e-4", jv.OldroydB(FIG3["G"], float("inf"), FIG3["Oh"]),
              dict(dt=1.0, t_end=150.0, eps=1e-4))]
    for name, mat, kw in cases:
        run, rec = _run(mat, n_xi=n_xi, n_eta=n_eta, **kw)
        H = run.history
        rec["all_history_finite"] = bool(all(np.all(np.isfinite(H[k])) for k in H))
        res[name] = rec
        print(f"extreme {name}: {rec['status']} ({rec['message']}), t_final "
              f"{rec['t_final']:.2f}, h_min {rec['h_min_final']:.4f}", flush=True)
    return res


if __name__ == "__main__":
    main()
