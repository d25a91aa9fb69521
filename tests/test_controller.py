import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hifoojax as hj


def test_static_controller_shapes():
    K = hj.Controller.static(np.ones((2, 3)))
    assert K.order == 0 and K.Ak.shape == (0, 0) and K.Bk.shape == (0, 3) and K.Ck.shape == (2, 0)


def test_controller_is_a_pytree():
    K = hj.Controller(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.ones((1, 1)))
    leaves, tree = jax.tree_util.tree_flatten(K)
    assert len(leaves) == 4
    K2 = jax.tree_util.tree_map(lambda a: 2 * a, K)
    np.testing.assert_array_equal(K2.Ak, 2 * np.eye(2))


def test_controller_shape_errors():
    with pytest.raises(hj.InvalidControllerError, match="Bk: has shape"):
        hj.Controller(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), np.ones((1, 1)))
    with pytest.raises(hj.InvalidControllerError, match="Ak must be square"):
        hj.Controller(np.ones((2, 3)), np.ones((2, 1)), np.ones((1, 2)), np.ones((1, 1)))


def test_vectorization_is_column_major():
    par = hj.Parameterization(2, nu=1, ny=3)
    assert par.nvar == (2 + 1) * (2 + 3)
    x = np.arange(par.nvar, dtype=float)
    K = par.to_controller(x)
    np.testing.assert_array_equal(K.Ak, np.array([[0.0, 2.0], [1.0, 3.0]]))
    np.testing.assert_array_equal(K.Bk, np.arange(4, 10.0).reshape(3, 2).T)
    np.testing.assert_array_equal(K.Dk, np.array([[12.0, 13.0, 14.0]]))
    np.testing.assert_array_equal(par.to_vector(K), x)


def test_structure_fixes_entries():
    nan = np.nan
    S = hj.Structure(Dk=[[nan, 0.0], [0.5, nan]])
    par = hj.Parameterization(0, nu=2, ny=2, structure=S)
    assert par.nvar == 2
    K = par.to_controller(np.array([1.0, 2.0]))
    np.testing.assert_array_equal(K.Dk, [[1.0, 0.0], [0.5, 2.0]])
    with pytest.raises(hj.InvalidControllerError, match="fixed entries"):
        par.to_vector(hj.Controller.static(np.ones((2, 2))))
    with pytest.raises(hj.InvalidControllerError, match="Structure.Dk: has shape"):
        hj.Parameterization(0, nu=3, ny=2, structure=S)


@pytest.mark.parametrize("order", [-1, 1.5, "2", True])
def test_bad_orders(order):
    with pytest.raises(hj.InvalidControllerError, match="order"):
        hj.Parameterization(order, 1, 1)


def test_padding_keeps_transfer_function():
    r = np.random.default_rng(0)
    K = hj.Controller(-np.eye(1) * 2, r.standard_normal((1, 2)), r.standard_normal((1, 1)), r.standard_normal((1, 2)))
    K3 = K.padded(3)
    assert K3.order == 3
    for w in (0.0, 0.7, 5.0):
        T1 = K.Ck @ np.linalg.solve(1j * w * np.eye(1) - K.Ak, K.Bk) + K.Dk
        T3 = K3.Ck @ np.linalg.solve(1j * w * np.eye(3) - K3.Ak, K3.Bk) + K3.Dk
        np.testing.assert_allclose(T1, T3, atol=1e-14)
    assert K3.padded(1).order == 1


def test_numpy_and_traced_vectors_give_the_same_controller():
    """A NumPy vector gives NumPy blocks (hifoo's host side, no eager JAX compilation); a JAX array or a
    tracer goes through JAX; both place the free entries and keep the fixed ones identically."""
    import jax.numpy as jnp

    S = hj.Structure(Ak=np.array([[np.nan, 0.5], [np.nan, np.nan]]))
    par = hj.Parameterization(2, 2, 3, S)
    x = np.arange(1.0, par.nvar + 1.0)
    K_np = par.to_controller(x)
    K_jax = par.to_controller(jnp.asarray(x))
    K_jit = jax.jit(lambda v: par.to_controller(v).Dk)(jnp.asarray(x))
    assert all(isinstance(M, np.ndarray) for M in (K_np.Ak, K_np.Bk, K_np.Ck, K_np.Dk))
    for name in ("Ak", "Bk", "Ck", "Dk"):
        np.testing.assert_array_equal(getattr(K_np, name), np.asarray(getattr(K_jax, name)))
    np.testing.assert_array_equal(K_np.Dk, np.asarray(K_jit))
    assert K_np.Ak[0, 1] == 0.5
    np.testing.assert_array_equal(par.to_vector(K_np), x)


def test_controllers_built_from_traced_blocks_differentiate():
    """jax.grad through hj.Controller.static / hj.Controller on traced blocks: the closed-loop norm's gradient in
    Dk matches central differences (HE1), and a shape error is still caught while tracing."""
    P = hj.compleib("HE1")
    dk0 = jnp.array([[-0.3], [0.4]])
    norm = lambda dk: hj.hinfnorm(*hj.closed_loop(P, hj.Controller.static(dk)))[0]  # noqa: E731
    assert np.isfinite(float(norm(dk0)))
    g = np.asarray(jax.grad(norm)(dk0))
    h = 1e-6
    fd = np.array([[(float(norm(dk0.at[i, 0].add(h))) - float(norm(dk0.at[i, 0].add(-h)))) / (2 * h)] for i in range(2)])
    np.testing.assert_allclose(g, fd, rtol=1e-5)
    full = lambda ak: hj.Controller(ak, jnp.zeros((1, 1)), jnp.zeros((2, 1)), dk0).Ak.sum()  # noqa: E731
    assert float(jax.grad(full)(jnp.array([[-1.0]]))[0, 0]) == 1.0
    with pytest.raises(hj.InvalidControllerError, match="Bk: has shape"):
        jax.jit(lambda ak: hj.Controller(ak, jnp.zeros((2, 1)), jnp.zeros((2, 1)), dk0).Ak)(jnp.array([[-1.0]]))


def test_statespace_signal_names_close_the_loop_in_python_control():
    """Controller.to_statespace names its inputs y[j] and outputs u[i], as Plant.to_statespace names the
    measurements and controls: control.interconnect by name closes the (positive-feedback) loop, whose
    norm and poles are those of hj.closed_loop."""
    control = pytest.importorskip("control")
    P = hj.compleib("HE1")
    K = hj.Controller.static(np.array([[-0.3], [0.4]])).padded(1)
    G, Ks = P.to_statespace(), K.to_statespace()
    assert list(Ks.input_labels) == ["y[0]"] and list(Ks.output_labels) == ["u[0]", "u[1]"]
    loop = control.interconnect([G, Ks], inplist=[f"w[{i}]" for i in range(P.nw)],
                                outlist=[f"z[{i}]" for i in range(P.nz)])
    A, B, C, D = (np.asarray(M) for M in hj.closed_loop(P, K))
    assert loop.nstates == A.shape[0]
    np.testing.assert_allclose(np.sort_complex(loop.poles()), np.sort_complex(np.linalg.eigvals(A)), rtol=1e-9)
    gamma, _ = hj.hinfnorm(A, B, C, D)
    assert float(hj.hinfnorm(loop)[0]) == pytest.approx(float(gamma), rel=1e-9)
