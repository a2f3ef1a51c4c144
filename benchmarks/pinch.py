"""Small scales: pinch-off with the moving axial mesh against the fixed mesh (method I).

    python benchmarks/pinch.py [--parts newtonian js fig3] [--out FILE] [--figure PNG]

- newtonian: the Newtonian bridge (eps = 0.05) at Oh = 100, 10, 0.79 and 0.1 on the moving
  mesh (201 x 9, 401 x 9 and 201 x 13) and on the fixed mesh (201 x 9, 401 x 9), each to
  h_min = 1e-4 or to where it stops: status and reason, wall time, steps, Newton iterations,
  factorizations, the fewest points in the neck (h < 2 h_min) once h_min < 0.1, the volume
  drift, the extrapolated pinch time, and the thinning rate ``-Oh dh_min/dt`` (a straight
  line fitted to h_min(t) over each half decade of h_min) against the similarity laws:
  0.0709 for Stokes flow (Papageorgiou 1995) and 0.0304 viscous-inertial (Eggers 1993).
  At Oh = 0.1 also the local exponent ``d ln h_min / d ln tau`` (``tau = t_p - t``, ``t_p``
  from extrapolating ``h_min^(3/2)``, the inviscid scaling) and the prefactor
  ``h_min / tau^(2/3)``, against 2/3 and 0.717 (Day, Hinch & Lister 1998);
- js: the Johnson-Segalman threads of the paper's Figs. 6-7 (a = 0.9, 0.7; G = 0.0119,
  Oh = 0.79, lam = inf) on the moving mesh at 201 x 9 and 401 x 9, and a = 0.9 on the fixed
  mesh: where each stops and why;
- fig3: the Fig. 3 scene (Oldroyd-B, lam = inf) on both meshes at 9 x 201: the plateau and
  the wall time (the fixed mesh stays the default there);
- mixed: method II on both meshes at 9 x 201: the purely elastic solid of Fig. 8 (Oh = 0,
  G = 0.0119, dt = 0.02) and the Newtonian bridge (Oh = 0.79, dt = 0.05, to h_min = 1e-4):
  where each stops, why, the smallest h_min and the largest energy drift (the solid).

Printed and saved as JSON (the h_min(t) series with every run, for figures); compare two runs
as ratios on the same machine.
"""

import argparse
import math
import platform
import time

import numpy as np
from _common import merge_json

import jaxvisco as jv

LAWS = {"stokes": 0.0709, "viscous_inertial": 0.0304}
BINS = [(10 ** -(k / 2 + 0.5), 10 ** -(k / 2)) for k in range(1, 8)]  # half decades to 1e-4


def thinning_rates(H, oh):
    """``-Oh dh_min/dt`` fitted over each half decade of h_min (at least 4 states)."""
    out = []
    for lo, hi in BINS:
        s = (H["h_min"] > lo) & (H["h_min"] <= hi)
        if s.sum() >= 4:
            rate = -oh * np.polyfit(H["t"][s], H["h_min"][s], 1)[0]
            out.append({"h_lo": lo, "h_hi": hi, "states": int(s.sum()), "rate": float(rate)})
    return out


def inertial_exponents(H):
    """Local exponent and prefactor of ``h_min = c tau^(2/3)`` with ``t_p`` from a straight
    line through ``h_min^(3/2)`` over the last 20 states."""
    t, h = H["t"], H["h_min"]
    c = np.polyfit(t[-20:], h[-20:] ** 1.5, 1)
    tp = -c[1] / c[0]
    tau = tp - t
    out = []
    for hh in (0.5, 0.3, 0.2, 0.1, 0.05, 0.03, 0.02):
        j = int(np.argmax(h < hh))
        if 0 < j < len(t) - 1 and h[j] < hh:
            ex = (math.log(h[j + 1] / h[j - 1])) / (math.log(tau[j + 1] / tau[j - 1]))
            out.append({"h_min": float(h[j]), "tau": float(tau[j]), "exponent": float(ex),
                        "prefactor": float(h[j] / tau[j] ** (2 / 3))})
    return float(tp), out


def series(H, n=400):
    k = np.unique(np.linspace(0, len(H["t"]) - 1, n).astype(int))
    return {"t": H["t"][k].tolist(), "h_min": H["h_min"][k].tolist()}


def pinch_run(material, oh, *, n_xi, n_eta, mesh, h_stop=1e-4, t_end=None, **kw):
    t_end = t_end or max(100.0, 40 * oh)
    t0 = time.perf_counter()
    r = jv.collapse(material, n_xi=n_xi, n_eta=n_eta, mesh=mesh, h_break=h_stop,
                    t_end=t_end, quiet=True, **kw)
    wall = time.perf_counter() - t0
    H = r.history
    thin = H["h_min"] < 0.1
    row = {"grid": f"{n_eta}x{n_xi}", "mesh": mesh, "status": r.status, "reason": r.message,
           "wall_s": wall, "steps": len(H["t"]) - 1,
           "newton_iterations": int(H["newton_iterations"].sum()),
           "factorizations": int(H["factorizations"].sum()),
           "h_min_reached": float(H["h_min"].min()), "t_final": float(H["t"][-1]),
           "neck_points_min": int(H["neck_points"][thin].min()) if thin.any() else None,
           "volume_drift": float(H["volume"][-1] / H["volume"][0] - 1),
           "pinch_time": float(r.pinch_time) if math.isfinite(r.pinch_time) else None,
           "rates": thinning_rates(H, oh), "series": series(H)}
    return row, r


def part_newtonian():
    out = {}
    grids = [(201, 9, "moving"), (401, 9, "moving"), (201, 13, "moving"), (201, 9, "fixed"),
             (401, 9, "fixed")]
    for oh in (100.0, 10.0, 0.79, 0.1):
        rows = []
        for n_xi, n_eta, mesh in grids:
            # the fixed mesh: no neck-points stop, so that it shows where it fails by itself
            row, r = pinch_run(jv.Newtonian(oh), oh, n_xi=n_xi, n_eta=n_eta, mesh=mesh,
                               energy_rtol=None)
            if oh == 0.1 and mesh == "moving":
                row["t_p_inertial"], row["inertial"] = inertial_exponents(r.history)
            rows.append(row)
            rates = " ".join(f"{x['rate']:.4f}" for x in row["rates"])
            print(f"Oh {oh:6g} {row['grid']:>7} {mesh:6}: {row['status']:12} h_min "
                  f"{row['h_min_reached']:.2e} t {row['t_final']:.4f} wall {row['wall_s']:.1f} s"
                  f" steps {row['steps']} neck {row['neck_points_min']} rates {rates}")
        out[f"Oh={oh:g}"] = rows
    return {"laws": LAWS, "scenes": out}


def part_js():
    rows = []
    for a, n_xi, mesh in ((0.9, 201, "moving"), (0.9, 401, "moving"), (0.9, 201, "fixed"),
                          (0.7, 201, "moving"), (0.7, 401, "moving")):
        mat = jv.JohnsonSegalman(G=0.0119, lam=float("inf"), a=a, eta_s=0.79)
        row, r = pinch_run(mat, 0.79, n_xi=n_xi, n_eta=9, mesh=mesh, t_end=200.0,
                           energy_rtol=None)
        row["a"] = a
        S = np.abs(eu_polymer_stress(r, mat))
        row["largest_polymer_stress"] = float(S.max())
        rows.append(row)
        print(f"JS a = {a} {row['grid']} {mesh}: {row['status']} at t = {row['t_final']:.4f},"
              f" h_min {row['h_min_reached']:.3g}, polymer stress {S.max():.3g}")
    return rows


def eu_polymer_stress(run, material):
    from jaxvisco.thread._eulerian import polymer_stress

    return polymer_stress(run.scene, run.u, material)


def part_fig3():
    rows = []
    mat = jv.OldroydB(G=0.0119, lam=float("inf"), eta_s=0.79)
    for mesh in ("fixed", "moving"):
        t0 = time.perf_counter()
        r = jv.collapse(mat, mesh=mesh, quiet=True, t_end=400.0)
        rows.append({"mesh": mesh, "grid": "9x201", "status": r.status,
                     "plateau": float(r.history["h_min"][-1]),
                     "t_final": float(r.history["t"][-1]), "steps": len(r.history["t"]) - 1,
                     "wall_s": time.perf_counter() - t0})
        print(f"Fig. 3 {mesh}: {r.status} plateau {rows[-1]['plateau']:.7f} wall "
              f"{rows[-1]['wall_s']:.1f} s")
    return rows


def part_mixed():
    rows = []
    scenes = {"solid": (jv.OldroydB(G=0.0119, lam=float("inf"), eta_s=0.0), 0.02, 40.0),
              "newtonian": (jv.Newtonian(0.79), 0.05, 100.0)}
    for name, (mat, dt, t_end) in scenes.items():
        for mesh in ("fixed", "moving"):
            t0 = time.perf_counter()
            r = jv.collapse_mixed(mat, n_xi=201, n_eta=9, dt=dt, t_end=t_end, mesh=mesh,
                                  h_break=1e-4, quiet=True)
            H = r.history
            E = H["kinetic"] + H["elastic"] + H["surface"]
            k = int(np.argmin(H["h_min"]))
            rows.append({"scene": name, "mesh": mesh, "grid": "9x201", "dt": dt,
                         "status": r.status, "reason": r.message,
                         "t_final": float(H["t"][-1]), "h_min_smallest": float(H["h_min"][k]),
                         "t_of_smallest": float(H["t"][k]),
                         "rise_after_smallest": float(H["h_min"][-1] - H["h_min"][k]),
                         "energy_drift_max": float(np.max(np.abs(E - E[0]))),
                         "energy_initial": float(E[0]), "steps": len(H["t"]) - 1,
                         "wall_s": time.perf_counter() - t0})
            x = rows[-1]
            print(f"method II {name} {mesh}: {x['status']} at t = {x['t_final']:.4g}, smallest "
                  f"h_min {x['h_min_smallest']:.4g}, energy drift {x['energy_drift_max']:.3g}")
    return rows


def figure(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = out["newtonian"]["scenes"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for key, rows in scenes.items():
        oh = float(key.split("=")[1])
        row = rows[0]  # moving, 201 x 9
        t, h = np.asarray(row["series"]["t"]), np.asarray(row["series"]["h_min"])
        ax[0].semilogy(t / max(t[-1], 1e-12), h, label=key)
        mid = 0.5 * (h[1:] + h[:-1])
        rate = -oh * np.diff(h) / np.diff(t)
        ax[1].loglog(mid, np.maximum(rate, 1e-4), label=key)
    for name, v in LAWS.items():
        ax[1].axhline(v, ls="--", c="k", lw=0.8)
        ax[1].text(1.2e-4, v * 1.05, name.replace("_", "-"))
    ax[0].set(xlabel="t / t_final", ylabel="h_min")
    ax[1].set(xlabel="h_min", ylabel="-Oh dh_min/dt", ylim=(1e-2, 0.2))
    ax[1].invert_xaxis()
    ax[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print("wrote", path)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--parts", nargs="+", default=["newtonian", "js", "fig3", "mixed"])
    p.add_argument("--out", default="benchmarks/results/pinch.json")
    p.add_argument("--figure", default="docs/images/pinch.png")
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor()}
    if "newtonian" in args.parts:
        out["newtonian"] = part_newtonian()
    if "js" in args.parts:
        out["js"] = part_js()
    if "fig3" in args.parts:
        out["fig3"] = part_fig3()
    if "mixed" in args.parts:
        out["mixed"] = part_mixed()
    merge_json(out, args.out)
    if "newtonian" in args.parts and args.figure:
        figure(out, args.figure)


if __name__ == "__main__":
    main()
