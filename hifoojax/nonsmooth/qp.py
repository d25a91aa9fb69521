"""Minimum-norm element of the convex hull of a set of vectors.

Solves ``min_w ||G w||^2  s.t.  w >= 0, sum(w) = 1`` over the valid columns of
``G`` (shape ``(n, N)``).  Two solvers:

* ``method="jax"`` (default): Wolfe's minimum-norm-point algorithm (1976) written
  as a ``lax.while_loop`` with a fixed iteration cap, so it is jittable and
  vmappable.  Each step solves the bordered KKT system of the affine minimiser of
  the current "corral" (masked to fixed size ``N + 1``).  It finds exact supports;
  on hitting the cap it still returns a feasible ``w``.
* ``method="clarabel"``: the interior-point solver Clarabel on the second-order
  cone form ``min t  s.t. (t, G w) in SOC, 1^T w = 1, w >= 0`` (host NumPy, not
  jittable): the exact reference.

Every feasible ``w`` gives a valid upper bound ``||G w||`` on the distance from 0
to the hull, so an inexact solve only makes a certificate conservative.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import _lapack


class MinNormResult(NamedTuple):
    """``w (N,)`` feasible weights (0 on invalid columns), ``d = G w (n,)``,
    ``q = ||d||^2``, ``iterations`` used and ``converged`` (optimality test met)."""

    w: jax.Array
    d: jax.Array
    q: jax.Array
    iterations: jax.Array
    converged: jax.Array


def _affine_minimizer(K: jax.Array, S: jax.Array) -> jax.Array:
    """Weights ``v (N,)`` minimising ``v^T K v`` s.t. ``sum v = 1``, ``v = 0`` off ``S``.

    ``K (N, N)`` is the Gram matrix ``G^T G``; a tiny relative ridge keeps the
    bordered system solvable when the corral is numerically affinely dependent.
    """
    N = K.shape[0]
    s = S.astype(K.dtype)
    scale = jnp.max(jnp.diag(K) * s) + 1e-300
    M = K * s[:, None] * s[None, :] + jnp.diag(1.0 - s) + jnp.diag(s) * (1e-13 * scale)
    top = jnp.concatenate([M, s[:, None]], axis=1)
    bot = jnp.concatenate([s, jnp.zeros((1,), K.dtype)])[None, :]
    rhs = jnp.zeros((N + 1,), K.dtype).at[N].set(1.0)
    v = _lapack.solve(jnp.concatenate([top, bot], axis=0), rhs)[:N] * s
    return v / jnp.sum(v)


def _wolfe_mnp(Gt: jax.Array, mask: jax.Array, max_iter: int, tol: float) -> MinNormResult:
    """Wolfe's min-norm-point algorithm on the rows of ``Gt (N, n)``."""
    N = Gt.shape[0]
    K = Gt @ Gt.T
    norms2 = jnp.where(mask, jnp.diag(K), jnp.inf)
    i0 = jnp.argmin(norms2)
    scale = jnp.max(jnp.where(mask, jnp.diag(K), 0.0))
    w0 = jnp.zeros((N,), Gt.dtype).at[i0].set(1.0)
    S0 = jnp.zeros((N,), bool).at[i0].set(True)

    def cond(c):
        _, _, it, done = c
        return (~done) & (it < max_iter)

    def body(c):
        w, S, it, _ = c
        v = _affine_minimizer(K, S)
        interior = jnp.all(jnp.where(S, v > 1e-14, True))
        # Major cycle: accept v, look for the most violating vertex.
        kv = K @ v
        xx = v @ kv
        scores = jnp.where(mask, kv, jnp.inf)
        j = jnp.argmin(scores)
        optimal = (xx - scores[j] <= tol * scale) | S[j]
        S_major = S.at[j].set(True)
        # Minor cycle: move from w towards v until a weight hits 0, drop it.
        ratio = jnp.where(S & (v <= 1e-14), w / jnp.maximum(w - v, 1e-300), jnp.inf)
        theta = jnp.clip(jnp.min(ratio), 0.0, 1.0)
        w_minor = w + theta * (v - w)
        S_minor = S & (w_minor > 1e-14) & (ratio > theta)
        w_minor = jnp.where(S_minor, w_minor, 0.0)
        w_minor = w_minor / jnp.sum(w_minor)
        w_new = jnp.where(interior, v, w_minor)
        S_new = jnp.where(interior, jnp.where(optimal, S, S_major), S_minor)
        return w_new, S_new, it + 1, interior & optimal

    # A single valid column is its own answer: skip the loop (cheap BFGS iterations
    # while the bundle holds one gradient).
    single = jnp.sum(mask) <= 1
    w, S, it, done = jax.lax.while_loop(cond, body, (w0, S0, jnp.int32(0), single))
    w = jnp.where(mask, jnp.maximum(w, 0.0), 0.0)
    w = w / jnp.sum(w)
    d = Gt.T @ w
    return MinNormResult(w, d, d @ d, it, done & jnp.any(mask))  # (no valid column: NaN, not converged)


def min_norm_in_hull(
    G,
    mask=None,
    *,
    method: str = "jax",
    max_iter: int | None = None,
    tol: float = 1e-13,
) -> MinNormResult:
    """Minimum-norm element ``d = G w`` of the convex hull of the valid columns of ``G``.

    Parameters
    ----------
    G : array ``(n, N)``
        Columns are the vectors (e.g. gradients).
    mask : bool array ``(N,)``, optional
        Valid columns (default: all).  At least one column must be valid (with none,
        ``d`` is NaN and ``converged`` False).
    method : ``"jax"`` or ``"clarabel"``
        ``"jax"`` is jittable/vmappable (Wolfe's min-norm-point algorithm);
        ``"clarabel"`` calls the Clarabel conic solver on the host (NumPy output).
    max_iter : int, optional
        Iteration cap of the JAX solver (default ``max(3 N, 20)``).
    tol : float
        Optimality tolerance of the JAX solver, relative to ``max ||g_j||^2``:
        stop when ``||d||^2 - min_j g_j^T d <= tol * max_j ||g_j||^2``.

    Returns
    -------
    MinNormResult
        ``w (N,)`` with ``w >= 0``, ``sum w = 1``, ``w = 0`` on invalid columns;
        ``d (n,)``; ``q = ||d||^2``; iteration count; converged flag.
    """
    if method == "clarabel":
        return _clarabel_min_norm(np.asarray(G, float), None if mask is None else np.asarray(mask, bool))
    if method != "jax":
        raise ValueError(f"unknown method {method!r}; use 'jax' or 'clarabel'")
    G = jnp.asarray(G)
    N = G.shape[1]
    mask = jnp.ones((N,), bool) if mask is None else jnp.asarray(mask, bool)
    cap = max(3 * N, 20) if max_iter is None else int(max_iter)
    return _wolfe_mnp(G.T, mask, cap, tol)


def _clarabel_min_norm(G: np.ndarray, mask: np.ndarray | None) -> MinNormResult:
    import clarabel
    import scipy.sparse as sp

    n, N = G.shape
    mask = np.ones(N, bool) if mask is None else mask
    idx = np.flatnonzero(mask)
    Gv = G[:, idx]
    m = idx.size
    # Variables z = [t, w_1..w_m]; constraints A z + s = b, s in cones.
    A = np.zeros((1 + m + 1 + n, 1 + m))
    b = np.zeros(1 + m + 1 + n)
    A[0, 1:] = 1.0
    b[0] = 1.0  # ZeroCone: 1^T w = 1
    A[1 : 1 + m, 1:] = -np.eye(m)  # Nonnegative: w >= 0
    A[1 + m, 0] = -1.0  # SOC: (t, G w)
    A[2 + m :, 1:] = -Gv
    P = sp.csc_matrix((1 + m, 1 + m))
    q = np.zeros(1 + m)
    q[0] = 1.0
    cones = [clarabel.ZeroConeT(1), clarabel.NonnegativeConeT(m), clarabel.SecondOrderConeT(n + 1)]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = 1e-12
    settings.tol_gap_rel = 1e-12
    settings.tol_feas = 1e-12
    sol = clarabel.DefaultSolver(P, q, sp.csc_matrix(A), b, cones, settings).solve()
    wv = np.maximum(np.asarray(sol.x)[1:], 0.0)
    if not np.all(np.isfinite(wv)) or wv.sum() <= 0:
        wv = np.full(m, 1.0 / m)
    wv = wv / wv.sum()
    w = np.zeros(N)
    w[idx] = wv
    d = G @ w
    ok = sol.status in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
    return MinNormResult(w, d, float(d @ d), int(sol.iterations), ok)
