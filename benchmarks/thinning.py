"""The elasto-capillary thread: Oldroyd-B and FENE-P thinning at high Weissenberg number
(method I on the moving mesh).

    python benchmarks/thinning.py [--parts forms upwind resolution fene deborah]
                                  [--out FILE] [--figure PNG]

The scene (Turkoz et al. 2018; Eggers, Herrada & Snoeijer 2020): Deborah 60, total Oh 3.16,
solvent fraction 0.25, i.e. ``eta_s = 0.79``, ``G = 0.0395``, ``lam = 60``, ``eps = 0.05``;
every run to h_min = 1e-4, t = 3000, or where it stops.

- forms: the conformation carried as A, as its square root b or as its logarithm Psi
  (``polymer_field``), 101 x 9: how long each holds and at what cost;
- upwind: A and Psi without the upwind bias of the advection (``MovingMesh(upwind=0)``): the
  odd-even mode of A along the thread;
- resolution: Psi on 101 x 9, 201 x 9, 401 x 9 and 201 x 13 (the default moving mesh);
- mesh: the ``"thinning"`` mesh (small weight on 1/h^q, large on the slope of ln h) on
  101, 201 and 401 x 9, and other weights on 201 x 9;
- fene: FENE-P with L^2 = 100 on the same scene (201 x 9 and 401 x 9, thinning mesh): the
  breakup time;
- deborah: lam = 1 and 10 (the other parameters the same, 201 x 9, thinning mesh);
- slender: the slender-jet (1D) level on 201, 401 and 801 points (thinning mesh), Oldroyd-B
  to h_min = 1e-6 and FENE-P (L^2 = 100).

Per run: status and reason, wall time, steps, Newton iterations, the smallest h_min and the
decades it lies below the onset of thinning, the fitted elasto-capillary rate against
1/(3 lam) (Entov & Hinch 1997) with its window, the prefactor ``h_min exp(t / (3 lam))`` over
the window, the largest A_zz, the mid-thread radius and tension ``G (A_zz - A_rr) h`` (1 in
the balance of Entov & Hinch) at the end, and the h_min(t) series. The
window rule: from the onset (the first state after which the local rate
``-3 lam d ln h_min/dt``, over each factor 1.2 of h_min, stays below 1.1 up to the window's
end) to where h_min is three times its final value (the last factor 3 is where a run that
stops goes wrong). Printed and
saved as JSON; compare two runs as ratios on the same machine.
"""

import argparse
import math
import platform
import time

import numpy as np
from _common import merge_json

import jaxvisco as jv

SCENE = {"G": 0.0395, "lam": 60.0, "eta_s": 0.79, "eps": 0.05}


def local_rates(H, lam, factor=1.2):
    """``-3 lam d ln h_min / dt`` over each step of h_min by ``factor`` (h_min decreasing)."""
    t, h = np.asarray(H["t"]), np.asarray(H["h_min"])
    out, i = [], 0
    while True:
        j = i + int(np.argmax(h[i:] < h[i] / factor))
        if j <= i or h[j] >= h[i] / factor:
            break
        out.append((t[i], t[j], h[i], h[j], -3 * lam * math.log(h[j] / h[i]) / (t[j] - t[i])))
        i = j
    return out


def window(H, lam):
    """``(i, j)``: the fitting window of the module docstring, or None."""
    t, h = np.asarray(H["t"]), np.asarray(H["h_min"])
    stop = np.nonzero(h <= 3 * h[-1])[0]
    j = int(stop[0]) if len(stop) else len(t) - 1
    rates = [r for r in local_rates({"t": t[:j + 1], "h_min": h[:j + 1]}, lam)]
    for k in range(len(rates)):
        if all(r[4] < 1.1 for r in rates[k:]):
            i = int(np.searchsorted(t, rates[k][0]))
            return (i, j) if j > i + 4 else None
    return None


def series(H, n=400):
    k = np.unique(np.linspace(0, len(H["t"]) - 1, n).astype(int))
    return {"t": np.asarray(H["t"])[k].tolist(), "h_min": np.asarray(H["h_min"])[k].tolist()}


def thinning_run(material, *, n_xi, n_eta, polymer_field="log-conformation", mesh="moving",
                 t_end=3000.0, label="", h_stop=1e-4):
    """One run of the scene: method I with ``n_eta`` points, the slender-jet level with
    ``n_eta=None``."""
    lam = float(material.lam)
    t0 = time.perf_counter()
    kw = dict(eps=SCENE["eps"], n_xi=n_xi, mesh=mesh, polymer_field=polymer_field,
              h_break=h_stop, t_end=t_end, energy_rtol=None, quiet=True)
    if n_eta is None:
        r = jv.collapse_slender(material, **kw)
    else:
        r = jv.collapse(material, n_eta=n_eta, **kw)
    wall = time.perf_counter() - t0
    H = r.history
    t, h = np.asarray(H["t"]), np.asarray(H["h_min"])
    row = {"label": label, "grid": f"{n_eta or '1D'}x{n_xi}", "polymer_field": polymer_field,
           "mesh": mesh if isinstance(mesh, str) else "custom",
           "status": r.status, "reason": r.message, "wall_s": wall, "steps": len(t) - 1,
           "newton_iterations": int(H["newton_iterations"].sum()),
           "h_min_reached": float(h.min()), "t_final": float(t[-1]),
           "pinch_time": float(r.pinch_time) if math.isfinite(r.pinch_time) else None,
           "volume_drift": float(H["volume"][-1] / H["volume"][0] - 1)}
    w = window(H, lam)
    if w is not None:
        i, j = w
        slope = np.polyfit(t[i:j + 1], np.log(h[i:j + 1]), 1)[0]
        pref = h[i:j + 1] * np.exp(t[i:j + 1] / (3 * lam))
        row.update({"onset_t": float(t[i]), "onset_h": float(h[i]),
                    "window": [float(t[i]), float(t[j])],
                    "decades_below_onset": float(math.log10(h[i] / h.min())),
                    "rate_over_entov_hinch": float(-slope * 3 * lam),
                    "prefactor": [float(pref.min()), float(pref.max())]})
    st = r.state()
    if st.A is not None:
        # mid-thread (z = 0): the tension G (A_zz - A_rr) h, 1 in Entov & Hinch's balance
        A0 = st.A[0] if st.A.ndim == 2 else np.mean(st.A[0], axis=0)
        N1 = A0[2] - A0[0]
        row["A_zz_max"] = float(np.max(st.A[..., 2]))
        row["h_mid"] = float(st.h[0])
        row["tension_mid"] = float(float(material.G) * N1 * st.h[0])
    row["series"] = series(H)
    print(f"{label:28} {row['grid']:>6} {polymer_field:18}: {r.status:8} t {t[-1]:8.2f} "
          f"h_min {h.min():.3g} ({row.get('decades_below_onset', 0):.2f} decades) rate "
          f"{row.get('rate_over_entov_hinch', float('nan')):.4f} wall {wall:.1f} s "
          f"steps {len(t) - 1}", flush=True)
    return row


def oldroyd_b(lam=SCENE["lam"]):
    return jv.OldroydB(G=SCENE["G"], lam=lam, eta_s=SCENE["eta_s"])


def part_forms():
    return [thinning_run(oldroyd_b(), n_xi=101, n_eta=9, polymer_field=f, label="forms")
            for f in ("conformation", "sqrt-conformation", "log-conformation")]


def part_upwind():
    mesh = jv.MovingMesh(upwind=0.0)
    return [thinning_run(oldroyd_b(), n_xi=101, n_eta=9, polymer_field=f, mesh=mesh,
                         label="no upwinding") for f in ("conformation", "log-conformation")]


def part_resolution():
    return [thinning_run(oldroyd_b(), n_xi=nx, n_eta=ne, label="resolution")
            for nx, ne in ((101, 9), (201, 9), (401, 9), (201, 13))]


def part_mesh():
    rows = [thinning_run(oldroyd_b(), n_xi=nx, n_eta=9, mesh="thinning",
                         label="mesh thinning") for nx in (101, 201, 401)]
    for alpha, gamma in ((0.05, 4.0), (0.2, 8.0), (1.0, 4.0)):
        rows.append(thinning_run(oldroyd_b(), n_xi=201, n_eta=9,
                                 mesh=jv.MovingMesh(alpha=alpha, gamma=gamma),
                                 label=f"alpha {alpha:g} gamma {gamma:g}"))
        rows[-1].update({"alpha": alpha, "gamma": gamma})
    return rows


def part_fene():
    mat = jv.FENEP(G=SCENE["G"], lam=SCENE["lam"], L=10.0, eta_s=SCENE["eta_s"])
    return [thinning_run(mat, n_xi=nx, n_eta=9, mesh="thinning", label="FENE-P L^2 = 100")
            for nx in (201, 401)]


def part_deborah():
    return [thinning_run(oldroyd_b(lam), n_xi=201, n_eta=9, mesh="thinning",
                         label=f"De = {lam:g}") for lam in (1.0, 10.0)]


def part_slender():
    rows = [thinning_run(oldroyd_b(), n_xi=nx, n_eta=None, mesh="thinning", h_stop=1e-6,
                         t_end=5000.0, label="slender-jet (1D)") for nx in (201, 401, 801)]
    mat = jv.FENEP(G=SCENE["G"], lam=SCENE["lam"], L=10.0, eta_s=SCENE["eta_s"])
    rows += [thinning_run(mat, n_xi=nx, n_eta=None, mesh="thinning", h_stop=1e-6,
                          label="slender-jet FENE-P L^2 = 100") for nx in (401, 801)]
    return rows


PARTS = {"forms": part_forms, "upwind": part_upwind, "resolution": part_resolution,
         "mesh": part_mesh, "fene": part_fene, "deborah": part_deborah,
         "slender": part_slender}


def figure(out, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for key, a in (("mesh", ax[0]), ("slender", ax[1])):
        for row in out.get(key, []):
            s = row["series"]
            a.semilogy(s["t"], s["h_min"], label=f"{row['label']} {row['grid']}")
        t = np.linspace(0, 1500, 50)
        a.semilogy(t, 0.2 * np.exp(-(t - 100) / (3 * SCENE["lam"])), "k--", lw=0.8,
                   label="exp(-t / 3 lam)")
        a.set(xlabel="t", ylabel="h_min", title=key, ylim=(1e-6, 1.2))
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print("wrote", path)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--parts", nargs="+", default=list(PARTS), choices=list(PARTS))
    p.add_argument("--out", default="benchmarks/results/thinning.json")
    p.add_argument("--figure", default="docs/images/thinning.png")
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor(), "scene": SCENE}
    for name in args.parts:
        out[name] = PARTS[name]()
    merge_json(out, args.out)
    if args.figure:
        figure(out, args.figure)


if __name__ == "__main__":
    main()
