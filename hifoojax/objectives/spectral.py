"""Spectral abscissa ``alpha(A) = max Re eig(A)`` with a ``custom_jvp`` rule.

The tangent at ``A`` along ``dA`` is ``Re(u^H dA v)`` where ``v`` is the right
eigenvector of the active eigenvalue (the first of largest real part) and
``u^H`` is the matching row of ``V^-1`` (so ``u^H v = 1``).  Eigenvectors are
never differentiated.  Non-finite input gives ``+inf`` with a zero tangent.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import _lapack
from ..errors import InvalidSystemError
from ..systems._validate import _as_array


def _safe(A):
    finite = jnp.all(jnp.isfinite(A))
    return finite, jnp.where(finite, A, 0.0)


def spectral_abscissa(A):
    """``max Re eig(A)`` for a real square ``A`` of shape ``(n, n)``; ``+inf`` if ``A`` has NaN/Inf.

    ``A`` may be a JAX or NumPy array or nested lists.  Differentiable (see the
    module docstring), works under ``jit`` and ``vmap``.
    """
    if not isinstance(A, jax.Array):  # (NumPy arrays, lists: checked as data; JAX arrays and tracers pass)
        A = jnp.asarray(_as_array(A, "A", InvalidSystemError), dtype=jnp.float64)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise InvalidSystemError(f"A: has shape {A.shape}, expected a square (n, n) matrix")
    return _abscissa(A)


@jax.custom_jvp
def _abscissa(A):
    """:func:`spectral_abscissa` of a square JAX array, with the custom tangent rule."""
    finite, A = _safe(A)
    alpha = jnp.max(jnp.real(_lapack.eigvals(A)))
    return jnp.where(finite, alpha, jnp.inf)


def active_eigen_gradient(A):
    """``(alpha, G)`` with ``G = Re(conj(u) v^T)``, the gradient of ``alpha`` in matrix space."""
    finite, A = _safe(A)
    w, V = _lapack.eig(A)
    k = jnp.argmax(jnp.real(w))
    v = V[:, k]
    e_k = jnp.zeros(A.shape[0], dtype=V.dtype).at[k].set(1.0)
    # y^T = e_k^T V^-1  is the left eigenvector normalised so that y^T v = 1.
    y = _lapack.solve(V.T, e_k)
    G = jnp.real(jnp.outer(y, v))
    ok = finite & jnp.all(jnp.isfinite(G))
    return jnp.where(finite, jnp.real(w[k]), jnp.inf), jnp.where(ok, G, 0.0)


@_abscissa.defjvp
def _spectral_abscissa_jvp(primals, tangents):
    (A,), (dA,) = primals, tangents
    alpha, G = active_eigen_gradient(A)
    return alpha, jnp.sum(G * dA)
