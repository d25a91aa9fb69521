"""Min-norm element of a convex hull: JAX solver vs Clarabel and KKT checks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hifoojax.nonsmooth import min_norm_in_hull


def _instances():
    rng = np.random.default_rng(1234)
    out = []
    for n, N in [(2, 3), (3, 6), (5, 12), (10, 20), (20, 40)]:
        out.append(rng.standard_normal((n, N)) + 2.0)  # 0 usually outside the hull
        out.append(rng.standard_normal((n, N)))  # 0 often inside
    G = rng.standard_normal((4, 8)) + 1.0
    out.append(np.concatenate([G, G[:, :3]], axis=1))  # duplicate columns
    v = rng.standard_normal(4) + 3.0
    out.append(np.outer(v, rng.uniform(0.5, 2.0, 7)))  # collinear columns, same side
    out.append(np.outer(v, np.linspace(-1.0, 2.0, 7)))  # collinear through 0
    out.append(np.concatenate([G, np.zeros((4, 1))], axis=1))  # 0 is a column
    return out


@pytest.mark.parametrize("G", _instances())
def test_jax_matches_clarabel_and_kkt(G):
    r = min_norm_in_hull(G)
    c = min_norm_in_hull(G, method="clarabel")
    w = np.asarray(r.w)
    assert np.all(w >= 0) and abs(w.sum() - 1) < 1e-12
    dj = np.linalg.norm(G @ w)
    dc = np.linalg.norm(G @ c.w)
    scale = np.abs(G).max()
    # Both are feasible; Clarabel is (near) exact: the JAX value must be as small.
    assert dj <= dc + 1e-8 * scale
    # Optimality (KKT): every column makes an angle >= 90 deg with d: g_j^T d >= ||d||^2.
    d = G @ w
    assert np.min(G.T @ d) >= d @ d - 1e-10 * scale**2


def test_mask_and_zero_in_hull():
    G = np.array([[1.0, -1.0, 0.0, 100.0], [0.0, 0.0, 1.0, 100.0]])
    r = min_norm_in_hull(G, np.array([True, True, True, False]))
    assert float(np.linalg.norm(r.d)) < 1e-12  # 0 = (g1 + g2) / 2
    assert float(r.w[3]) == 0.0
    r = min_norm_in_hull(G, np.array([True, False, True, False]))
    # segment [(1,0), (0,1)]: closest point to 0 is (1/2, 1/2)
    np.testing.assert_allclose(np.asarray(r.d), [0.5, 0.5], atol=1e-12)


def test_vmappable_and_jittable():
    rng = np.random.default_rng(7)
    Gs = rng.standard_normal((6, 3, 5)) + 1.0
    f = jax.jit(jax.vmap(lambda G: min_norm_in_hull(G).q))
    q = np.asarray(f(jnp.asarray(Gs)))
    ref = [min_norm_in_hull(G, method="clarabel").q for G in Gs]
    np.testing.assert_allclose(q, ref, rtol=1e-7, atol=1e-14)
