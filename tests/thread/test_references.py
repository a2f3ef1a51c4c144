"""Nonlinear references in the default suite (issue 38): a short run of a strongly deformed
thread (eps = 0.25 to t = 6, h_min falls from 0.75 to about 0.5) for each polymer path of
method I (labels, A at lam = inf, finite lam, Johnson-Segalman slip, Giesekus), for method II
and for the Newtonian liquid, on 21 x 7 with dt = 0.2, against the same scene converged under
refinement (41 x 9 at dt 0.1, 81 x 11 at dt 0.05: ``python benchmarks/references.py`` wrote
references.json, with every run). The bound is 3 times the coarse run's measured distance
from the finest (the coarse grid's own discretisation error), so a change of the physics
that moves a result by more than twice that error fails: a transposed velocity gradient, a
flipped surface slope, B for C."""

import json
from pathlib import Path

import numpy as np
import pytest

REFS = json.loads((Path(__file__).parent / "references.json").read_text())
FACTOR = 3.0


def _scenes():
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from references import scenes

    return scenes()


@pytest.mark.parametrize("name", sorted(REFS["scenes"]))
def test_short_nonlinear_run_matches_the_converged_reference(name):
    fn, material, extra = _scenes()[name]
    ref = REFS["scenes"][name]
    assert ref["options"] == extra  # the scene is the one the references were made of
    run = fn(material, **REFS["scene"], **REFS["coarse"], rtol=None, quiet=True, **extra)
    assert run.status == "completed", run.message
    H = run.history
    for q in REFS["quantities"]:
        got, want = float(H[q][-1]), ref["reference"][q]
        # the reference's own error (its last refinement step) is below the coarse error
        # (measured 4-12 times below: BDF2's dt^2 dominates both); a Newtonian thread's
        # elastic energy is exactly 0
        assert (ref["reference_error_bound"][q] < ref["coarse_error"][q]
                or ref["coarse_error"][q] == ref["reference_error_bound"][q] == want == 0)
        bound = FACTOR * ref["coarse_error"][q] + 1e-12 * max(1.0, abs(want))
        assert abs(got - want) <= bound, (name, q, got, want, bound)
    assert H["h_min"][-1] < 0.6 and H["h_min"][0] > 0.74  # strongly deformed
    # the energy budget of the same run (eq. energy balance: the free energy falls by what
    # viscosity and relaxation dissipate), which no other default test checks: closed to
    # 0.17-0.33% of the energy released on this grid (measured per scene; the trapezoid
    # rule and BDF2 are both O(dt^2)); the bound is 3 times the largest
    E = H["kinetic"] + H["elastic"] + H["surface"]
    D = H["viscous_dissipation"] + H["polymer_dissipation"]
    spent = np.sum(0.5 * (D[1:] + D[:-1]) * np.diff(H["t"]))
    assert abs(E[-1] - E[0] + spent) < 1e-2 * (E[0] - E[-1]), (name, E[-1] - E[0] + spent)
