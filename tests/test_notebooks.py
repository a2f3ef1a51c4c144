"""The notebooks run top to bottom (their code cells, in order, in one namespace)."""

import json
from pathlib import Path

import matplotlib
import numpy as np
import pytest

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


def _spectrum_recovered(ns):
    spec, G, lam = ns["spec"], ns["G"], ns["lam"]
    assert spec.n_modes == 3  # BIC picks the three generating modes
    for k in range(3):  # ascending lam, as generated
        assert abs(spec.G[k] - G[k]) < 3 * spec.G_stderr[k]
        assert abs(spec.lam[k] - lam[k]) < 3 * spec.lam_stderr[k]


# the numbers each notebook prints beside the statement it checks (issue 38: asserted), by
# the index of the cell after which they hold
CHECKS = {
    "rheometry.ipynb": {
        # Oldroyd-B CaBER: R ~ exp(-t/(3 lam)) (Entov-Hinch); measured 0.99700 over t > 18,
        # where the thinning is not yet fully asymptotic
        9: lambda ns: (abs(ns["rate"] * 3 - 1) < 1e-2
                       # Newtonian: R = 1 - t/(6 eta) to r_min = 1e-4 (Papageorgiou's
                       # 0.0709 aside: the 0D balance), t = 0.6 (1 - r_min); solver rtol 1e-9
                       and abs(float(ns["newt"].t_breakup) - 0.6 * (1 - 1e-4)) < 1e-6),
        # the Jeffreys creep compliance: measured 1.5e-9 (solves at rtol 1e-9)
        13: lambda ns: float(abs(ns["c"].compliance - ns["J"]).max()) < 1e-8,
        15: lambda ns: _spectrum_recovered(ns) is None,
    },
    "fig2_thinning.ipynb": {
        # "the thread radius is observed to thin exponentially, with a rate of decay
        # 1/(3 lambda)": measured 1.0142 (2D, 0.01 < h_min < 0.1) and 1.0019 (1D,
        # 1e-4 < h_min < 1e-3) times 1/(3 lam), approaching it from above; bounds 5% and 1%
        # (those of tests/thread); 2D stops at the corner (h_min 0.0033), 1D reaches 1e-4
        1: lambda ns: (abs(ns["rate2"] - 1) < 0.05 and abs(ns["rate1"] - 1) < 0.01
                       and ns["run1"].status == "breakup" and ns["run2"].h_min.min() < 0.01),
        # the polymer carries the thread's tension G (A_zz - A_rr) h mid-thread: the two
        # levels agree to 2.7% (measured 1.866 and 1.817); bound 5%
        3: lambda ns: abs(ns["tension2"] / ns["tension1"] - 1) < 0.05,
    },
    "fig3_collapse.ipynb": {
        # "the solution becomes stationary ... the velocity goes to zero"
        1: lambda ns: ns["run"].status == "steady" and ns["run"].history["max_speed"][-1] < 1e-5,
        # "the solvent viscosity does not affect the final state": Oh 0.79 and 3.95 rest on
        # plateaus 2.3e-4 apart (measured; the adaptive steps' error), bound 4 times that
        3: lambda ns: abs(ns["slow"].h_min[-1] - ns["run"].h_min[-1]) < 1e-3,
        # sigma_zz highest inside the thread; sigma_rr positive in the drop, negative in the
        # thread (measured 0.0158 and -0.0112)
        5: lambda ns: (ns["z_zz"] < 1.0 and ns["S"][..., 0][ns["drop"]].mean() > 0
                       > ns["S"][..., 0][ns["thread"]].mean()),
    },
    "fig4_5_equilibrium.ipynb": {
        1: lambda ns: ns["res"].status == "completed" and all(
            abs(st.volume / st.volume_reference - 1) < 1e-10 for st in ns["res"].states),
        # Fig. 5 "identical": measured 3.1e-3 in shape (at the junction) and 6.0e-4 in h_min
        # between 9 x 201 (method I, adaptive) and the 11 x 601 equilibrium; bounds 3 times
        3: lambda ns: (ns["diff"].max() < 1e-2
                       and abs(ns["h_run"].min() - ns["eq"].h_min) < 2e-3),
    },
    "fig8_methods.ipynb": {
        # the two methods on one grid and steps: measured 9.1e-5 (elastic liquid, to t = 60)
        # and 1.6e-5 (Newtonian, to t = 27, h_min 0.093); bounds about 3 times; the solid's
        # mapping folds at the arrest (t = 12.7)
        1: lambda ns: (np.abs(np.subtract(*[r.h_min for r in
                                            ns["runs"]["elastic liquid, Oh = 0.79"]])).max() < 3e-4
                       and np.abs(np.subtract(*[r.h_min for r in
                                                ns["runs"]["Newtonian, Oh = 0.79"]])).max() < 5e-5
                       and ns["solid"].status == "singular-map"),
    },
    "fig6_7_johnson_segalman.ipynb": {
        # "a steady state only for the affine case a = 1 while for the other cases the
        # numerical solution breaks": a = 1 on the Fig. 3 plateau (0.1799), a = 0.9 and 0.7
        # stop thinning below 0.06 (measured 0.0504 and 0.0354, by the energy monitor)
        1: lambda ns: (ns["runs"][1.0].status == "steady"
                       and abs(ns["runs"][1.0].h_min[-1] - 0.1799) < 1e-3
                       and all(ns["runs"][a].status != "steady" and ns["runs"][a].h_min[-1] < 0.06
                               for a in (0.9, 0.7))),
        # Fig. 7: sigma_zz peaks at the thinnest section and dominates (measured 519 against
        # 27.0 for |sigma_zr|, 8.8 for |sigma_rr|). The thread there is a near-uniform
        # cylinder: the peak sits on the xi line next to the neck's (z = 3.259 against 3.234),
        # where h is 0.15% above h_min; the bound is 1%
        3: lambda ns: (abs(ns["h_at_peak"] / ns["st"].h.min() - 1) < 1e-2
                       and all(np.abs(ns["S"][..., 1, 1]).max()
                               > 10 * np.abs(ns["S"][..., i, j]).max()
                               for i, j in ((1, 0), (0, 0), (2, 2)))),
    },
    "thread.ipynb": {
        1: lambda ns: ns["res"].status == "completed",
        # Rayleigh-Chandrasekhar rate 0.12913 (k = 1/2, Oh = 0.79); measured 0.12916, BDF2's
        # phase error at dt = 0.2 is (omega dt)^2/3 = 2e-4 of it
        3: lambda ns: abs(ns["omega"] / 0.129127 - 1) < 1e-3,
    },
}


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, monkeypatch):
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setattr(plt, "show", lambda *a, **k: plt.close("all"))
    cells = json.loads(path.read_text())["cells"]
    namespace = {"__name__": "__notebook__"}
    for i, cell in enumerate(cells):
        if cell["cell_type"] == "code":
            source = "".join(cell["source"])
            exec(compile(source, f"{path.name}[cell {i}]", "exec"), namespace)
            check = CHECKS.get(path.name, {}).get(i)
            assert check is None or check(namespace), f"{path.name}[cell {i}]: its numbers"
