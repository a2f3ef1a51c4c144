"""Elastic-equilibrium benchmark and convergence study (Section IV.A, Figs. 4 and 5).

    python benchmarks/equilibrium.py [--parts timing convergence soft] [--timing-grids 301]
                                     [--out FILE]

- timing: the continuation 100 -> 0.1 and 100 -> 0.0119 at 11 x 301 and 11 x 2001
  (``--timing-grids``: the n_xi at n_eta = 11), total wall time, compile time (first
  solve minus the median later solve), Newton iterations per continuation step, attempts
  and rejections, peak resident memory;
- convergence: h_min at G = 0.1 and 0.0119 under xi refinement (101, 201, 301, 601, 1001, 2001 at
  n_eta = 11) and eta refinement (7, 9, 11, 15 at n_xi = 601), errors against the finest
  grid and the observed orders (least-squares slope of log error against log h);
- soft: h_min against the elasto-capillary length l_e = G^(1/3) R0 (eq. le) as G -> 0;
- conditioning: the smallest singular value of the Jacobian at G = 100 (the converged
  state, or the reference state where Newton fails there) for n_eta 7, 9, 11 and n_xi 301
  to 2001, by inverse iteration on J^T J with a sparse LU, and where the null vector sits.

Parts merge into the existing JSON, so that one part can be rerun alone.

Results are printed and saved as JSON; compare two runs as ratios on the same machine.
"""

import argparse
import platform
import statistics
import time

import numpy as np
from _common import merge_json, peak_gib

import jaxvisco as jv
from jaxvisco.solver import _banded as bd
from jaxvisco.thread import _axisym as ax
from jaxvisco.thread import _equilibrium as eq


def run(Gs, n_xi, n_eta):
    t0 = time.perf_counter()
    res = jv.elastic_equilibrium(Gs, n_xi=n_xi, n_eta=n_eta)
    wall = time.perf_counter() - t0
    ok = [s for s in res.steps if s.converged]
    later = [s.wall_time for s in res.steps[1:]]
    typical = statistics.median(later) if later else 0.0
    return res, {
        "grid": f"{n_eta}x{n_xi}", "G": Gs, "status": res.status, "message": res.message,
        "wall_s": wall, "compile_s": max(res.steps[0].wall_time - typical, 0.0),
        "wall_without_compile_s": wall - max(res.steps[0].wall_time - typical, 0.0),
        "attempts": len(res.steps), "rejected": len(res.steps) - len(ok),
        "newton_per_step_mean": float(np.mean([s.iterations for s in ok])) if ok else None,
        "newton_per_step_max": int(max(s.iterations for s in ok)) if ok else None,
        "h_min": {f"{s.G:g}": s.h_min for s in res.states},
        "volume_error": max((abs(s.volume / s.volume_reference - 1) for s in res.path),
                            default=None),
        "peak_rss_gib": peak_gib(),
    }


def sigma_min(n_xi, n_eta, iters=60):
    """Smallest singular value of the equilibrium Jacobian at G = 100 and the column where
    its singular vector peaks."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    res = jv.elastic_equilibrium(100.0, n_xi=n_xi, n_eta=n_eta)
    thread = ax.Thread(n_xi, n_eta)
    u = res.path[0].u if res.path else eq._initial_guess(thread)
    args = eq._material_args(jv.Material(energy=jv.NeoHookean(1.0)), 100.0)
    rows, cols, vals = bd.coo(bd.assemble(eq.make_residual(thread), np.asarray(u),
                                          np.zeros((0,)), args))
    n = u.shape[0] * u.shape[1]
    lu = spl.splu(sp.csc_matrix((vals, (rows, cols)), shape=(n, n)))
    x = np.random.default_rng(0).standard_normal(n)
    for _ in range(iters):
        y = lu.solve(lu.solve(x, trans="T"))
        lam = np.linalg.norm(y)
        x = y / lam
    v = np.abs(x.reshape(u.shape))
    ne = n_eta
    return {"grid": f"{n_eta}x{n_xi}", "converged_at_G100": res.status == "completed",
            "sigma_min": float(1 / np.sqrt(lam)),
            "null_vector_column": int(np.argmax(v.max(axis=1))),
            "null_vector_field": ["r", "z", "p"][int(np.argmax(
                [v[:, :ne].max(), v[:, ne:2 * ne].max(), v[:, 2 * ne:].max()]))]}


def order(hs, errs):
    hs, errs = np.asarray(hs), np.asarray(errs)
    keep = errs > 0
    if keep.sum() < 2:
        return None
    return float(np.polyfit(np.log(hs[keep]), np.log(errs[keep]), 1)[0])


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--parts", nargs="+", default=["timing", "convergence", "soft"])
    p.add_argument("--out", default="benchmarks/results/equilibrium.json")
    p.add_argument("--timing-grids", nargs="+", type=int, default=[301, 2001],
                   help="n_xi of the timing part (n_eta = 11); 11 x 2001 takes about 25 min")
    p.add_argument("--conditioning-grids", nargs="+",
                   default=["7x301", "9x301", "11x301", "9x601", "11x601", "11x1501", "11x2001"])
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor()}

    if "timing" in args.parts:
        out["timing"] = []
        for nx in args.timing_grids:
            for Gs in ([0.1], [0.0119]):
                _, rec = run(Gs, nx, 11)
                out["timing"].append(rec)
                print(f"timing {rec['grid']:>8} to G = {Gs[0]:<7g} {rec['status']:>9}  "
                      f"wall {rec['wall_s']:6.1f} s (compile {rec['compile_s']:5.1f} s)  "
                      f"{rec['attempts']} attempts ({rec['rejected']} rejected), Newton "
                      f"{rec['newton_per_step_mean']}/step  peak {rec['peak_rss_gib']:.2f} "
                      f"GiB  {rec['message']}", flush=True)

    if "convergence" in args.parts:
        conv = {"xi": [], "eta": []}
        for nx in (101, 201, 301, 601, 1001, 2001):
            _, rec = run([0.1, 0.0119], nx, 11)
            conv["xi"].append(rec)
            print(f"xi  {rec['grid']:>8}  h_min {rec['h_min']}", flush=True)
        for ne in (7, 9, 11, 15):
            _, rec = run([0.1, 0.0119], 601, ne)
            conv["eta"].append(rec)
            print(f"eta {rec['grid']:>8}  h_min {rec['h_min']}", flush=True)
        for G in ("0.1", "0.0119"):
            xs = [r for r in conv["xi"] if G in r["h_min"]]
            if len(xs) < 2:
                continue
            ref = xs[-1]["h_min"][G]
            hs = [2 * np.pi / (int(r["grid"].split("x")[1]) - 1) for r in xs[:-1]]
            errs = [abs(r["h_min"][G] - ref) for r in xs[:-1]]
            conv[f"xi_errors_G{G}"] = dict(zip([r["grid"] for r in xs[:-1]], errs))
            conv[f"xi_order_G{G}"] = order(hs, errs)
            es = [r for r in conv["eta"] if G in r["h_min"]]
            if len(es) < 2:
                continue
            ref_e = es[-1]["h_min"][G]
            conv[f"eta_errors_G{G}"] = {r["grid"]: abs(r["h_min"][G] - ref_e) for r in es[:-1]}
            print(f"G = {G}: xi errors {conv[f'xi_errors_G{G}']} order "
                  f"{conv[f'xi_order_G{G}']}; eta errors {conv[f'eta_errors_G{G}']}",
                  flush=True)
        out["convergence"] = conv

    if "soft" in args.parts:
        Gs = [0.1, 0.05, 0.03, 0.02, 0.0119, 0.008, 0.005, 0.003]
        res, rec = run(Gs, 601, 11)
        rec["h_min_over_le"] = {f"{s.G:g}": s.h_min / s.G ** (1 / 3) for s in res.states}
        out["soft"] = rec
        print(f"soft 11x601: {rec['status']} ({rec['message']}); h_min / G^(1/3): "
              f"{rec['h_min_over_le']}", flush=True)

    if "conditioning" in args.parts:
        out["conditioning"] = []
        for g in args.conditioning_grids:
            ne, nx = (int(v) for v in g.split("x"))
            rec = sigma_min(nx, ne)
            out["conditioning"].append(rec)
            print(f"conditioning {g:>8}: sigma_min {rec['sigma_min']:.3e} "
                  f"(converged at G = 100: {rec['converged_at_G100']}), null vector in "
                  f"{rec['null_vector_field']} at column {rec['null_vector_column']}",
                  flush=True)

    merge_json(out, args.out)


if __name__ == "__main__":
    main()
