"""Every LAPACK call in hifoojax's programs factors one matrix, however the program is vmapped.

jaxlib 0.10's batched CPU LAPACK kernels split a batch over XLA's thread pool and block on it; two of
them at once deadlock a 2-thread pool (it hung CI).  ``hifoojax._lapack`` maps such batches one matrix
at a time; these tests read the lowered programs, so any direct ``jnp.linalg`` call that slips back
into a vmapped path fails here instead of hanging somewhere else.
"""

import re

import jax
import jax.numpy as jnp
import numpy as np

import hifoojax as hj
from hifoojax import _lapack
from hifoojax.synthesis.objectives import make_abscissa_objective, make_hinf_objective
from hifoojax.systems.controller import Parameterization


def _lapack_batch_dims(fn, *args):
    text = jax.jit(fn).lower(*args).as_text()
    calls = [ln for ln in text.splitlines() if re.search(r"custom_call @lapack_\w+", ln)]
    assert calls, "expected LAPACK calls in the program"
    return {int(m) for ln in calls for m in re.findall(r'num_batch_dims = "(\d+)"', ln)}


def test_vmapped_norm_and_gradient_use_unbatched_lapack():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((6, 30, 30)) - 8 * np.eye(30)
    B, C, D = rng.standard_normal((30, 2)), rng.standard_normal((3, 30)), np.zeros((3, 2))
    norm = jax.vmap(lambda a: hj.hinf_info(a, B, C, D).gamma)
    grad = jax.vmap(jax.grad(lambda a: hj.hinf_info(a, B, C, D).gamma))
    assert _lapack_batch_dims(norm, A) == {0}
    assert _lapack_batch_dims(grad, A) == {0}


def test_vmapped_stage_objectives_use_unbatched_lapack():
    plant = hj.compleib("AC8")
    par = Parameterization(1, plant.nu, plant.ny)
    Z = jnp.zeros((4, 3, par.nvar))  # starts x samples, as gradient sampling evaluates them
    for make in (make_abscissa_objective, make_hinf_objective):
        vg = jax.vmap(jax.vmap(jax.value_and_grad(make(plant, par))))
        assert _lapack_batch_dims(vg, Z) == {0}


def test_wrappers_match_numpy_under_nested_vmap():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((3, 4, 7, 7))
    b = rng.standard_normal((3, 4, 7, 2))
    x = jax.vmap(jax.vmap(_lapack.solve))(A, b)
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
    w = jax.vmap(jax.vmap(_lapack.eigvals))(A)
    ref = np.linalg.eigvals(A)
    np.testing.assert_allclose(np.sort_complex(np.asarray(w).ravel()), np.sort_complex(ref.ravel()), atol=1e-10)
    s = jax.vmap(_lapack.singular_values)(A[0])
    np.testing.assert_allclose(s, np.linalg.svd(A[0], compute_uv=False), rtol=1e-12)
    T, Z = jax.vmap(_lapack.schur)(A[0])
    np.testing.assert_allclose(Z @ T @ np.swapaxes(Z, -1, -2), A[0], atol=1e-12)
    assert np.allclose(np.tril(np.asarray(T), -2), 0)  # quasi-triangular: 1x1 and 2x2 blocks


def test_solve_gradient_matches_jnp_linalg():
    rng = np.random.default_rng(2)
    A, b = rng.standard_normal((5, 5)) + 5 * np.eye(5), rng.standard_normal(5)

    def loss(solve):
        return lambda A, b: jnp.sum(jnp.sin(solve(A, b)))

    g1 = jax.grad(loss(_lapack.solve), argnums=(0, 1))(A, b)
    g2 = jax.grad(loss(jnp.linalg.solve), argnums=(0, 1))(A, b)
    for u, v in zip(g1, g2):
        np.testing.assert_allclose(u, v, rtol=1e-10, atol=1e-12)


def test_small_batches_are_unrolled_and_bitwise_equal_to_single_calls():
    # Batches up to _lapack.UNROLL become one call per matrix (no loop); larger ones a lax.map.  Either
    # way each matrix is factored alone, so the results are bitwise those of unbatched calls (hifoo's
    # iterates must not depend on how many frequencies or samples are evaluated together).
    rng = np.random.default_rng(3)
    for k in (1, _lapack.UNROLL, _lapack.UNROLL + 3):
        U = np.triu(rng.standard_normal((k, 6, 6))) + 4 * np.eye(6)
        R = rng.standard_normal((k, 6, 2))
        batched = jax.jit(jax.vmap(_lapack.upper_triangular_solve))(U, R)
        single = np.stack([np.asarray(jax.jit(_lapack.upper_triangular_solve)(U[i], R[i])) for i in range(k)])
        assert np.array_equal(np.asarray(batched), single)
        text = jax.jit(jax.vmap(_lapack.upper_triangular_solve)).lower(U, R).as_text()
        assert ("stablehlo.while" in text) == (k > _lapack.UNROLL)
        assert _lapack_batch_dims(jax.vmap(_lapack.upper_triangular_solve), U, R) == {0}
