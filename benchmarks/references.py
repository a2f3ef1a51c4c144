"""Nonlinear reference values for the default test suite (issue 38), converged under
refinement: each scene is a short run of a strongly deformed thread (eps = 0.25, to t = 6,
where h_min has fallen from 0.75 to about 0.5), run on the test's coarse grid and step and
on two refinements (grid and step together: n_xi x2, n_eta +2, dt /2). The finest run is the
reference; the coarse run's distance from it is the error the test allows (times 3), so that
a change of the physics larger than that fails. Writes tests/thread/references.json with the
command, the runs and the machine.

    python benchmarks/references.py
"""

import json
import platform
import sys
import time
from pathlib import Path

import jaxvisco as jv

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "thread" / "references.json"
QUANTITIES = ("h_min", "h_bulge", "kinetic", "elastic", "surface")
COARSE = {"n_xi": 21, "n_eta": 7, "dt": 0.2}
LADDER = [COARSE, {"n_xi": 41, "n_eta": 9, "dt": 0.1}, {"n_xi": 81, "n_eta": 11, "dt": 0.05}]
SCENE = {"eps": 0.25, "t_end": 6.0}


def scenes():
    """name -> (function, material, extra options): every polymer path of method I, method II
    and the Newtonian liquid."""
    inf = float("inf")
    return {
        "eulerian-newtonian": (jv.collapse, jv.Newtonian(0.79), {}),
        "eulerian-labels": (jv.collapse, jv.OldroydB(0.1, inf, 0.79), {}),
        "eulerian-conformation-lam-inf": (jv.collapse, jv.OldroydB(0.1, inf, 0.79),
                                          {"polymer_field": "conformation"}),
        "eulerian-oldroyd-b-lam-2": (jv.collapse, jv.OldroydB(0.1, 2.0, 0.79), {}),
        "eulerian-oldroyd-b-lam-2-direct": (jv.collapse, jv.OldroydB(0.1, 2.0, 0.79),
                                            {"polymer_field": "conformation"}),
        "eulerian-oldroyd-b-lam-2-sqrt": (jv.collapse, jv.OldroydB(0.1, 2.0, 0.79),
                                          {"polymer_field": "sqrt-conformation"}),
        "eulerian-johnson-segalman-a0.6": (jv.collapse, jv.JohnsonSegalman(0.1, 2.0, 0.6, 0.79),
                                           {}),
        "eulerian-giesekus": (jv.collapse, jv.Giesekus(0.1, 2.0, 0.3, 0.79), {}),
        "mixed-neo-hookean": (jv.collapse_mixed, jv.OldroydB(0.1, inf, 0.79), {}),
    }


def run(fn, material, extra, grid):
    kw = {**SCENE, **grid, "rtol": None, "quiet": True, **extra}
    t0 = time.perf_counter()
    r = fn(material, **kw)
    assert r.status == "completed", r.message
    H = r.history
    return {**grid, **{q: float(H[q][-1]) for q in QUANTITIES},
            "wall_s": time.perf_counter() - t0}


def main():
    out = {"command": "python benchmarks/references.py", "machine": platform.platform(),
           "scene": SCENE, "quantities": QUANTITIES, "coarse": COARSE, "scenes": {}}
    for name, (fn, material, extra) in scenes().items():
        rows = [run(fn, material, extra, g) for g in LADDER]
        coarse, mid, fine = rows
        err = {q: abs(coarse[q] - fine[q]) for q in QUANTITIES}
        # the finest run's own error, from the last refinement (FD4 x BDF2: at least 4x
        # smaller per halving, so |mid - fine| bounds it)
        fine_err = {q: abs(mid[q] - fine[q]) for q in QUANTITIES}
        out["scenes"][name] = {"options": extra, "runs": rows,
                               "reference": {q: fine[q] for q in QUANTITIES},
                               "coarse_error": err, "reference_error_bound": fine_err}
        print(name, {q: f"{coarse[q]:.6g} (err {err[q]:.1e})" for q in QUANTITIES},
              flush=True)
    OUT.write_text(json.dumps(out, indent=1) + "\n")
    print(OUT)


if __name__ == "__main__":
    sys.exit(main())
