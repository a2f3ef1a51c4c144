"""A regime map of the Fig. 3 bridge by ``jaxvisco sweep``, and what running points on
long-lived workers saves against one command-line call per point.

    python benchmarks/sweep.py [--nxi 101]
        [--parts map,compile,beads,beads-thinning,bead-check,batch] [--out FILE]

- map: method I (2D, 9 x NXI, lam = inf, eps = 0.05, to a plateau or t = 400) over 6 moduli
  G from 0.005 to 0.1 (log-spaced) and Oh = 0.3, 0.79, 3, on two local workers; each point's
  status and plateau h_min, beside the elastic equilibrium's h_min at the same G
  (``jv.elastic_equilibrium``, 11 x 301, continued down from G = 100: the rest state the
  plateau should reach);
- compile: the six points at Oh = 0.79 by ``jaxvisco sweep --workers 1`` against six
  ``jaxvisco collapse`` calls one after another sharing one persistent compilation cache, as a
  user's calls do (each way from an empty cache; wall time, same core count);
- beads: ``examples/beads.toml``, the elasto-capillary scene's material (Oldroyd-B,
  G = 0.0395) at the slender-jet level (101 points, fixed steps dt = 0.25 to t = 100) over 16
  Deborah numbers lam = 1-100 x 16 Ohnesorge numbers 0.03-3 (log-spaced), 256 points on two
  workers: each point's status
  and beads (``bead_ratio_max``, ``beads_max``), and per De the largest Oh with a bead
  (Bhat et al. 2010, Nature Phys. 6, 625: a satellite bead needs inertia, none at large Oh);
- beads-thinning: the same on the thinning mesh (``mesh = "thinning"``, fixed steps);
- bead-check: one of the thinning mesh's beads at large Oh (De = 4.64, Oh = 1.62) on 101 and
  201 points at dt = 0.25, and on 201 points at dt = 0.125: the bead's ratio to its col and
  the time at which h_min reaches the map's h-break 0.02, so that a bead that is an artefact
  of the grid or the step would show as a change;
- batch: 16 of those points (4 x 4) on one worker as one ``jax.vmap`` batch of 16 against
  batches of 1 (the points one after another in one compiled program), each from an empty
  cache, and the largest difference of their h_min at t = 10, 20, 50.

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
PARTS = ("map", "compile", "beads", "beads-thinning", "bead-check", "batch")
BEAD_SPEC = Path(__file__).parent.parent / "examples" / "beads.toml"
BEAD_TIMES = [10, 20, 50]


def bead_spec(n, batch):
    """examples/beads.toml with n x n points in batches of ``batch``."""
    text = BEAD_SPEC.read_text()
    assert text.count("n = 16") == 2 and "batch = 1\n" in text
    return text.replace("n = 16", f"n = {n}").replace("batch = 1\n", f"batch = {batch}\n")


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


def _f(v):
    return float(v) if v not in (None, "") else None


def beads_part(d, out, mesh="fixed"):
    key = "beads" if mesh == "fixed" else f"beads_{mesh}"
    (d / key).mkdir()
    text = bead_spec(16, 1)
    if mesh != "fixed":
        text = text.replace('rtol = "off"\n', f'rtol = "off"\nmesh = "{mesh}"\n')
    wall, rows = sweep(d / key, text, 2)
    table = [{"lam": float(r["lam"]), "Oh": float(r["Oh"]), "status": r["status"],
              "t_final": _f(r["t_final"]), "h_min_final": _f(r["h_min_final"]),
              "beads_max": int(r["beads_max"]) if r["beads_max"] else None,
              "bead_ratio_max": _f(r["bead_ratio_max"])} for r in rows]
    table.sort(key=lambda x: (x["lam"], x["Oh"]))
    statuses = {}
    for r in table:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    by_lam = {}
    for r in table:
        if r["beads_max"]:
            by_lam[r["lam"]] = max(by_lam.get(r["lam"], 0.0), r["Oh"])
    out[key] = {"points": len(table), "wall_s": wall, "workers": 2, "grid": "1D x 101",
                "mesh": mesh, "dt": 0.25, "t_end": 100, "G": 0.0395, "statuses": statuses,
                "with_beads": sum(bool(r["beads_max"]) for r in table),
                "largest_Oh_with_bead": {f"{k:.4g}": v for k, v in sorted(by_lam.items())},
                "rows": table}
    print(f"{key}: {len(table)} points in {wall:.1f} s on 2 workers; {statuses}; with beads "
          f"{out[key]['with_beads']}")


def bead_check_part(out, lam=4.641588833612778, Oh=1.623508579639391, h_break=0.02):
    import jaxvisco as jv
    from jaxvisco.cli._sweep import bead_ratios

    m = jv.OldroydB(0.0395, lam, Oh)
    rows = []
    for n_xi, dt in ((101, 0.25), (201, 0.25), (201, 0.125)):
        t0 = time.perf_counter()
        b = jv.collapse_slender_batch([m], eps=0.05, n_xi=n_xi, dt=dt, n_steps=round(100 / dt),
                                      mesh="thinning")
        t, h, codes, z = (np.asarray(x)[0] for x in b)
        hmin = h.min(axis=1)
        end = int(np.nonzero(hmin <= h_break)[0][0])
        assert not np.any(codes[:end]), (n_xi, dt)
        ratio = bead_ratios(h[end])
        rows.append({"n_xi": n_xi, "dt": dt, "t_break": float(t[end]),
                     "bead_ratio_at_break": float(ratio.max()) if ratio.size else None,
                     "z_min_at_break": float(z[end][int(np.argmin(h[end]))]),
                     "wall_s": time.perf_counter() - t0})
        print(f"bead check {n_xi} points, dt {dt}: h_min {h_break} at t = {t[end]:.4g}, bead "
              f"ratio {rows[-1]['bead_ratio_at_break']}", flush=True)
    out["bead_check"] = {"lam": lam, "Oh": Oh, "G": 0.0395, "eps": 0.05, "mesh": "thinning",
                         "h_break": h_break, "runs": rows}


def batch_part(d, out):
    res = {}
    for size in (16, 1):
        (d / f"batch{size}").mkdir()
        res[size] = sweep(d / f"batch{size}", bead_spec(4, size), 1)
    cols = [f"h_min_at_{t}" for t in BEAD_TIMES]
    diff = 0.0
    a = {r["point"]: r for r in res[16][1]}
    for r in res[1][1]:
        for c in cols:
            x, y = _f(r[c]), _f(a[r["point"]][c])
            if x is not None and y is not None:
                diff = max(diff, abs(x - y))
            elif (x is None) != (y is None):
                diff = float("inf")
    out["batch"] = {"points": 16, "batch_16_s": res[16][0], "batch_1_s": res[1][0],
                    "ratio_batch16_over_batch1": res[16][0] / res[1][0],
                    "max_h_min_difference": diff}
    print(f"16 points: one vmap batch {res[16][0]:.1f} s, batches of 1 {res[1][0]:.1f} s; "
          f"largest h_min difference {diff:.3g}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nxi", type=int, default=101)
    ap.add_argument("--parts", default=",".join(PARTS))
    ap.add_argument("--out", default="benchmarks/results/sweep.json")
    a = ap.parse_args()
    parts = a.parts.split(",")
    out = {"machine": platform.platform(), "processor": platform.processor()}
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        if "map" in parts:
            map_part(d, a, out)
        if "compile" in parts:
            compile_part(d, a, out)
        if "beads" in parts:
            beads_part(d, out)
        if "beads-thinning" in parts:
            beads_part(d, out, mesh="thinning")
        if "bead-check" in parts:
            bead_check_part(out)
        if "batch" in parts:
            batch_part(d, out)
    merge_json(out, a.out)


def map_part(d, a, out):
    out.update({"grid": f"9x{a.nxi}", "G": G, "Oh": OH})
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


def compile_part(d, a, out):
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


if __name__ == "__main__":
    main()
