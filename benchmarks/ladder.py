"""The fidelity ladder: the same thread scenes at the filament (0D), slender-jet (1D) and
axisymmetric (2D, method I) levels, what each costs and where each is wrong.

    python benchmarks/ladder.py [--parts fig3 newtonian thinning] [--out FILE] [--figure PNG]

- fig3: the Fig. 3 scene (Oldroyd-B, lam = inf, G = 0.0119, Oh = 0.79, eps = 0.05): the
  plateau h_min against the elastic equilibrium's 0.180208 (the converged rest state, 801 and
  1001 points agree to 1e-6; tests/thread/test_eulerian.py), and t(h_min = 0.3) of the collapse;
- newtonian: the bridge at Oh = 0.79 and 10: the pinch time, ``-Oh dh_min/dt`` over the
  decade below 1e-3 (the similarity laws 0.0304 and, at high Oh, 0.0709), 2D on 201 and
  401 points (the reference), 1D on 401;
- thinning: the elasto-capillary De = 60 thread (G = 0.0395, lam = 60, Oh = 0.79): h_min at
  t = 100, 200, 300, 400, 500, 600 against 2D on 401 x 9 (the thinning mesh), and the
  Entov-Hinch rate;
- js: the Johnson-Segalman thread of Figs. 6-7 (a = 0.9, lam = inf): h_min at t = 10, 20, 30
  against 2D on 401 x 9, and where each level stops;
- batch: 64 runs of the 1D level as one vmapped program against 64 sequential runs.

0D is :func:`jaxvisco.rheometry.caber` started from the neck (R0 = 1 - eps, at rest, A = I): a
cylinder, no bridge, no drops, followed to r_min = 1e-4 (its documented range). Per level:
wall time of the first call (with compilation) and of a second call of the same structure
(compiled), the answer, its error. Printed and saved as JSON; compare two runs as ratios on
the same machine.
"""

import argparse
import math
import platform
import time

import numpy as np
from _common import merge_json

import jaxvisco as jv
import jaxvisco.rheometry as rheometry

EPS = 0.05
H_EQ = 0.180208  # the elastic equilibrium's h_min at G = 0.0119 (Fig. 5's rest state)


def timed(fn, twice):
    t0 = time.perf_counter()
    r = fn()
    first = time.perf_counter() - t0
    second = None
    if twice:
        t0 = time.perf_counter()
        r = fn()
        second = time.perf_counter() - t0
    return r, first, second


def level_run(level, material, *, n_xi=None, mesh="fixed", twice=True, **kw):
    kw = {"eps": EPS, "quiet": True, "energy_rtol": None, **kw}
    n_xi = n_xi or (201 if level == "2d" else 401)
    if level == "2d":
        fn = lambda: jv.collapse(material, n_xi=n_xi, n_eta=9, mesh=mesh, **kw)  # noqa: E731
    else:
        fn = lambda: jv.collapse_slender(material, n_xi=n_xi, mesh=mesh, **kw)  # noqa: E731
    r, first, second = timed(fn, twice)
    H = r.history
    return r, {"level": level, "grid": f"{'9' if level == '2d' else '1D'}x{n_xi}",
               "mesh": mesh, "status": r.status, "wall_first_s": first,
               "wall_compiled_s": second, "steps": len(H["t"]) - 1,
               "t_final": float(H["t"][-1]), "h_min_final": float(H["h_min"][-1])}


def caber_run(material, t_end, n=4000, twice=True):
    ts = np.linspace(0.0, t_end, n)
    fn = lambda: rheometry.caber(material, ts, R0=1 - EPS, r_min=1e-4)  # noqa: E731
    c, first, second = timed(lambda: _block(fn()), twice)
    R = np.asarray(c.radius)
    return c, {"level": "0d", "grid": "ODE", "mesh": "", "status":
               "breakup" if np.isfinite(float(c.t_breakup)) else "completed",
               "wall_first_s": first, "wall_compiled_s": second, "steps": n,
               "t_final": float(ts[-1]), "h_min_final": float(np.nanmin(R[R > 0]))}, ts, R


def _block(c):
    import jax

    return jax.block_until_ready(c)


def part_fig3():
    mat = jv.OldroydB(G=0.0119, lam=float("inf"), eta_s=0.79)
    rows = []
    for level in ("2d", "1d"):
        r, row = level_run(level, mat, t_end=1000.0)
        H = r.history
        row["plateau"] = row["h_min_final"]
        row["plateau_error"] = row["plateau"] - H_EQ
        row["t_h03"] = float(np.interp(-0.3, -H["h_min"], H["t"]))
        rows.append(row)
    c, row, ts, R = caber_run(mat, 1000.0)
    row["plateau"] = float(R[-1])
    row["plateau_error"] = row["plateau"] - H_EQ
    row["t_h03"] = float(np.interp(-0.3, -R, ts)) if R.min() < 0.3 else None
    rows.append(row)
    for x in rows:
        print(f"fig3 {x['level']} {x['grid']}: plateau {x['plateau']:.6f} (error "
              f"{x['plateau_error']:+.2e}), wall {x['wall_first_s']:.1f} / "
              f"{x['wall_compiled_s'] or 0:.1f} s", flush=True)
    return {"reference_plateau": H_EQ, "rows": rows}


def _rate(H, oh, lo, hi):
    s = (H["h_min"] > lo) & (H["h_min"] <= hi)
    return float(-oh * np.polyfit(H["t"][s], H["h_min"][s], 1)[0]) if s.sum() >= 4 else None


def part_newtonian():
    out = {}
    for oh in (0.79, 10.0):
        mat = jv.Newtonian(oh)
        t_end = max(100.0, 40 * oh)
        rows = []
        for level, n_xi, h_stop in (("2d", 401, 1e-4), ("2d", 201, 1e-4), ("1d", 401, 1e-6)):
            r, row = level_run(level, mat, n_xi=n_xi, mesh="moving", t_end=t_end,
                               h_break=h_stop, twice=level == "1d")
            row["pinch_time"] = float(r.pinch_time) if math.isfinite(r.pinch_time) else None
            row["rate_1e-4_1e-3"] = _rate(r.history, oh, 1e-4, 1e-3)
            row["rate_1e-6_1e-5"] = _rate(r.history, oh, 1e-6, 1e-5)
            rows.append(row)
        c, row, ts, R = caber_run(mat, t_end)
        row["pinch_time"] = float(c.t_breakup)
        rows.append(row)
        ref = rows[0]["pinch_time"]
        for x in rows:
            x["pinch_time_error"] = (x["pinch_time"] - ref if x["pinch_time"] is not None
                                     and ref is not None else None)
            print(f"Oh {oh:g} {x['level']} {x['grid']}: pinch {x['pinch_time']}, rate "
                  f"{x.get('rate_1e-4_1e-3')}, wall {x['wall_first_s']:.1f} s", flush=True)
        out[f"Oh={oh:g}"] = rows
    return out


def part_thinning():
    mat = jv.OldroydB(G=0.0395, lam=60.0, eta_s=0.79)
    times = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0]
    rows, series = [], {}
    for level, n_xi in (("2d", 401), ("2d", 201), ("1d", 401)):
        r, row = level_run(level, mat, n_xi=n_xi, mesh="thinning", t_end=3000.0,
                           h_break=1e-4, twice=level == "1d")
        H = r.history
        series[row["grid"]] = (H["t"], H["h_min"])
        row["h_min_at"] = {f"{t:g}": (float(np.interp(t, H["t"], H["h_min"]))
                                      if t <= H["t"][-1] else None) for t in times}
        s = (H["h_min"] > 1e-3) & (H["h_min"] < 1e-2)
        row["rate_1e-3_1e-2"] = (float(-np.polyfit(H["t"][s], np.log(H["h_min"][s]), 1)[0]
                                       * 180.0) if s.sum() >= 4 else None)
        rows.append(row)
    c, row, ts, R = caber_run(mat, 3000.0, n=6000)
    row["h_min_at"] = {f"{t:g}": float(np.interp(t, ts, R)) for t in times}
    s = (R > 1e-3) & (R < 1e-2)
    row["rate_1e-3_1e-2"] = (float(-np.polyfit(ts[s], np.log(R[s]), 1)[0] * 180.0)
                             if s.sum() >= 4 else None)
    rows.append(row)
    ref = rows[0]["h_min_at"]
    for x in rows:
        x["relative_error_at"] = {k: (v / ref[k] - 1 if v is not None and ref[k] is not None
                                      else None) for k, v in x["h_min_at"].items()}
        errs = {k: (round(v, 4) if v is not None else None)
                for k, v in x["relative_error_at"].items()}
        print(f"thinning {x['level']} {x['grid']}: {x['status']} t {x['t_final']:.0f} "
              f"h_min {x['h_min_final']:.3g} rate {x['rate_1e-3_1e-2']} errors {errs} "
              f"wall {x['wall_first_s']:.1f} s", flush=True)
    return {"times": times, "rows": rows}


def part_js():
    """The Johnson-Segalman thread of Figs. 6-7 (a = 0.9, lam = inf, G = 0.0119, Oh = 0.79):
    h_min at t = 10, 20, 30 against 2D on 401 x 9 (moving mesh), and where each level stops."""
    mat = jv.JohnsonSegalman(G=0.0119, lam=float("inf"), a=0.9, eta_s=0.79)
    times = [10.0, 20.0, 30.0]
    rows = []
    for level, n_xi in (("2d", 401), ("2d", 201), ("1d", 401)):
        r, row = level_run(level, mat, n_xi=n_xi, mesh="moving", t_end=200.0, h_break=1e-4,
                           twice=level == "1d")
        H = r.history
        row["reason"] = r.message
        row["h_min_at"] = {f"{t:g}": (float(np.interp(t, H["t"], H["h_min"]))
                                      if t <= H["t"][-1] else None) for t in times}
        rows.append(row)
    ref = rows[0]["h_min_at"]
    for x in rows:
        x["relative_error_at"] = {k: (v / ref[k] - 1 if v is not None and ref[k] is not None
                                      else None) for k, v in x["h_min_at"].items()}
        print(f"js {x['level']} {x['grid']}: {x['status']} t {x['t_final']:.2f} h_min "
              f"{x['h_min_final']:.3g} errors {x['relative_error_at']}", flush=True)
    return {"times": times, "rows": rows}


def part_batch(n=64):
    """``n`` 1D runs (Oldroyd-B, lam = 60, G log-spaced over [0.02, 0.1], 101 points, 100
    fixed steps of 0.5) as one ``jax.vmap``-ed program and one by one, compiled."""
    import jax
    import jax.numpy as jnp

    def one(G):
        t, h, codes = jv.collapse_slender_fixed(jv.OldroydB(G, 60.0, 0.79), eps=EPS,
                                                n_xi=101, dt=0.5, n_steps=100)
        return h.min(axis=1), codes

    Gs = jnp.asarray(np.geomspace(0.02, 0.1, n))
    batch, single = jax.jit(jax.vmap(one)), jax.jit(one)
    _, batch_first, _ = timed(lambda: jax.block_until_ready(batch(Gs)), False)
    (hb, cb), batch_s, _ = timed(lambda: jax.block_until_ready(batch(Gs)), False)
    _, single_first, _ = timed(lambda: jax.block_until_ready(single(Gs[0])), False)
    t0 = time.perf_counter()
    hs = jnp.stack([jax.block_until_ready(single(G))[0] for G in Gs])
    seq_s = time.perf_counter() - t0
    out = {"n": n, "batch_first_s": batch_first, "batch_compiled_s": batch_s,
           "single_first_s": single_first, "sequential_compiled_s": seq_s,
           "ratio_batch_over_sequential": batch_s / seq_s,
           "max_difference": float(jnp.max(jnp.abs(hb - hs))),
           "all_converged": bool(jnp.all(cb == 0))}
    print("batch", out, flush=True)
    return out


PARTS = {"fig3": part_fig3, "newtonian": part_newtonian, "thinning": part_thinning,
         "js": part_js, "batch": part_batch}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--parts", nargs="+", default=list(PARTS), choices=list(PARTS))
    p.add_argument("--out", default="benchmarks/results/ladder.json")
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor()}
    for name in args.parts:
        out[name] = PARTS[name]()
    merge_json(out, args.out)


if __name__ == "__main__":
    main()
