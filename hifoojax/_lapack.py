"""LAPACK-backed linear algebra that never reaches jaxlib's batched CPU kernels.

Why: jaxlib 0.10's CPU LAPACK kernels (LU, eig, Schur, SVD, triangular solve, ...) split a
batch of matrices into chunks, schedule the chunks on XLA's intra-op thread
pool and block until they finish.  When XLA runs as many independent batched
LAPACK calls at once as the pool has threads (2 on this machine), every pool
thread waits for chunks that no thread is left to run: the process hangs at 0%
CPU.  This hung the test suite and the COMPleib sweep here (stacks in
``ParallelBatchMap`` / ``BlockingCounter::Wait`` under ``lapack_dgehrd_ffi``).
A kernel whose batch is a single matrix runs inline on the calling thread and
never waits on the pool.

So each wrapper below is a ``jax.custom_batching.custom_vmap`` function whose
batching rule is a ``lax.map`` over the batch: callers still ``vmap`` freely
(over random starts, gradient-sampling points, frequencies), and every LAPACK
call that XLA executes factors one matrix.  The price is a loop instead of one
kernel call: 16 complex 4x4 LU solves cost 61 us one by one against 22 us
batched (n = 9: 61 vs 39 us).  The frequency responses in ``objectives/hinf.py``
are one triangular solve each in a Schur basis (n = 240: 16 frequencies in 3.7 ms).

The wrappers are for values only (no autodiff through them; a zero tangent
is fine), except
:func:`solve`, which is differentiable through ``lax.custom_linear_solve``.
Inputs are one matrix (no leading batch axes), as in the ``jnp.linalg``
functions they replace.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


#: The LAPACK wrappers below unroll batches of at most this many matrices (one call per matrix, no
#: loop).  A ``lax.map`` iteration costs about six XLA operations besides the call (slicing, copying,
#: bookkeeping), which dominate small systems: the level test's polish evaluates three frequencies
#: per round.
UNROLL = 4


def one_at_a_time(fn, unroll: int = 0):
    """``fn`` with a batching rule that maps it over the batch axis sequentially.

    Besides the LAPACK wrappers below, callers use it for whole per-system
    computations whose loops and ``lax.cond`` branches must not run for the
    slowest lane of a ``vmap`` batch (a ``cond`` on a batched flag runs both
    branches; a ``while_loop`` runs until every lane is done).  Batches of at most ``unroll`` lanes
    are unrolled into one call per lane; keep it 0 for whole computations (every unrolled lane is
    another copy of the program to compile: a vmapped 82-state level set compiled 50 % longer).
    """
    wrapped = custom_vmap(fn)

    @wrapped.def_vmap
    def _rule(axis_size, in_batched, *args):
        batched = [a for a, b in zip(args, in_batched) if b]

        def one(lane):
            lane = iter(lane)
            return wrapped(*[next(lane) if b else a for a, b in zip(args, in_batched)])

        if axis_size <= unroll:  # the same calls, without the loop's slicing and copying
            lanes = [one([a[i] for a in batched]) for i in range(axis_size)]
            out = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *lanes)
        else:
            out = jax.lax.map(one, batched)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return wrapped


eigvals = one_at_a_time(lambda A: jnp.linalg.eigvals(A), UNROLL)
eigvals.__doc__ = "Eigenvalues of a square ``(n, n)`` matrix (complex ``(n,)``), as ``jnp.linalg.eigvals``."

eig = one_at_a_time(lambda A: tuple(jnp.linalg.eig(A)), UNROLL)
eig.__doc__ = "``(w, V)`` of a square ``(n, n)`` matrix, as ``jnp.linalg.eig`` (not differentiable)."

singular_values = one_at_a_time(lambda T: jnp.linalg.svd(T, compute_uv=False), UNROLL)
singular_values.__doc__ = "Singular values (descending, ``(min(p, m),)``) of a ``(p, m)`` matrix."

svd = one_at_a_time(lambda T: tuple(jnp.linalg.svd(T, full_matrices=False)), UNROLL)
svd.__doc__ = "Thin SVD ``(U, s, Vh)`` of a ``(p, m)`` matrix, as ``jnp.linalg.svd(full_matrices=False)``."


schur = one_at_a_time(lambda A: tuple(jax.lax.linalg.schur(A)), UNROLL)
schur.__doc__ = ("``(T, Z)`` with ``A = Z T Z^H``: real quasi-triangular ``T`` (LAPACK's standardized 2x2 blocks) "
                 "for a real ``A``, as ``jax.lax.linalg.schur``.")

upper_triangular_solve = one_at_a_time(
    lambda U, R: jax.scipy.linalg.solve_triangular(U, R, lower=False), UNROLL)
upper_triangular_solve.__doc__ = "``U^-1 R`` for an upper triangular ``(n, n)`` ``U`` (values only)."

_lu_solve_values = one_at_a_time(lambda A, b: jnp.linalg.solve(A, b), UNROLL)


def solve(A, b):
    """``A^-1 b`` for a square ``(n, n)`` ``A`` and ``b`` of shape ``(n,)`` or ``(n, k)``; differentiable.

    Forward and reverse derivatives (in ``A`` and ``b``) come from
    ``lax.custom_linear_solve``, whose solves are again one-matrix LU solves.
    """
    A = jnp.asarray(A)
    b = jnp.asarray(b)
    dtype = jnp.result_type(A, b)
    A, b = A.astype(dtype), b.astype(dtype)
    A_values = jax.lax.stop_gradient(A)
    return jax.lax.custom_linear_solve(
        lambda x: A @ x,
        b,
        solve=lambda _, y: _lu_solve_values(A_values, y),
        transpose_solve=lambda _, y: _lu_solve_values(A_values.T, y),
    )
