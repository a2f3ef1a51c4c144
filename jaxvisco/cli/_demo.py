"""The rheometry tour behind ``jaxvisco rheometry``: a table, a figure and JSON."""

import json
import time
from pathlib import Path

import numpy as np

from ..materials import _material as mat
from ..rheometry import _protocols as rh


def demo_models():
    """Four models with the same modulus, relaxation time and solvent viscosity."""
    return {
        "Oldroyd-B": mat.OldroydB(1.0, 1.0, eta_s=0.1),
        "Giesekus(alpha=0.3)": mat.Giesekus(1.0, 1.0, 0.3, eta_s=0.1),
        "FENE-P(L=10)": mat.FENEP(1.0, 1.0, 10.0, eta_s=0.1),
        "Johnson-Segalman(a=0.8)": mat.JohnsonSegalman(1.0, 1.0, 0.8, eta_s=0.1),
    }


def _late_thinning_rate(res, lam):
    """-d ln R / dt over the last tenth of the finite radii, times 3 lam (1 for Oldroyd-B)."""
    R = np.asarray(res.radius)
    t = np.asarray(res.t)
    keep = R > 0
    t, R = t[keep], R[keep]
    n = max(len(t) // 10, 3)
    slope = np.polyfit(t[-n:], np.log(R[-n:]), 1)[0]
    return -slope * 3 * lam


def rheometry_demo(out: Path) -> dict:
    """Run the tour, print a table, write ``rheometry.png`` and ``rheometry.json`` to out."""
    out.mkdir(parents=True, exist_ok=True)
    rates = np.geomspace(1e-2, 1e2, 25)
    omegas = np.geomspace(1e-2, 1e2, 40)
    ts_ext = np.linspace(0.0, 5.0, 101)
    ts_caber = np.linspace(0.0, 25.0, 126)
    results = {}
    t0 = time.perf_counter()
    models = demo_models()
    for k, (name, m) in enumerate(models.items(), 1):
        print(f"  [{k}/{len(models)}] {name}: compiling and solving steady shear, SAOS, "
              f"extension and CaBER ... ({time.perf_counter() - t0:.0f} s so far)", flush=True)
        ss = rh.steady_shear(m, rates)
        sa = rh.saos(m, omegas)
        ext = rh.startup_extension(m, 1.0, ts_ext)
        sext = rh.steady_extension(m, [0.2, 1.0])
        cab = rh.caber(m, ts_caber, r_min=1e-4)  # stiff as R -> 0: default Kvaerno4
        gs, gl = np.asarray(sa.g_storage), np.asarray(sa.g_loss)
        cross = np.nan
        idx = np.nonzero(np.diff(np.sign(gs - gl)))[0]
        if idx.size:
            i = idx[0]
            # log-linear interpolation of G' - G'' = 0
            a, b = np.log(gs[i] / gl[i]), np.log(gs[i + 1] / gl[i + 1])
            step = np.log(omegas[i + 1] / omegas[i])
            cross = float(np.exp(np.log(omegas[i]) + a / (a - b) * step))
        lam = float(m.lam)
        results[name] = {
            "eta_0": float(ss.eta[0]),
            "eta_at_rate_10": float(np.interp(np.log(10.0), np.log(rates), np.asarray(ss.eta))),
            "n1_at_rate_10": float(np.interp(np.log(10.0), np.log(rates), np.asarray(ss.n1))),
            "saos_crossover_omega": cross,
            "eta_e_steady_Wi_0.2": float(sext.eta_e[0]),
            "eta_e_steady_Wi_1": float(sext.eta_e[1]) if bool(sext.steady[1]) else None,
            "caber_rate_times_3lam": _late_thinning_rate(cab, lam),
            "caber_t_breakup": float(cab.t_breakup),
            "curves": {
                "rate": rates.tolist(), "eta": np.asarray(ss.eta).tolist(),
                "n1": np.asarray(ss.n1).tolist(), "omega": omegas.tolist(),
                "g_storage": gs.tolist(), "g_loss": gl.tolist(), "t_ext": ts_ext.tolist(),
                "eta_e": np.asarray(ext.eta_e).tolist(), "t_caber": ts_caber.tolist(),
                "radius": np.asarray(cab.radius).tolist(),
            },
        }
    wall = time.perf_counter() - t0

    print("jaxvisco rheometry tour: G = 1, lam = 1, eta_s = 0.1 (units of G and lam)")
    hdr = (f"{'model':<26}{'eta_0':>8}{'eta(10)':>9}{'N1(10)':>9}{'w_cross':>9}"
           f"{'eta_e(0.2)':>11}{'eta_e(1)':>10}{'CaBER 3lam*rate':>17}")
    print(hdr)
    print("-" * len(hdr))
    for name, r in results.items():
        ee1 = "no steady" if r["eta_e_steady_Wi_1"] is None else f"{r['eta_e_steady_Wi_1']:.4g}"
        print(f"{name:<26}{r['eta_0']:>8.4g}{r['eta_at_rate_10']:>9.4g}{r['n1_at_rate_10']:>9.4g}"
              f"{r['saos_crossover_omega']:>9.4g}{r['eta_e_steady_Wi_0.2']:>11.4g}{ee1:>10}"
              f"{r['caber_rate_times_3lam']:>17.4g}")
    print(f"({wall:.1f} s including compilation)")

    _figure(results, out / "rheometry.png")
    (out / "rheometry.json").write_text(json.dumps({"wall_time_s": wall, "models": results},
                                                   indent=1))
    print(f"wrote {out / 'rheometry.png'} and {out / 'rheometry.json'}")
    return results


def _figure(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    for name, r in results.items():
        c = r["curves"]
        (line,) = axes[0, 0].loglog(c["rate"], c["eta"], label=name)
        axes[0, 1].loglog(c["omega"], c["g_storage"], color=line.get_color(), label=f"{name} G'")
        axes[0, 1].loglog(c["omega"], c["g_loss"], "--", color=line.get_color())
        axes[1, 0].semilogy(c["t_ext"], c["eta_e"], color=line.get_color())
        R = np.asarray(c["radius"])
        t = np.asarray(c["t_caber"])
        axes[1, 1].semilogy(t[R > 0], R[R > 0], color=line.get_color())
    axes[0, 0].set(xlabel="shear rate", ylabel="viscosity", title="steady shear")
    axes[0, 1].set(xlabel="omega", ylabel="G' (solid), G'' (dashed)", title="SAOS")
    axes[1, 0].set(xlabel="t", ylabel="eta_e", title="start-up extension, rate = 1/lam")
    axes[1, 1].set(xlabel="t", ylabel="R / R0", title="CaBER thinning (gamma = 1, R0 = 1)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
