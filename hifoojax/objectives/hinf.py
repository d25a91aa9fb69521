"""H-infinity norm of a stable continuous-time system, under ``jit`` and ``vmap``.

Value (no derivative): a level-set iteration of the Boyd-Balakrishnan /
Bruinsma-Steinbuch kind.

1. A lower bound ``gamma_lb = max sigma_max(T(j w))`` over candidate
   frequencies: 0, infinity (``sigma_max(D)``), the moduli of the poles, a
   logarithmic grid spanning them and an optional warm start ``omega0``;
   the best one is polished by a shrinking local pattern search in ``log w``.
2. Level test at ``gamma = gamma_lb (1 + rtol)``: the purely imaginary
   eigenvalues ``j w_i`` of the Hamiltonian ``H(gamma)`` are the frequencies
   where some singular value of ``T(j w)`` equals ``gamma``.  ``sigma_max`` is
   evaluated at the midpoints of consecutive crossings; if no midpoint beats
   ``gamma`` the value is certified: ``gamma_lb <= ||T||_inf < gamma_lb (1 + rtol)``.
   Otherwise the best midpoint (polished) becomes the new lower bound.

The returned value is always an attained ``sigma_max(T(j w*))``, never an
extrapolation, so in exact arithmetic it can only err low, and only if a
crossing is missed.  In float64 that gain carries its own evaluation error,
which on very ill-conditioned loops can put it slightly above the true peak
(the closed loop of python-control's hinfsyn controller on COMPleib AC4,
``cond(A) = 4.4e11``: 1.8e-8 above the 40-digit value).
Eigenvalues are flagged as imaginary with a generous threshold
(:data:`IMAG_RTOL`): a spurious flag costs one evaluation, a missed one
would under-estimate the norm.

Frequency responses use a complex Schur form of ``A`` computed once per call
(LAPACK's real Schur form, its 2x2 blocks rotated to triangular), so each
frequency is one triangular solve, ``O(n^2)``.

Derivative: ``gamma = sigma_max(C (j w* I - A)^-1 B + D)`` with ``w*`` held
fixed (Danskin); a ``custom_jvp`` of ``sigma_max`` gives the tangent
``Re(u^H dT v)`` from the top singular pair.  At ``w* = inf`` only ``D``
enters.  Unstable or non-finite input gives ``+inf`` and a zero tangent.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .. import _lapack, _memory_maps
from .._compiled import Program

#: Default relative tolerance of the level-set certificate.
DEFAULT_RTOL = 1e-10
#: An eigenvalue ``l`` of the Hamiltonian counts as imaginary if ``|Re l| <= IMAG_RTOL * |l| + IMAG_ATOL * ||H||``.
#: A spurious flag only subdivides an interval (its midpoints stay inside the true intervals where the
#: gain exceeds the level), a missed crossing can lose the peak: 1e-6 missed one of ENNS's order-7 loop
#: (real part 9.4e-7 relative in NumPy, above 1e-6 in JAX: the norm certified 3e-4 low); 1e-3 missed both
#: crossings of a broad, flat peak of COMPleib HF2D10 with gains of 3e6 (a nearly double pair: real parts
#: 1.56e-4 at |l| = 0.16, i.e. 0.97e-3 relative; the norm certified 2e-4 low).
IMAG_RTOL = 1e-2
IMAG_ATOL = 1e-12
#: An eigenvalue just outside that band (``|Re l| <= NEAR_AXIS_RTOL * |l|``) is taken as a crossing too,
#: and the gain at its frequency ``Im l`` is tested as well (one evaluation each): two crossings close
#: together (a narrow bump just above the level) make a nearly double pair that the perturbation of an
#: ill-conditioned Hamiltonian moves off the axis as one eigenvalue pair, and no midpoint of the
#: crossings found falls in the bump.  An ENNS order-6 loop (``sigma_max(D)`` and ``sigma_max(T(0))``
#: 2.6e-10 and 6.7e-6 below the level, ``||H|| = 4.3e8`` after inversion): its bump at 2.0 rad/s,
#: 3.8e-4 above ``||D||``, was one pair with a relative real part of 1.13e-2, and ``||D||`` was
#: "certified" (bench/results/enns_order6_underestimate_*).
NEAR_AXIS_RTOL = 1e-1
#: Maximum number of level-set iterations (each one Hamiltonian eigenvalue problem).
MAX_LEVEL_ITERATIONS = 30
#: The level test's gain at the peak and the direct ``sigma_max(C (jwI - A)^-1 B + D)`` must agree to this
#: relative tolerance for the value to count as certified (see ``_hinf_info_traced``).
CONSISTENCY_RTOL = 1e-6
#: ``hinf_info(..., bound=b)`` stops before the level test only at a gain above ``b (1 + BOUND_MARGIN)``
#: (the gains that decide are computed in different bases and agree to about 1e-13 on sane loops).
BOUND_MARGIN = 1e-9
#: Systems with more states seed the level test with several polished local peaks (fewer Hamiltonian problems).
MANY_STATES = 16
_GRID_POINTS = 24
_CHUNK = 16
_SMALL_CHUNK = 4  # the level test's chunk up to MANY_STATES states: a few crossings (AC8: 25 us against 50 us)
_LARGE_CHUNK = 8  # ... and above (AC10's path: 7.8 -> 6.6 ms per evaluation against 16; BDT2's the same within noise)
_POLISH_ROUNDS = 7  # parabolic steps with h = 1e-2 ... 1e-8 (relative, in log w)
_POLISH_INSIDE = 1e-4  # an adaptive polish stops at a round whose three gains differ by at most this ...
_POLISH_DONE_GAIN = 1e-13  # ... and whose parabola's vertex adds at most this (both relative)
_PEAKS = 4  # for n > MANY_STATES, local maxima of the candidates polished before the first level test
_SMALL_PEAKS = 3  # for n <= MANY_STATES (in the modal basis)
_MODAL_PEAKS = 8  # for n > MANY_STATES in the modal basis (AC10's path: 1.187 -> 1.027 level tests per evaluation)
_POLISH_SHARE = 0.5  # ... those at least this share of the best one


class HinfInfo(NamedTuple):
    """Diagnostics of one norm evaluation (all JAX scalars).

    Attributes:
        gamma: the norm (``+inf`` if unstable or non-finite data).
        omega: the peak frequency in rad/s (``+inf`` for a peak at infinite frequency).
        stable: whether ``A`` was finite and Hurwitz.
        certified: whether the level test proved ``gamma`` to relative tolerance ``rtol``: its last
            Hamiltonian found no crossing above the level, and the level test's own gain at the
            peak agrees with the direct ``sigma_max(T(j omega))`` to ``max(CONSISTENCY_RTOL, rtol)`` (otherwise
            the realization is too ill-conditioned for its gains, so the proof only brackets the
            norm between the two; when the level test's gain is the higher one by more than
            ``rtol``, the crossings at the direct gain are searched again for a peak elsewhere
            between the two, and one found is returned uncertified; so is a peak that rose above
            the level in the direct evaluation only).
        iterations: Hamiltonian eigenvalue problems solved.
        bounded: whether the computation stopped early at the caller's ``bound`` (``gamma`` is then a
            lower bound of the norm above ``bound``; see :func:`hinf_info`).
    """

    gamma: jax.Array
    omega: jax.Array
    stable: jax.Array
    certified: jax.Array
    iterations: jax.Array
    bounded: jax.Array


# ---------------------------------------------------------------------------
# frequency responses
# ---------------------------------------------------------------------------


def _complex_schur(T, Z):
    """Complex Schur form ``(U, W)`` (``U`` upper triangular, ``W`` unitary, ``Z T Z^T = W U W^H``) from a real one.

    ``T`` is LAPACK's real quasi-triangular Schur factor: each standardized 2x2
    block (a complex pair) is triangularized by one complex Givens rotation
    built from its eigenvector, applied to the two rows, the two columns and
    ``Z``.  The blocks do not overlap, so the rotations form one block-diagonal
    unitary ``G`` and ``U = G T G^H``, ``W = Z G^H`` are formed at once, each
    row (column) combined with its block partner: ``O(n^2)`` elementwise work
    and no sequential loop.  The diagonal of ``U`` holds the eigenvalues.
    """
    n = T.shape[0]
    U = T.astype(jnp.complex128)
    W = Z.astype(jnp.complex128)
    if n < 2:
        return U, W
    # the block in rows and columns (k, k + 1), k = 0 .. n - 2, where the subdiagonal entry is nonzero
    a, d = jnp.diagonal(U)[:-1], jnp.diagonal(U)[1:]
    b, c = jnp.diagonal(U, 1), jnp.diagonal(U, -1)
    pair = c != 0
    half = 0.5 * (a - d)
    x1 = half + jnp.sqrt(half * half + b * c)  # lambda - d for an eigenvalue lambda; eigenvector (x1, c)
    r = jnp.sqrt(jnp.abs(x1) ** 2 + jnp.abs(c) ** 2)
    r = jnp.where(pair & (r > 0), r, 1.0)
    cs = jnp.where(pair, x1 / r, 1.0)
    sn = jnp.where(pair, c / r, 0.0)
    # G's rows: a block's top row k is (conj(cs), conj(sn)) on (k, k + 1), its bottom row (-sn, cs) on (k, k + 1)
    no = jnp.zeros(1, bool)
    top, bottom = jnp.concatenate([pair, no]), jnp.concatenate([no, pair])
    one = jnp.ones(1, U.dtype)
    cs_top, cs_bottom = jnp.concatenate([cs, one]), jnp.concatenate([one, cs])
    sn_top, sn_bottom = jnp.concatenate([sn, 0 * one]), jnp.concatenate([0 * one, sn])
    idx = jnp.arange(n)
    partner = jnp.where(top, idx + 1, jnp.where(bottom, idx - 1, idx))
    alpha = jnp.where(top, jnp.conj(cs_top), jnp.where(bottom, cs_bottom, 1.0))  # G[i, i]
    beta = jnp.where(top, jnp.conj(sn_top), jnp.where(bottom, -sn_bottom, 0.0))  # G[i, partner(i)]
    U = alpha[:, None] * U + beta[:, None] * U[partner, :]  # G U
    ca, cb = jnp.conj(alpha)[None, :], jnp.conj(beta)[None, :]
    U = U * ca + U[:, partner] * cb  # (G U) G^H
    W = W * ca + W[:, partner] * cb  # Z G^H
    below = bottom[:, None] & (idx[None, :] == idx[:, None] - 1)  # the blocks' subdiagonal entries
    return jnp.where(below, 0.0, U), W


class _Response(NamedTuple):
    """Precomputed data for ``T(j w) = C (j w I - A)^-1 B + D`` in a complex Schur basis of ``A``."""

    U: jax.Array  # upper triangular (complex) Schur factor of A
    B: jax.Array  # W^H B
    C: jax.Array  # C W
    D: jax.Array


def _prepare(A, B, C, D) -> _Response:
    """One real Schur decomposition of ``A`` (about the cost of its eigenvalues), made triangular.

    Every frequency response afterwards is one triangular solve, ``O(n^2 m)``
    (CM4's 240-state loop: 16 frequencies in 3.7 ms against 14.4 ms by
    Hessenberg elimination, whose row-by-row scan dominated the evaluation).
    """
    U, W = _complex_schur(*_lapack.schur(A))
    return _Response(U, jnp.conj(W.T) @ B.astype(jnp.complex128), C.astype(jnp.complex128) @ W, D)


_BALANCE_SWEEPS = 16


def _balance(A, B, C):
    """Diagonal similarity ``(D^-1 A D, D^-1 B, C D)`` with ``D`` a power of two per state.

    Simultaneous (Jacobi-style) sweeps scale state ``i`` by ``2^round(log2(sqrt(r_i / c_i)))``,
    with ``r_i`` and ``c_i`` the off-diagonal 1-norms of row and column ``i``, as
    LAPACK's ``gebal`` does one state at a time.  Powers of two make the
    transfer function exactly the same; badly scaled realizations (COMPleib's
    AC10, PAS, state-scaled resonances) otherwise lose digits in the
    Schur-basis frequency responses and the level test.
    """
    n = A.shape[0]
    off = 1.0 - jnp.eye(n)

    def sweep(carry):
        k, _, A, d, d1, d2 = carry  # d1, d2: the scalings one and two sweeps before
        absA = jnp.abs(A) * off
        c, r = jnp.sum(absA, axis=0), jnp.sum(absA, axis=1)
        ok = (c > 0) & (r > 0) & jnp.isfinite(c) & jnp.isfinite(r)
        e = jnp.round(0.5 * jnp.log2(jnp.where(ok, r, 1.0) / jnp.where(ok, c, 1.0)))
        e = jnp.clip(jnp.where(ok, e, 0.0), -64, 64)
        f = jnp.ldexp(jnp.ones_like(e), e.astype(jnp.int32))  # (XLA's exp2 is off by up to 4e-15 at most integers)
        return k + 1, jnp.any(e != 0), A * f[None, :] / f[:, None], d * f, d, d1

    def going(c):
        k, scaled, _, d, _, d2 = c
        # back at the scaling of two sweeps before: from there the sweeps alternate between two scalings
        cycle = (k >= 2) & jnp.all(d == d2)
        return (k < _BALANCE_SWEEPS) & scaled & ~cycle

    # A sweep that scales no state leaves A as it is, and so would every later one: stop there (the
    # same result as all _BALANCE_SWEEPS sweeps; AC8's order-0 loop stops after 7, BDT2's after 5).
    # HE1's and REA2's loops alternate between two scalings (period 2): stop at the first repeat and
    # take the one that sweep _BALANCE_SWEEPS would have reached.  A scaling by powers of two is exact,
    # so A is a function of d alone and the result is bitwise that of all the sweeps.  (CM4's never settles.)
    ones = jnp.ones(n, A.dtype)
    k, scaled, A_k, d_k, d_1, d_2 = jax.lax.while_loop(going, sweep, (0, jnp.asarray(True), A, ones, ones, ones))
    other = scaled & (k >= 2) & jnp.all(d_k == d_2) & ((_BALANCE_SWEEPS - k) % 2 == 1)
    d = jnp.where(other, d_1, d_k)
    A = jnp.where(other, A * (d[None, :] / d[:, None]), A_k)
    return A, B / d[:, None], C * d[None, :]


def _scaled_gram(T):
    """``(big (K,), G (K, k, k))`` for a stack ``T (K, p, m)``: ``big`` the largest modulus of each matrix (1 where
    it is 0 or not finite) and ``G`` the ``k x k`` Gram matrix (``k = min(p, m)``) of ``T / big``, scaled first so
    that the squares neither over- nor underflow; ``sigma_max(T) = big sqrt(lambda_max(G))``."""
    K, p, m = T.shape
    big = jnp.max(jnp.abs(T), axis=(1, 2))
    big = jnp.where((big > 0) & jnp.isfinite(big), big, 1.0)
    S = T / big[:, None, None]
    G = jnp.einsum("kij,kil->kjl", jnp.conj(S), S) if m <= p else jnp.einsum("kji,kli->kjl", S, jnp.conj(S))
    return big, G


def _largest_singular_values(T, approximate: bool = False):
    """``sigma_max`` of each matrix of a stack ``T`` ``(K, p, m)`` (complex), shape ``(K,)``.

    With ``k = min(p, m) <= 2`` in closed form from the ``k x k`` Gram matrix
    (its largest eigenvalue is perfectly conditioned, so nothing is lost by
    squaring), which needs no LAPACK call; otherwise one SVD per matrix.
    ``approximate`` (screening only): with ``k = 3`` the trigonometric closed form
    for the Gram matrix's largest eigenvalue, whose relative error grows to about
    ``sqrt(eps)`` where the two largest singular values coincide.
    """
    K, p, m = T.shape
    if min(p, m) == 0:
        return jnp.zeros(K)
    if approximate and min(p, m) == 3:
        return _largest_singular_values_3(T)
    if min(p, m) <= 2:
        big, G = _scaled_gram(T)
        if min(p, m) == 1:
            return big * jnp.sqrt(jnp.real(G[:, 0, 0]))
        a, d, b = jnp.real(G[:, 0, 0]), jnp.real(G[:, 1, 1]), G[:, 0, 1]
        half = 0.5 * (a - d)
        lam = 0.5 * (a + d) + jnp.sqrt(half * half + jnp.real(b * jnp.conj(b)))
        return big * jnp.sqrt(lam)
    return jax.vmap(_lapack.singular_values)(T)[:, 0]


def _largest_singular_values_3(T):
    """``sigma_max`` of a stack ``T (K, p, m)`` with ``min(p, m) = 3``: the largest eigenvalue of the
    ``3 x 3`` Gram matrix ``G`` by the trigonometric formula ``q + 2 r cos(acos(det((G - q I) / r) / 2) / 3)``
    (``q = tr G / 3``, ``r^2 = ||G - q I||_F^2 / 6``), elementwise over the stack."""
    big, G = _scaled_gram(T)
    a, b, c = (jnp.real(G[:, i, i]) for i in range(3))
    x, y, z = G[:, 0, 1], G[:, 0, 2], G[:, 1, 2]
    q = (a + b + c) / 3.0
    a, b, c = a - q, b - q, c - q
    off = jnp.real(x * jnp.conj(x)) + jnp.real(y * jnp.conj(y)) + jnp.real(z * jnp.conj(z))
    r = jnp.sqrt((a * a + b * b + c * c + 2.0 * off) / 6.0)
    det = a * b * c + 2.0 * jnp.real(x * z * jnp.conj(y)) - a * jnp.real(z * jnp.conj(z)) \
        - b * jnp.real(y * jnp.conj(y)) - c * jnp.real(x * jnp.conj(x))
    safe = jnp.where(r > 0, r, 1.0)
    half = jnp.clip(det / (2.0 * safe**3), -1.0, 1.0)
    lam = q + jnp.where(r > 0, 2.0 * r * jnp.cos(jnp.arccos(half) / 3.0), 0.0)
    return big * jnp.sqrt(jnp.maximum(lam, 0.0))


def _sigma_batch(resp: _Response, omegas):
    """``sigma_max(T(j w))`` for ``omegas`` ``(K,)`` (``inf`` allowed: gives ``sigma_max(D)``)."""
    infinite = jnp.isinf(omegas)
    w = jnp.where(infinite, 0.0, omegas)
    n = resp.U.shape[0]
    eye = jnp.eye(n, dtype=resp.U.dtype)
    # one triangular solve per frequency (jaxlib's batched trsm would run on XLA's pool, see _lapack)
    X = jax.vmap(lambda s: _lapack.upper_triangular_solve(s * eye - resp.U, resp.B))(1j * w)
    T = jnp.einsum("ij,kjl->kil", resp.C, X) + resp.D[None]
    T = jnp.where(infinite[:, None, None], resp.D[None].astype(T.dtype), T)
    sig = _largest_singular_values(T)
    return jnp.where(jnp.isfinite(sig), sig, -jnp.inf)


def _sigma_where(resp: _Response, omegas, valid, chunk: int = _CHUNK):
    """``sigma_max(T(j w))`` at the valid entries of ``omegas`` ``(K,)``, ``-inf`` elsewhere.

    Only the chunks of ``chunk`` frequencies that hold valid entries (gathered first) are evaluated.
    """
    K = omegas.shape[0]
    order = jnp.argsort(~valid)  # valid entries first (stable sort)
    count = jnp.sum(valid)
    pad = (-K) % chunk
    w = jnp.concatenate([omegas[order], jnp.zeros(pad)])
    nchunks = (K + pad) // chunk

    def body(c):
        i, sig = c
        part = _sigma_batch(resp, jax.lax.dynamic_slice(w, (i * chunk,), (chunk,)))
        return i + 1, jax.lax.dynamic_update_slice(sig, part, (i * chunk,))

    _, sig = jax.lax.while_loop(lambda c: (c[0] < nchunks) & (c[0] * chunk < count), body,
                                (0, jnp.full(K + pad, -jnp.inf)))
    sig = jnp.where(jnp.arange(K) < count, sig[:K], -jnp.inf)
    return jnp.zeros(K).at[order].set(sig)


def _modal_sigma(poles, Bm, Cm, D, omegas, approximate: bool = False):
    """``sigma_max`` of ``Cm diag(1 / (j w - poles)) Bm + D`` for ``omegas (K,)`` (``inf``: ``sigma_max(D)``).

    The response in the eigenvector basis (``Bm = V^-1 B``, ``Cm = C V``): ``O(n m p)``
    per frequency with no sequential solve, but only as accurate as ``V`` is
    well conditioned, so it only chooses frequencies (non-finite values count as
    ``-inf``); the values that matter are evaluated again exactly.
    """
    infinite = jnp.isinf(omegas)
    w = jnp.where(infinite, 0.0, omegas)
    r = 1.0 / (1j * w[:, None] - poles[None, :])  # (K, n)
    r = jnp.where(infinite[:, None], 0.0, r)
    T = jnp.einsum("pn,kn,nm->kpm", Cm, r, Bm) + D[None]
    sig = _largest_singular_values(T, approximate)
    return jnp.where(jnp.isfinite(sig), sig, -jnp.inf)


def _triangular_eigenvectors(U):
    """Right eigenvectors ``X (n, n)`` of an upper triangular ``U`` (complex): unit upper triangular, with
    ``U X = X diag(U)``.

    Back substitution for all eigenvectors at once, from the bottom row up:
    ``X_ik = -sum_{j > i} U_ij X_jk / (U_ii - U_kk)`` for ``i < k``, in blocks of
    rows (the rows below a block enter through one matrix product; its own rows
    are a loop), so about ``n^3 / 3`` multiplications.  A pivot smaller than
    ``eps max(|U_kk|, 1e-3 max_j |U_jj|)`` is replaced by that bound (as
    LAPACK's ``trevc``): a repeated eigenvalue gives large entries rather than
    ``inf``, and callers check what they compute with ``X``.
    """
    n = U.shape[0]
    d = jnp.diagonal(U)
    floor = 1e-3 * jnp.max(jnp.abs(d))
    eps = jnp.finfo(jnp.float64).eps
    size = max(32, -(-n // 8))  # at most 8 blocks (each its own shapes to compile)
    below = jnp.zeros((0, 0), U.dtype)  # X[i1:, i1:], the rows already done (their columns k >= i1)
    for i1 in range(n, 0, -size):
        i0 = max(0, i1 - size)
        b, cols = i1 - i0, n - i0
        dk = d[i0:]
        # the rows below the block: X[i1:, i0:] is zero in its first b columns (k < i1 <= j)
        rhs = U[i0:i1, i1:] @ jnp.concatenate([jnp.zeros((n - i1, b), U.dtype), below], axis=1)
        strict = jnp.triu(U[i0:i1, i0:i1], 1)
        k = jnp.arange(cols)

        def row(t, Xb, rhs=rhs, strict=strict, dk=dk, i0=i0, b=b, k=k):
            r = b - 1 - t  # the block's row, i = i0 + r
            pivot = U[i0 + r, i0 + r] - dk
            small = eps * jnp.maximum(jnp.abs(dk), floor)
            pivot = jnp.where(jnp.abs(pivot) < small, small, pivot)
            later = k > r
            x = jnp.where(later, -(rhs[r] + strict[r] @ Xb) / jnp.where(later, pivot, 1.0), (k == r).astype(U.dtype))
            return Xb.at[r].set(x)

        Xb = jax.lax.fori_loop(0, b, row, jnp.zeros((b, cols), U.dtype))
        below = jnp.concatenate([Xb, jnp.concatenate([jnp.zeros((n - i1, b), U.dtype), below], axis=1)], axis=0)
    return below


class _Modal(NamedTuple):
    """``T(j w) = Cm diag(1 / (j w - poles)) Bm + D`` from the Schur form of a :class:`_Response`."""

    poles: jax.Array  # (n,) the diagonal of the Schur factor
    B: jax.Array  # (n, m) X^-1 W^H B
    C: jax.Array  # (p, n) C W X
    D: jax.Array


def _modal_from_schur(resp: _Response) -> _Modal:
    """The eigenvector basis ``W X`` of a Schur-basis response: :func:`_triangular_eigenvectors` (about
    ``n^3 / 3`` complex multiplications; 2.9 ms at n = 240) and one triangular solve."""
    X = _triangular_eigenvectors(resp.U)
    return _Modal(jnp.diagonal(resp.U), _lapack.upper_triangular_solve(X, resp.B), resp.C @ X, resp.D)


#: The modal screening of a large system is used only where its gains at the frequencies it picks agree
#: with the exact ones to this share of the largest (measured 1e-15 ... 2e-14 on AC10, BDT2, HF1, CM4 loops).
_MODAL_TRUST = 1e-8
#: The exact polish of the peak the modal screening found starts with this step (in ``log w``).
_MODAL_POLISH_STEP = 1e-4


def _modal_seed_peak(resp: _Response, modal: _Modal, omegas, valid, steps):
    """``(trusted, gamma, omega)``: the best exact gain among the modally screened and polished peaks.

    The candidates ``(omegas, valid, steps)`` (:func:`_screening_candidates`) are screened, their
    ``_MODAL_PEAKS`` highest local maxima polished (vmapped) and the best one scanned
    (:func:`_scan_peak`, as :func:`_local_scan`), all in the modal basis: ``O(n m p)`` per frequency and
    no sequential solve.  Their exact gains come from the Schur basis; ``trusted``
    is False when modal and exact gains differ by more than ``_MODAL_TRUST`` of
    the largest (an ill-conditioned eigenvector basis), and then the caller screens
    in the Schur basis instead.  (The exact screening made 200-400 triangular solves
    per evaluation: a value and gradient along a hifoo path took 10.1 ms against 7.6 ms
    now on AC10's loops, 18.5 against 16.3 ms on BDT2's; CM4's 194 against 155 ms.)
    """
    sigma = lambda w: _modal_sigma(modal.poles, modal.B, modal.C, modal.D, w, approximate=True)  # noqa: E731
    sig = _repeat_duplicates(jnp.where(valid, sigma(jnp.where(valid, omegas, 0.0)), -jnp.inf), valid)
    vals, idx = _highest_local_maxima(sig, _MODAL_PEAKS)
    worth = jnp.isfinite(vals) & (vals >= _POLISH_SHARE * vals[0])
    seeds = jnp.where(worth, omegas[idx], jnp.nan)
    polish = lambda g, w0, h0: _polish_with(sigma, g, w0, h0, adaptive=True)  # noqa: E731
    g_pol, w_pol = jax.vmap(polish)(vals, seeds, steps[idx])
    w_pol = jnp.where(jnp.isnan(w_pol), omegas[idx[0]], w_pol)
    g_pol = jnp.where(worth, g_pol, -jnp.inf)
    best = w_pol[jnp.argmax(g_pol)]
    # the local scan around the best peak (a cluster of resonances: several peaks within 1e-3)
    on = jnp.isfinite(best) & (best > 0)
    _, w_scan = _scan_peak(sigma, jnp.where(on, best, 1.0))
    w_scan = jnp.where(on, w_scan, best)
    picks = jnp.concatenate([omegas[idx[0]][None], w_pol, w_scan[None]])
    exact = _sigma_batch(resp, picks)
    top = jnp.max(exact)
    agree = jnp.abs(_modal_sigma(modal.poles, modal.B, modal.C, modal.D, picks) - exact) <= _MODAL_TRUST * jnp.abs(top)
    trusted = jnp.all(agree) & jnp.isfinite(top) & jnp.all(jnp.isfinite(modal.B)) & jnp.all(jnp.isfinite(modal.C))
    k = jnp.argmax(exact)
    return trusted, exact[k], picks[k]


def _half_grid_step(grid):
    """Half the spacing of the log grid ``grid``, in ``log w``: the first polishing step at a grid point."""
    return 0.5 * jnp.log(grid[-1] / grid[0]) / (grid.shape[0] - 1)


def _screening_candidates(poles, omega0, grid):
    """Frequencies whose ``sigma_max`` seeds the level test of a large system: ``(omegas, valid, steps)``.

    0, infinity, ``omega0``, the log grid, and the imaginary parts and moduli
    of the complex poles.  A real pole adds only a broad feature, which the
    grid sees; a lightly damped pair adds a narrow peak near its imaginary
    part.  Entries within 1e-6 (relative) of a smaller one are marked invalid,
    and those are not evaluated: on COMPleib HF2D9_M256 (256 poles, 36 of them
    complex, 18 distinct pairs) this leaves 60 of 539 candidates.  The
    candidates only seed the iteration: the level test finds and certifies
    the global peak from any start.

    ``steps`` is the first polishing step (in ``log w``) of a peak found at each
    candidate: half the grid spacing at a grid point (a broad peak lies within
    a factor 2 or so of it; with 1e-2 the polish moves at most about 1 %, and
    the peak was left to a second level test: on BDT2's loops 1.63 Hamiltonian
    eigenvalue problems per evaluation of a BFGS run, against 1.29), 1e-2
    elsewhere (a resonance is narrow: a wide first step would leave it).
    """
    complex_pole = poles.imag != 0
    nan = jnp.full(poles.shape, jnp.nan)
    extra = jnp.concatenate([jnp.where(complex_pole, jnp.abs(poles.imag), nan),
                             jnp.where(complex_pole, jnp.abs(poles), nan)])
    w = jnp.concatenate([jnp.array([0.0, jnp.inf]), omega0[None], grid, extra])
    grid_step = _half_grid_step(grid)
    steps = jnp.concatenate([jnp.full(3, 1e-2), jnp.full(grid.shape, grid_step), jnp.full(extra.shape, 1e-2)])
    order = jnp.argsort(w)  # NaN sorts last
    w, steps = w[order], steps[order]
    dup = jnp.concatenate([jnp.zeros(1, bool), w[1:] <= w[:-1] * (1.0 + 1e-6)])
    return w, ~dup & ~jnp.isnan(w), steps


def _small_screening_steps(poles, mags, grid):
    """First polishing steps (in ``log w``) of the small-system candidates ``[0, inf, omega0, |Im p|, |p|,
    grid]``: 1e-2 at the first three, the damping ratio ``|Re p| / |p|`` at a pole's two (clipped to
    1e-2 ... half the grid spacing) and half the grid spacing at a grid point.

    A peak lies up to half a grid spacing from the nearest grid point, and about a
    damping ratio from its pole's frequencies.  (The fixed schedule from 1e-2 moved
    at most about 1.1 %: 27 % of the evaluations at random stabilizing AC8 gains,
    15 % on REA2, left the screened peak 0.2-1.6 % short of the true one, and a
    second level test had to find it.)
    """
    half_grid = _half_grid_step(grid)
    pole_steps = jnp.clip(jnp.abs(poles.real) / jnp.maximum(mags, 1e-300), 1e-2, jnp.maximum(half_grid, 1e-2))
    return jnp.concatenate([jnp.full(3, 1e-2), pole_steps, pole_steps, jnp.full(grid.shape, half_grid)])


def _repeat_duplicates(sig, valid):
    """``sig`` with each invalid entry (a duplicate frequency of sorted candidates) replaced by the last valid
    one before it, so that a repeated frequency is one plateau for :func:`_highest_local_maxima`."""
    rep = jax.lax.cummax(jnp.where(valid, jnp.arange(sig.shape[0]), 0))
    return jnp.where(valid, sig, sig[rep])


def _highest_local_maxima(sig, count: int):
    """``(values, indices)`` of the ``count`` highest local maxima of ``sig`` ``(K,)`` (gains at sorted
    frequencies), descending; ``-inf`` values where there are fewer.  A plateau of equal entries (a
    repeated frequency) counts once, at its first entry."""
    left = jnp.concatenate([jnp.array([-jnp.inf]), sig[:-1]])
    right = jnp.concatenate([sig[1:], jnp.array([-jnp.inf])])
    peak = (sig > left) & (sig >= right) & jnp.isfinite(sig)
    return jax.lax.top_k(jnp.where(peak, sig, -jnp.inf), count)


def _polished_local_peaks(resp: _Response, omegas, valid, steps, count: int = _PEAKS):
    """Best ``(sigma, omega)`` after polishing the ``count`` highest local maxima of sigma over the valid
    entries of the sorted ``omegas`` (each polish from its entry's first step in ``steps``).

    At an H-infinity optimum several peaks are (nearly) equal; seeding the
    level test with all of them usually saves one Hamiltonian eigenvalue
    problem, which dominates the cost for large ``n``.
    """
    sig = _repeat_duplicates(_sigma_where(resp, omegas, valid), valid)
    vals, idx = _highest_local_maxima(sig, count)
    w_peaks = omegas[idx]
    # Polish one peak after the other, and only those that can matter: at a finite positive frequency
    # and at least _POLISH_SHARE of the best (a polish is 22 evaluations: 4.4 s on a 484-state loop with
    # 484 inputs, whose peak at omega = 0 needs none).
    worth = jnp.isfinite(vals) & (vals >= _POLISH_SHARE * vals[0]) & jnp.isfinite(w_peaks) & (w_peaks > 0)

    def one(args):
        g0, w0, h0, go = args
        return jax.lax.cond(go, lambda: _polish(resp, g0, w0, h0), lambda: (g0, w0))

    g, om = jax.lax.map(one, (vals, w_peaks, steps[idx], worth))
    j = jnp.argmax(g)
    return g[j], om[j]


def _small_polished_peaks(modal, cands, sig, steps, count: int = _SMALL_PEAKS):
    """Frequencies ``(count,)`` of the ``count`` highest local maxima of the screened gains ``sig`` (over the
    candidates ``cands`` sorted by frequency), each polished adaptively from its first step in ``steps``
    (in the modal response ``modal``); NaN where there are fewer peaks.

    At an H-infinity optimum several peaks are nearly equal (AC8: the gains at 0, 0.746 and 11.7 rad/s
    within 1e-6): polishing only the best screened candidate (often at ``omega = 0``, which has nothing
    to polish) left the highest peak to a second level test in 42 % of the evaluations of a hifoo run.
    The polishes run as one vmapped loop: a small system's cost is the number of operations executed.
    """
    order = jnp.argsort(cands)  # (infinity last)
    w, s, h = cands[order], sig[order], steps[order]
    vals, idx = _highest_local_maxima(s, count)  # (0 and omega0 = 0 are one plateau)
    seeds = jnp.where(jnp.isfinite(vals), w[idx], jnp.nan)  # NaN: not polished (as 0 and infinity)
    polish = lambda g, w0, h0: _polish_with(modal, g, w0, h0, adaptive=True)[1]  # noqa: E731
    return jax.vmap(polish)(vals, seeds, h[idx])


_SCAN_POINTS = 16
_SCAN_HALF_WIDTH = 0.05  # in log w: +-5 %


def _scan_peak(sigma, omega):
    """``(gain, frequency)``: the best of ``_SCAN_POINTS`` frequencies within ``_SCAN_HALF_WIDTH`` (in ``log w``)
    of ``omega > 0``, polished adaptively, for a response ``sigma`` (frequencies ``(K,)`` -> gains ``(K,)``)."""
    pts = omega * jnp.exp(jnp.linspace(-_SCAN_HALF_WIDTH, _SCAN_HALF_WIDTH, _SCAN_POINTS))
    sig = sigma(pts)
    j = jnp.argmax(sig)
    return _polish_with(sigma, sig[j], pts[j], _SCAN_HALF_WIDTH / (_SCAN_POINTS - 1), adaptive=True)


def _local_scan(resp: _Response, gamma, omega):
    """``(gamma, omega)`` or, if higher, the polished best of ``_SCAN_POINTS`` frequencies within
    ``_SCAN_HALF_WIDTH`` (in ``log w``) of a finite positive ``omega``.

    A cluster of resonances (CM4's loops near 95 rad/s) has several local peaks
    within a few tenths of a percent: the polish from a pole's frequency climbs
    one of them, and the level test needed a second Hamiltonian eigenvalue
    problem (a 480 x 480 one) for the others in half the evaluations.  The scan
    costs about two polishes (BDT2: about 4 ms of a 28 ms evaluation, about
    what the second level tests it removes cost there).
    """
    def scan(args):
        gamma, omega = args
        g2, w2 = _scan_peak(lambda w: _sigma_batch(resp, w), omega)
        better = g2 > gamma
        return jnp.where(better, g2, gamma), jnp.where(better, w2, omega)

    # (a cond: skipped at a peak at 0 or infinity; the level set of a large system is not vmapped)
    return jax.lax.cond(jnp.isfinite(omega) & (omega > 0), scan, lambda a: a, (gamma, omega))


def _polish(resp: _Response, gamma, omega, h0=1e-2):
    """:func:`_polish_with` (adaptive, as every polish of the level set) the exact (Schur-basis) frequency
    response."""
    return _polish_with(lambda w: _sigma_batch(resp, w), gamma, omega, h0, adaptive=True)


def _polish_with(sigma, gamma, omega, h0=1e-2, adaptive=False):
    """Parabolic refinement of a finite positive peak ``omega`` in ``log w``; never lowers ``gamma``.

    Each round evaluates ``sigma_max`` at ``c e^-h, c, c e^h`` in one batch
    around a centre ``c`` (initially ``omega``), keeps the best point seen and
    moves the centre to the vertex of the parabola through the three values
    (clamped to ``|step| <= h``), or to the best of the three when the parabola
    is not concave; ``h`` shrinks geometrically from ``h0``
    (default 1e-2; the level test passes a quarter of the width of the
    crossing interval, whose midpoint can be far from its peak) to 1e-8.  An accurate
    peak frequency matters for the gradient (Danskin: the tangent is exact only
    at the maximizer) and saves Hamiltonian eigenvalue problems.

    ``adaptive`` (every polish of the level set; the fixed schedule is kept for
    comparison.  Along a real BDT2 hifoo path it lowered the level tests per
    evaluation from 1.20 to 1.03, AC10's from 1.37 to 1.19):

    * a round whose vertex lies beyond ``h`` moves by up to ``2 h`` and keeps ``h``
      for the next round.  From 1e-2 on AC8's loops the first round's vertex often
      pointed the wrong way and the second was clamped: the polish ended 0.3-1.5 %
      short of the peak in a quarter of the evaluations, and a second level test
      had to find it;
    * the rounds stop once the three gains differ by at most ``_POLISH_INSIDE``
      (relative: the points lie well inside the peak, where the parabola models it)
      and the parabola's vertex would add at most ``_POLISH_DONE_GAIN``.  The level
      test polishes the screened peak itself in almost every evaluation (its
      near-crossings at ``gamma (1 + rtol)``), and stops after a round or two
      instead of 7.
    """
    active = jnp.isfinite(omega) & (omega > 0)
    offsets = jnp.array([-1.0, 0.0, 1.0])

    h0 = jnp.clip(h0, 1e-6, 0.5)
    ratio = (1e-8 / h0) ** (1.0 / (_POLISH_ROUNDS - 1))

    def round_(h, c):
        g, w, centre = c
        pts = centre * jnp.exp(h * offsets)
        sig = sigma(pts)
        curv = sig[0] - 2 * sig[1] + sig[2]
        step = jnp.where(curv < 0, 0.5 * h * (sig[0] - sig[2]) / jnp.where(curv < 0, curv, -1.0), 0.0)
        j = jnp.argmax(sig)
        better = active & (sig[j] > g)
        # a convex parabola has no vertex to go to: move to the best of the three instead (from a midpoint far
        # from a wide flat bump the first round's left point was 0.12 rad/s from its peak, the centre stayed)
        reach = 2.0 * h if adaptive else h
        centre = jnp.where(curv < 0, centre * jnp.exp(jnp.clip(step, -reach, reach)), pts[j])
        return (jnp.where(better, sig[j], g), jnp.where(better, pts[j], w), centre), curv, step, sig

    centre0 = jnp.where(active, omega, 1.0)
    if adaptive:
        def cond(c):
            r, _, done, _ = c
            return (r < _POLISH_ROUNDS) & ~done

        def body(c):
            r, h, _, state = c
            state, curv, step, sig = round_(h, state)
            far = (curv < 0) & (jnp.abs(step) > h)
            # Done when the three points lie well inside the peak (gains within _POLISH_INSIDE of each other:
            # the parabola models it there) and its vertex would add at most _POLISH_DONE_GAIN (relative).
            # A narrow resonance (an ENNS loop: gain 1e4, width ~1e-4 in log w) so goes on to a small h.
            top = jnp.maximum(sig[1], 1e-300)
            concave = curv < 0
            gain = jnp.where(concave, (sig[2] - sig[0]) ** 2 / (8.0 * jnp.where(concave, -curv, 1.0)), jnp.inf)
            done = ~active | (concave & (-curv <= _POLISH_INSIDE * top) & (gain <= _POLISH_DONE_GAIN * top))
            return r + 1, jnp.where(far, h, jnp.maximum(h * ratio, 1e-8)), done, state

        _, _, _, (g, w, centre) = jax.lax.while_loop(
            cond, body, (jnp.array(0), h0, jnp.asarray(False), (gamma, omega, centre0)))
    else:
        def body(r, c):
            return round_(h0 * ratio**r, c)[0]

        g, w, centre = jax.lax.fori_loop(0, _POLISH_ROUNDS, body, (gamma, omega, centre0))
    gv = sigma(centre[None])[0]
    better = active & (gv > g)
    return jnp.where(better, gv, g), jnp.where(better, centre, w)


# ---------------------------------------------------------------------------
# level-set iteration
# ---------------------------------------------------------------------------


def _hamiltonian(A, B, C, D, gamma):
    """The ``(2n, 2n)`` Hamiltonian whose imaginary eigenvalues are where ``gamma`` is a singular value."""
    m, p = B.shape[1], C.shape[0]
    R = D.T @ D - gamma**2 * jnp.eye(m)
    S = D @ D.T - gamma**2 * jnp.eye(p)
    RiDtC = _lapack.solve(R, D.T @ C)
    RiBt = _lapack.solve(R, B.T)
    SiC = _lapack.solve(S, C)
    top = jnp.concatenate([A - B @ RiDtC, -gamma * B @ RiBt], axis=1)
    bot = jnp.concatenate([gamma * C.T @ SiC, -A.T + C.T @ D @ RiBt], axis=1)
    return jnp.concatenate([top, bot], axis=0)


def _crossing_frequencies(A, B, C, D, gamma):
    """``(crossings, near, spread)``, each ``(2n,)``: the imaginary parts ``>= 0`` of the Hamiltonian's
    (numerically) imaginary eigenvalues, and those of the eigenvalues just outside that band
    (:data:`NEAR_AXIS_RTOL`), ``inf`` elsewhere; ``spread`` is ``|Re l| / |l|`` of both kinds (``0``
    elsewhere), how far rounding may have moved them."""
    Hm = _hamiltonian(A, B, C, D, gamma)
    lam = _lapack.eigvals(Hm)
    scale = jnp.max(jnp.sum(jnp.abs(Hm), axis=0))
    upper = (lam.imag >= 0) & jnp.all(jnp.isfinite(lam))
    on = (jnp.abs(lam.real) <= IMAG_RTOL * jnp.abs(lam) + IMAG_ATOL * scale) & upper
    near = (jnp.abs(lam.real) <= NEAR_AXIS_RTOL * jnp.abs(lam)) & upper & ~on
    spread = jnp.where(on | near, jnp.abs(lam.real) / jnp.where(jnp.abs(lam) > 0, jnp.abs(lam), 1.0), 0.0)
    return jnp.where(on, lam.imag, jnp.inf), jnp.where(near, lam.imag, jnp.inf), spread


class _Inverted(NamedTuple):
    """The system ``T(alpha / s)`` and the gains at infinity and at DC (fixed for a level-set run).

    ``T(alpha / s) = D_hat + C_hat (s I - A_hat)^-1 B_hat`` with ``A_hat = alpha A^-1``,
    ``B_hat = A^-1 B``, ``C_hat = -alpha C A^-1``, ``D_hat = T(0) = D - C A^-1 B``
    (stable when ``A`` is); a crossing ``omega_hat`` of it is ``omega = alpha / omega_hat``.
    Its Hamiltonian inverts ``D_hat^T D_hat - gamma^2 I`` instead of
    ``D^T D - gamma^2 I``: well conditioned when the level is close to
    ``sigma_max(D)`` but not to ``sigma_max(T(0))``.
    """

    alpha: jax.Array
    A: jax.Array
    B: jax.Array
    C: jax.Array
    D: jax.Array
    gain_inf: jax.Array  # sigma_max(D)
    gain_dc: jax.Array  # sigma_max(T(0))


def _inverted(A, B, C, D) -> _Inverted:
    n = A.shape[0]
    Ai = _lapack.solve(jax.lax.stop_gradient(A), jnp.eye(n))
    alpha = jnp.sqrt(jnp.max(jnp.sum(jnp.abs(A), axis=0)) / jnp.max(jnp.sum(jnp.abs(Ai), axis=0)))
    T0 = D - C @ Ai @ B
    sD, s0 = (_largest_singular_values(M[None].astype(jnp.complex128))[0] for M in (D, T0))
    return _Inverted(alpha, alpha * Ai, Ai @ B, -alpha * C @ Ai, T0, sD, s0)


#: The level test switches to the inverted system when ``gamma^2 - sigma_max(D)^2`` is below this share of
#: ``gamma^2`` and ``sigma_max(T(0))`` is farther from the level than ``sigma_max(D)``.
_INVERT_GAP = 1e-2

#: Relative gap ``(gamma^2 - g^2) / gamma^2`` below which a level counts as touching the gain ``g`` at an end
#: (infinity or DC); when it touches both, the level test first tests ``gamma (1 + _FLAT_GAP)``.
_FLAT_GAP = 1e-6


def _end_gaps(gamma, inv: _Inverted):
    """``(gamma^2 - sigma_max(D)^2, gamma^2 - sigma_max(T(0))^2, gamma^2)``: how far a level is above the gains
    at infinity and at DC."""
    g2 = gamma * gamma
    return g2 - inv.gain_inf**2, g2 - inv.gain_dc**2, g2


def _crossing_midpoints(A, B, C, D, gamma, inv: _Inverted):
    """``(mids, valid, width, spread)`` to test at level ``gamma``: midpoints of consecutive imaginary-axis
    crossings (and 0), the frequencies of near-axis eigenvalues and of off-axis crossings (the last
    ``2n`` entries, centres for :func:`_probes`), and a first polishing step in ``log w`` for each (a
    quarter of an interval's width); ``spread (2n,)``, see :func:`_crossing_frequencies`.

    When ``gamma`` is within ``_INVERT_GAP`` of ``sigma_max(D)`` (an optimizer
    flattens the response towards its value at infinity), the Hamiltonian's
    ``(D^T D - gamma^2 I)^-1`` is huge and its eigenvalues lose the imaginary
    axis (an ENNS loop at order 6: ``||H|| = 6e10``, no crossing found, the
    norm 2e-5 low); then the crossings come from the inverted system ``inv``
    (computed once per run), unless ``sigma_max(T(0))`` is as close to the level.
    The system is selected before the one Hamiltonian eigenvalue problem, not
    after two: under ``vmap`` a ``cond`` on a batched flag runs both branches
    (that doubled the cost of a gradient-sampling batch).
    """
    gap_inf, gap_zero, g2 = _end_gaps(gamma, inv)
    invert = (gap_inf < _INVERT_GAP * g2) & (gap_zero > gap_inf)
    pick = lambda hat, M: jnp.where(invert, hat, M)  # noqa: E731
    w_sel, near_sel, spread = _crossing_frequencies(pick(inv.A, A), pick(inv.B, B), pick(inv.C, C), pick(inv.D, D),
                                                    gamma)

    def back(ws):  # frequencies of the selected system -> of the system itself
        ws_back = jnp.where(jnp.isfinite(ws) & (ws > 0), inv.alpha / jnp.where(ws > 0, ws, 1.0), jnp.inf)
        return jnp.where(invert, ws_back, ws)

    # The near-axis eigenvalues count as crossings too (a spurious one only subdivides an interval): the two
    # crossings of a narrow bump can both leave the band (an ENNS order-7 loop: a bump between 0.597 and
    # 0.643 rad/s seen as eigenvalues at 0.58 and 0.66, 1e-2 off the axis), and only their midpoint is in it.
    near = back(near_sel)
    w = jnp.sort(jnp.concatenate([back(w_sel), near]))
    w = jnp.concatenate([jnp.zeros(1), w])
    mids = 0.5 * (w[:-1] + w[1:])
    valid = jnp.isfinite(mids)
    # a quarter of each interval's width in log w (the first one, from 0, is wide)
    width = jnp.where(valid & (w[:-1] > 0), 0.25 * jnp.log(w[1:] / jnp.where(w[:-1] > 0, w[:-1], 1.0)), 0.5)
    # ... and the frequencies of the near-axis eigenvalues themselves (a narrow bump's two crossings merged
    # into one pair), with a small first polishing step
    near_valid = jnp.isfinite(near)
    # ... and the frequencies of the crossings that rounding moved off the axis by a relative `spread`, as
    # centres for probes (see _probes), only when the selected Hamiltonian is ill-conditioned: the level is
    # near the feedthrough gain of the system it comes from (sigma_max(D), or T(0) for the inverted one).
    # (A level near the other end's gain leaves it well conditioned: AC8's optimum has its DC gain level
    # with two peaks, and probing their accurate near-tangencies cost 39 of a hifoo run's 55 gains per
    # evaluation.)  Relative spreads, so that the inverted system's frequencies map back with them.
    ill = jnp.where(invert, gap_zero, gap_inf) < _INVERT_GAP * g2
    both = jnp.where(jnp.isfinite(w_sel), back(w_sel), near)  # (an eigenvalue is "on" or "near", not both)
    centre_ok = ill & jnp.isfinite(both) & (both > 0) & (spread > _PROBE_MIN_SPREAD)
    centres = jnp.where(centre_ok, both, 0.0)
    near_only = near_valid & ~centre_ok  # (the other near-axis frequencies are centres)
    centre_width = jnp.where(jnp.isfinite(w_sel), 0.25 * spread, 0.05)
    return (jnp.concatenate([mids, jnp.where(near_only, near, 0.0), centres]),
            jnp.concatenate([valid, near_only, centre_ok]),
            jnp.concatenate([width, jnp.full(near.shape, 0.05), centre_width]), spread)


def _probes(omegas, valid, sig, spread):
    """Probe frequencies ``(K * len(_PROBE_OFFSETS),)``, their validity and polishing widths around the
    :data:`_PROBE_CENTRES` off-axis crossings (the last ``len(spread)`` entries of :func:`_crossing_midpoints`'s
    candidates ``omegas``, with gains ``sig``) whose own gains are largest: ``w exp(t s)`` for the offsets
    ``t`` and the crossing's relative spread ``s``.

    The two crossings of a flat bump can merge into one eigenvalue pair whose imaginary part lies outside
    the bump (an all-pass plus a resonance 1e-7 high, ``||H|| = 3e11``: the crossings at 82.9 and 83.43
    rad/s came out as 83.44 +- 0.98 rad/s, and the norm was 4e-9 low, "certified").  Only a few centres:
    a loop with many lightly damped modes has many (CM4: 540 ms against 160 ms per evaluation with all).
    """
    k = spread.shape[0]
    c_w, c_ok, c_sig = omegas[-k:], valid[-k:], sig[-k:]
    count = min(_PROBE_CENTRES, k)
    _, idx = jax.lax.top_k(jnp.where(c_ok, c_sig, -jnp.inf), count)
    ok = c_ok[idx]
    offsets = jnp.asarray(_PROBE_OFFSETS)
    w = (jnp.where(ok, c_w[idx], 1.0)[:, None] * jnp.exp(spread[idx][:, None] * offsets[None, :])).ravel()
    return (jnp.where(jnp.repeat(ok, offsets.shape[0]), w, 0.0), jnp.repeat(ok, offsets.shape[0]),
            jnp.repeat(0.25 * spread[idx], offsets.shape[0]))


def _probe_count(k: int) -> int:
    """Number of probes :func:`_probes` returns for ``k`` centres."""
    return min(_PROBE_CENTRES, k) * len(_PROBE_OFFSETS)


#: Raised levels ``gamma (1 + r)`` that the level test tries in turn on a response flat at both ends (see
#: :func:`_level_set`); the last one is the resolution of the test there.
_FLAT_LADDER = (1e-3, 1e-4, 1e-5, 1e-6)

#: Relative resolution of the level test on flat responses (see :func:`hinfnorm`): a documented bound,
#: not a tolerance of the algorithm.
FLAT_RESOLUTION = 1e-6

#: The level test polishes its best candidate when that is above ``level (1 - _POLISH_BELOW)``.
_POLISH_BELOW = 1e-4

#: ... and the best midpoints of this many crossing intervals away from the current peak, when as close.
_OTHER_BUMPS = 2
_OWN_PEAK = 1e-3  # (relative, in log w)

#: Probes at ``w exp(t s)`` around the :data:`_PROBE_CENTRES` best off-axis crossings ``w`` of relative spread
#: ``s`` (see :func:`_probes`), for spreads above :data:`_PROBE_MIN_SPREAD`.
_PROBE_CENTRES = 4
_PROBE_OFFSETS = (-2.0, -1.5, -1.0, -0.75, -0.5, -0.25, -0.125, 0.125, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0)
_PROBE_MIN_SPREAD = 1e-6


def _level_set(A, B, C, D, omega0, rtol, bound=None):
    """Certified peak of a stable system; returns ``(gamma, omega, certified, iterations, abscissa, early)``.

    ``abscissa`` is ``max Re`` of the eigenvalues of ``A`` (computed here for the
    candidate frequencies; the caller's stability test reuses it).  With a
    ``bound`` (``n > MANY_STATES`` only; smaller systems ignore it) the level
    test is skipped when the seed peak's gain, in the Schur basis and directly,
    already exceeds ``bound (1 + BOUND_MARGIN)``: ``early`` is then True, the
    gain is a lower bound of the norm above ``bound``, and nothing is certified.
    """
    resp = _prepare(A, B, C, D)
    small = A.shape[0] <= MANY_STATES
    # The poles (stability, screening): LAPACK's geev for small systems (with eigenvectors), the Schur
    # diagonal for larger ones unless it puts a pole near the axis (_poles_from_schur).
    if small:  # eigenvectors too: the screening runs in the modal basis
        poles, V = _lapack.eig(A)
    else:
        poles = _poles_from_schur(A, resp.U)
    mags = jnp.abs(poles)
    lo = jnp.maximum(jnp.min(mags), 1e-8) / 10.0
    hi = jnp.maximum(jnp.max(mags), lo * 100.0) * 10.0
    grid = jnp.exp(jnp.linspace(jnp.log(lo), jnp.log(hi), _GRID_POINTS))
    w0 = jnp.where(jnp.isfinite(omega0) & (omega0 >= 0), omega0, 0.0)
    if A.shape[0] > MANY_STATES:  # Hamiltonian eigenvalue problems are expensive: seed well
        cands = _screening_candidates(poles, w0, grid)
        trusted, g_m, w_m = _modal_seed_peak(resp, _modal_from_schur(resp), *cands)
        gamma, omega = jax.lax.cond(
            trusted, lambda: _polish(resp, g_m, w_m, _MODAL_POLISH_STEP),
            lambda: _local_scan(resp, *_polished_local_peaks(resp, *cands)))
    else:
        # Screening and polish in the modal basis (no sequential solves: most of the cost of a small
        # system's evaluation before); then the exact gains at the screened and the polished
        # frequency.  An ill-conditioned V can only pick a worse start for the level test, which then
        # takes another iteration: every level is an exact gain.
        Cm = C.astype(jnp.complex128) @ V
        Bm = _lapack.solve(V, B.astype(jnp.complex128))
        modal = lambda w: _modal_sigma(poles, Bm, Cm, D, w, approximate=True)  # noqa: E731
        cands = jnp.concatenate([jnp.array([0.0, jnp.inf]), w0[None], jnp.abs(poles.imag), mags, grid])
        steps = _small_screening_steps(poles, mags, grid)
        sig = modal(cands)
        j = jnp.argmax(sig)
        w_pol = _small_polished_peaks(modal, cands, sig, steps)
        pair = jnp.concatenate([cands[j][None], jnp.where(jnp.isnan(w_pol), cands[j], w_pol)])
        exact = _sigma_batch(resp, pair)
        k = jnp.argmax(exact)
        gamma, omega = exact[k], pair[k]
    if bound is None or small:
        early = jnp.asarray(False)
    else:
        # The Schur-basis gain decides, the direct one confirms: they differ on ill-conditioned loops, and
        # the stop is only for gains that both bases see above the bound.  (A stop on a wrong gain would
        # reject a trial the exact value might accept: a shorter step, never a worse point.)
        level_b = bound + BOUND_MARGIN * jnp.abs(bound)
        above = gamma > level_b
        direct = jax.lax.cond(above, lambda w: _direct_gain(A, B, C, D, w), lambda w: -jnp.inf, omega)
        early = above & (direct > level_b)
    inv = _inverted(A, B, C, D)  # (used by every level test; not inside the loop)
    chunk = _SMALL_CHUNK if small else _LARGE_CHUNK

    def cond(c):
        _, _, done, it, _, _, _, _ = c
        return (~done) & (it < MAX_LEVEL_ITERATIONS)

    def body(c):
        g, w, _, it, _, rung, doubt, w_schur = c
        # Flat at both ends (gamma within _FLAT_GAP of sigma_max(D) and of sigma_max(T(0))): both
        # Hamiltonians are ill-conditioned at gamma (1 + rtol), so test raised levels, down the ladder
        # _FLAT_LADDER (one rung per iteration while none finds a higher gain).  An ENNS order-6 loop:
        # ||D|| and ||T(0)|| 1e-9 apart, a bump 5.4e-5 higher at 1.10 rad/s that the test at rtol 1e-10
        # missed and "certified" ||D||; another (4e-10 apart) with a bump 1e-3 higher at 1.03 rad/s whose
        # crossings the test at 1e-6 lost (under jit; not in an eager call), found at 1e-3 and 1e-4.  A
        # proof at a raised level alone does not certify to rtol.
        gap_inf, gap_zero, g2 = _end_gaps(g, inv)
        flat = (gap_inf < _FLAT_GAP * g2) & (gap_zero < _FLAT_GAP * g2)
        r_used = jnp.where(flat, jnp.maximum(rtol, jnp.asarray(_FLAT_LADDER)[rung]), rtol)
        level = g * (1.0 + r_used)
        mids, valid, width, spread = _crossing_midpoints(A, B, C, D, level, inv)
        sig = _sigma_where(resp, mids, valid, chunk)
        k = spread.shape[0]

        def probe(_):
            p_w, p_valid, p_width = _probes(mids, valid, sig, spread)
            return p_w, _sigma_where(resp, p_w, p_valid, chunk), p_width

        nothing = lambda _: (jnp.zeros(_probe_count(k)), jnp.full(_probe_count(k), -jnp.inf),  # noqa: E731
                             jnp.zeros(_probe_count(k)))
        p_w, p_sig, p_width = jax.lax.cond(jnp.any(valid[-k:]), probe, nothing, None)
        mids, sig, width = (jnp.concatenate(pair) for pair in ((mids, p_w), (sig, p_sig), (width, p_width)))
        j = jnp.argmax(sig)
        # The best candidate is polished before the comparison when it is above the level or close below it:
        # on a flat response the crossings are inaccurate, and a candidate on the slope of a bump that the
        # level cuts may itself lie below the level (an all-pass plus a resonance 1e-7 high: the best probe
        # 3e-8 below a bump 4e-8 above the level).
        # ... and so are the _OTHER_BUMPS best midpoints of intervals away from the current peak: ill-conditioned
        # crossings move along the axis too, a bump can lie between the probes, and then the best candidate is
        # the current peak's own near-tangency, which polishes back to it (an ENNS order-5 loop: a bump 3.5e-7
        # above the level on [2.0264, 2.0272] rad/s, crossings 2.0136 and 2.0411, midpoint 2.0273 just below
        # the level; the norm came out 3.5e-7 low, "certified").
        n_mid = 2 * k  # (the interval midpoints come first; then near-axis frequencies, then probe centres)
        m_w, m_sig, m_width = mids[:n_mid], sig[:n_mid], width[:n_mid]
        # (the interval holding the current peak, or within _OWN_PEAK of it in log w: rounding moves its crossings)
        own = _log_distance(m_w, w) <= 4.0 * m_width + _OWN_PEAK
        # (not the best candidate itself: polished twice, and the three-candidate polish for nothing)
        own = own | (jnp.arange(n_mid) == j)
        _, others = jax.lax.top_k(jnp.where(own, -jnp.inf, m_sig), _OTHER_BUMPS)
        cand_g = jnp.concatenate([sig[j][None], m_sig[others]])
        cand_w = jnp.concatenate([mids[j][None], m_w[others]])
        cand_h = jnp.concatenate([width[j][None], m_width[others]])
        close = (cand_g > level * (1.0 - _POLISH_BELOW)) & jnp.isfinite(cand_w)

        def polish_all(a):  # (only when another candidate is close: otherwise the best one alone, as before)
            return jax.vmap(lambda g_, w_, h_: _polish(resp, g_, w_, h_))(*a)

        def polish_best(a):
            g_b, w_b = jax.lax.cond(close[0], lambda b: _polish(resp, *b), lambda b: b[:2], (a[0][0], a[1][0], a[2][0]))
            return a[0].at[0].set(g_b), a[1].at[0].set(w_b)

        pol_g, pol_w = jax.lax.cond(jnp.any(close[1:]), polish_all, polish_best, (cand_g, cand_w, cand_h))
        pol_g, pol_w = jnp.where(close, pol_g, cand_g), jnp.where(close, pol_w, cand_w)
        # ... and the direct gain of each close candidate away from the current peak counts too: at a sharp
        # resonance the Schur-basis gain can err low by more than the level's margin (two near-equal peaks,
        # one at 1.4e-3 rad/s with damping 3e-3 beside modes of 5e3 rad/s: Schur basis 0.99999993, direct
        # 1.00000004, true 1.00000003; the level 1 + 1e-10 "certified" the other peak, 3.2e-8 low).  The
        # value must not stay below a gain a float64 sweep would see, so such a peak is taken, but a peak
        # above the level in one basis only is not settled to rtol (the direct gain errs high as often:
        # 1.00000017 against a true 0.99999997), and the result is left uncertified.  Only a direct gain
        # _DIRECT_MARGIN above the level counts: on flat full-order loops the two bases' rounding (1e-9)
        # otherwise took a point of the flat response for another peak.
        away = _log_distance(pol_w, w) > _OWN_PEAK
        pol_d = _direct_gains_where(A, B, C, D, pol_w, close & away)
        pol_best = jnp.where(pol_d > level * (1.0 + _DIRECT_MARGIN), jnp.maximum(pol_g, pol_d), pol_g)
        b = jnp.argmax(pol_best)
        g_new, w_new = pol_best[b], pol_w[b]
        improved = g_new > level
        direct_only = improved & (pol_g[b] <= level)
        doubt = doubt | direct_only
        lower = flat & ~improved & (rung < len(_FLAT_LADDER) - 1)  # the next rung down
        rung = jnp.where(improved, 0, jnp.where(lower, rung + 1, rung))
        w_schur = jnp.where(improved & ~direct_only, w_new, w_schur)
        return (jnp.where(improved, g_new, g), jnp.where(improved, w_new, w), ~improved & ~lower, it + 1, r_used,
                rung, doubt, w_schur)

    # a zero response at more than 2n points is identically zero: nothing to certify
    zero = gamma <= 0.0
    gamma, omega, done, iters, r_used, _, doubt, omega_schur = jax.lax.while_loop(
        cond, body, (gamma, omega, zero | early, jnp.array(0), jnp.asarray(rtol, dtype=jnp.float64), jnp.array(0),
                     jnp.asarray(False), omega))
    certified = done & ~early & ~doubt & (zero | (r_used <= rtol))
    gamma, omega, certified, iters = _confirm_below(resp, A, B, C, D, inv, chunk, gamma, omega, certified, iters,
                                                    rtol)
    return jnp.maximum(gamma, 0.0), omega, certified, iters, jnp.max(poles.real), early, omega_schur


#: Relative margin above the level by which a candidate's direct gain alone raises it (see _level_set).
_DIRECT_MARGIN = 1e-8

#: Candidates away from the peak that :func:`_confirm_below` polishes and checks directly.
_CONFIRM_CANDIDATES = 3


def _log_distance(omegas, omega):
    """``|log(omegas / omega)|``, with a frequency ``<= 0`` taken as 1 (how far candidates lie from a peak)."""
    return jnp.abs(jnp.log(jnp.where(omegas > 0, omegas, 1.0) / jnp.where(omega > 0, omega, 1.0)))


def _direct_gains_where(A, B, C, D, omegas, valid):
    """Direct gains (LU solves, :func:`_direct_gain`) at the finite ``omegas >= 0`` where ``valid``; ``-inf``
    elsewhere."""
    ok = valid & jnp.isfinite(omegas) & (omegas >= 0)
    gains = jax.vmap(lambda w: _direct_gain(A, B, C, D, w))(jnp.where(ok, omegas, 1.0))
    return jnp.where(ok, gains, -jnp.inf)


def _confirm_below(resp, A, B, C, D, inv, chunk, gamma, omega, certified, iters, rtol):
    """The level test again at the direct gain, when the level test's own gain ``gamma`` at its peak is
    above the direct one by more than ``rtol``; returns ``(gamma, omega, certified, iters)``.

    The last Hamiltonian proved no gain above ``gamma (1 + rtol)``.  When the
    Schur-basis gain at a sharp resonance errs high (a 2-channel system with
    peaks 1e-7 apart: 1.00000004 there against a direct, and true, 0.99999985),
    that proof leaves a peak between the two gains elsewhere unseen (the true
    norm, 1.0, at 6.98 rad/s: "certified" 1.5e-7 low).  So the crossings at
    ``direct (1 + rtol)`` are found, and the :data:`_CONFIRM_CANDIDATES` best
    midpoints away from the peak itself (whose gains in the two bases bracket
    its own value) are polished and evaluated in both bases: one above that
    level, and still away from the peak, is returned, uncertified (the peak just left is not settled to
    ``rtol`` either).  Otherwise the result stands.  The check costs one
    Hamiltonian eigenvalue problem, and runs only when needed (a loop that a
    ``vmap`` batch runs only when a lane needs it).
    """
    finite = jnp.isfinite(omega) & (omega >= 0)
    direct = _direct_gains_where(A, B, C, D, omega[None], finite[None])[0]
    need = certified & finite & (gamma > direct * (1.0 + rtol))

    def body(c):
        _, g, w, cert, it = c
        level = direct * (1.0 + rtol)
        mids, valid, width, _ = _crossing_midpoints(A, B, C, D, level, inv)
        sig = _sigma_where(resp, mids, valid, chunk)
        own = _log_distance(mids, w) <= 4.0 * width + _OWN_PEAK
        _, idx = jax.lax.top_k(jnp.where(valid & ~own, sig, -jnp.inf), _CONFIRM_CANDIDATES)
        c_g, c_w, c_h = sig[idx], mids[idx], width[idx]
        close = jnp.isfinite(c_g) & (c_g > level * (1.0 - _POLISH_BELOW))
        p_g, p_w = jax.vmap(lambda g_, w_, h_: _polish(resp, g_, w_, h_))(c_g, jnp.where(close, c_w, 1.0), c_h)
        p_g = jnp.where(close, jnp.maximum(p_g, _direct_gains_where(A, B, C, D, p_w, close)), -jnp.inf)
        # (a candidate that polishes back to the peak itself is that peak: its bases disagree, nothing new)
        back = _log_distance(p_w, w) <= _OWN_PEAK
        p_g = jnp.where(back, -jnp.inf, p_g)
        b = jnp.argmax(p_g)
        found = p_g[b] > level
        return (jnp.asarray(False), jnp.where(found, p_g[b], g), jnp.where(found, p_w[b], w), cert & ~found, it + 1)

    _, gamma, omega, certified, iters = jax.lax.while_loop(
        lambda c: c[0], body, (need, gamma, omega, certified, iters))
    return gamma, omega, certified, iters


#: ``_poles_from_schur`` asks geev again when the Schur diagonal has a pole with ``Re p`` above
#: ``-POLE_GUARD ||A||_1``.
POLE_GUARD = 1e-10


def _poles_from_schur(A, U):
    """The eigenvalues of ``A`` ``(n,)``: the diagonal of its complex Schur factor ``U``, or LAPACK's geev
    when that diagonal has a pole within ``POLE_GUARD ||A||_1`` of the imaginary axis (or beyond it).

    The Schur diagonal saves geev's cost (BDT2's 82-state loop: 3.6 of 25 ms per evaluation; CM4's
    240 states: 29 of 250 ms) and is as accurate for a well-conditioned ``A``.  Near the axis, where
    stability is decided, geev's own balancing (permutations and scaling) counts: on a full-order
    AC10 loop (entries of 1e9 after ``_balance``) the Schur diagonal put a stable pair at +1.4e-3
    (an eigenvalue condition number of about 1e4), inside the guard (0.1).  The guard covers
    condition numbers up to about ``POLE_GUARD / eps = 5e5``; CM4's lightly damped modes (``Re p``
    = -9e-5, ``||A||_1`` = 4e4, guard 4e-6) stay outside it.
    """
    diag = jnp.diagonal(U)
    norm1 = jnp.max(jnp.sum(jnp.abs(A), axis=0))
    near = ~(jnp.max(diag.real) < -POLE_GUARD * norm1)  # (NaN included)
    return jax.lax.cond(near, lambda a: _lapack.eigvals(a).astype(diag.dtype), lambda a: diag, A)


def _direct_gain(A, B, C, D, omega):
    """``sigma_max(C (j omega I - A)^-1 B + D)`` by an LU solve (values only)."""
    return _largest_singular_values(transfer_at(A, B, C, D, omega)[None])[0]


#: :func:`_level_set` as a nested jit: traced once per shapes and tolerance, and its jaxpr reused by every
#: program that evaluates the norm (BFGS init and run, the samples, the sampling's line search) instead of
#: traced again in each (XLA inlines it: the same computation).  A cold AC8 order-0 hifoo: 11.1 -> 8.5 s of
#: tracing, 34.5 -> 30.6 s of wall, the same iterates.
_level_set_traced_once = jax.jit(_level_set, static_argnames=("rtol",))


@functools.lru_cache(maxsize=None)
def _level_set_per_system(rtol: float, bounded: bool = False):
    """:func:`_level_set` that a ``vmap`` batch runs one system after the other (``n > MANY_STATES``).

    Under a plain ``vmap`` every lane runs as many level iterations and chunks
    of midpoints as the slowest one, and both branches of each ``cond`` (the
    polishes of the seed peaks and of each new peak).  Its LAPACK calls factor
    one matrix at a time anyway (:mod:`hifoojax._lapack`), so for a large system
    mapping the whole computation loses no vectorization that matters.  Small
    systems keep the ``vmap``: there the per-operation overhead that it shares
    between lanes dominates.
    """
    if bounded:
        return _lapack.one_at_a_time(
            lambda A, B, C, D, omega0, bound: _level_set_traced_once(A, B, C, D, omega0, rtol=rtol, bound=bound))
    return _lapack.one_at_a_time(lambda A, B, C, D, omega0: _level_set_traced_once(A, B, C, D, omega0, rtol=rtol))


# ---------------------------------------------------------------------------
# differentiable value
# ---------------------------------------------------------------------------


@jax.custom_jvp
def sigma_max(T):
    """Largest singular value of a complex matrix, with tangent ``Re(u^H dT v)`` (no singular-vector derivatives)."""
    return _lapack.singular_values(T)[0]


@sigma_max.defjvp
def _sigma_max_jvp(primals, tangents):
    (T,), (dT,) = primals, tangents
    U, s, Vh = _lapack.svd(T)
    u, v = U[:, 0], jnp.conj(Vh[0])
    return s[0], jnp.real(jnp.conj(u) @ dT @ v)


def transfer_at(A, B, C, D, omega):
    """``T(j omega) = C (j omega I - A)^-1 B + D`` (complex ``(p, m)``); ``omega = inf`` gives ``D``."""
    infinite = jnp.isinf(omega)
    w = jnp.where(infinite, 0.0, omega)
    Z = 1j * w * jnp.eye(A.shape[0]) - A
    T = C @ _lapack.solve(Z, B.astype(jnp.complex128)) + D
    return jnp.where(infinite, D.astype(T.dtype), T)


def _stable_and_safe(A, B, C, D, abscissa, margin=0.0):
    """``(stable, A, B, C, D)`` with a stable dummy system in place of an unstable or non-finite one.

    ``abscissa`` is ``max Re eig(A)`` (of any exact similarity of ``A``; NaN or
    garbage for non-finite data, which is tested here); stable means ``abscissa < -margin``.
    """
    finite = jnp.all(jnp.isfinite(A)) & jnp.all(jnp.isfinite(B)) & jnp.all(jnp.isfinite(C)) & jnp.all(jnp.isfinite(D))
    stable = finite & (abscissa < -margin)
    A_safe = jnp.where(stable, A, -jnp.eye(A.shape[0]))
    B_safe, C_safe, D_safe = (jnp.where(stable, M, 0.0) for M in (B, C, D))
    return stable, A_safe, B_safe, C_safe, D_safe


def hinf_info(A, B=None, C=None, D=None, omega0=None, *, rtol: float = DEFAULT_RTOL, bound=None,
              margin=0.0) -> HinfInfo:
    """H-infinity norm with diagnostics (see :class:`HinfInfo`); differentiable in ``gamma``.

    Args:
        A, B, C, D: real ``(n, n)``, ``(n, m)``, ``(p, n)``, ``(p, m)`` arrays, or a single
            continuous-time python-control ``StateSpace`` as ``A`` (as :func:`hinfnorm`).
        omega0: optional warm-start frequency (rad/s), e.g. the previous peak.
        rtol: relative tolerance of the certificate (a Python number, ``0 < rtol < 1``).
        bound: optional scalar (traced or not): the caller only needs to know whether the norm
            exceeds it.  For more than ``MANY_STATES`` states, when the first candidate peak's gain is
            already above ``bound (1 + BOUND_MARGIN)`` the level test is skipped and that gain
            (a lower bound of the norm, at least ``bound``) is returned with ``bounded`` True and
            ``certified`` False.  Otherwise (and always for smaller systems) the result is the
            certified norm, as without ``bound``.  An optimizer's line search uses it to reject a trial
            point without paying for the Hamiltonian eigenvalue problem.

    Works under ``jit``, ``vmap`` and ``grad``.  Called on concrete arrays it
    checks the shapes (:class:`~hifoojax.errors.InvalidSystemError`) and runs
    one compiled program per shape, so repeated calls do not recompile.
    Non-finite data is not an error here: it gives ``gamma = +inf``, ``stable = False``.
    """
    _check_rtol(rtol)
    A, B, C, D = _abcd_of(A, B, C, D, "hinf_info")
    if jnp.shape(A)[:1] == (0,):  # a static gain (no states): sigma_max(D) at every frequency
        if not _is_traced(A, B, C, D):
            _check_abcd_shapes(A, B, C, D)
        return _static_info(D)
    if not _is_traced(A, B, C, D, omega0, bound, margin):
        _check_abcd_shapes(A, B, C, D)
        _memory_maps.relieve_pressure()
        w0 = float("nan") if omega0 is None else omega0
        data = (*(jnp.asarray(M, dtype=jnp.float64) for M in (A, B, C, D)), jnp.asarray(w0, dtype=jnp.float64))
        if bound is not None or float(margin) != 0.0:
            _check_margin(margin)
            extra = () if bound is None else (jnp.asarray(bound, dtype=jnp.float64),)
            return _hinf_info_with(float(rtol), bound is not None)(*data, *extra,
                                                                    jnp.asarray(margin, dtype=jnp.float64))
        return _hinf_info_program(float(rtol))(*data)
    return _hinf_info_traced(A, B, C, D, omega0, rtol, bound, margin)


def _static_info(D) -> HinfInfo:
    """The norm of a system without states, ``T(s) = D``: ``sigma_max(D)`` (differentiable), reported at
    ``omega = 0`` as python-control's ``linfnorm`` does (every frequency is a peak); exact, so certified."""
    D = jnp.asarray(D, dtype=jnp.float64)
    gamma = sigma_max(D) if min(D.shape) > 0 else jnp.zeros(())
    gamma = jnp.where(jnp.all(jnp.isfinite(D)), gamma, jnp.inf)
    ok = jnp.isfinite(gamma)
    return HinfInfo(gamma, jnp.where(ok, 0.0, jnp.inf), ok, ok, jnp.int32(0), jnp.bool_(False))


def _check_margin(margin) -> None:
    if not (jnp.ndim(margin) == 0 and math.isfinite(float(margin)) and float(margin) >= 0):
        raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")


def _hinf_info_traced(A, B, C, D, omega0, rtol, bound=None, margin=0.0) -> HinfInfo:
    A, B, C, D = (jnp.asarray(M, dtype=jnp.float64) for M in (A, B, C, D))
    omega0 = jnp.asarray(jnp.nan if omega0 is None else omega0, dtype=jnp.float64)
    # The level set runs on the raw data (non-finite entries zeroed), not on the
    # stability-masked copies: feeding `where`-selected arrays into its loops
    # made XLA:CPU (jax 0.10) deadlock under vmap.  Unstable lanes are masked below.
    consts = [jax.lax.stop_gradient(jnp.nan_to_num(M, nan=0.0, posinf=0.0, neginf=0.0)) for M in (A, B, C, D)]
    Ab, Bb, Cb = _balance(*consts[:3])
    # (the balanced A is an exact similarity: powers of two, so its poles decide stability)
    bounded = bound is not None and A.shape[0] > MANY_STATES
    extra = (jax.lax.stop_gradient(jnp.asarray(bound, dtype=jnp.float64)),) if bounded else ()
    level_set = _level_set_per_system(float(rtol), bounded) if A.shape[0] > MANY_STATES else functools.partial(
        _level_set_traced_once, rtol=float(rtol))
    gamma_level, omega, certified, iters, abscissa, early, omega_schur = level_set(
        Ab, Bb, Cb, consts[3], jax.lax.stop_gradient(omega0), *extra)
    omega, omega_schur = jax.lax.stop_gradient(omega), jax.lax.stop_gradient(omega_schur)
    stable, A_s, B_s, C_s, D_s = _stable_and_safe(A, B, C, D, jax.lax.stop_gradient(abscissa),
                                                  jax.lax.stop_gradient(jnp.asarray(margin, dtype=jnp.float64)))
    if min(B.shape[1], C.shape[0]) > 0:
        # The level set may end at a peak it took on a gain of one basis only (uncertified, see _level_set);
        # the value never falls below the direct gain at the last peak the Schur-basis gains reached (on
        # flat full-order loops the two bases' rounding otherwise moved the peak to a 1e-9 lower gain).
        gamma = sigma_max(transfer_at(A_s, B_s, C_s, D_s, omega))
        gamma_schur = sigma_max(transfer_at(A_s, B_s, C_s, D_s, omega_schur))
        keep = gamma_schur > gamma
        gamma, omega = jnp.where(keep, gamma_schur, gamma), jnp.where(keep, omega_schur, omega)
    else:
        gamma = jnp.zeros(())
    # The level test works with its own (Schur-basis, balanced) gains; its last Hamiltonian proves only
    # that no gain exceeds *its* level.  When that gain and the direct one at the peak disagree, the
    # proof brackets the norm between the two, not to rtol, and the value is not certified.  A
    # full-order AC10 loop (entries of 1e11): level 51 against a direct 2.73, true norm 2.945; FS with
    # gains of 1e15: level 0.4 % above the (accurate) direct value.
    g_direct = jax.lax.stop_gradient(gamma)
    # (a caller asking for a looser rtol than CONSISTENCY_RTOL accepts a disagreement up to its rtol: the
    # bracket between the two gains is then within what it asked for)
    agreement = max(CONSISTENCY_RTOL, float(rtol))
    consistent = jnp.abs(gamma_level - g_direct) <= agreement * jnp.maximum(gamma_level, g_direct) + 1e-300
    certified = certified & consistent
    if bounded:  # an early stop returns a gain above the bound (both gains were above it by a margin)
        gamma = jnp.where(early, jnp.maximum(gamma, extra[0]), gamma)
    gamma = jnp.where(stable, gamma, jnp.inf)
    omega = jnp.where(stable, omega, jnp.inf)
    return HinfInfo(gamma, omega, stable, certified & stable, iters, early & stable)


def _is_traced(*xs) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(xs))


def _check_abcd_shapes(A, B, C, D):
    """Shape check only (any dtype): the arrays must form an ``n``-state system (``n = 0``: a static gain)."""
    from ..errors import InvalidSystemError

    shapes = {k: tuple(jnp.shape(M)) for k, M in zip("ABCD", (A, B, C, D))}
    if any(len(s) != 2 for s in shapes.values()):
        raise InvalidSystemError(f"A, B, C, D must be 2-D arrays, got shapes {shapes}")
    (n, n2), (nb, m), (p, nc), (pd, md) = shapes["A"], shapes["B"], shapes["C"], shapes["D"]
    if n != n2:
        raise InvalidSystemError(f"A: has shape {(n, n2)}, expected ({n}, {n}) (must be square)")
    if nb != n:
        raise InvalidSystemError(f"B: has shape {(nb, m)}, expected ({n}, m) (rows = states)")
    if nc != n:
        raise InvalidSystemError(f"C: has shape {(p, nc)}, expected (p, {n}) (columns = states)")
    if (pd, md) != (p, m):
        raise InvalidSystemError(f"D: has shape {(pd, md)}, expected ({p}, {m}) (outputs x inputs)")


def _validate_abcd(A, B, C, D):
    import numpy as np

    from ..errors import InvalidSystemError
    from ..systems._validate import as_real_matrix

    A, B, C = (as_real_matrix(M, k, InvalidSystemError) for M, k in ((A, "A"), (B, "B"), (C, "C")))
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else as_real_matrix(D, "D", InvalidSystemError)
    _check_abcd_shapes(A, B, C, D)
    return A, B, C, D


def hinfnorm(A, B=None, C=None, D=None, *, omega0=None, rtol: float = DEFAULT_RTOL):
    """H-infinity norm ``(gamma, omega_peak)`` of the continuous-time system ``(A, B, C, D)``.

    Also accepts a single python-control ``StateSpace`` (continuous time).
    ``gamma = +inf`` for an unstable ``A``; ``omega_peak`` is in rad/s and is
    ``+inf`` when the peak is at infinite frequency (``gamma = sigma_max(D)``).
    A static gain (``A`` is ``0 x 0``) gives ``(sigma_max(D), 0.0)``, as python-control's ``linfnorm``.
    ``gamma`` is differentiable in ``A, B, C, D`` (custom rule at the peak)
    and the function works under ``jit`` and ``vmap``.

    With concrete inputs the shapes and finiteness are checked, and
    :class:`~hifoojax.errors.NormNotCertifiedError` is raised if the level
    set iteration could not certify the value to ``rtol``.  Under tracing no
    check is possible: use :func:`hinf_info` to see the ``certified`` flag.

    Known limitation (flat responses): when the gain at the peak equals both
    ``sigma_max(D)`` and ``sigma_max(T(0))`` to 1e-6 (an all-pass, a notch
    filter, a Pade delay) the value is certified only to ``FLAT_RESOLUTION``
    (1e-6, ``hifoojax.objectives.hinf.FLAT_RESOLUTION``): a smaller ``rtol``
    raises :class:`~hifoojax.errors.NormNotCertifiedError`, whose message says
    so; pass ``rtol=1e-6`` for such systems.  And when ``sigma_max(T(j w))``
    stays within about 1e-5 of ``sigma_max(D)`` over a wide band (an all-pass
    plus a small resonance; an optimizer's flattened closed loop), the
    Hamiltonian at the level is ill-conditioned and a bump less than about
    1e-6 above the level can lose its crossings: the value is then
    "certified" up to ``FLAT_RESOLUTION`` low (seeded all-pass systems of 11
    states: at worst 2.1e-7 low in 40; ``tests/test_hinfnorm.py``).
    """
    A, B, C, D = _abcd_of(A, B, C, D, "hinfnorm")
    _check_rtol(rtol)
    traced = _is_traced(A, B, C, D, omega0)
    if not traced:
        A, B, C, D = _validate_abcd(A, B, C, D)
    elif D is None:
        D = jnp.zeros((C.shape[0], B.shape[1]))
    info = hinf_info(A, B, C, D, omega0, rtol=rtol)  # compiled once per shape for concrete input
    if not traced and bool(info.stable) and not bool(info.certified):
        from ..errors import NormNotCertifiedError

        raise NormNotCertifiedError(
            f"the level-set iteration did not certify the H-infinity norm to rtol={rtol:g} "
            f"after {int(info.iterations)} iterations (largest gain found {float(info.gamma):.16g} at "
            f"{float(info.omega):.6g} rad/s: a lower bound of the norm up to the float64 error of evaluating "
            "the gain, which an ill-conditioned realization can make large)"
            + _flat_hint(A, B, C, D, float(info.gamma), rtol)
        )
    return info.gamma, info.omega


def _abcd_of(A, B, C, D, caller: str):
    """``(A, B, C, D)``, unpacked from a python-control ``StateSpace`` passed alone as ``A`` (``D`` may stay
    None: zero); a discrete-time system or a missing ``B`` / ``C`` raises."""
    if B is None and C is None and hasattr(A, "A") and hasattr(A, "B"):
        sys = A
        if getattr(sys, "dt", 0) not in (0, None):
            raise ValueError(f"{caller}: discrete-time systems (dt={sys.dt}) are not supported")
        A, B, C, D = sys.A, sys.B, sys.C, sys.D
    if B is None or C is None:
        raise TypeError(f"{caller} needs A, B, C (and optionally D), or a StateSpace")
    if D is None:
        D = jnp.zeros((jnp.shape(C)[0], jnp.shape(B)[1]))
    return A, B, C, D


def _flat_hint(A, B, C, D, gamma: float, rtol: float) -> str:
    """The advice for an uncertified value of a response flat at both ends (an all-pass, a notch filter, a
    Pade delay: ``sigma_max(D)`` and ``sigma_max(T(0))`` both within ``FLAT_RESOLUTION`` of the value),
    which the level test certifies only to ``FLAT_RESOLUTION``; empty otherwise."""
    import numpy as np

    try:
        at_zero = float(np.linalg.norm(C @ np.linalg.solve(-np.asarray(A), B) + D, 2))
    except np.linalg.LinAlgError:
        return ""
    at_infinity = float(np.linalg.norm(D, 2))
    flat = max(abs(gamma - at_zero), abs(gamma - at_infinity)) <= FLAT_RESOLUTION * gamma
    if rtol < CONSISTENCY_RTOL and not flat:
        return (f"; on an ill-conditioned realization the level test's Schur-basis gains and the direct ones can "
                f"disagree by more than rtol (a sharp resonance, a full-order loop): pass rtol={CONSISTENCY_RTOL:g} "
                f"for a value certified to that")
    if not flat or rtol >= FLAT_RESOLUTION:
        return ""
    return (f"; the response is flat at both ends (sigma_max(D) = {at_infinity:.16g}, sigma_max(T(0)) = "
            f"{at_zero:.16g}), as for an all-pass or a notch filter, and there the level test certifies only to "
            f"{FLAT_RESOLUTION:g}: pass rtol={FLAT_RESOLUTION:g} to accept that")


def _check_rtol(rtol) -> None:
    """The certificate tolerance is a static Python number with ``0 < rtol < 1``."""
    try:
        ok = 0.0 < float(rtol) < 1.0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"rtol must be a number with 0 < rtol < 1, got {rtol!r}")


def _hinf_info_impl(A, B, C, D, omega0, rtol):
    return _hinf_info_traced(A, B, C, D, omega0, rtol)


@functools.lru_cache(maxsize=8)
def _hinf_info_program(rtol: float) -> Program:
    """The compiled concrete-input ``hinf_info`` for one tolerance (one executable per shape)."""
    return Program(functools.partial(_hinf_info_impl, rtol=rtol))


_memory_maps.register_cache(_hinf_info_program.cache_clear)


@functools.lru_cache(maxsize=8)
def _hinf_info_with(rtol: float, bounded: bool):
    """The jitted concrete-input ``hinf_info`` with a ``bound`` (if ``bounded``) and a ``margin`` (no
    compile-ahead: the optimizer traces its own)."""
    if bounded:
        return jax.jit(lambda A, B, C, D, omega0, bound, margin: _hinf_info_traced(A, B, C, D, omega0, rtol, bound,
                                                                                   margin))
    return jax.jit(lambda A, B, C, D, omega0, margin: _hinf_info_traced(A, B, C, D, omega0, rtol, None, margin))


_memory_maps.register_cache(_hinf_info_with.cache_clear)


def precompile_hinf_info(n: int, m: int, p: int, *, rtol: float = DEFAULT_RTOL) -> None:
    """Compile, in this thread, the concrete ``hinf_info`` for an ``(n, m, p)`` system.

    A later ``hinf_info`` on arrays of those shapes (from any thread) uses, or
    waits for, this program.
    """
    _check_rtol(rtol)
    shapes = [jax.ShapeDtypeStruct(s, jnp.float64) for s in ((n, n), (n, m), (p, n), (p, m), ())]
    _hinf_info_program(float(rtol)).ensure_compiled(*shapes)
