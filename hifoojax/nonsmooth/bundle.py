"""Ring buffer of recent (point, gradient) pairs and the stationarity certificate.

The certificate at ``x`` is ``dnorm = ||min-norm element of conv{g_j}||`` over
the bundle gradients together with ``g(x)``, and ``evaldist = max_j ||x - x_j||``
(the true largest distance, as HANSO's ``postprocess``): dnorm bounds the
distance from 0 to the Goldstein ``evaldist``-subdifferential of f at x.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .qp import min_norm_in_hull


class Bundle(NamedTuple):
    """``X (N, n)`` points, ``G (N, n)`` gradients, ``mask (N,)`` valid slots,
    ``ptr`` index of the newest entry."""

    X: jax.Array
    G: jax.Array
    mask: jax.Array
    ptr: jax.Array


def bundle_new(x: jax.Array, g: jax.Array, size: int) -> Bundle:
    """Bundle holding only ``(x, g)``, with room for ``size`` entries."""
    n = x.shape[0]
    X = jnp.zeros((size, n), x.dtype).at[0].set(x)
    G = jnp.zeros((size, n), x.dtype).at[0].set(g)
    return Bundle(X, G, jnp.zeros((size,), bool).at[0].set(True), jnp.int32(0))


def bundle_push(b: Bundle, x: jax.Array, g: jax.Array) -> Bundle:
    """Add ``(x, g)``, overwriting the oldest entry once full."""
    p = (b.ptr + 1) % b.mask.shape[0]
    return Bundle(b.X.at[p].set(x), b.G.at[p].set(g), b.mask.at[p].set(True), p)


def bundle_update(b: Bundle, x: jax.Array, g: jax.Array, step: jax.Array, evaldist: float) -> Bundle:
    """HANSO's rule: reset to ``{(x, g)}`` if the step exceeded ``evaldist``, else push."""
    fresh = bundle_new(x, g, b.mask.shape[0])
    pushed = bundle_push(b, x, g)
    return jax.tree_util.tree_map(lambda a, c: jnp.where(step > evaldist, a, c), fresh, pushed)


def certificate(x: jax.Array, g: jax.Array, X: jax.Array, G: jax.Array, mask: jax.Array):
    """``(dnorm, evaldist, w)`` at ``x`` from ``g = grad f(x)`` and a bundle.

    ``X, G (N, n)``, ``mask (N,)``.  ``(x, g)`` is prepended (a duplicate is
    harmless), so ``w`` has shape ``(N + 1,)`` with ``w[0]`` the weight of ``g``.
    """
    Xa = jnp.concatenate([x[None], X])
    Ga = jnp.concatenate([g[None], G])
    ma = jnp.concatenate([jnp.ones((1,), bool), mask])
    r = min_norm_in_hull(Ga.T, ma)
    dist = jnp.where(ma, jnp.linalg.norm(Xa - x[None], axis=1), 0.0)
    return jnp.sqrt(r.q), jnp.max(dist), r.w
