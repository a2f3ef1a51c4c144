"""Solver-core benchmark: structured Jacobian assembly, block-banded LU factor and solve, on
a thread-like residual with 8 unknowns per node at the paper's grid sizes.

    python benchmarks/solver_core.py [--sizes 11x301 11x801 22x1000] [--out FILE]

For each size, in one process and on the same matrix:

- assembly time of the block-banded Jacobian (5 b JVPs by colouring), and of a dense
  ``jax.jacfwd`` only where the dense matrix fits in a quarter of the memory (never at the
  paper's sizes: its size is reported instead);
- factor and solve time of jaxvisco's block LU against ``scipy.sparse.linalg.splu`` (SuperLU
  in the natural column order, which keeps the band; its default COLAMD order only on the
  smallest grid, where it is already 20x slower) and LAPACK's banded ``dgbtrf``/``dgbtrs`` on
  the scalar band form;
- factor time of the same scan with BLAS on one thread, and of the two-ended factorization
  (``jaxvisco.solver._banded.factor_parallel``: top and bottom swept towards the middle as two
  programs side by side, the thread step's default on a CPU with two cores), against
  ``dgbtrf`` at its better thread count;
- factor and solve time of the partitioned factorization (``method="partitioned"``, the
  default on an accelerator: about sqrt(n) interiors factored as one batched scan) on the
  same matrix and device, and its agreement with the scan LU;
- factor throughput in GFLOP/s (12.7 n b^3 flops for the block LU) as a fraction of this
  process's float64 matrix-multiply rate at the block size and at 2000 x 2000;
- jit compile time of assembly + factor + solve (first call minus a steady call);
- peak resident memory of the process after each size.

The JSON has one record per size; compare two runs as ratios on the same machine.
"""

import argparse
import platform
import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from _common import peak_gib, timed, write_json

from jaxvisco.solver import _banded as bd
from jaxvisco.solver import _grid as gr

FIELDS = 8  # u_r, u_z, p, A_rr, A_rz, A_zz, A_tt, h: the Eulerian Oldroyd-B unknowns per node
PARITY = ("even", "odd", "even", "even", "odd", "even", "even", "even")


def residual(grid):
    """A nonlinear 8-field residual with the couplings of a thread residual: mapped domain
    r = h eta, z = xi; FD4 first, second and mixed derivatives with per-field parity;
    Chebyshev derivatives in eta; products of fields (convected terms)."""
    eta = jnp.asarray(grid.eta)
    ne = grid.n_eta

    def fn(u, g, args):
        f = u.reshape(grid.n_xi, FIELDS, ne).transpose(0, 2, 1)  # (n_xi, n_eta, 8)
        h = 1.0 + 0.1 * jnp.tanh(f[..., 7])
        z = jnp.broadcast_to(jnp.asarray(grid.xi)[:, None], h.shape)
        m = gr.metric(h * eta[None, :], z, grid)
        out = []
        for k in range(FIELDS):
            fk, par = f[..., k], PARITY[k]
            nxt = f[..., (k + 1) % FIELDS]
            lap = gr.d2_xi(fk, grid, parity=par) + gr.d2_eta(fk, grid) / h**2
            conv = nxt * gr.d_z(fk, m, grid, parity=par) + fk * gr.d_r(nxt, m, grid)
            out.append(lap + conv + gr.d_xi_eta(fk, grid, parity=par) * 0.1 + fk**3 - 0.5)
        R = jnp.stack(out, axis=-1).transpose(0, 2, 1).reshape(grid.n_xi, FIELDS * ne)
        return R, jnp.zeros((0,), u.dtype)

    return fn


def numpy_timed(fn, repeats=3):
    runs, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs), out


def matmul_gflops(n):
    a = jnp.asarray(np.random.default_rng(0).standard_normal((n, n)))
    f = jax.jit(lambda a: a @ a)
    reps = max(1, int(2e9 / (2 * n**3)))
    g = jax.jit(lambda a: jax.lax.fori_loop(0, reps, lambda i, x: (x @ a) * (1.0 / n), a))
    _, run = timed(lambda: g(a), repeats=3)
    del f
    return 2 * n**3 * reps / run / 1e9


def fmt(seconds):
    return "skipped" if seconds is None else f"{seconds * 1e3:.1f}"


def to_scipy(J):
    """The banded Jacobian as a CSR matrix and as LAPACK band storage."""
    bands = np.asarray(J.bands)
    n, w, b, _ = bands.shape
    rows, cols, vals = [], [], []
    for d in range(w):
        j = np.arange(n)
        c = j + d - bd.HALF
        ok = (c >= 0) & (c < n)
        jj = j[ok]
        blk = bands[jj, d]  # (k, b, b)
        rr = (jj[:, None, None] * b + np.arange(b)[None, :, None]) + 0 * np.arange(b)
        cc = (c[ok][:, None, None] * b + np.arange(b)[None, None, :]) + 0 * rr
        rows.append(rr.ravel())
        cols.append(cc.ravel())
        vals.append(blk.ravel())
    N = n * b
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(N, N))
    A.eliminate_zeros()
    kl = ku = (bd.HALF + 1) * b - 1
    ab = np.zeros((2 * kl + ku + 1, N))
    coo = A.tocoo()
    ab[kl + ku + coo.row - coo.col, coo.col] = coo.data
    return A, ab, kl, ku


def bench(n_eta, n_xi, dense_limit_bytes, splu_limit):
    grid = gr.Grid(n_xi, n_eta)
    b = FIELDS * n_eta
    fn = residual(grid)
    u = jnp.asarray(0.1 * np.random.default_rng(1).standard_normal((n_xi, b)))
    g = jnp.zeros((0,), u.dtype)
    rhs = jnp.asarray(np.random.default_rng(2).standard_normal((n_xi, b)))
    rec = {"grid": f"{n_eta}x{n_xi}", "n_eta": n_eta, "n_xi": n_xi, "block": b,
           "unknowns": n_xi * b}

    asm = jax.jit(lambda u: bd.assemble(fn, u, g))
    fac = jax.jit(bd.factor)
    sol = jax.jit(lambda F, r: bd.solve(F, r, g)[0])
    full = jax.jit(lambda u, r: bd.solve(bd.factor(bd.assemble(fn, u, g)), r, g)[0])

    first, run = timed(lambda: full(u, rhs), repeats=2)
    rec["compile_s"] = max(first - run, 0.0)
    rec["assemble_factor_solve_s"] = run
    _, rec["assemble_s"] = timed(lambda: asm(u), repeats=3)
    J = asm(u)
    _, rec["factor_s"] = timed(lambda: fac(J), repeats=3)
    F = fac(J)
    _, rec["solve_s"] = timed(lambda: sol(F, rhs), repeats=3)
    x = sol(F, rhs)
    # the same with BLAS on one thread (what the two-ended factor runs under)
    with bd.single_threaded_blas():
        _, rec["factor_blas1_s"] = timed(lambda: fac(J), repeats=3)
    # the thread step's default on a CPU with two cores: the two-ended factor, its two
    # sweeps side by side on two threads (each donating the factors of the call before)
    with ThreadPoolExecutor(max_workers=1) as pool:
        held = [bd.factor_parallel(J, pool)]

        def two_ended():
            held[0] = bd.factor_parallel(J, pool, old=held[0])
            return held[0]

        _, rec["factor_two_ended_s"] = timed(two_ended, repeats=3)
        F2 = held[0]
    x2 = sol(F2, rhs)
    rec["two_ended_agrees"] = float(jnp.max(jnp.abs(x2 - x)) / jnp.max(jnp.abs(x)))
    _, rec["solve_two_ended_s"] = timed(lambda: sol(F2, rhs), repeats=3)
    # the accelerator factorization (default on a GPU) on the same matrix, on this device
    fac_p = jax.jit(lambda J: bd.factor(J, method="partitioned"))
    _, rec["factor_partitioned_s"] = timed(lambda: fac_p(J), repeats=3)
    Fp = fac_p(J)
    _, rec["solve_partitioned_s"] = timed(lambda: sol(Fp, rhs), repeats=3)
    rec["partitioned_parts"] = int(Fp.band.V.shape[0]) if isinstance(Fp.band, bd._PartLU) else 1
    rec["partitioned_agrees"] = float(jnp.max(jnp.abs(sol(Fp, rhs) - x)) / jnp.max(jnp.abs(x)))
    Rx, _ = bd.matvec(J, x, g)
    rec["solve_residual_rel"] = float(jnp.max(jnp.abs(Rx - rhs)) / jnp.max(jnp.abs(rhs)))
    flops = 12.67 * n_xi * b**3
    rec["factor_gflops"] = flops / rec["factor_s"] / 1e9
    rec["banded_jacobian_bytes"] = int(J.bands.size * 8)

    dense_bytes = (n_xi * b) ** 2 * 8
    rec["dense_jacobian_bytes"] = int(dense_bytes)
    if dense_bytes <= dense_limit_bytes:
        def flat(z):
            return fn(z.reshape(u.shape), g, None)[0].ravel()

        dj = jax.jit(jax.jacfwd(flat))
        _, rec["dense_jacfwd_s"] = timed(lambda: dj(u.ravel()), repeats=1)
    else:
        rec["dense_jacfwd_s"] = None  # would not fit: the reason the band exists

    A, ab, kl, ku = to_scipy(J)
    r = np.asarray(rhs).ravel()
    rec["nnz"] = int(A.nnz)
    A_csc = A.tocsc()
    # SuperLU with the natural (banded) column order: COLAMD destroys the band here (52 s
    # against 0.4 s at 11 x 301), so it is timed only on the smallest grids
    N = n_xi * b
    if N <= splu_limit:
        rec["splu_factor_s"], lu = numpy_timed(
            lambda: spla.splu(A_csc, permc_spec="NATURAL"), repeats=1)
        rec["splu_solve_s"], xs = numpy_timed(lambda: lu.solve(r))
        rec["splu_fill_nnz"] = int(lu.L.nnz + lu.U.nnz)
        rec["splu_agrees"] = float(np.max(np.abs(xs - np.asarray(x).ravel())) /
                                   np.max(np.abs(xs)))
        rec["factor_speedup_vs_splu"] = rec["splu_factor_s"] / rec["factor_s"]
    else:  # SuperLU's fill grows past the band: minutes per factorization here
        rec["splu_factor_s"] = rec["splu_solve_s"] = None
        xs = np.asarray(x).ravel()
    if N <= 5000:
        rec["splu_colamd_factor_s"], _ = numpy_timed(lambda: spla.splu(A_csc), repeats=1)
    dgbtrf, dgbtrs = sla.lapack.dgbtrf, sla.lapack.dgbtrs
    rec["lapack_band_factor_s"], (lub, piv, info) = numpy_timed(
        lambda: dgbtrf(ab, kl, ku, m=N, n=N))
    with bd.single_threaded_blas():
        rec["lapack_band_factor_blas1_s"], _ = numpy_timed(lambda: dgbtrf(ab, kl, ku, m=N, n=N))
    rec["lapack_band_solve_s"], (xb, info2) = numpy_timed(lambda: dgbtrs(lub, kl, ku, r, piv))
    rec["lapack_agrees"] = float(np.max(np.abs(xb - xs)) / np.max(np.abs(xs)))
    # normwise backward errors |A x - b| / (|A| |x| + |b|) (inf-norms): the measure of a
    # solver's stability on ill-conditioned matrices (these have 1/h^2 and Chebyshev N^4)
    normA = float(abs(A).sum(axis=1).max())

    def backward(xv):
        return float(np.max(np.abs(A @ xv - r)) /
                     (normA * np.max(np.abs(xv)) + np.max(np.abs(r))))

    rec["backward_error"] = backward(np.asarray(x).ravel())
    rec["lapack_backward_error"] = backward(xb)
    rec["partitioned_backward_error"] = backward(np.asarray(sol(Fp, rhs)).ravel())
    rec["two_ended_backward_error"] = backward(np.asarray(x2).ravel())
    rec["factor_speedup_vs_lapack_band"] = rec["lapack_band_factor_s"] / rec["factor_s"]
    # against dgbtrf at its better thread count (OpenBLAS threads help it, unlike the scan)
    best = min(rec["lapack_band_factor_s"], rec["lapack_band_factor_blas1_s"])
    rec["two_ended_speedup_vs_lapack_band"] = best / rec["factor_two_ended_s"]
    rec["two_ended_speedup_vs_scan"] = rec["factor_s"] / rec["factor_two_ended_s"]
    if rec["dense_jacfwd_s"]:
        rec["assembly_speedup_vs_dense"] = rec["dense_jacfwd_s"] / rec["assemble_s"]
    rec["peak_rss_gib"] = peak_gib()
    return rec


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--sizes", nargs="+", default=["11x41", "11x301", "11x801", "22x1000"],
                   help="n_eta x n_xi")
    p.add_argument("--out", default="benchmarks/results/solver_core.json")
    p.add_argument("--dense-limit-gib", type=float, default=1.0,
                   help="largest dense Jacobian to form for the comparison")
    p.add_argument("--splu-limit", type=int, default=30000,
                   help="largest system (unknowns) to factor with SuperLU (11 x 801 took 162 s)")
    args = p.parse_args()
    out = {"machine": platform.platform(), "processor": platform.processor(),
           "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]}
    out["matmul_gflops_2000"] = matmul_gflops(2000)
    out["records"] = []
    for s in args.sizes:
        ne, nx = (int(v) for v in s.split("x"))
        b = FIELDS * ne
        rate_b = matmul_gflops(b)
        rec = bench(ne, nx, args.dense_limit_gib * 2**30, args.splu_limit)
        rec["matmul_gflops_block"] = rate_b
        rec["fraction_of_matmul_block"] = rec["factor_gflops"] / rate_b
        rec["fraction_of_matmul_2000"] = rec["factor_gflops"] / out["matmul_gflops_2000"]
        out["records"].append(rec)
        print(f"{rec['grid']:>8}  b={b:3d}  compile {rec['compile_s']:6.1f}s  "
              f"assemble {rec['assemble_s']*1e3:8.1f}ms  factor {rec['factor_s']*1e3:8.1f}ms "
              f"(splu {fmt(rec['splu_factor_s'])}, band LAPACK "
              f"{rec['lapack_band_factor_s']*1e3:8.1f}, one thread "
              f"{rec['lapack_band_factor_blas1_s']*1e3:.1f}; scan with BLAS on one thread "
              f"{rec['factor_blas1_s']*1e3:.1f}; two-ended side by side "
              f"{rec['factor_two_ended_s']*1e3:.1f}ms = "
              f"{rec['two_ended_speedup_vs_lapack_band']:.2f}x dgbtrf, agrees "
              f"{rec['two_ended_agrees']:.1e})  solve {rec['solve_s']*1e3:6.1f}ms "
              f"(splu {fmt(rec['splu_solve_s'])})  {rec['factor_gflops']:5.1f} GFLOP/s = "
              f"{rec['fraction_of_matmul_block']:.2f} of matmul(b), "
              f"{rec['fraction_of_matmul_2000']:.2f} of matmul(2000)  "
              f"dense jacfwd {rec['dense_jacfwd_s']}  partitioned factor "
              f"{rec['factor_partitioned_s']*1e3:.1f}ms solve {rec['solve_partitioned_s']*1e3:.1f}"
              f"ms ({rec['partitioned_parts']} parts, agrees {rec['partitioned_agrees']:.1e}, "
              f"backward error {rec['partitioned_backward_error']:.1e} against "
              f"{rec['backward_error']:.1e})  "
              f"peak {rec['peak_rss_gib']:.1f} GiB",
              flush=True)
    write_json(out, args.out)


if __name__ == "__main__":
    main()
