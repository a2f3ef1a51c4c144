"""A regime map of the Fig. 3 bridge by ``jaxvisco sweep``, and what running points on
long-lived workers saves against one command-line call per point.

    python benchmarks/sweep.py [--nxi 101] [--out FILE]

- map: method I (2D, 9 x NXI, lam = inf, eps = 0.05, to a plateau or t = 400) over 6 moduli
  G from 0.005 to 0.1 (log-spaced) and Oh = 0.3, 0.79, 3, on two local workers; each point's
  status and plateau h_min, beside the elastic equilibrium's h_min at the same G
  (``jv.elastic_equilibrium``, 11 x 301, continued down from G = 100: the rest state the
  plateau should reach);
- compile: the six points at Oh = 0.79 by ``jaxvisco sweep --workers 1`` against six
  ``jaxvisco collapse`` calls one after another sharing one persistent compilation cache, as a
  user's calls do (each way from an empty cache; wall time, same core count).

Printed and saved as JSON (benchmarks/results/sweep.json); compare runs as ratios on one
machine.
"""

import argparse
import csv
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import merge_json

import jaxvisco as jv

G = [float(g) for g in np.geomspace(0.005, 0.1, 6)]
OH = [0.3, 0.79, 3.0]


def spec(nxi, oh):
    return (f'[scene]\nfidelity = "2d"\nnxi = {nxi}\nlam = "inf"\nt-end = 400\n'
            f"[sweep]\nG = {G}\nOh = {oh}\n")


def sweep(folder, text, workers):
    (folder / "s.toml").write_text(text)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "jaxvisco.cli", "sweep", str(folder / "s.toml"),
                    "--out", str(folder / "out"), "--workers", str(workers), "--cache-dir",
                    str(folder / "cache")], check=True, capture_output=True)
    wall = time.perf_counter() - t0
    with open(folder / "out" / "results.csv", newline="") as f:
        return wall, list(csv.DictReader(f))


def equilibrium_branch():
    gs = sorted(G, reverse=True)
    t0 = time.perf_counter()
    res = jv.elastic_equilibrium([100.0] + gs, n_xi=301, n_eta=11)
    wall = time.perf_counter() - t0
    out = {}
    for g in gs:
        try:
            out[f"{g:.6g}"] = float(np.min(res.at(g).h))
        except (KeyError, ValueError, IndexError):
            out[f"{g:.6g}"] = None
    return out, str(res.status), wall


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nxi", type=int, default=101)
    ap.add_argument("--out", default="benchmarks/results/sweep.json")
    a = ap.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor(),
           "grid": f"9x{a.nxi}", "G": G, "Oh": OH}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "map").mkdir()
        wall, rows = sweep(d / "map", spec(a.nxi, OH), 2)
        eq, eq_status, eq_wall = equilibrium_branch()
        table = []
        for r in rows:
            g = float(r["G"])
            plateau = float(r["plateau"]) if r["plateau"] else None
            ref = eq.get(f"{g:.6g}")
            table.append({"G": g, "Oh": float(r["Oh"]), "status": r["status"],
                          "t_final": float(r["t_final"]) if r["t_final"] else None,
                          "h_min_final": float(r["h_min_final"]) if r["h_min_final"] else None,
                          "plateau": plateau, "equilibrium": ref,
                          "plateau_minus_equilibrium": (plateau - ref if plateau is not None
                                                        and ref is not None else None),
                          "wall_s": float(r["wall_s"])})
            print(f"G {g:.4g} Oh {r['Oh']}: {r['status']}, h_min {r['h_min_final']}, "
                  f"equilibrium {ref}")
        out["map"] = {"wall_s": wall, "workers": 2, "rows": sorted(
            table, key=lambda x: (x["Oh"], x["G"])), "equilibrium_status": eq_status,
            "equilibrium_wall_s": eq_wall}
        print(f"map: {len(rows)} points in {wall:.1f} s on 2 workers")
        (d / "pool").mkdir()
        pool, _ = sweep(d / "pool", spec(a.nxi, [0.79]), 1)
        seq = []
        for k, g in enumerate(G):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "jaxvisco.cli", "collapse", "--nxi",
                            str(a.nxi), "--lam", "inf", "--t-end", "400", "--G", str(g),
                            "--Oh", "0.79", "--out", str(d / f"seq{k}"), "--cache-dir",
                            str(d / "cache_separate")], check=True, capture_output=True)
            seq.append(time.perf_counter() - t0)
        out["compile"] = {"points": len(G), "sweep_one_worker_s": pool,
                          "separate_calls_s": float(sum(seq)), "separate_each_s": seq,
                          "ratio_sweep_over_separate": pool / sum(seq)}
        print(f"6 points: sweep on one worker {pool:.1f} s, six separate calls "
              f"{sum(seq):.1f} s")
    merge_json(out, a.out)


if __name__ == "__main__":
    main()
