"""Stability of method I's rest state (the Fig. 3 scene after the collapse).

    python benchmarks/rest_state.py [--parts eigen long] [--grids 7x51 9x101 9x201 11x201]
                                    [--out FILE]

- eigen: the Fig. 3 scene (Oldroyd-B, lam = inf, G = 0.0119, Oh = 0.79, eps = 0.05) is run
  to ``--t-rest`` with dt = 0.1, once with the conformation tensor A as the polymer field
  (the paper's method I) and once with the reference-map labels X = (R, Z). At the final
  state, with the velocity set to zero, the semi-discrete system is linearised,
  ``M du/dt + K du = 0`` (M = dR/du_dot, K = dR/du, both block-banded from ``jax.jvp``),
  and the eigenvalues ``s`` of ``(K + s M) v = 0`` are found: all of them by dense QZ on
  small grids, and on every grid the dominant one by power iteration of backward Euler
  with dt = 1 (a sparse LU of ``M + K``). The largest real part is the growth rate of the
  semi-discrete rest state; from it, the growth per unit
  time of the BDF2 recursion at dt = 0.5, 0.1 and 0.05 (the largest root ``z`` of
  ``(3/2 - 2/z + 1/(2 z^2)) = s dt``, rate ``ln|z| / dt``).
- long: the Fig. 3 scene with labels from rest to t = 1000 at dt = 0.1 on each grid, with
  ``steady_speed`` tiny so that the run continues past the steady state: the time at which
  the largest speed first falls below 1e-6 and the largest speed and h_min drift after it.

Printed and saved as JSON; compare two runs as ratios on the same machine.
"""

import argparse
import json
import platform
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl
from _common import peak_gib, write_json

import jaxvisco as jv
from jaxvisco.solver import _banded as bd
from jaxvisco.thread import _eulerian as eu

FIG3 = dict(G=0.0119, Oh=0.79, eps=0.05)


def fig3():
    return jv.OldroydB(FIG3["G"], float("inf"), FIG3["Oh"])


def to_sparse(J: bd.BandedJacobian) -> sp.csc_matrix:
    """The block-banded Jacobian (no border) as a scipy sparse matrix."""
    rows, cols, vals = bd.coo(J)
    n = J.bands.shape[0] * J.bands.shape[2]
    return sp.csc_matrix((vals, (rows, cols)), shape=(n, n))


def leading_eigenvalues(K, M, *, dense_below=3000):
    """All eigenvalues ``s`` of ``(K + s M) v = 0`` (dense QZ) for small systems, largest
    real part first, with the eigenvector of the first; None for larger ones."""
    if K.shape[0] > dense_below:
        return None, None
    import scipy.linalg as sl

    w, V = sl.eig(K.toarray(), -M.toarray())
    ok = np.isfinite(w) & (np.abs(w) < 1e10)  # the algebraic rows' infinite eigenvalues
    s, V = w[ok], V[:, ok]
    o = np.argsort(-s.real)
    return s[o], V[:, o[0]]


def dominant_growth(K, M, *, dt=1.0, steps=400, tail=100, seed=0):
    """The largest growth rate by power iteration of backward Euler,
    ``(M + dt K) x_{n+1} = M x_n``: each mode is multiplied by ``1 / (1 - s dt)`` per step,
    so the norm ratio over the last ``tail`` steps gives the dominant ``s`` (real part for a
    complex pair, to O(1/tail)); also the mode. Works at any size (one sparse LU)."""
    lu = spl.splu((M + dt * K).tocsc())
    x = np.random.default_rng(seed).standard_normal(K.shape[0])
    x /= np.linalg.norm(x)
    logs = []
    for _ in range(steps):
        x = lu.solve(M @ x)
        nrm = np.linalg.norm(x)
        logs.append(np.log(nrm))
        x /= nrm
    amp = np.exp(np.mean(logs[-tail:]))
    return float((1 - 1 / amp) / dt), x


def bdf2_rate(s, dt):
    """Growth per unit time of constant-step BDF2 on ``y' = s y``."""
    # (3/2 - 2/z + 1/(2 z^2)) = s dt  <=>  (3/2 - s dt) z^2 - 2 z + 1/2 = 0
    z = np.roots([1.5 - s * dt, -2.0, 0.5])
    return float(np.log(np.max(np.abs(z))) / dt)


def eigen_case(n_xi, n_eta, field, t_rest, dt=0.1):
    mat = fig3()
    t0 = time.perf_counter()
    run = eu.collapse(mat, eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, dt=dt, t_end=t_rest,
                      steady_speed=1e-30, polymer_field=field, rtol=None)
    wall = time.perf_counter() - t0
    u = np.asarray(run.u).copy()
    ne = n_eta
    speed = float(run.history["max_speed"][-1])
    u[:, :2 * ne] = 0.0  # linearise about rest
    K, M = (to_sparse(J) for J in eu.linearise(run.scene, u, mat))
    rate, v = dominant_growth(K, M)
    s, _ = leading_eigenvalues(K, M)
    v = v.reshape(n_xi, -1)
    col = int(np.argmax(np.abs(v).max(axis=1)))
    poly = np.abs(v[:, 3 * ne - 1:]).max()
    vel = np.abs(v[:, :2 * ne]).max()
    top = complex(s[0]) if s is not None else complex(rate, 0.0)
    out = {"grid": f"{n_eta}x{n_xi}", "field": field, "unknowns": int(K.shape[0]),
           "status": run.status, "t": float(run.history["t"][-1]), "max_speed": speed,
           "h_min": float(run.history["h_min"][-1]), "run_wall_s": wall,
           "max_real_power_iteration": rate,
           "leading_dense": None if s is None else [[float(x.real), float(x.imag)]
                                                     for x in s[:6]],
           "max_real": float(top.real), "mode_z": float(run.scene.grid.xi[col]),
           "mode_velocity_over_polymer": float(vel / poly) if poly > 0 else float("nan"),
           "bdf2_rate": {str(d): bdf2_rate(top, d) for d in (0.5, 0.1, 0.05)}}
    print(f"{out['grid']:>7} {field:>12}: t = {out['t']:.0f}, speed {speed:.2e}, "
          f"max Re s = {top.real:+.3e} (power iteration {rate:+.3e}), mode at z = "
          f"{out['mode_z']:.2f}; "
          f"BDF2 rate at dt 0.1: {out['bdf2_rate']['0.1']:+.3e}", flush=True)
    return out


def long_case(n_xi, n_eta, dt=0.1, t_end=1000.0):
    mat = fig3()
    t0 = time.perf_counter()
    run = eu.collapse(mat, eps=FIG3["eps"], n_xi=n_xi, n_eta=n_eta, dt=dt, t_end=t_end,
                      steady_speed=1e-30, polymer_field="labels", snapshot_every=10**9,
                      rtol=None)
    wall = time.perf_counter() - t0
    H = run.history
    t, v, h = H["t"], H["max_speed"], H["h_min"]
    below = np.nonzero((v < 1e-6) & (t > 10))[0]
    out = {"grid": f"{n_eta}x{n_xi}", "dt": dt, "status": run.status, "message": run.message,
           "t_final": float(t[-1]), "wall_s": wall, "steps": len(t) - 1,
           "factorizations": int(np.sum(H["factorizations"])),
           "t_speed_below_1e-6": float(t[below[0]]) if below.size else None,
           "max_speed_after": float(np.max(v[below[0]:])) if below.size else None,
           "h_min_at": {str(tt): float(np.interp(tt, t, h)) for tt in (60, 100, 200, 500, 1000)
                        if tt <= t[-1]},
           "max_speed_at": {str(tt): float(np.interp(tt, t, v)) for tt in
                            (60, 100, 200, 500, 1000) if tt <= t[-1]},
           "volume_drift": float(H["volume"][-1] / H["volume"][0] - 1),
           "peak_rss_gib": peak_gib()}
    print(f"{out['grid']:>7} labels to t = {out['t_final']:.0f}: {run.status}, speed < 1e-6 "
          f"from t = {out['t_speed_below_1e-6']}, max speed after {out['max_speed_after']}, "
          f"h_min {out['h_min_at']}, {wall:.0f} s", flush=True)
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--parts", nargs="+", default=["eigen", "long"])
    p.add_argument("--grids", nargs="+", default=["7x51", "9x101", "9x201", "11x201"])
    p.add_argument("--long-grids", nargs="+", default=["9x201", "11x201"])
    p.add_argument("--t-rest", type=float, default=60.0)
    p.add_argument("--out", default="benchmarks/results/rest_state.json")
    a = p.parse_args()
    try:  # parts merge into an existing file, so that one part can be rerun alone
        with open(a.out) as f:
            out = json.load(f)
    except (OSError, ValueError):
        out = {}
    out.update({"machine": platform.platform(), "scene": FIG3, "t_rest": a.t_rest})
    # written after every case, so that an interrupted run keeps what it measured
    if "eigen" in a.parts:
        out["eigen"] = []
        for g in a.grids:
            ne, nx = (int(x) for x in g.split("x"))
            for field in ("conformation", "labels"):
                out["eigen"].append(eigen_case(nx, ne, field, a.t_rest))
                write_json(out, a.out)
    if "long" in a.parts:
        out["long"] = []
        for g in a.long_grids:
            ne, nx = (int(x) for x in g.split("x"))
            out["long"].append(long_case(nx, ne))
            write_json(out, a.out)


if __name__ == "__main__":
    main()
