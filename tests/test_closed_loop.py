import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hifoojax as hj


def _random_plant(seed, n=5, nw=2, nu=2, nz=3, ny=2, d22=True):
    r = np.random.default_rng(seed)
    m = lambda *s: r.standard_normal(s)  # noqa: E731
    return hj.Plant(m(n, n), m(n, nw), m(n, nu), m(nz, n), m(ny, n), m(nz, nw), m(nz, nu), m(ny, nw),
                    0.3 * m(ny, nu) if d22 else None)


def _random_controller(seed, nk, nu=2, ny=2, scale=0.3):
    r = np.random.default_rng(seed + 100)
    return hj.Controller(r.standard_normal((nk, nk)) - 2 * np.eye(nk), scale * r.standard_normal((nk, ny)),
                         scale * r.standard_normal((nu, nk)), scale * r.standard_normal((nu, ny)))


def _tf(A, B, C, D, s):
    return C @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B) + D


@pytest.mark.parametrize("nk", [0, 1, 3])
@pytest.mark.parametrize("d22", [False, True])
def test_lft_matches_transfer_function_algebra(nk, d22):
    """Fl(G, K)(s) = G11 + G12 K (I - G22 K)^-1 G21 (positive feedback), from transfer matrices alone."""
    P = _random_plant(1, d22=d22)
    K = _random_controller(2, nk)
    Acl, Bcl, Ccl, Dcl = (np.asarray(M) for M in hj.closed_loop(P, K))
    assert Acl.shape == (5 + nk, 5 + nk)
    for s in (0.3j, 1.7 + 2j, 10j):
        G11 = _tf(P.A, P.B1, P.C1, P.D11, s)
        G12 = _tf(P.A, P.B2, P.C1, P.D12, s)
        G21 = _tf(P.A, P.B1, P.C2, P.D21, s)
        G22 = _tf(P.A, P.B2, P.C2, P.D22, s)
        Ks = K.Dk if nk == 0 else _tf(K.Ak, K.Bk, K.Ck, K.Dk, s)
        expected = G11 + G12 @ Ks @ np.linalg.solve(np.eye(2) - G22 @ Ks, G21)
        np.testing.assert_allclose(_tf(Acl, Bcl, Ccl, Dcl, s), expected, rtol=1e-10, atol=1e-10)
    # the NumPy implementation used by the final verification gives the same closed loop
    from hifoojax.systems.closed_loop import closed_loop_numpy

    for M, M_np in zip((Acl, Bcl, Ccl, Dcl), closed_loop_numpy(P, K)):
        np.testing.assert_allclose(M_np, M, rtol=1e-12, atol=1e-12)


def _chain_rule(P, K, GA, GB, GC, GD):
    """The explicit chain rule of the reference note (section 1.2), as an oracle for autodiff."""
    n = P.nx
    F = np.eye(P.nu) - K.Dk @ P.D22
    Fi = np.linalg.inv(F)
    L = np.vstack([P.B2, K.Bk @ P.D22])
    Lh = L @ Fi
    Rh = np.hstack([P.C2 + P.D22 @ Fi @ K.Dk @ P.C2, P.D22 @ Fi @ K.Ck])
    D21h = (np.eye(P.ny) + P.D22 @ Fi @ K.Dk) @ P.D21
    D12h = P.D12 @ Fi
    G12, G21, G22 = GA[:n, n:], GA[n:, :n], GA[n:, n:]
    GB2, GC2 = GB[n:], GC[:, n:]
    dAk = G22
    dBk = np.hstack([G21, G22]) @ Rh.T + GB2 @ D21h.T
    dCk = Lh.T @ np.vstack([G12, G22]) + D12h.T @ GC2
    dDk = Lh.T @ GA @ Rh.T + Lh.T @ GB @ D21h.T + D12h.T @ GC @ Rh.T + D12h.T @ GD @ D21h.T
    return dAk, dBk, dCk, dDk


@pytest.mark.parametrize("nk", [0, 2])
def test_autodiff_matches_reference_chain_rule(nk):
    P = _random_plant(3, d22=True)
    K = _random_controller(4, nk)
    r = np.random.default_rng(5)
    W = [r.standard_normal(np.shape(M)) for M in hj.closed_loop(P, K)]
    phi = lambda K: sum(jnp.sum(w * M) for w, M in zip(W, hj.closed_loop(P, K)))  # noqa: E731
    g = jax.grad(phi)(K)
    oracle = _chain_rule(P, K, *W)
    for got, want in zip((g.Ak, g.Bk, g.Ck, g.Dk), oracle):
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-10, atol=1e-12)


def test_ill_posed_loop_is_reported():
    P = _random_plant(6, nu=1, ny=1, d22=False)
    P.D22 = np.array([[2.0]])
    K = hj.Controller.static([[0.5]])  # I - Dk D22 = 0
    with pytest.raises(hj.IllPosedLoopError, match="ill-posed"):
        hj.closed_loop(P, K)


def test_wrong_controller_size_is_reported():
    P = _random_plant(7)
    with pytest.raises(hj.InvalidControllerError, match="Dk: has shape"):
        hj.closed_loop(P, hj.Controller.static(np.ones((1, 2))))


def test_closed_loop_under_jit_and_vmap():
    P = _random_plant(8)
    par = hj.Parameterization(1, P.nu, P.ny)
    X = np.random.default_rng(9).standard_normal((4, par.nvar))
    f = jax.jit(jax.vmap(lambda x: hj.closed_loop(P, par.to_controller(x))[0]))
    out = f(X)
    assert out.shape == (4, 6, 6)
    np.testing.assert_allclose(out[2], hj.closed_loop(P, par.to_controller(X[2]))[0], rtol=1e-14)
