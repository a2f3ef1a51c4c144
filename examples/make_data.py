"""Write the example data sets of this folder (run from the repository root:
``python examples/make_data.py``; ``--out DIR`` writes them elsewhere).

Every file is synthetic: computed by ``jaxvisco.rheometry`` (``thinning.csv``: by the
thinning experiment's filament level) from the material named in its
first comment line, with relative Gaussian noise of the stated size from a fixed seed, so
that a fit of it has a known answer. ``rheometer_export.txt`` holds the SAOS data of
``saos.csv`` as a rheometer's export writes them (tab-separated, a units row, kPa, Hz and
decimal commas). ``tests/test_examples.py`` regenerates them and compares.
"""

import argparse
from pathlib import Path

import numpy as np

import jaxvisco as jv
from jaxvisco import rheometry as rh

GIESEKUS = jv.Giesekus(2.0, 1.5, 0.3, eta_s=0.1)
GIESEKUS_TEXT = "Giesekus(G=2, lam=1.5, alpha=0.3, eta_s=0.1)"
CARREAU = jv.CarreauYasuda(10.0, 0.1, 1.0, 2.0, 0.5)
CARREAU_TEXT = "CarreauYasuda(eta0=10, eta_inf=0.1, lam=1, a=2, n=0.5)"
OLDROYD = jv.OldroydB(2.0, 1.5, eta_s=0.1)
OLDROYD_TEXT = "OldroydB(G=2, lam=1.5, eta_s=0.1)"
THREAD = jv.OldroydB(G=0.0395, lam=60.0, eta_s=0.79)
THREAD_TEXT = "OldroydB(G=0.0395, lam=60, eta_s=0.79)"
SPECTRUM_G = (1e3, 300.0, 100.0, 30.0)
SPECTRUM_LAM = (1e-3, 1e-2, 1e-1, 1.0)


def _write(path: Path, about: str, header, columns) -> None:
    rows = np.column_stack(columns)
    lines = [f"# {about}", ",".join(header)]
    lines += [",".join(f"{v:.10g}" for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")


def _noisy(rng, y, level):
    y = np.asarray(y)
    return y * (1 + level * rng.standard_normal(y.shape))


def make(out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(2026)
    written = []
    ts = np.linspace(0.1, 8.0, 30)
    for rate in (0.3, 1.0, 3.0):
        r = rh.startup_shear(GIESEKUS, rate, ts)
        p = out / f"startup_rate{rate:g}.csv"
        _write(p, f"start-up shear at rate {rate:g} 1/s of {GIESEKUS_TEXT}, 1% noise",
               ["t", "sigma_xy", "n1"], [ts, _noisy(rng, r.sigma_xy, 0.01),
                                         _noisy(rng, r.n1, 0.01)])
        written.append(p)
    w = np.geomspace(1e-2, 1e2, 25)
    s = rh.saos(GIESEKUS, w)
    gp, gpp = _noisy(rng, s.g_storage, 0.01), _noisy(rng, s.g_loss, 0.01)
    p = out / "saos.csv"
    _write(p, f"SAOS of {GIESEKUS_TEXT}, 1% noise", ["omega", "g_storage", "g_loss"],
           [w, gp, gpp])
    written.append(p)
    p = out / "rheometer_export.txt"
    rows = ["Angular Frequency\tStorage Modulus\tLoss Modulus\t", "[rad/s]\t[kPa]\t[kPa]\t"]
    rows += ["\t".join(f"{v:.10g}".replace(".", ",") for v in row) + "\t"
             for row in np.column_stack([w, gp / 1e3, gpp / 1e3])]
    p.write_text("# the data of saos.csv as a rheometer exports them\n" + "\n".join(rows)
                 + "\n")
    written.append(p)
    rates = np.geomspace(1e-2, 1e3, 30)
    p = out / "flow.csv"
    _write(p, f"flow curve of {CARREAU_TEXT}, 1% noise", ["rate", "sigma_xy"],
           [rates, _noisy(rng, rh.steady_shear(CARREAU, rates).sigma_xy, 0.01)])
    written.append(p)
    w = np.geomspace(1e-1, 1e4, 41)
    s = rh.saos(jv.maxwell_modes(G=list(SPECTRUM_G), lam=list(SPECTRUM_LAM)), w)
    p = out / "saos_spectrum.csv"
    _write(p, f"SAOS of a Maxwell spectrum G = {SPECTRUM_G} Pa, lam = {SPECTRUM_LAM} s, "
              f"2% noise", ["omega", "g_storage", "g_loss"],
           [w, _noisy(rng, s.g_storage, 0.02), _noisy(rng, s.g_loss, 0.02)])
    written.append(p)
    tc = np.linspace(0.0, 6.0, 25)
    p = out / "creep.csv"
    _write(p, f"creep compliance under 0.7 Pa of {OLDROYD_TEXT}, no noise",
           ["t", "compliance"], [tc, rh.creep(OLDROYD, 0.7, tc).compliance])
    written.append(p)
    tl = np.linspace(0.05, 6.0, 40)
    la = rh.laos(OLDROYD, 2.0, 3.0, tl)
    p = out / "laos.csv"
    _write(p, f"LAOS at strain 2, omega 3 rad/s from rest of {OLDROYD_TEXT}, no noise",
           ["t", "sigma_xy", "n1"], [tl, la.sigma_xy, la.n1])
    written.append(p)
    # the thinning thread: h_min(t) of the elasto-capillary scene's filament (0D level), in the
    # scene's units (R0, sqrt(rho R0^3 / gamma))
    tt = np.linspace(1.0, 200.0, 40)
    exp = jv.Experiment("thinning", tt, np.ones_like(tt), fidelity="0d")
    p = out / "thinning.csv"
    _write(p, f"h_min of a thinning thread, the filament (0D) of {THREAD_TEXT} from R0 = 0.95, "
              f"in units R0 and sqrt(rho R0^3 / gamma), 1% noise", ["t", "h_min"],
           [tt, _noisy(rng, jv.predict(THREAD, exp)["h_min"], 0.01)])
    written.append(p)
    return written


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent))
    for path in make(Path(ap.parse_args().out)):
        print(path)
