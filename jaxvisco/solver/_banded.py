"""Block-banded Jacobians and their LU factorisation.

Unknowns are laid out by xi column: ``u`` has shape (n, b), one block of ``b`` values per
column (all eta points of all fields, plus per-column unknowns such as the surface height),
and a small vector ``g`` of global unknowns (a pressure level, a Lagrange multiplier). A
residual ``fn(u, g, args) -> (R, Rg)`` has the same shapes; residual column ``j`` may depend
on unknown columns ``j-2..j+2`` only (wrapping around when periodic), and on ``g``; ``Rg`` may
depend on everything.

The Jacobian is held as ``bands[j, d] = dR_j / du_{j+d-2}`` (shape (n, 5, b, b)) plus the
border ``dR/dg``, ``dRg/du``, ``dRg/dg``. It is assembled by colouring: columns with equal
colour are at least 5 apart, so one JVP per colour and block component gives all their blocks
without overlap (5 b JVPs of the residual, never a dense Jacobian). The
border comes from ``m`` JVPs and ``m`` VJPs.

The factorisation is a block LU without pivoting across blocks (partial pivoting inside each
diagonal block), as a ``lax.scan`` over columns, as two scans from both ends towards the middle
(:class:`_TwistLU`; :func:`factor_parallel` runs them on two cores) or partitioned for
accelerators (:class:`_PartLU`); global unknowns and, when periodic, the last two columns
(which carry the wrap-around corners) form a border eliminated by a Schur complement.
"""

import contextlib
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.lax import linalg as lax_linalg
from jaxtyping import Array

from .._config import solver_jit

HALF = 2  # stencil half-width in columns
WIDTH = 2 * HALF + 1


def colouring(n: int, periodic: bool) -> tuple[np.ndarray, int]:
    """Colours such that equal colours are >= 5 columns apart (cyclically if periodic)."""
    colours = np.arange(n) % WIDTH
    ncol = WIDTH
    if periodic:
        r = n % WIDTH
        if r:
            colours[n - r:] = WIDTH + np.arange(r)
            ncol += r
    return colours, ncol


class BandedJacobian(eqx.Module, strict=True):
    """``bands[j, d] = dR_j/du_{j+d-2}``; ``ug = dR/dg`` (n, b, m); ``gu = dRg/du`` (m, n, b);
    ``gg = dRg/dg`` (m, m). Blocks that would reach outside a non-periodic grid are zero."""

    bands: Array
    ug: Array
    gu: Array
    gg: Array
    periodic: bool = eqx.field(static=True)

    @property
    def shape(self):
        n, _, b, _ = self.bands.shape
        return n, b, self.gg.shape[0]


def assemble(fn, u: Array, g: Array, args=None, *, periodic: bool = False) -> BandedJacobian:
    """The block-banded Jacobian of ``fn(u, g, args) -> (R, Rg)`` at ``(u, g)``."""
    n, b = u.shape
    m = g.shape[0]
    if n < WIDTH:
        raise ValueError(f"need at least {WIDTH} columns, got {n}")
    colours_np, ncol = colouring(n, periodic)
    # The colour map enters as a traced value (not a folded constant): the seeds are built
    # from it inside the computation.
    colours = jax.lax.optimization_barrier(jnp.asarray(colours_np))
    f = lambda u, g: fn(u, g, args)

    # The ncol * b seeds one at a time (lax.map), each by its own JVP. Against a vmap of b
    # JVPs per colour, one seed at a time was 1.7x faster at 11 x 301 and 22 x 200 (b-wide
    # batched tangents streamed through memory). Against one jax.linearize mapped over the
    # seeds, a JVP per seed compiles 0.5-2 s faster (equilibrium and method II residuals,
    # 201 to 801 xi points) and assembles as fast within this machine's spread (README).
    def seed(i):
        c, k = i // b, i % b
        tu = (colours == c).astype(u.dtype)[:, None] * jax.nn.one_hot(k, b, dtype=u.dtype)[None, :]
        return jax.jvp(lambda u: f(u, g)[0], (u,), (tu,))[1]

    Y = jax.lax.map(seed, jnp.arange(ncol * b)).reshape(ncol, b, n, b)  # (ncol, b_k, n, b_r)
    j = jnp.arange(n)[:, None]
    d = jnp.arange(WIDTH)[None, :]
    col = j + d - HALF
    valid = jnp.ones_like(col, bool) if periodic else (col >= 0) & (col < n)
    col = jnp.mod(col, n)
    picked = Y[colours[col], :, j, :]  # (n, 5, b_k, b_r)
    bands = jnp.where(valid[:, :, None, None], jnp.swapaxes(picked, -1, -2), 0.0)

    def jvp_g(k):
        _, (dR, dRg) = jax.jvp(f, (u, g), (jnp.zeros_like(u), jax.nn.one_hot(k, m, dtype=g.dtype)))
        return dR, dRg

    if m:
        (R0, _), vjp = jax.vjp(f, u, g)
        dR_dg, dRg_dg_cols = jax.vmap(jvp_g)(jnp.arange(m))  # (m, n, b), (m, m) [col k]
        gu, _ = jax.vmap(lambda k: vjp((jnp.zeros_like(R0), jax.nn.one_hot(k, m, dtype=g.dtype))))(
            jnp.arange(m))
        ug = jnp.moveaxis(dR_dg, 0, -1)
        gg = dRg_dg_cols.T
    else:
        ug = jnp.zeros((n, b, 0), u.dtype)
        gu = jnp.zeros((0, n, b), u.dtype)
        gg = jnp.zeros((0, 0), u.dtype)
    return BandedJacobian(bands=bands, ug=ug, gu=gu, gg=gg, periodic=periodic)


def to_dense(J: BandedJacobian) -> Array:
    """The full matrix (tests and small problems only), unknowns ordered (u.ravel(), g)."""
    n, b, m = J.shape
    A = jnp.zeros((n, b, n, b))
    for d in range(WIDTH):
        cols = np.arange(n) + d - HALF
        ok = np.ones(n, bool) if J.periodic else (cols >= 0) & (cols < n)
        rows = np.arange(n)[ok]
        A = A.at[rows, :, np.mod(cols[ok], n), :].add(J.bands[rows, d])
    A = A.reshape(n * b, n * b)
    top = jnp.concatenate([A, J.ug.reshape(n * b, m)], axis=1)
    bottom = jnp.concatenate([J.gu.reshape(m, n * b), J.gg], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def coo(J: BandedJacobian) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rows, cols, values)`` of the nonzero entries of a non-periodic Jacobian without
    border, unknowns ordered ``u.ravel()``: for a sparse matrix of a large grid (eigenvalue
    and conditioning studies), where :func:`to_dense` would not fit."""
    if J.periodic or J.shape[2]:
        raise ValueError("coo handles non-periodic Jacobians without global unknowns")
    n, _, b, _ = J.bands.shape
    B = np.asarray(J.bands)
    rows, cols, vals = [], [], []
    for d in range(WIDTH):
        for j in range(max(0, HALF - d), min(n, n + HALF - d)):
            r, k = np.nonzero(B[j, d])
            rows.append(j * b + r)
            cols.append((j + d - HALF) * b + k)
            vals.append(B[j, d][r, k])
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


def neighbours(x: Array, periodic: bool) -> Array:
    """``x[j + d - 2]`` for ``d = 0..4`` as (n, 5, ...): the columns each band block of row
    ``j`` multiplies, zero beyond a non-periodic grid's ends."""
    n = x.shape[0]
    cols = np.arange(n)[:, None] + np.arange(WIDTH)[None, :] - HALF
    valid = np.ones_like(cols, bool) if periodic else (cols >= 0) & (cols < n)
    valid = valid.reshape(valid.shape + (1,) * (x.ndim - 1))
    return jnp.where(jnp.asarray(valid), x[np.mod(cols, n)], 0.0)


def matvec(J: BandedJacobian, x: Array, y: Array) -> tuple[Array, Array]:
    """``J @ (x, y)`` with ``x`` (n, b), ``y`` (m,)."""
    xs = neighbours(x, J.periodic)  # (n, 5, b)
    R = jnp.einsum("jdrk,jdk->jr", J.bands, xs) + J.ug @ y
    Rg = jnp.einsum("mjb,jb->m", J.gu, x) + J.gg @ y
    return R, Rg


# --------------------------------------------------------------------------- block LU


def _lu(A: Array) -> tuple[Array, Array]:
    """Packed LU with partial pivoting, ``A[perm] = L U``, keeping the permutation itself:
    ``jax.scipy.linalg.lu_solve`` rebuilds it from the pivots on every call, which costs
    more than the triangular solves for the small diagonal blocks here."""
    lu, _, perm = lax_linalg.lu(A)
    return lu, perm


def _lu_solve(lu: Array, perm: Array, v: Array, trans: bool = False) -> Array:
    """``A^{-1} v`` (or ``A^{-T} v``) from :func:`_lu`; ``v`` (b,) or (b, k)."""
    vec = v.ndim == 1
    x = v[:, None] if vec else v
    tri = lax_linalg.triangular_solve
    if not trans:  # A = P^T L U
        x = tri(lu, x[perm], left_side=True, lower=True, unit_diagonal=True)
        x = tri(lu, x, left_side=True, lower=False)
    else:  # A^T = U^T L^T P
        x = tri(lu, x, left_side=True, lower=False, transpose_a=True)
        x = tri(lu, x, left_side=True, lower=True, transpose_a=True, unit_diagonal=True)
        x = jnp.zeros_like(x).at[perm].set(x)
    return x[:, 0] if vec else x


class _BandLU(eqx.Module, strict=True):
    """Block LU ``A = L U`` of a non-periodic block-banded matrix (half-width 2).

    ``L`` is block unit-lower with ``L_{ik} = A''_{ik} A''_{kk}^{-1}``; ``U`` is block upper
    with the eliminated blocks ``A''_{kj}``; the diagonal blocks ``A''_{kk}`` are held as
    their inverses (from LU with partial pivoting): a solve is then matrix-vector products
    only. Measured against holding the LU factors (README, "The band solve"): the solve is
    1.3-2.1x faster from b = 44 to 174, the factorization 6-26% slower, a gain wherever a
    factorization serves more than 1-23 solves (the chord iteration's 27-31 on the thread).
    """

    inv: Array  # (n, b, b) inverses of the diagonal blocks A''_kk
    upper: Array  # (n, 2, b, b): A''_{k,k+1}, A''_{k,k+2}
    lower: Array  # (n, 2, b, b): L_{k+1,k}, L_{k+2,k}


def _sweep(A: Array, init, steps: int):
    """``steps`` block LU steps on the band rows ``A`` from column 0 (``A`` needs
    ``steps + 2`` rows; ``init`` holds rows 0 and 1 from their diagonal on). Returns the
    factors of those columns and the carry: rows ``steps`` and ``steps + 1`` updated by the
    elimination (3 and 4 blocks from column ``steps``)."""
    b = A.shape[-1]
    eye = jnp.eye(b, dtype=A.dtype)

    def step(carry, k):
        rowk, rowk1 = carry  # row k: cols k..k+2 (3 blocks); row k+1: cols k..k+3 (4)
        lu, perm = _lu(rowk[0])
        inv = _lu_solve(lu, perm, eye)
        row2 = A[k + 2]  # untouched so far: cols k..k+4
        # [L1; L2] = [A''_{k+1,k}; A''_{k+2,k}] A''_kk^{-1}, one product for both
        L12 = jnp.concatenate([rowk1[0], row2[0]], axis=0) @ inv
        L1, L2 = L12[:b], L12[b:]
        new_k = jnp.stack([rowk1[1] - L1 @ rowk[1], rowk1[2] - L1 @ rowk[2], rowk1[3]])
        new_k1 = jnp.stack([row2[1] - L2 @ rowk[1], row2[2] - L2 @ rowk[2], row2[3], row2[4]])
        return (new_k, new_k1), (inv, rowk[1:], jnp.stack([L1, L2]))

    carry, (inv, upper, lower) = jax.lax.scan(step, init, jnp.arange(steps))
    return _BandLU(inv=inv, upper=upper, lower=lower), carry


def _first_rows(A: Array):
    return A[0, HALF:], A[1, HALF - 1:]


def _band_factor(bands: Array) -> _BandLU:
    n, _, b, _ = bands.shape
    eye = jnp.eye(b, dtype=bands.dtype)
    # two padding rows with identity diagonals keep the scan uniform at the end
    pad = jnp.zeros((2, WIDTH, b, b), bands.dtype).at[:, HALF].set(eye)
    A = jnp.concatenate([bands, pad], axis=0)
    return _sweep(A, _first_rows(A), n)[0]


def _prev(arr, k, lag, slot):
    """``arr[k - lag, slot]``, or zeros before the first column."""
    return jnp.where(k >= lag, arr[jnp.maximum(k - lag, 0), slot], 0.0)


def _l_solve(F: _BandLU, r: Array) -> Array:
    """``L z = r`` over ``F``'s columns; r (n, b, k)."""
    zero = jnp.zeros_like(r[0])

    def fwd(carry, k):
        z1, z2 = carry  # z_{k-1}, z_{k-2}
        z = r[k] - _prev(F.lower, k, 1, 0) @ z1 - _prev(F.lower, k, 2, 1) @ z2
        return (z, z1), z

    return jax.lax.scan(fwd, (zero, zero), jnp.arange(r.shape[0]))[1]


def _u_solve(F: _BandLU, z: Array, after=None) -> Array:
    """``U x = z``, with ``after = (x_n, x_{n+1})`` the values past the last column that the
    last two rows couple to (zero without)."""
    zero = jnp.zeros_like(z[0])

    def bwd(carry, k):
        x1, x2 = carry  # x_{k+1}, x_{k+2}
        x = F.inv[k] @ (z[k] - F.upper[k, 0] @ x1 - F.upper[k, 1] @ x2)
        return (x, x1), x

    init = (zero, zero) if after is None else after
    return jax.lax.scan(bwd, init, jnp.arange(z.shape[0]), reverse=True)[1]


def _ut_solve(F: _BandLU, r: Array) -> Array:
    """``U^T w = r``."""
    zero = jnp.zeros_like(r[0])

    def fwd(carry, k):
        w1, w2 = carry
        U1 = _prev(F.upper, k, 1, 0)  # A''_{k-1,k}
        U2 = _prev(F.upper, k, 2, 1)  # A''_{k-2,k}
        w = F.inv[k].T @ (r[k] - U1.T @ w1 - U2.T @ w2)
        return (w, w1), w

    return jax.lax.scan(fwd, (zero, zero), jnp.arange(r.shape[0]))[1]


def _lt_solve(F: _BandLU, w: Array, after=None) -> Array:
    """``L^T x = w``, with ``after`` as in :func:`_u_solve`."""
    zero = jnp.zeros_like(w[0])

    def bwd(carry, k):
        x1, x2 = carry
        x = w[k] - F.lower[k, 0].T @ x1 - F.lower[k, 1].T @ x2
        return (x, x1), x

    init = (zero, zero) if after is None else after
    return jax.lax.scan(bwd, init, jnp.arange(w.shape[0]), reverse=True)[1]


def _columns(fn):
    """``fn`` on a right-hand side (n, b, k), also taking one of shape (n, b)."""
    def wrapped(F, rhs):
        vec = rhs.ndim == 2
        x = fn(F, rhs[..., None] if vec else rhs)
        return x[..., 0] if vec else x
    return wrapped


@_columns
def _band_solve(F: _BandLU, r: Array) -> Array:
    """Solve ``A x = rhs``; rhs (n, b) or (n, b, k)."""
    return _u_solve(F, _l_solve(F, r))


@_columns
def _band_solve_transpose(F: _BandLU, r: Array) -> Array:
    """Solve ``A^T x = rhs`` with the same factors: ``U^T w = rhs``, then ``L^T x = w``."""
    return _lt_solve(F, _ut_solve(F, r))


# --------------------------------------------------------------------------- two-ended


class _TwistLU(eqx.Module, strict=True):
    """Two-ended block LU: the columns before ``m`` (the top) are eliminated from the first
    column on, those after ``m + 1`` (the bottom) from the last column back, and the two
    middle columns ``S = (m, m+1)`` last. In the order (top, bottom, S), ``A = L U`` with
    the Schur complement ``A_SS - A_ST A_TT^{-1} A_TS - A_SB A_BB^{-1} A_BS`` as the last
    diagonal block; the top and bottom do not couple, so their eliminations are two
    independent scans of half the length (run side by side on two cores by
    :func:`factor_parallel`). The bottom is held as the block-reversed band
    (``bands[::-1, ::-1]``, a symmetric block permutation that keeps it banded). No
    pivoting across blocks, as in :class:`_BandLU`."""

    top: _BandLU  # columns 0..m-1
    bot: _BandLU  # columns n-1 down to m+2
    mid: Array  # (2b, 2b): inverse of the middle Schur complement


def _twist_size(n: int) -> int:
    """``m``: the top's columns (the bottom's are ``n - m - 2``); both at least 2."""
    return (n - HALF) // 2


def _twist_top(bands: Array):
    m = _twist_size(bands.shape[0])
    A = bands[:m + HALF]
    return _sweep(A, _first_rows(A), m)


def _twist_bottom(bands: Array):
    n = bands.shape[0]
    m = _twist_size(n)
    A = bands[m:][::-1, ::-1]
    return _sweep(A, _first_rows(A), n - m - HALF)


def _twist_mid(bands: Array, top_rows, bot_rows) -> Array:
    """The middle Schur complement's inverse from the rows the two sweeps leave: each
    carries ``A_SS`` minus its own side's elimination, so the sum minus ``A_SS``."""
    m = _twist_size(bands.shape[0])
    (tk, tk1), (bk, bk1) = top_rows, bot_rows  # bottom rows: (m+1, m), columns m+1, m
    S = jnp.block([[tk[0] + bk1[1] - bands[m, 2], tk[1] + bk1[0] - bands[m, 3]],
                   [tk1[0] + bk[1] - bands[m + 1, 1], tk1[1] + bk[0] - bands[m + 1, 2]]])
    lu, perm = _lu(S)
    return _lu_solve(lu, perm, jnp.eye(S.shape[0], dtype=S.dtype))


def _twist_factor(bands: Array) -> _TwistLU:
    top, top_rows = _twist_top(bands)
    bot, bot_rows = _twist_bottom(bands)
    return _TwistLU(top=top, bot=bot, mid=_twist_mid(bands, top_rows, bot_rows))


def _twist_cut(F: _TwistLU, r: Array):
    m = F.top.inv.shape[0]
    return r[:m], r[m:m + HALF], r[m + HALF:][::-1]


def _twist_glue(xT, xS, xB):
    return jnp.concatenate([xT, xS, xB[::-1]], axis=0)


def _stacked(M: Array, v: Array) -> Array:
    """``M @ v`` (M (2b, 2b)) for the middle pair ``v`` (2, b, k) -> (2, b, k)."""
    b = v.shape[1]
    return (M @ v.reshape(HALF * b, -1)).reshape(v.shape)


@_columns
def _twist_solve(F: _TwistLU, r: Array) -> Array:
    rT, rS, rB = _twist_cut(F, r)
    zT, zB = _l_solve(F.top, rT), _l_solve(F.bot, rB)
    Lt, Lb = F.top.lower, F.bot.lower  # (L_{k+1,k}, L_{k+2,k}); the bottom's S is (m+1, m)
    yS = jnp.stack([rS[0] - Lt[-1, 0] @ zT[-1] - Lt[-2, 1] @ zT[-2] - Lb[-1, 1] @ zB[-1],
                    rS[1] - Lt[-1, 1] @ zT[-1] - Lb[-1, 0] @ zB[-1] - Lb[-2, 1] @ zB[-2]])
    xS = _stacked(F.mid, yS)
    xT = _u_solve(F.top, zT, after=(xS[0], xS[1]))
    xB = _u_solve(F.bot, zB, after=(xS[1], xS[0]))
    return _twist_glue(xT, xS, xB)


@_columns
def _twist_solve_transpose(F: _TwistLU, r: Array) -> Array:
    """``U^T w = r`` (top, bottom, then S with ``mid^T``), then ``L^T x = w``."""
    rT, rS, rB = _twist_cut(F, r)
    wT, wB = _ut_solve(F.top, rT), _ut_solve(F.bot, rB)
    Ut, Ub = F.top.upper, F.bot.upper  # (A''_{k,k+1}, A''_{k,k+2})
    yS = jnp.stack([rS[0] - Ut[-1, 0].T @ wT[-1] - Ut[-2, 1].T @ wT[-2] - Ub[-1, 1].T @ wB[-1],
                    rS[1] - Ut[-1, 1].T @ wT[-1] - Ub[-1, 0].T @ wB[-1] - Ub[-2, 1].T @ wB[-2]])
    xS = _stacked(F.mid.T, yS)
    xT = _lt_solve(F.top, wT, after=(xS[0], xS[1]))
    xB = _lt_solve(F.bot, wB, after=(xS[1], xS[0]))
    return _twist_glue(xT, xS, xB)


# --------------------------------------------------------------------------- partitioned


class _PartLU(eqx.Module, strict=True):
    """Partitioned block LU for accelerators (a one-level nested dissection, as in SPIKE):
    the columns are cut into ``P`` interiors of ``m`` columns separated by separators of
    ``HALF`` columns, so that interiors do not couple to each other. With ``A_II`` the
    block-diagonal interior part, ``V = A_II^{-1} A_IS`` (the spikes) and the separators'
    Schur complement ``S = A_SS - A_SI V`` (block tridiagonal over the separators, blocks
    of ``2b``), ``A x = r`` is ``z = A_II^{-1} r_I``, ``S x_S = r_S - A_SI z``,
    ``x_I = z - V x_S``. The ``P`` interior factorizations and solves are one batched scan
    of ``m`` steps instead of one scan of ``n`` (what an accelerator runs in parallel); the
    Schur system is a scan of ``P - 1`` steps. No pivoting across blocks, as in
    :class:`_BandLU`. Columns past ``n`` (padding to ``P m + 2 (P - 1)``) are identity."""

    inner: _BandLU  # batched over P: (P, m, ...)
    V: Array  # (P, m, b, 4b): A_pp^{-1} [A_{p, S_{p-1}}, A_{p, S_p}]
    R: Array  # (P, 4b, 4, b): [A_{S_{p-1}, p}; A_{S_p, p}] on interior columns 0, 1, m-2, m-1
    schur: _BandLU  # (P - 1) separators, blocks 2b
    n: int = eqx.field(static=True)
    m: int = eqx.field(static=True)


def _partition_sizes(n: int, parts: int) -> tuple[int, int]:
    """``(P, m)`` with ``P m + HALF (P - 1) >= n``, interiors of at least ``2 WIDTH`` columns."""
    parts = max(1, min(parts, (n + HALF) // (2 * WIDTH + HALF)))
    m = -(-(n - HALF * (parts - 1)) // parts)
    return parts, m


def _part_factor(bands: Array, parts: int) -> _PartLU:
    n, _, b, _ = bands.shape
    P, m = _partition_sizes(n, parts)
    if P < 2:
        raise ValueError("a partitioned factorization needs at least two parts")
    total = P * m + HALF * (P - 1)
    eye = jnp.eye(b, dtype=bands.dtype)
    pad = jnp.zeros((total - n, WIDTH, b, b), bands.dtype).at[:, HALF].set(eye)
    A = jnp.concatenate([bands, pad], axis=0)
    starts = np.arange(P) * (m + HALF)
    rows = starts[:, None] + np.arange(m)[None, :]  # (P, m) global columns of the interiors
    i = np.arange(m)[:, None] + np.arange(WIDTH)[None, :] - HALF  # local column of each band
    inside = (i >= 0) & (i < m)
    inner_bands = jnp.where(jnp.asarray(inside)[None, :, :, None, None], A[rows], 0.0)
    inner = jax.vmap(_band_factor)(inner_bands)
    # A_{I_p, S}: rows 0, 1 reach the left separator, rows m-2, m-1 the right one
    E = jnp.zeros((P, m, b, 2 * HALF * b), bands.dtype)
    for r in range(HALF):  # left separator columns start-2, start-1 -> slots 0, 1
        for d in range(HALF - r):
            slot = r + d  # column start - 2 + slot
            E = E.at[:, r, :, slot * b:(slot + 1) * b].set(A[rows[:, r], d])
    for r in range(HALF):  # right separator columns start+m, start+m+1 -> slots 2, 3
        row = m - HALF + r
        for d in range(HALF + 1 + (HALF - 1 - r), WIDTH):
            slot = HALF + (row + d - HALF - m)
            E = E.at[:, row, :, slot * b:(slot + 1) * b].set(A[rows[:, row], d])
    E = E.at[0, :, :, :HALF * b].set(0.0)  # no separator before the first interior
    E = E.at[P - 1, :, :, HALF * b:].set(0.0)  # nor after the last
    V = jax.vmap(_band_solve)(inner, E)
    # A_{S, I_p} on interior columns (0, 1, m-2, m-1): separator rows (left s-2, s-1; right)
    loc = np.array([0, 1, m - 2, m - 1])
    R = jnp.zeros((P, 2 * HALF * b, 4, b), bands.dtype)
    for side, offset in ((0, -HALF), (1, m)):
        for k in range(HALF):  # separator row at interior-local column offset + k
            for c, lc in enumerate(loc):
                d = lc - (offset + k) + HALF
                if 0 <= d < WIDTH:
                    srow = starts + offset + k  # its global column (may be out of range)
                    ok = (srow >= 0) & (srow < total)
                    blk = A[np.clip(srow, 0, total - 1), d]
                    blk = jnp.where(jnp.asarray(ok)[:, None, None], blk, 0.0)
                    r0 = (side * HALF + k) * b
                    R = R.at[:, r0:r0 + b, c, :].set(blk)
    # Schur complement of the separators: A_SS minus each interior's R V
    C = jnp.einsum("prcb,pcbs->prs", R, V[:, loc])  # (P, 4b, 4b)
    h = HALF * b
    sep = starts[:-1] + m  # first column of separator q (between interiors q and q+1)
    D = jnp.zeros((P - 1, 2 * b, 2 * b), bands.dtype)
    for r in range(HALF):
        for c in range(HALF):
            D = D.at[:, r * b:(r + 1) * b, c * b:(c + 1) * b].set(A[sep + r, c - r + HALF])
    # C[p] has rows and columns (S_{p-1}; S_p): separator q gets the right corner of its
    # left interior q and the left corner of its right interior q + 1, which also couples
    # it to separator q + 1 (a block-tridiagonal system, held in the pentadiagonal form)
    diag = D - C[:-1, h:, h:] - C[1:, :h, :h]
    sb = jnp.zeros((P - 1, WIDTH, 2 * b, 2 * b), bands.dtype).at[:, HALF].set(diag)
    if P > 2:
        sb = sb.at[:-1, HALF + 1].set(-C[1:-1, :h, h:])  # (S_q, S_{q+1})
        sb = sb.at[1:, HALF - 1].set(-C[1:-1, h:, :h])  # (S_{q+1}, S_q)
    schur = _band_factor(sb)
    return _PartLU(inner=inner, V=V, R=R, schur=schur, n=n, m=m)


def _part_split(F: _PartLU, r: Array):
    """Right-hand side (n, b, k) -> interiors (P, m, b, k) and separators (P-1, 2b, k)."""
    P, m = F.V.shape[0], F.m
    total = P * m + HALF * (P - 1)
    r = jnp.concatenate([r, jnp.zeros((total - F.n,) + r.shape[1:], r.dtype)], axis=0)
    starts = np.arange(P) * (m + HALF)
    rI = r[starts[:, None] + np.arange(m)[None, :]]
    sep = starts[:-1] + m
    rS = r[sep[:, None] + np.arange(HALF)[None, :]]  # (P-1, 2, b, k)
    return rI, rS.reshape(P - 1, HALF * r.shape[1], *r.shape[2:])


def _part_join(F: _PartLU, xI: Array, xS: Array) -> Array:
    P, b = F.V.shape[0], xI.shape[2]
    xS = xS.reshape(P - 1, HALF, b, *xS.shape[2:])
    pieces = []
    for p in range(P):
        pieces.append(xI[p])
        if p < P - 1:
            pieces.append(xS[p])
    return jnp.concatenate(pieces, axis=0)[:F.n]


def _neighbours(xS: Array) -> Array:
    """Separator values (P-1, 2b, k) -> each interior's (left; right) ones (P, 4b, k), zero
    beyond the ends."""
    zero = jnp.zeros((1,) + xS.shape[1:], xS.dtype)
    return jnp.concatenate([jnp.concatenate([zero, xS], 0), jnp.concatenate([xS, zero], 0)],
                           axis=1)


def _part_solve(F: _PartLU, rhs: Array) -> Array:
    vec = rhs.ndim == 2
    r = rhs[..., None] if vec else rhs
    m, b = F.m, r.shape[1]
    loc = np.array([0, 1, m - 2, m - 1])
    rI, rS = _part_split(F, r)
    z = jax.vmap(_band_solve)(F.inner, rI)  # (P, m, b, k)
    Rz = jnp.einsum("prcb,pcbk->prk", F.R, z[:, loc])  # (P, 4b, k)
    h = HALF * b
    yS = rS - Rz[:-1, h:] - Rz[1:, :h]
    xS = _band_solve(F.schur, yS)  # (P-1, 2b, k)
    around = _neighbours(xS)
    xI = z - jnp.einsum("pmbs,psk->pmbk", F.V, around)
    x = _part_join(F, xI, xS)
    return x[..., 0] if vec else x


def _part_solve_transpose(F: _PartLU, rhs: Array) -> Array:
    """``A^T x = r``: ``S^T y_S = r_S - V^T r_I``, ``x_I = A_II^{-T} (r_I - A_SI^T y_S)``."""
    vec = rhs.ndim == 2
    r = rhs[..., None] if vec else rhs
    m, b = F.m, r.shape[1]
    loc = np.array([0, 1, m - 2, m - 1])
    h = HALF * b
    rI, rS = _part_split(F, r)
    Vr = jnp.einsum("pmbs,pmbk->psk", F.V, rI)  # (P, 4b, k)
    yS = _band_solve_transpose(F.schur, rS - Vr[:-1, h:] - Vr[1:, :h])
    around = _neighbours(yS)
    RTy = jnp.einsum("prcb,prk->pcbk", F.R, around)  # (P, 4, b, k)
    rI = rI.at[:, loc].add(-RTy)
    xI = jax.vmap(_band_solve_transpose)(F.inner, rI)
    x = _part_join(F, xI, yS)
    return x[..., 0] if vec else x


# --------------------------------------------------------------------------- bordered


_SOLVES = {_BandLU: (_band_solve, _band_solve_transpose),
           _PartLU: (_part_solve, _part_solve_transpose),
           _TwistLU: (_twist_solve, _twist_solve_transpose)}


def _solve_any(F, rhs):
    return _SOLVES[type(F)][0](F, rhs)


def _solve_any_transpose(F, rhs):
    return _SOLVES[type(F)][1](F, rhs)


METHODS = ("scan", "two-ended", "partitioned")


def default_method() -> str:
    """``"partitioned"`` on an accelerator (the default backend is a GPU or TPU), where its
    batched interiors run in parallel, else ``"scan"`` (on CPU the scan is as fast and
    simpler)."""
    return "scan" if jax.default_backend() == "cpu" else "partitioned"


class Factorization(eqx.Module, strict=True):
    """Factors of a :class:`BandedJacobian`, for repeated solves and transpose solves.

    The banded part covers columns ``0..n_int-1`` (all columns, or all but the last two when
    periodic); the border (the last two columns when periodic, then the globals) is
    eliminated through its Schur complement ``S = D - C A^{-1} B``.
    """

    band: _BandLU | _PartLU | _TwistLU
    B: Array  # (n_int, b, s): interior rows, border columns
    C: Array  # (s, n_int, b): border rows, interior columns
    AinvB: Array  # (n_int, b, s)
    S_lu: Array
    S_perm: Array
    n: int = eqx.field(static=True)
    b: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    periodic: bool = eqx.field(static=True)


def _split(J: BandedJacobian):
    """Interior band, border columns B, border rows C and corner D."""
    n, b, m = J.shape
    if not J.periodic:
        return J.bands, J.ug, J.gu, J.gg
    ni = n - 2
    dense_rows = []  # the last two rows as dense rows over all n columns
    # interior band: rows 0..ni-1, couplings to columns >= ni (wrap or not) move into B
    cols = np.arange(ni)[:, None] + np.arange(WIDTH)[None, :] - HALF
    colm = np.mod(cols, n)
    inside = colm < ni
    # blocks inside stay (their relative offset is unchanged for rows whose stencil does not
    # wrap into 0..ni-1 from the far side; rows 0, 1 reach n-2, n-1 which are border)
    bands = jnp.where(jnp.asarray(inside)[:, :, None, None], J.bands[:ni], 0.0)
    Bcols = []
    for c in (n - 2, n - 1):
        sel = jnp.asarray(colm == c)
        Bcols.append(jnp.einsum("jd,jdrk->jrk", sel.astype(J.bands.dtype), J.bands[:ni]))
    B = jnp.concatenate(Bcols + [J.ug[:ni]], axis=2) if m else jnp.concatenate(Bcols, axis=2)
    for rr in (n - 2, n - 1):
        row = jnp.zeros((b, n, b), J.bands.dtype)
        for d in range(WIDTH):
            row = row.at[:, (rr + d - HALF) % n, :].add(J.bands[rr, d])
        dense_rows.append(row)
    rows = jnp.concatenate(dense_rows, axis=0)  # (2b, n, b)
    C = jnp.concatenate([rows[:, :ni], J.gu[:, :ni]], axis=0)
    D_top = jnp.concatenate([rows[:, ni:].reshape(2 * b, 2 * b), J.ug[ni:].reshape(2 * b, m)], 1)
    D_bot = jnp.concatenate([J.gu[:, ni:].reshape(m, 2 * b), J.gg], axis=1)
    D = jnp.concatenate([D_top, D_bot], axis=0)
    return bands, B, C, D


def jacobian_spec(n: int, b: int, m: int, *, periodic: bool = False,
                  dtype=jnp.float64) -> BandedJacobian:
    """A :class:`BandedJacobian` of ``jax.ShapeDtypeStruct`` leaves: the shapes of an
    (n, b, m) Jacobian."""
    spec = lambda *shape: jax.ShapeDtypeStruct(shape, dtype)  # noqa: E731
    return BandedJacobian(bands=spec(n, WIDTH, b, b), ug=spec(n, b, m), gu=spec(m, n, b),
                          gg=spec(m, m), periodic=periodic)


def placeholder(n: int, b: int, m: int, *, periodic: bool = False,
                dtype=jnp.float64, method: str | None = None) -> Factorization:
    """Zero factors with the shapes of a factored (n, b, m) Jacobian: a stand-in where a
    compiled function takes factors it will not use (the reuse of factors across steps)."""
    J = jacobian_spec(n, b, m, periodic=periodic, dtype=dtype)
    # the method read now, not from a trace cached under another default
    method = _check_method(method)
    shapes = jax.eval_shape(lambda J: factor(J, method=method), J)
    # zeros made here and copied over: jnp.zeros would compile one function per shape
    return jax.tree_util.tree_map(lambda x: jax.device_put(np.zeros(x.shape, x.dtype)), shapes)


def _check_method(method):
    method = default_method() if method is None else method
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    return method


def _cuts(n_int: int) -> bool:
    """Whether a band of ``n_int`` columns is long enough for the two-ended factorization
    (two columns on each side of the middle pair)."""
    return n_int >= 3 * HALF


def _band_part(bands: Array, method: str, parts: int | None):
    n_int = bands.shape[0]
    parts = max(2, round(n_int ** 0.5)) if parts is None else parts
    if method == "partitioned" and _partition_sizes(n_int, parts)[0] >= 2:
        return _part_factor(bands, parts)
    if method == "two-ended" and _cuts(n_int):
        return _twist_factor(bands)
    return _band_factor(bands)


def _border(band, B, C, D):
    """``(A^{-1} B, LU of S = D - C A^{-1} B)`` for the factored band ``A``."""
    s = D.shape[0]
    AinvB = _solve_any(band, B) if s else B
    S = D - jnp.einsum("sjb,jbt->st", C, AinvB)
    S_lu, S_perm = _lu(S) if s else (S, jnp.zeros((0,), jnp.int32))
    return AinvB, S_lu, S_perm


def _factorization(J: BandedJacobian, band, B, C, border) -> Factorization:
    n, b, m = J.shape
    AinvB, S_lu, S_perm = border
    return Factorization(band=band, B=B, C=C, AinvB=AinvB, S_lu=S_lu, S_perm=S_perm, n=n, b=b,
                         m=m, periodic=J.periodic)


def factor(J: BandedJacobian, *, method: str | None = None,
           parts: int | None = None) -> Factorization:
    """Factor a block-banded (bordered, possibly periodic) Jacobian.

    ``method``: ``"scan"`` (block LU as one scan over the columns), ``"two-ended"``
    (:class:`_TwistLU`, two scans of half the length, one after the other in one program;
    :func:`factor_parallel` runs them side by side), ``"partitioned"`` (:class:`_PartLU`,
    ``parts`` interiors, default about sqrt(n)) or ``None`` (:func:`default_method`). All
    solve to round-off of each other."""
    method = _check_method(method)
    bands, B, C, D = _split(J)
    band = _band_part(bands, method, parts)
    return _factorization(J, band, B, C, _border(band, B, C, D))


@functools.cache
def _blas():
    # jaxlib's CPU LU and triangular solves call scipy's LAPACK and BLAS: load it first, so
    # that the controller finds it
    import scipy.linalg.cython_lapack  # noqa: F401
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController().select(user_api="blas")


@contextlib.contextmanager
def single_threaded_blas():
    """BLAS and LAPACK on one thread while the block runs (restored after), for
    :func:`factor_parallel`: with a threaded OpenBLAS, two factorizations side by side wait
    on each other's triangular solves of the diagonal blocks (measured: the two sweeps side
    by side took 0.34-0.40 s against 0.27 s for the one scan at 11 x 301, b = 88). Work
    that XLA dispatched must finish inside the block."""
    with _blas().limit(limits=1):
        yield


_split_program = solver_jit(_split)
# ``old``: factors to donate (the new ones take their memory); kept although unused, since
# jit drops unused arguments, and their donation with them
_donating = functools.partial(solver_jit, donate="all-except-first", keep_unused=True)


@solver_jit
def _scan_program(J):
    return factor(J, method="scan")


@_donating
def _top_program(bands, old):
    return _twist_top(bands)


@_donating
def _bottom_program(bands, old):
    return _twist_bottom(bands)


@_donating
def _join_program(parts, old):
    """``(mid, border)``: the middle block and the border. Only what is new comes back: a
    factor passed through a program would be copied."""
    bands, B, C, D, top, bot = parts
    mid = _twist_mid(bands, top[1], bot[1])
    return mid, _border(_TwistLU(top=top[0], bot=bot[0], mid=mid), B, C, D)


def _joined(F: Factorization):
    """The parts of two-ended factors that :func:`_join_program` makes, to donate to it."""
    return F.band.mid, (F.AinvB, F.S_lu, F.S_perm)


def factor_parallel(J: BandedJacobian, pool, *, old: Factorization | None = None
                    ) -> Factorization:
    """:func:`factor` with ``method="two-ended"``, called outside ``jit``: the top and bottom
    sweeps are compiled apart and run side by side, one on a thread of ``pool`` (a
    ``concurrent.futures`` executor) and one on the caller's, with BLAS single-threaded
    (:func:`single_threaded_blas`), then joined with the border in a third program. XLA runs
    the independent loops of one program one after the other on the CPU: separate programs
    on separate threads are what puts the two sweeps on two cores. ``old`` (factors of a
    Jacobian of the same shape, two-ended) is donated: the new factors take its memory."""
    if not _cuts(J.shape[0] - (2 if J.periodic else 0)):  # too short: the scan
        return _scan_program(J)
    if old is not None and not isinstance(old.band, _TwistLU):
        raise ValueError("old factors must be two-ended")
    # a non-periodic split is the identity: no program (it would copy the bands)
    bands, B, C, D = _split_program(J) if J.periodic else _split(J)
    keep = (None, None) if old is None else (old.band.top, old.band.bot)
    with single_threaded_blas():
        top = pool.submit(lambda: jax.block_until_ready(_top_program(bands, keep[0])))
        bot = jax.block_until_ready(_bottom_program(bands, keep[1]))
        top = top.result()
    mid, border = _join_program((bands, B, C, D, top, bot),
                                None if old is None else _joined(old))
    return _factorization(J, _TwistLU(top=top[0], bot=bot[0], mid=mid), B, C, border)


def parallel_programs(J: BandedJacobian, old: Factorization) -> list:
    """``(program, example arguments)`` of :func:`factor_parallel`'s programs for a Jacobian
    shaped like ``J`` (arrays or shapes) and factors like ``old``: what to compile ahead of
    the first call. The examples are zeros that numpy allocates lazily (never touched)."""
    zeros = lambda tree: jax.tree_util.tree_map(  # noqa: E731
        lambda x: np.zeros(x.shape, x.dtype), tree)
    J = zeros(jax.eval_shape(lambda J: J, J))
    if not _cuts(J.shape[0] - (2 if J.periodic else 0)):  # too short: the scan
        return [(_scan_program, (J,))]
    parts = zeros(jax.eval_shape(_split, J))
    bands = parts[0]
    jobs = [(_split_program, (J,))] if J.periodic else []
    top = zeros(jax.eval_shape(_twist_top, bands))
    bot = zeros(jax.eval_shape(_twist_bottom, bands))
    return jobs + [(_top_program, (bands, old.band.top)), (_bottom_program, (bands, old.band.bot)),
                   (_join_program, ((*parts, top, bot), zeros(_joined(old))))]


def _to_interior(F: Factorization, x: Array, y: Array):
    if F.periodic:
        return x[:-2], jnp.concatenate([x[-2:].reshape(-1), y])
    return x, y


def _from_interior(F: Factorization, xi: Array, t: Array):
    if F.periodic:
        return jnp.concatenate([xi, t[: 2 * F.b].reshape(2, F.b)], axis=0), t[2 * F.b:]
    return xi, t


def solve(F: Factorization, r: Array, rg: Array) -> tuple[Array, Array]:
    """Solve ``J (x, y) = (r, rg)`` with the factors (``r`` (n, b), ``rg`` (m,))."""
    ri, rs = _to_interior(F, r, rg)
    z = _solve_any(F.band, ri)
    if rs.shape[0] == 0:
        return _from_interior(F, z, rs)
    t = _lu_solve(F.S_lu, F.S_perm, rs - jnp.einsum("sjb,jb->s", F.C, z))
    xi = z - F.AinvB @ t
    return _from_interior(F, xi, t)


def solve_transpose(F: Factorization, r: Array, rg: Array) -> tuple[Array, Array]:
    """Solve ``J^T (x, y) = (r, rg)`` with the same factors."""
    ri, rs = _to_interior(F, r, rg)
    if rs.shape[0] == 0:
        return _from_interior(F, _solve_any_transpose(F.band, ri), rs)
    # [[A^T, C^T], [B^T, D^T]]: Schur complement S^T = D^T - B^T A^{-T} C^T
    w = _solve_any_transpose(F.band, ri)
    t = _lu_solve(F.S_lu, F.S_perm, rs - jnp.einsum("jbs,jb->s", F.AinvB, ri), trans=True)
    xi = w - _solve_any_transpose(F.band, jnp.einsum("sjb,s->jb", F.C, t))
    return _from_interior(F, xi, t)
