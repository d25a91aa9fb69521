"""Invariant zeros and left invertibility of a state-space system (the structure a singular H-infinity problem hinges on).

The system ``(A, B, C, D)`` (``n`` states, ``m`` inputs, ``p`` outputs, continuous
time) has the Rosenbrock pencil ``S(s) = [[s I - A, -B], [C, D]]``.  Its *normal
rank* minus ``n`` is the normal rank of the transfer ``C (s I - A)^-1 B + D``;
the system is *left invertible* when that equals ``m`` (no input direction is
invisible at the output); its *invariant zeros* are the finite ``s`` at which
``S(s)`` loses rank below its normal rank (decoupling zeros included).

:func:`left_invertible_zeros` reduces the pencil by orthogonal transformations
(the row-compression step of Emami-Naeini and Van Dooren, "Computation of zeros
of linear multivariable systems", Automatica 18, 1982): while some outputs do
not see the input directly, those outputs' state directions are forced to zero
and eliminated, and the rows of ``A`` that feed them become new outputs.  Each
step removes at least one state, and finite zeros and normal rank are kept.
At the end ``D`` has full row rank; if it is square, the system is left
invertible and its zeros are the eigenvalues of ``A - B D^-1 C`` of the reduced
system.  Rank decisions are relative to the norm of the system matrix.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class ZeroStructure(NamedTuple):
    """Result of :func:`left_invertible_zeros`.

    Attributes:
        left_invertible: the transfer ``C (sI - A)^-1 B + D`` has normal rank ``m``.
        zeros: ``(k,)`` complex invariant zeros when ``left_invertible`` (empty
            if there are none); ``None`` otherwise (not computed).
        infinite_zero_orders: ``(steps,)`` number of states removed per reduction
            step (the infinite-zero structure: a relative degree ``r`` channel
            contributes to ``r`` steps).
    """

    left_invertible: bool
    zeros: np.ndarray | None
    infinite_zero_orders: tuple


def _rank(s: np.ndarray, tol: float) -> int:
    return int(np.sum(s > tol))


def left_invertible_zeros(A, B, C, D, *, rtol: float = 1e-10) -> ZeroStructure:
    """Left invertibility and invariant zeros of ``(A, B, C, D)``.

    Args:
        A: ``(n, n)``; B: ``(n, m)``; C: ``(p, n)``; D: ``(p, m)``, real.
        rtol: rank tolerance relative to the Frobenius norm of ``[[A, B], [C, D]]``.

    Returns:
        :class:`ZeroStructure`.
    """
    A, B, C, D = (np.array(M, dtype=float) for M in (A, B, C, D))
    n, m = B.shape
    p = C.shape[0]
    if A.shape != (n, n) or C.shape != (p, n) or D.shape != (p, m):
        raise ValueError(f"left_invertible_zeros: inconsistent shapes A{A.shape} B{B.shape} C{C.shape} D{D.shape}")
    scale = np.linalg.norm(np.block([[A, B], [C, D]])) if (n + p) and (n + m) else 0.0
    tol = rtol * max(scale, np.finfo(float).tiny)
    removed = []
    while True:
        # rows of [C D]: the first r see the input through D, the other p - r do not
        U, sd, _ = np.linalg.svd(D, full_matrices=True) if D.size else (np.eye(D.shape[0]), np.zeros(0), None)
        r = _rank(sd, tol)
        CU, DU = U.T @ C, U.T @ D
        C_hat, D_hat, C_bar = CU[:r], DU[:r], CU[r:]
        if C_bar.shape[0] == 0:
            break
        if n:
            _, sc, Zt = np.linalg.svd(C_bar, full_matrices=True)
            rho = _rank(sc, tol)
        else:
            rho = 0
        if rho == 0:
            # outputs that see neither the input nor the state: zero rows of the pencil, dropped
            C, D = C_hat, D_hat
            break
        # x = V [x1; x2] with C_bar x = 0 forcing x2 = 0 (x2 spans C_bar's row space)
        V = np.concatenate([Zt[rho:].T, Zt[:rho].T], axis=1)
        n1 = n - rho
        Av, Bv, Cv = V.T @ A @ V, V.T @ B, C_hat @ V
        A, B = Av[:n1, :n1], Bv[:n1]
        C = np.vstack([Av[n1:, :n1], Cv[:, :n1]])
        D = np.vstack([Bv[n1:], D_hat])
        n = n1
        removed.append(rho)
    p_final = D.shape[0]
    if p_final < m:
        return ZeroStructure(False, None, tuple(removed))
    # D is square and invertible (full row rank, p_final = m)
    zeros = np.linalg.eigvals(A - B @ np.linalg.solve(D, C)) if n else np.zeros(0, dtype=complex)
    return ZeroStructure(True, zeros.astype(complex), tuple(removed))


def is_minimum_phase(zeros: np.ndarray, A, *, rtol: float = 1e-8) -> bool:
    """All ``zeros`` strictly in the open left half plane: ``Re z < -rtol * max(1, ||A||)``."""
    if zeros is None:
        return False
    margin = rtol * max(1.0, float(np.linalg.norm(np.asarray(A), 2)) if np.size(A) else 1.0)
    return bool(np.all(np.real(zeros) < -margin))


__all__ = ["ZeroStructure", "left_invertible_zeros", "is_minimum_phase"]
