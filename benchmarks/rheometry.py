"""Rheometry benchmark: compile and run time of each protocol and of one fit, jaxvisco against
scipy's solve_ivp on the same Oldroyd-B and Giesekus problems (same process, same tolerance),
and the accuracy bought by each ODE solver choice.

    python benchmarks/rheometry.py [--out benchmarks/results/rheometry.json]

Compile time = first call - steady-state call; run time = median of 5 further calls. Compare
two runs as ratios of these numbers on the same machine.
"""

import argparse
import json
import platform
import time
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import numpy as np
from _common import timed as _timed
from scipy.integrate import solve_ivp

import jaxvisco as jv
from jaxvisco import rheometry as rh

RTOL, ATOL = 1e-9, 1e-11


def timed(fn, repeats=5):
    first, run = _timed(fn, repeats)
    return {"compile_s": max(first - run, 0.0), "run_s": run}


def scipy_startup(model, L, ts, method="LSODA"):
    """The same ODE, dA/dt = L A + A L^T - [(A - I) + alpha (A - I)^2]/lam, in numpy."""
    lam, alpha = float(model.lam), float(getattr(model, "alpha", 0.0))
    I = np.eye(3)

    def rhs(t, y):
        A = y.reshape(3, 3)
        D = A - I
        return (L @ A + A @ L.T - (D + alpha * D @ D) / lam).ravel()

    sol = solve_ivp(rhs, (0.0, ts[-1]), I.ravel(), t_eval=ts, method=method, rtol=RTOL, atol=ATOL)
    return sol.y.T.reshape(-1, 3, 3)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--out", default="benchmarks/results/rheometry.json")
    args = p.parse_args()
    models = {"oldroyd-b": jv.OldroydB(1.0, 1.0, eta_s=0.1),
              "giesekus": jv.Giesekus(1.0, 1.0, 0.3, eta_s=0.1)}
    ts = np.linspace(0.0, 10.0, 101)
    rates = np.geomspace(0.01, 100, 20)
    out = {"machine": platform.machine(), "cpus": jax.device_count(), "jax": jax.__version__,
           "rtol": RTOL, "atol": ATOL, "protocols": {}, "vs_scipy": {}, "solver_trade": {}}
    for name, m in models.items():
        rows = {
            "steady_shear[20 rates]": lambda m=m: rh.steady_shear(m, rates).sigma_xy,
            "startup_shear": lambda m=m: rh.startup_shear(m, 1.0, ts).sigma_xy,
            "saos[20 omegas]": lambda m=m: rh.saos(m, rates).g_loss,
            "startup_extension": lambda m=m: rh.startup_extension(m, 0.3, ts).eta_e,
            "steady_extension[2 rates]": lambda m=m: rh.steady_extension(m, [0.1, 0.3]).eta_e,
            "step_strain": lambda m=m: rh.step_strain(m, 1.0, ts).sigma_xy,
            "caber": lambda m=m: rh.caber(m, np.linspace(0, 20, 101), r_min=1e-4).radius,
        }
        out["protocols"][name] = {k: timed(f) for k, f in rows.items()}
        for proto, L in (("startup_shear", jv.shear_gradient(1.0)),
                         ("startup_extension", jv.extension_gradient(0.3))):
            L = np.asarray(L)
            t_sc = timed(lambda: scipy_startup(m, L, ts), repeats=3)["run_s"]
            jx = out["protocols"][name][proto]["run_s"]
            A_ref = scipy_startup(m, L, ts, method="Radau")
            A_jv = np.asarray(jv.solve_flow(m, lambda t, a, L=L: L, ts, rtol=RTOL, atol=ATOL).A)
            out["vs_scipy"][f"{name}/{proto}"] = {
                "jaxvisco_run_s": jx,
                "scipy_lsoda_run_s": t_sc,
                "ratio_scipy_over_jaxvisco": t_sc / jx,
                "max_abs_difference_A": float(np.max(np.abs(A_ref - A_jv))),
            }
    # accuracy against cost of the ODE solver and tolerance (Giesekus start-up shear)
    m = models["giesekus"]
    ref = jv.solve_flow(m, lambda t, a: jv.shear_gradient(1.0), ts, solver=diffrax.Tsit5(),
                        rtol=1e-13, atol=1e-14).A
    for sname, solver in (("Kvaerno4", diffrax.Kvaerno4()), ("Tsit5", diffrax.Tsit5())):
        for rtol in (1e-6, 1e-9, 1e-12):
            f = lambda: jv.solve_flow(m, lambda t, a: jv.shear_gradient(1.0), ts, solver=solver,  # noqa: E731
                                      rtol=rtol, atol=rtol * 1e-2)
            t = timed(eqx.filter_jit(lambda: f().A), repeats=3)
            sol = f()
            out["solver_trade"][f"{sname}@rtol={rtol:g}"] = {
                **t, "steps": int(sol.stats["num_steps"]),
                "max_error_A": float(np.max(np.abs(np.asarray(sol.A) - np.asarray(ref)))),
            }
    # one fit: Giesekus start-up shear, 3 parameters, 80 points
    r = rh.startup_shear(m, 1.0, ts[1:81])
    exp = jv.Experiment("startup-shear", ts[1:81], {"sigma_xy": r.sigma_xy, "n1": r.n1}, rate=1.0)
    t0 = time.perf_counter()
    res = jv.fit(jv.Giesekus(0.8, 1.3, 0.2, eta_s=0.1), exp, ["G", "lam", "alpha"])
    out["fit"] = {"wall_s_including_compile": time.perf_counter() - t0, "steps": int(res.steps),
                  "max_rel_error": max(abs(float(res.values[k]) / v - 1)
                                       for k, v in dict(G=1.0, lam=1.0, alpha=0.3).items())}

    print(f"{'model/protocol':<44}{'compile s':>10}{'run ms':>10}")
    for name, rows in out["protocols"].items():
        for k, v in rows.items():
            print(f"{name + '/' + k:<44}{v['compile_s']:>10.2f}{1e3 * v['run_s']:>10.2f}")
    print("\nagainst scipy solve_ivp (LSODA, same rtol/atol), run time only:")
    for k, v in out["vs_scipy"].items():
        print(f"  {k:<34} scipy/jaxvisco = {v['ratio_scipy_over_jaxvisco']:.2f}"
              f"   |A_jv - A_radau| = {v['max_abs_difference_A']:.1e}")
    print("\nsolver trade (Giesekus start-up shear, error against rtol 1e-13):")
    for k, v in out["solver_trade"].items():
        print(f"  {k:<20} steps {v['steps']:>5}  run {1e3 * v['run_s']:>8.2f} ms"
              f"  error {v['max_error_A']:.1e}")
    print(f"\nfit: {out['fit']['wall_s_including_compile']:.1f} s, {out['fit']['steps']} steps, "
          f"max rel. error {out['fit']['max_rel_error']:.1e}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
