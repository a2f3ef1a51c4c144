"""Residuals in local form, and their block-banded Jacobian by the chain rule.

A residual in local form is ``R = F(phi(u_dot, u))``:

- ``phi`` is a list of linear *features* (:class:`Feature`). Each takes one field of the column
  block (the block columns ``cols``), maps it by a matrix in eta (Chebyshev derivative,
  interpolation, identity) and then by a stencil in xi (the value, or the FD4 first or second
  derivative with a mirror parity); a feature may be read from ``u_dot`` instead of ``u``.
- A feature may first map its field entry by entry by a named nodewise function (``pre``,
  supplied with the state: ``maps[pre]``), such as method II's reference coordinate
  ``R = h0(Z) eta`` of the unknown ``Z``; its derivative then scales the feature's stencil
  at the node it reads (``... E_f diag(g'(u_{j+d}))`` below).
- ``F`` is *nodewise*: residual row ``r`` of column ``j`` depends on the features of column
  ``j`` at the row's eta node ``row_nodes[r]`` only, and on column features (one value per
  column, such as the surface height).

Then, with ``E_f`` the eta matrix of feature ``f`` read at the row's node and ``L_f`` its
xi stencil,

    dR_j / du_{j+d} = sum_f  diag(dF/dphi_f)_j  L_f[j, d]  E_f,

and ``dF/dphi_f`` at every node is one JVP of ``F`` with ``phi_f`` seeded by ones everywhere
(``F`` is nodewise, so the outputs do not mix). That is one JVP of ``F`` per feature, about 36
for a thread scene, against the ``5 b`` JVPs of the whole residual (545 at 22 x 1000) that
colouring needs (:func:`jaxvisco.solver._banded.assemble`); the contraction with the
constant stencils
is a few dense products.

A nodewise ``F`` is a promise this module cannot check while tracing: a residual that breaks it
gets a wrong Jacobian. The tests compare every local form with the coloured assembly.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import _banded as bd
from . import _grid as gr


@dataclasses.dataclass(frozen=True, eq=False)
class Feature:
    """``phi = xi_op(v[:, cols] @ eta.T)`` with ``v = u`` (or ``u_dot`` when ``rate``), shape (n_xi,
    m); ``xi`` is 0, 1, 2 or 4 (value, :func:`jaxvisco.solver._grid.d_xi`,
    :func:`jaxvisco.solver._grid.d2_xi`, :func:`jaxvisco.solver._grid.d4_xi` with ``parity``);
    ``eta`` (m, len(cols)) defaults to the identity. Output ``i`` sits at eta node ``nodes[i]``
    (default ``i``). A ``column`` feature has one field column and one value per xi column,
    shape (n_xi,), seen by every row. With ``pre``, ``v`` is first replaced by ``maps[pre](v)``,
    a function acting on each entry alone (the maps are given to :func:`evaluate` and
    :func:`assemble`)."""

    name: str
    cols: tuple
    xi: int = 0
    parity: str = "even"
    eta: np.ndarray | None = None
    nodes: tuple | None = None
    rate: bool = False
    column: bool = False
    pre: str | None = None

    def __post_init__(self):
        if self.xi not in (0, 1, 2, 4):
            raise ValueError(f"feature {self.name}: xi must be 0, 1, 2 or 4, got {self.xi}")
        if self.column and (len(self.cols) != 1 or self.eta is not None):
            raise ValueError(f"column feature {self.name} takes one column and no eta matrix")
        if self.pre is not None and self.rate:
            raise ValueError(f"feature {self.name}: a rate cannot be mapped first (pre)")

    @property
    def matrix(self) -> np.ndarray:
        k = len(self.cols)
        return np.eye(k) if self.eta is None else np.asarray(self.eta, float)

    @property
    def node_index(self) -> np.ndarray:
        m = self.matrix.shape[0]
        return np.arange(m) if self.nodes is None else np.asarray(self.nodes)


def _xi_op(v, f: Feature, grid: gr.Grid):
    if f.xi == 1:
        return gr.d_xi(v, grid, parity=f.parity)
    if f.xi == 2:
        return gr.d2_xi(v, grid, parity=f.parity)
    if f.xi == 4:
        return gr.d4_xi(v, grid, parity=f.parity)
    return v


def evaluate(features, u_dot, u, grid: gr.Grid, maps=None) -> dict:
    """The feature values ``{name: phi}`` of a state (see :class:`Feature`); ``maps`` holds
    the functions named by the features' ``pre``."""
    out = {}
    for f in features:
        v = (u_dot if f.rate else u)[:, np.asarray(f.cols)]
        if f.pre is not None:
            v = maps[f.pre](v)
        if f.column:
            out[f.name] = _xi_op(v[:, 0], f, grid)
        else:
            out[f.name] = _xi_op(v if f.eta is None else v @ f.matrix.T, f, grid)
    return out


@functools.lru_cache(maxsize=16)
def _xi_matrices(n: int, length: float, periodic: bool) -> dict:
    """The first, second and fourth xi derivatives of every parity as (n, n) matrices: the
    grid's own functions applied to the identity, compiled as one function (op by op, each operation
    would compile on its own while the step is traced)."""
    grid = gr.Grid(n, 3, length=length, periodic=periodic)

    op = {1: gr.d_xi, 2: gr.d2_xi, 4: gr.d4_xi}

    def ops(eye):
        return {(o, p): op[o](eye, grid, parity=p) for o in op for p in gr.PARITIES}

    with jax.ensure_compile_time_eval():
        out = jax.jit(ops)(np.eye(n))
    return {k: np.asarray(v) for k, v in out.items()}


@functools.lru_cache(maxsize=64)
def _stencil(n: int, order: int, parity: str, length: float, periodic: bool) -> np.ndarray:
    """``L[j, d] = d(op u)_j / du_{j+d-2}`` of an xi operator (the same functions the features
    evaluate, applied to the identity), shape (n, 5)."""
    if periodic and n < bd.WIDTH:
        raise ValueError(f"a periodic grid needs at least {bd.WIDTH} columns, got {n}")
    M = np.eye(n) if order == 0 else _xi_matrices(n, length, periodic)[(order, parity)]
    j = np.arange(n)[:, None]
    col = j + np.arange(bd.WIDTH)[None, :] - bd.HALF
    valid = np.ones_like(col, bool) if periodic else (col >= 0) & (col < n)
    L = np.where(valid, M[j, np.mod(col, n)], 0.0)
    kept = np.zeros_like(M)
    np.add.at(kept, (np.broadcast_to(j, col.shape)[valid], np.mod(col, n)[valid]), L[valid])
    if not np.array_equal(kept, M):
        raise ValueError("an xi operator reaches beyond 2 columns")
    return L


def _row_matrices(features, row_nodes: np.ndarray) -> np.ndarray:
    """``E[f, r, :]``: feature ``f``'s eta matrix at row ``r``'s node, on its field's columns
    (zero where the row's node carries no value of the feature)."""
    E = np.zeros((len(features), len(row_nodes), len(features[0].cols)))
    for k, f in enumerate(features):
        M, nodes = f.matrix, f.node_index
        for r, node in enumerate(row_nodes):
            hit = [0] if f.column else np.flatnonzero(nodes == node)
            if len(hit):
                E[k, r] = M[hit[0]]
    return E


def _fields(features, b: int) -> list:
    """The fields (distinct ``cols``) in block order; they must not overlap."""
    fields = sorted({tuple(f.cols) for f in features})
    seen = np.zeros(b, int)
    for cols in fields:
        if list(cols) != list(range(cols[0], cols[0] + len(cols))):
            raise ValueError(f"a field's columns must be contiguous, got {cols}")
        seen[list(cols)] += 1
    if np.any(seen > 1):
        raise ValueError("the features' fields overlap")
    return fields


def assemble(features, local, row_nodes, u_dot, u, grid: gr.Grid,
             rate_coef, maps=None, *, state_coef=1.0) -> bd.BandedJacobian:
    """The block-banded Jacobian ``state_coef dR/du + rate_coef dR/du_dot`` of
    ``R = local(phi)``, ``phi = evaluate(features, u_dot, u, grid, maps)``, by the chain rule
    (module docstring); ``state_coef = 0`` gives ``dR/du_dot`` alone. No global unknowns."""
    n, b = u.shape
    row_nodes = np.asarray(row_nodes)
    if row_nodes.shape != (b,):
        raise ValueError(f"row_nodes must give one eta node per block row ({b}), got "
                         f"{row_nodes.shape}")
    phi = evaluate(features, u_dot, u, grid, maps)
    names = [f.name for f in features]

    # a JVP per seed, not jax.linearize once: the program is smaller (the main job's
    # assembly traces in 1.3 s instead of 2.0 s and compiles in 5.0 s instead of 5.3; at
    # 22 x 1000 traces in 0.9-1.2 s instead of 1.5-1.9), though it recomputes ``local``:
    # 58 against 64 ms a run at 9 x 201, 6% slower at 22 x 1000 (1.37-1.45 against
    # 1.29-1.37 s)
    def seed(k):
        return jax.jvp(local, (phi,), ({nm: jnp.full(phi[nm].shape, (k == i).astype(u.dtype))
                                         for i, nm in enumerate(names)},))[1]

    G = jax.lax.map(seed, jnp.arange(len(features)))  # (F, n, b): dF_r/dphi_f at row r's node
    rate = np.array([f.rate for f in features])
    G = G * jnp.where(jnp.asarray(rate), rate_coef, state_coef)[:, None, None]
    # Per field and xi operator, W[j, r, l] = sum_f G[f, j, r] E_f[r, l]; the field's block
    # columns of the bands are then sum_ops L[j, d] W[j, r, l].
    # features of a mapped field (pre) are scaled by the map's derivative at the node read
    op = lambda f: (f.xi, f.parity if f.xi else "even", f.pre or "")
    pieces, at = [], 0
    for cols in _fields(features, b):
        if cols[0] > at:
            pieces.append(jnp.zeros((n, bd.WIDTH, b, cols[0] - at), u.dtype))
        block = 0.0
        mine = [i for i, f in enumerate(features) if tuple(f.cols) == cols]
        v = u[:, np.asarray(cols)]
        # the maps' derivatives at the columns each stencil reads: (n, 5, len(cols))
        slopes = {pre: bd.neighbours(jax.jvp(maps[pre], (v,), (jnp.ones_like(v),))[1],
                                     grid.periodic)
                  for pre in {features[i].pre for i in mine} - {None}}
        for o in sorted({op(features[i]) for i in mine}):
            idx = [i for i in mine if op(features[i]) == o]
            E = _row_matrices([features[i] for i in idx], row_nodes)
            W = jnp.einsum("fjr,frl->jrl", G[np.array(idx)], jnp.asarray(E))
            L = jnp.asarray(_stencil(n, o[0], o[1], grid.length, grid.periodic))
            term = L[:, :, None, None] * W[:, None]
            if o[2]:
                term = term * slopes[o[2]][:, :, None, :]
            block = block + term
        pieces.append(block)
        at = cols[0] + len(cols)
    if at < b:
        pieces.append(jnp.zeros((n, bd.WIDTH, b, b - at), u.dtype))
    bands = jnp.concatenate(pieces, axis=-1)
    return bd.BandedJacobian(bands=bands, ug=jnp.zeros((n, b, 0), u.dtype),
                             gu=jnp.zeros((0, n, b), u.dtype), gg=jnp.zeros((0, 0), u.dtype),
                             periodic=grid.periodic)


def local_residual(features, local, grid: gr.Grid):
    """``residual(u_dot, u, g, t, args) -> (R, [])`` of the local form ``local(phi, t, args)``
    (no global unknowns), for :func:`jaxvisco.solver._bdf.integrate`."""

    def residual(u_dot, u, g, t, args):
        return local(evaluate(features, u_dot, u, grid), t, args), jnp.zeros((0,), u.dtype)

    return residual


def local_jacobian(features, local, row_nodes, grid: gr.Grid):
    """``jacobian(u_dot, u, g, t, args, c)``: the block-banded ``dR/du + c dR/du_dot`` of
    :func:`local_residual`'s residual by the chain rule (:func:`assemble`)."""

    def jacobian(u_dot, u, g, t, args, c):
        return assemble(features, lambda phi: local(phi, t, args), row_nodes, u_dot, u, grid, c)

    return jacobian
