"""Elastic-equilibrium benchmark and convergence study (Section IV.A, Figs. 4 and 5).

    python benchmarks/equilibrium.py [--parts timing convergence soft] [--out FILE]

- timing: the continuation 100 -> 0.1 and 100 -> 0.0119 at 11 x 301 and 11 x 2001 (which
  fails: see the note in the JSON's messages), total wall
  time, compile time (first solve minus the median later solve), Newton iterations per
  continuation step, attempts and rejections, peak resident memory;
- convergence: h_min at G = 0.1 and 0.0119 under xi refinement (101, 201, 301, 601, 1001, 2001 at
  n_eta = 11) and eta refinement (7, 9, 11, 15 at n_xi = 601), errors against the finest
  grid and the observed orders (least-squares slope of log error against log h);
- soft: h_min against the elasto-capillary length l_e = G^(1/3) R0 (eq. le) as G -> 0.

Results are printed and saved as JSON; compare two runs as ratios on the same machine.
"""

import argparse
import platform
import statistics
import time

import numpy as np
from _common import peak_gib, write_json

import jaxvisco as jv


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
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor()}

    if "timing" in args.parts:
        out["timing"] = []
        for nx in (301, 2001):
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

    write_json(out, args.out)


if __name__ == "__main__":
    main()
