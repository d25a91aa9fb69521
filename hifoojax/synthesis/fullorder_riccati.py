"""Riccati gamma-iteration (Doyle-Glover-Khargonekar-Francis) for the full-order H-infinity problem.

Plants with ``D11 != 0`` use the general (Glover-Doyle) test of :class:`GeneralPlant`;
what follows is the ``D11 = 0`` case.

Normalized plant (``D11 = 0``, ``D12' D12 = I``, ``D21 D21' = I``; cross terms allowed).
``gamma`` is achievable iff

* ``X`` stabilizing, ``X >= 0`` for
  ``Ax' X + X Ax + X (B1 B1'/g^2 - B2 B2') X + C1' (I - D12 D12') C1 = 0``, ``Ax = A - B2 D12' C1``;
* ``Y`` stabilizing, ``Y >= 0`` for
  ``Ay Y + Y Ay' + Y (C1' C1/g^2 - C2' C2) Y + B1 (I - D21' D21) B1' = 0``, ``Ay = A - B1 D21' C2``;
* ``rho(X Y) < g^2``.

Each Riccati equation is solved by the ordered real Schur form of its
Hamiltonian (stable invariant subspace); a Hamiltonian eigenvalue on the
imaginary axis, an ill-conditioned ``U11``, or an indefinite solution counts
as failure at that ``gamma``.

Central controller (positive feedback ``u = K y``), from the output-estimation
reduction: ``F = -(B2' X + D12' C1)``, ``A_t = A + B1 B1' X/g^2``,
``C2_t = C2 + D21 B1' X/g^2``, ``Y_t = Y (I - X Y/g^2)^{-1}``,
``L_t = -(Y_t C2_t' + B1 D21')``, and
``Ak = A_t + B2 F + L_t C2_t``, ``Bk = -L_t``, ``Ck = F``, ``Dk = 0``.

Singular ``D12`` / ``D21`` (regularization, documented): the plant is
augmented by extra regulated outputs ``eps u`` and extra disturbances
``eps v`` on the measurements; if the imaginary-axis rank conditions then
still fail, by ``eps x`` outputs and ``eps`` state disturbances as well.  The
augmented plant contains the original one as a sub-block, so any controller
achieving ``gamma`` on it achieves at most ``gamma`` on the original plant:
``gamma(eps)`` is an upper bound of the optimum that decreases to it as
``eps -> 0``.  ``eps`` is decreased by decades until ``gamma(eps)`` settles.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla


def _on_axis(ev, hn, rtol=1e-8, atol=1e-13):
    """Eigenvalues numerically on the imaginary axis: ``|Re l| <= rtol |l| + atol ||H||``."""
    return np.abs(ev.real) <= rtol * np.abs(ev) + atol * hn


def solve_hamiltonian_are(A, M, Q):
    """Stabilizing solution of ``A' X + X A + X M X + Q = 0`` (``A + M X`` stable), or None."""
    n = A.shape[0]
    H = np.block([[A, M], [-Q, -A.T]])
    # diagonal balancing of H (any similarity keeps the invariant subspace: V = D V_b); speeds up
    # the QR iteration a lot on badly scaled plants (CM4)
    _, (dsc, _) = sla.matrix_balance(H, permute=False, separate=True)
    Hb = H * dsc[None, :] / dsc[:, None]
    hn = max(np.linalg.norm(Hb, 1), 1.0)
    try:
        T, U, sdim = sla.schur(Hb, output="real", sort="lhp")
    except (np.linalg.LinAlgError, ValueError):  # eigenvalues too close to the axis to be ordered
        return None
    U = dsc[:, None] * U
    ev = sla.eigvals(T) if n <= 0 else _quasi_triangular_eigvals(T)
    if sdim != n or np.any(_on_axis(ev, hn)):
        return None
    U11, U21 = U[:n, :n], U[n:, :n]
    cn = np.linalg.norm(U[:, :n], axis=0)
    U11, U21 = U11 / cn[None, :], U21 / cn[None, :]
    if np.linalg.cond(U11) > 1e12:
        return None
    X = np.linalg.solve(U11.T, U21.T).T
    return 0.5 * (X + X.T)


def _psd(X, rtol=1e-9, atol=1e-10):
    """``X >= 0`` up to ``rtol`` of its largest eigenvalue, or ``atol`` (scaled units) for a solution
    that is zero up to rounding (COMPleib JE3: every disturbance is measured, ``Y = 0`` with
    eigenvalues of +-1e-12: a 1e-12 floor still misjudged some levels of its bisection)."""
    w = np.linalg.eigvalsh(X)
    return w.min() >= -max(rtol * np.abs(w).max(), atol)


def _coupled_riccati_test(plant, g):
    """``(feasible, (X, Y) or None)``: stabilizing ``X, Y >= 0`` from ``plant.riccati_x/y(g)`` and ``rho(X Y) < g^2``."""
    X = plant.riccati_x(g)
    if X is None or not _psd(X):
        return False, None
    Y = plant.riccati_y(g)
    if Y is None or not _psd(Y):
        return False, None
    rho = np.max(np.abs(np.linalg.eigvals(X @ Y)))
    return bool(rho < g**2 * (1 - 1e-12)), (X, Y)


class NormalizedPlant:
    """Plant with ``D11 = 0`` normalized so that ``D12' D12 = I`` and ``D21 D21' = I``.

    ``u = Ru un`` and ``yn = Ry y``: a normalized controller ``Kn`` gives ``K = Ru Kn Ry``.
    """

    def __init__(self, A, B1, B2, C1, C2, D12, D21):
        self.A, self.B1, self.C1 = A, B1, C1
        G = D12.T @ D12
        L12 = np.linalg.cholesky(G)  # G = L L'
        self.Ru = np.linalg.inv(L12.T)  # u = Ru un,  D12 Ru has orthonormal columns
        self.B2, self.D12 = B2 @ self.Ru, D12 @ self.Ru
        H = D21 @ D21.T
        L21 = np.linalg.cholesky(H)
        self.Ry = np.linalg.inv(L21)  # yn = Ry y
        self.C2, self.D21 = self.Ry @ C2, self.Ry @ D21

    def riccati_x(self, g):
        A, B1, B2, C1, D12 = self.A, self.B1, self.B2, self.C1, self.D12
        Ax = A - B2 @ (D12.T @ C1)
        M = B1 @ B1.T / g**2 - B2 @ B2.T
        Q = C1.T @ (C1 - D12 @ (D12.T @ C1))
        return solve_hamiltonian_are(Ax, M, 0.5 * (Q + Q.T))

    def riccati_y(self, g):
        A, B1, C1, C2, D21 = self.A, self.B1, self.C1, self.C2, self.D21
        Ay = A - (B1 @ D21.T) @ C2
        M = C1.T @ C1 / g**2 - C2.T @ C2
        Q = B1 @ B1.T - (B1 @ D21.T) @ (D21 @ B1.T)
        return solve_hamiltonian_are(Ay.T, M, 0.5 * (Q + Q.T))

    def feasible(self, g):
        return _coupled_riccati_test(self, g)

    def central_controller(self, g, X, Y):
        A, B1, B2, C1, C2, D12, D21 = self.A, self.B1, self.B2, self.C1, self.C2, self.D12, self.D21
        n = A.shape[0]
        F = -(B2.T @ X + D12.T @ C1)
        At = A + B1 @ (B1.T @ X) / g**2
        C2t = C2 + D21 @ (B1.T @ X) / g**2
        Yt = np.linalg.solve((np.eye(n) - X @ Y / g**2).T, Y.T).T  # Y (I - X Y/g^2)^{-1}
        Lt = -(Yt @ C2t.T + B1 @ D21.T)
        Ak = At + B2 @ F + Lt @ C2t
        Bk = -Lt
        Ck = F
        Dk = np.zeros((B2.shape[1], C2.shape[0]))
        # back to un-normalized u, y
        return Ak, Bk @ self.Ry, self.Ru @ Ck, self.Ru @ Dk @ self.Ry


def d11_bound(D11, D12, D21) -> float:
    """``max(||(I - D12 D12^+) D11||, ||D11 (I - D21^+ D21)||)``: no controller makes the norm smaller.

    The part of ``D11`` in output directions the control does not reach
    directly, and in disturbance directions the measurements do not see
    directly (in the normalized coordinates of Glover-Doyle, ``[D1111 D1112]``
    and ``[D1111; D1121]``), is left unchanged by every controller.
    """
    if not np.any(D11):
        return 0.0
    P12 = np.eye(D12.shape[0]) - D12 @ np.linalg.pinv(D12)
    P21 = np.eye(D21.shape[1]) - np.linalg.pinv(D21) @ D21
    return float(max(np.linalg.norm(P12 @ D11, 2), np.linalg.norm(D11 @ P21, 2)))


class GeneralPlant:
    """The gamma test with ``D11 != 0`` (Glover and Doyle 1988; Zhou, Doyle and Glover, "Robust and
    optimal control", 1996, section 17.2), for ``D12`` of full column rank and ``D21`` of full row rank.

    ``gamma`` is achievable iff ``gamma >`` :func:`d11_bound`, and with
    ``D1. = [D11 D12]``, ``R = D1.' D1. - diag(gamma^2 I, 0)``, ``B = [B1 B2]``,
    ``D.1 = [D11; D21]``, ``Rt = D.1 D.1' - diag(gamma^2 I, 0)``, ``C = [C1; C2]``:

    * ``X >= 0`` stabilizing for ``Ax' X + X Ax - X B R^-1 B' X + C1' (I - D1. R^-1 D1.') C1 = 0``,
      ``Ax = A - B R^-1 D1.' C1``;
    * ``Y >= 0`` stabilizing for ``Ay Y + Y Ay' - Y C' Rt^-1 C Y + B1 (I - D.1' Rt^-1 D.1) B1' = 0``,
      ``Ay = A - B1 D.1' Rt^-1 C``;
    * ``rho(X Y) < gamma^2``.

    With ``D11 = 0`` these are the equations of :class:`NormalizedPlant`.
    :meth:`central_controller` needs ``D12' D12 = I`` and ``D21 D21' = I``
    (the matrices of a :class:`NormalizedPlant`).
    """

    def __init__(self, A, B1, B2, C1, C2, D11, D12, D21):
        self.A, self.B1, self.B2, self.C1, self.C2 = A, B1, B2, C1, C2
        self.D11, self.D12, self.D21 = D11, D12, D21
        self.bound = d11_bound(D11, D12, D21)

    def riccati_x(self, g):
        A, B1, C1, D11, D12 = self.A, self.B1, self.C1, self.D11, self.D12
        nw = B1.shape[1]
        B, D1 = np.hstack([B1, self.B2]), np.hstack([D11, D12])
        R = D1.T @ D1
        R[:nw, :nw] -= g**2 * np.eye(nw)
        Ax = A - B @ np.linalg.solve(R, D1.T @ C1)
        M = -B @ np.linalg.solve(R, B.T)
        Q = C1.T @ (C1 - D1 @ np.linalg.solve(R, D1.T @ C1))
        return solve_hamiltonian_are(Ax, 0.5 * (M + M.T), 0.5 * (Q + Q.T))

    def riccati_y(self, g):
        A, B1, C1, D11, D21 = self.A, self.B1, self.C1, self.D11, self.D21
        nz = C1.shape[0]
        C, D1 = np.vstack([C1, self.C2]), np.vstack([D11, D21])
        Rt = D1 @ D1.T
        Rt[:nz, :nz] -= g**2 * np.eye(nz)
        Ay = A - B1 @ D1.T @ np.linalg.solve(Rt, C)
        M = -C.T @ np.linalg.solve(Rt, C)
        Q = B1 @ (B1.T - D1.T @ np.linalg.solve(Rt, D1 @ B1.T))
        return solve_hamiltonian_are(Ay.T, 0.5 * (M + M.T), 0.5 * (Q + Q.T))

    def feasible(self, g):
        if not g > self.bound * (1 + 1e-12):
            return False, None
        return _coupled_riccati_test(self, g)

    def central_controller(self, g, X, Y):
        """The central controller at level ``g`` (Zhou, Doyle and Glover, section 17.2, the parameterization with ``Q = 0``):
        ``(Ak, Bk, Ck, Dk)`` for positive feedback ``u = K y``, in this plant's ``u`` and ``y``.

        ``z`` and ``w`` are first rotated (orthogonal, norm-preserving) so that
        ``D12 = [0; I]`` and ``D21 = [0, I]``; ``X`` and ``Y`` do not change.
        """
        A, B1, B2, C1, C2, D11, D12, D21 = (self.A, self.B1, self.B2, self.C1, self.C2,
                                            self.D11, self.D12, self.D21)
        n, nw, nu, nz, ny = A.shape[0], B1.shape[1], B2.shape[1], C1.shape[0], C2.shape[0]
        U = np.hstack([np.linalg.qr(D12, mode="complete")[0][:, nu:], D12])  # U' D12 = [0; I]
        V = np.hstack([np.linalg.qr(D21.T, mode="complete")[0][:, ny:], D21.T])  # D21 V = [0, I]
        C1, D11, B1 = U.T @ C1, U.T @ D11 @ V, B1 @ V
        D12, D21 = U.T @ D12, D21 @ V
        a, b = nz - nu, nw - ny  # rows of z the control misses, columns of w the measurements miss
        D1111, D1112, D1121, D1122 = D11[:a, :b], D11[:a, b:], D11[a:, :b], D11[a:, b:]
        B, D1r = np.hstack([B1, B2]), np.hstack([D11, D12])
        R = D1r.T @ D1r
        R[:nw, :nw] -= g**2 * np.eye(nw)
        F = -np.linalg.solve(R, D1r.T @ C1 + B.T @ X)
        F12, F2 = F[b:nw], F[nw:]
        C, D1c = np.vstack([C1, C2]), np.vstack([D11, D21])
        Rt = D1c @ D1c.T
        Rt[:nz, :nz] -= g**2 * np.eye(nz)
        L = -np.linalg.solve(Rt.T, (B1 @ D1c.T + Y @ C.T).T).T
        L12, L2 = L[:, a:nz], L[:, nz:]
        G1 = g**2 * np.eye(a) - D1111 @ D1111.T
        G2 = g**2 * np.eye(b) - D1111.T @ D1111
        Dh11 = -D1121 @ D1111.T @ np.linalg.solve(G1, D1112) - D1122
        Dh12 = np.linalg.cholesky(np.eye(nu) - D1121 @ np.linalg.solve(G2, D1121.T))  # Dh12 Dh12'
        Dh21 = np.linalg.cholesky(np.eye(ny) - D1112.T @ np.linalg.solve(G1, D1112)).T  # Dh21' Dh21
        Z = np.linalg.inv(np.eye(n) - Y @ X / g**2)
        Bh2 = Z @ (B2 + L12) @ Dh12
        Ch2 = -Dh21 @ (C2 + F12)
        Bh1 = -Z @ L2 + Bh2 @ np.linalg.solve(Dh12, Dh11)
        Ch1 = F2 + Dh11 @ np.linalg.solve(Dh21, Ch2)
        Ah = A + B @ F + Bh1 @ np.linalg.solve(Dh21, Ch2)
        return Ah, Bh1, Ch1, Dh11


def general_gamma(sc, *, tol: float, info: dict, settle: float = 2e-5, time_limit: float = 50.0):
    """Optimum of a plant with ``D11 != 0`` by :class:`GeneralPlant` bisection: ``(gamma, lower_bound, make_controller)``.

    Singular ``D12`` / ``D21`` are regularized as in :func:`regularize` (with
    zero blocks of ``D11`` for the added outputs and inputs), ``eps`` falling
    a decade at a time until ``gamma(eps)`` settles.  ``lower_bound`` is the
    bisection's infeasible end for a regular plant, :func:`d11_bound` otherwise.
    """
    import time

    t0 = time.perf_counter()
    sing12, sing21 = singular_flags(sc)
    regular = not (sing12 or sing21)
    eps_list = [0.0] if regular else [10.0 ** (-k) for k in range(3, 11)]
    # imaginary-axis conditions (as in regularized_limit): failing them, a regular plant is
    # regularized by eps x outputs and eps state noise (COMPleib JE3)
    state_eps_needed = regular and not axis_conditions_ok(regularize(sc, 0.0)[0])
    if state_eps_needed:
        eps_list = [10.0 ** (-k) for k in range(3, 10)]
    history, best, hi_prev = [], None, None
    solved = []  # (eps, gamma(eps), plant) for every eps solved, in decreasing eps
    for eps in eps_list:
        npl, _ = regularize(sc, eps)
        seps = 0.0
        if eps > 0 and (state_eps_needed or not axis_conditions_ok(npl)):
            seps = eps
            npl, _ = regularize(sc, eps, seps)
        D11 = np.zeros((npl.C1.shape[0], npl.B1.shape[1]))
        D11[: sc.D11.shape[0], : sc.D11.shape[1]] = sc.D11
        # NormalizedPlant's D12 Ru, Ry D21 and scaled B2, C2: the same plant in normalized u and y
        gp = GeneralPlant(npl.A, npl.B1, npl.B2, npl.C1, npl.C2, D11, npl.D12, npl.D21)
        gp.Ru, gp.Ry = npl.Ru, npl.Ry
        lo = max(gp.bound, 0.0)
        hi = max(2.0 * lo, 1.0) if hi_prev is None else hi_prev * (1 + 1e-9)
        try:
            lo, hi, _, it = bisect(gp, lo, hi, tol)
        except RuntimeError:
            if best is None:
                raise
            history.append({"eps": eps, "state_eps": seps, "gamma": None, "note": "no feasible gamma; stopped"})
            break
        history.append({"eps": eps, "state_eps": seps, "gamma": hi, "lower": lo, "iterations": it})
        settled = best is not None and abs(best[1] - hi) <= settle * hi
        if best is not None and hi > best[1] * (1 + settle):
            history[-1]["note"] = "gamma rose (numerical breakdown); stopped"
            break
        best = (eps, hi, lo, gp)
        solved.append((eps, hi, gp))
        hi_prev = hi
        if eps == 0.0 or settled or time.perf_counter() - t0 > time_limit:
            break
    eps, gamma, lo, gp = best
    info["regularization"] = {"D12_singular": sing12, "D21_singular": sing21, "history": history,
                              "settled": settled_flag(history, settle)}
    info["d11_bound"] = d11_bound(sc.D11, sc.D12, sc.D21)
    if regular and not state_eps_needed:
        info["lower_bound_note"] = "Riccati bisection certificate (D11 != 0, Glover-Doyle test)"
        lower = lo
    else:
        info["lower_bound_note"] = "the part of D11 no controller can change"
        lower = info["d11_bound"]
    info["time_riccati"] = time.perf_counter() - t0

    def make_controller(delta, level: int = 0):
        """Central controller at ``gamma(eps) (1 + delta)`` in the scaled plant's ``u``, ``y`` (or None), and that
        level; ``level`` 0 is the smallest eps solved, 1 the next larger one, ... (as :func:`regularized_limit`)."""
        _, gamma_l, gp_l = solved[-1 - level]
        g_t = gamma_l * (1 + delta)
        ok, xy = gp_l.feasible(g_t)
        if not ok:
            return None, g_t
        Ak, Bk, Ck, Dk = gp_l.central_controller(g_t, *xy)
        return (Ak, Bk @ gp_l.Ry, gp_l.Ru @ Ck, gp_l.Ru @ Dk @ gp_l.Ry), g_t

    make_controller.levels = [e for e, _, _ in reversed(solved)]
    make_controller.gammas = [g for _, g, _ in reversed(solved)]
    return gamma, lower, make_controller


def _quasi_triangular_eigvals(T):
    """Eigenvalues of a real quasi-upper-triangular Schur factor (1x1 and 2x2 diagonal blocks)."""
    m = T.shape[0]
    ev = np.empty(m, complex)
    i = 0
    while i < m:
        if i + 1 < m and T[i + 1, i] != 0.0:
            a, b, c, d = T[i, i], T[i, i + 1], T[i + 1, i], T[i + 1, i + 1]
            tr, det = a + d, a * d - b * c
            disc = complex(tr * tr / 4 - det)
            r = np.sqrt(disc)
            ev[i], ev[i + 1] = tr / 2 + r, tr / 2 - r
            i += 2
        else:
            ev[i] = T[i, i]
            i += 1
    return ev


def _hamiltonian_axis_ok(A, M, Q):
    H = np.block([[A, M], [-Q, -A.T]])
    ev = np.linalg.eigvals(H)
    return not np.any(_on_axis(ev, max(np.linalg.norm(H, 1), 1.0)))


def singular_flags(sc, tol: float = 1e-8):
    """(D12 lacks full column rank, D21 lacks full row rank), relative to the unit-norm scaled channels."""
    nu, ny = sc.B2.shape[1], sc.C2.shape[0]
    s12 = np.linalg.svd(sc.D12, compute_uv=False)
    s21 = np.linalg.svd(sc.D21, compute_uv=False)
    return bool(s12.size < nu or s12.min() < tol), bool(s21.size < ny or s21.min() < tol)


def regularize(sc, eps: float, state_eps: float = 0.0):
    """The eps-augmented plant (see module docstring) as a :class:`NormalizedPlant`, and flags."""
    A, B1, B2, C1, C2, D12, D21 = sc.A, sc.B1, sc.B2, sc.C1, sc.C2, sc.D12, sc.D21
    n, nu, ny = A.shape[0], B2.shape[1], C2.shape[0]
    sing12, sing21 = singular_flags(sc)
    if sing12 and eps > 0:
        C1 = np.vstack([C1, np.zeros((nu, n))])
        D12 = np.vstack([D12, eps * np.eye(nu)])
    if sing21 and eps > 0:
        B1 = np.hstack([B1, np.zeros((n, ny))])
        D21 = np.hstack([D21, eps * np.eye(ny)])
    if state_eps > 0:
        C1 = np.vstack([C1, state_eps * np.eye(n)])
        D12 = np.vstack([D12, np.zeros((n, nu))])
        B1 = np.hstack([B1, state_eps * np.eye(n)])
        D21 = np.hstack([D21, np.zeros((ny, n))])
    return NormalizedPlant(A, B1, B2, C1, C2, D12, D21), (sing12, sing21)


def axis_conditions_ok(npl: NormalizedPlant) -> bool:
    """Imaginary-axis conditions of the X and Y problems (Hamiltonians at gamma = inf)."""
    A, B2, C1, D12 = npl.A, npl.B2, npl.C1, npl.D12
    Ax = A - B2 @ (D12.T @ C1)
    ok_x = _hamiltonian_axis_ok(Ax, -B2 @ B2.T, C1.T @ (C1 - D12 @ (D12.T @ C1)))
    B1, C2, D21 = npl.B1, npl.C2, npl.D21
    Ay = A - (B1 @ D21.T) @ C2
    ok_y = _hamiltonian_axis_ok(Ay.T, -C2.T @ C2, B1 @ B1.T - (B1 @ D21.T) @ (D21 @ B1.T))
    return ok_x and ok_y


def full_information_bound(A, B1, B2, C1, D12, hi: float, tol: float) -> float | None:
    """The lower end of :func:`full_information_bracket` (None where that is None)."""
    br = full_information_bracket(A, B1, B2, C1, D12, hi, tol)
    return None if br is None else br[0]


def full_information_bracket(A, B1, B2, C1, D12, hi: float, tol: float) -> tuple[float, float] | None:
    """A lower bound of the output-feedback optimum: the full-information (state-feedback) optimum.

    Any controller of the output-feedback problem is also a full-information
    controller (it may use ``x`` and ``w``), so the optimum of the
    full-information problem bounds the output-feedback optimum from below.
    With ``D11 = 0`` and ``D12`` of full column rank, ``gamma`` is achievable by
    full information iff the X Riccati equation of the module docstring has a
    stabilizing solution ``X >= 0`` (DGKF).  Returns ``(lo, hi)``: the
    bisection bracket of the full-information optimum, ``lo`` infeasible and
    ``hi`` feasible, ``hi - lo <= tol * hi``; or None when the bound does
    not apply: ``D12`` rank deficient, a Hamiltonian eigenvalue on the
    imaginary axis at ``gamma = inf`` (the equation then fails for every
    ``gamma`` and says nothing), or already infeasible at ``hi`` (``hi`` is an
    achieved upper bound, so that would be a numerical failure).
    """
    s = np.linalg.svd(D12, compute_uv=False)
    if s.size < B2.shape[1] or s.min() < 1e-8 * max(s.max(), 1e-300):
        return None
    Ru = np.linalg.inv(np.linalg.cholesky(D12.T @ D12).T)
    B2n, D12n = B2 @ Ru, D12 @ Ru
    Ax = A - B2n @ (D12n.T @ C1)
    Q = C1.T @ (C1 - D12n @ (D12n.T @ C1))
    Q = 0.5 * (Q + Q.T)
    if not _hamiltonian_axis_ok(Ax, -B2n @ B2n.T, Q):
        return None

    def feasible(g):
        X = solve_hamiltonian_are(Ax, B1 @ B1.T / g**2 - B2n @ B2n.T, Q)
        return X is not None and _psd(X)

    if not feasible(hi):
        return None
    lo = 0.0
    while hi - lo > tol * hi:
        mid = _midpoint(lo, hi)
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    return lo, hi


def _midpoint(lo: float, hi: float) -> float:
    """The next gamma of a bisection on ``[lo, hi]``: arithmetic while the bracket is wide, then geometric."""
    return 0.5 * (lo + hi) if lo <= 0 or hi / lo > 4 else float(np.sqrt(lo * hi))


def one_sided_bounds(sc, hi: float, tol: float) -> dict:
    """``{"full_information": b or None, "full_control": b or None}``: lower bounds of the optimum.

    Full control is the dual problem (the controller may act on every state
    and output; the bound applies when ``D21`` has full row rank), computed as
    the full-information bound of the transposed plant.  Both need ``D11 = 0``.
    """
    fi = full_information_bound(sc.A, sc.B1, sc.B2, sc.C1, sc.D12, hi, tol)
    fc = full_information_bound(sc.A.T, sc.C1.T, sc.C2.T, sc.B1.T, sc.D21.T, hi, tol)
    return {"full_information": fi, "full_control": fc}


def exact_singular_limit(sc, hi: float, tol: float) -> dict | None:
    """The optimum of a problem singular on one side only, when that side is "ideal": ``{...}`` or None.

    Filter side (``D21`` rank deficient, ``D12`` of full column rank, ``D11 = 0``):
    if the disturbance-to-measurement system ``(A, B1, C2, D21)`` is left
    invertible and all its invariant zeros lie in the open left half plane,
    the disturbance can be reconstructed from the measurements arbitrarily
    well (high-gain observers), and the output-feedback infimum equals the
    full-information optimum (Stoorvogel, "The H-infinity control problem: a
    state space approach", 1992: the dual quadratic matrix inequality is then
    solved by ``Q = 0``, which leaves the coupling condition free; the same
    statement in B. M. Chen, "Robust and H-infinity control", 2000).  The
    infimum is then not attained: controllers approach it as their gains grow.
    The control side is the dual statement (``D12`` deficient, ``D21`` of full
    row rank, ``(A, B2, C1, D12)`` right invertible and minimum phase: the
    full-control optimum).  Checked on COMPleib: the Gahinet-Apkarian LMI
    optimum agrees with the full-information optimum to 2e-5 on AC16, BDT1,
    DIS1, DIS4, HE3, NN15 and PSM, and the full-information optimum is the
    known full-order value of HF1 (1/sqrt 5) and CM4 (sqrt(2/3)).

    Returns ``{"side", "lower", "gamma", "zeros", "max_zero_real"}`` (``lower``
    and ``gamma`` the bisection bracket of that optimum), or None when neither
    side qualifies (both or neither singular, not invertible, a zero in the
    closed right half plane, or the one-sided bound does not apply).
    """
    from ..systems.zeros import is_minimum_phase, left_invertible_zeros

    if np.any(sc.D11 != 0):
        return None
    sing12, sing21 = singular_flags(sc)
    if sing12 == sing21:
        return None
    if sing21:
        side, zs = "filter", left_invertible_zeros(sc.A, sc.B1, sc.C2, sc.D21)
    else:
        side, zs = "control", left_invertible_zeros(sc.A.T, sc.C1.T, sc.B2.T, sc.D12.T)
    if not (zs.left_invertible and is_minimum_phase(zs.zeros, sc.A)):
        return None
    if side == "filter":
        br = full_information_bracket(sc.A, sc.B1, sc.B2, sc.C1, sc.D12, hi, tol)
    else:
        br = full_information_bracket(sc.A.T, sc.C1.T, sc.C2.T, sc.B1.T, sc.D21.T, hi, tol)
    if br is None:
        return None
    z = zs.zeros
    return {"side": side, "lower": br[0], "gamma": br[1], "zeros": int(z.size),
            "max_zero_real": float(np.max(z.real)) if z.size else None}


def bisect(npl: NormalizedPlant, lo: float, hi: float, tol: float, max_iter: int = 200):
    """gamma-bisection on [lo, hi] (hi grown until feasible).  Returns (lo, hi, (X, Y) at hi, iterations)."""
    it = 0
    ok, XY = npl.feasible(hi)
    while not ok:
        lo, hi = hi, hi * 4.0
        it += 1
        if hi > 1e12:
            raise RuntimeError("Riccati gamma-iteration: no feasible gamma below 1e12")
        ok, XY = npl.feasible(hi)
    if lo >= hi:
        lo = 0.0
    while hi - lo > tol * hi and it < max_iter:
        mid = _midpoint(lo, hi)
        ok, xy = npl.feasible(mid)
        if ok:
            hi, XY = mid, xy
        else:
            lo = mid
        it += 1
    return lo, hi, XY, it


def settled_flag(history, settle):
    g = [h["gamma"] for h in history if h.get("gamma") is not None]
    return len(g) >= 2 and abs(g[-1] - g[-2]) <= settle * g[-1]


def regularized_limit(sc, *, tol: float = 1e-6, info: dict, eps_list=None, settle: float = 2e-5, time_limit: float = 50.0):
    """gamma for eps = 1e-3, 1e-4, ... until two successive values agree to ``settle`` (relative).

    Returns ``(gamma, lower_bound, controller_in_scaled_coordinates)``.
    """
    import time

    t0 = time.perf_counter()
    if np.any(sc.D11 != 0):
        raise RuntimeError("regularized_limit is for D11 = 0; plants with D11 != 0 use general_gamma")
    if eps_list is None:
        eps_list = [10.0 ** (-k) for k in range(3, 13)]
    sing12, sing21 = singular_flags(sc)
    regular = not (sing12 or sing21)
    npl0 = regularize(sc, 0.0)[0] if regular else None
    history = []
    state_eps_needed = False
    if regular:
        eps_list = [0.0]
        state_eps_needed = not axis_conditions_ok(npl0)
        if state_eps_needed:
            eps_list = [10.0 ** (-k) for k in range(3, 10)]
    best = None
    solved = []  # (eps, gamma(eps), plant) for every eps solved, in decreasing eps
    hi_prev = None
    for eps in eps_list:
        npl, _ = regularize(sc, eps)
        seps = 0.0
        if eps > 0 and (state_eps_needed or not axis_conditions_ok(npl)):
            state_eps_needed = True
            seps = eps
            npl, _ = regularize(sc, eps, seps)
        if hi_prev is None:
            lo, hi = 0.0, 1.0
        else:
            # gamma(eps) decreases with eps and usually changes little: try a narrow bracket first
            lo, hi = hi_prev * (1 - 1e-2), hi_prev * (1 + 1e-9)
            ok, _ = npl.feasible(lo)
            if ok:
                hi, lo = lo, 0.0
        try:
            lo, hi, XY, it = bisect(npl, lo, hi, tol)
        except RuntimeError:
            if best is None:
                raise
            history.append({"eps": eps, "state_eps": seps, "gamma": None, "note": "Riccati numerically singular; stopped"})
            break
        if best is not None and hi > best[1] * (1 + settle):
            # gamma(eps) can only decrease as eps does: an increase is numerical breakdown
            history.append({"eps": eps, "state_eps": seps, "gamma": None,
                            "note": f"gamma rose to {hi:.6g} (numerical breakdown); stopped"})
            break
        history.append({"eps": eps, "state_eps": seps, "gamma": hi, "lower": lo, "iterations": it})
        solved.append((eps, hi, npl))
        settled = best is not None and abs(best[1] - hi) <= settle * hi
        best = (eps, hi, lo, npl, XY)
        hi_prev = hi
        if eps == 0.0 or settled or time.perf_counter() - t0 > time_limit:
            break
    eps, gamma, lo, npl, XY = best
    info["regularization"] = {
        "D12_singular": sing12,
        "D21_singular": sing21,
        "state_eps": state_eps_needed,
        "history": history,
        "settled": settled_flag(history, settle),
    }
    def make_controller(delta, level: int = 0):
        """Central controller at gamma(eps) (1 + delta) in scaled coordinates, or None, and that level.

        ``level`` 0 is the smallest eps solved, 1 the next larger one, ...: larger eps give
        larger gamma but better conditioned controllers (smaller observer gains).
        """
        eps_l, gamma_l, npl_l = solved[-1 - level]
        g_t = gamma_l * (1 + delta)
        ok, xy = npl_l.feasible(g_t)
        return (npl_l.central_controller(g_t, *xy), g_t) if ok else (None, g_t)

    make_controller.levels = [e for e, _, _ in reversed(solved)]
    make_controller.gammas = [g for _, g, _ in reversed(solved)]

    if eps == 0.0:
        lower = lo
        info["lower_bound_note"] = "Riccati bisection certificate (regular problem)"
    else:
        # the bracket's lower end bounds the regularized problem only; the one-sided problems
        # (full information, full control) bound the original singular one from below
        sides = one_sided_bounds(sc, gamma, tol)
        info["one_sided_bounds"] = sides
        known = [b for b in sides.values() if b is not None]
        lower = max(known) if known else 0.0
        info["lower_bound_note"] = (
            "largest one-sided optimum (full information / full control) of the original plant"
            if known
            else "no certificate for the singular original problem (neither one-sided bound applies)"
        )
        exact = exact_singular_limit(sc, gamma, tol)
        if exact is not None and exact["gamma"] > gamma * (1 + settle):
            # the regularized optimum bounds the infimum from above: this would contradict the theory
            info["singular_limit_rejected"] = dict(exact, regularized_gamma=gamma)
        elif exact is not None:
            info["singular_limit"] = dict(exact, regularized_gamma=gamma)
            gamma, lower = exact["gamma"], max(lower, exact["lower"])
            info["lower_bound_note"] = (
                f"exact singular limit: the {exact['side']} side is left invertible with no zeros in the "
                "closed right half plane, so the optimum is the one-sided optimum (an infimum, not attained)"
            )
    info["time_riccati"] = time.perf_counter() - t0
    return gamma, lower, make_controller
