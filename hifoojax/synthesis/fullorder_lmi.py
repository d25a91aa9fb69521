"""Bounded-real-lemma LMIs of the full-order H-infinity problem, solved with Clarabel.

Gahinet & Apkarian (1994): for a plant with ``D22 = 0`` a full-order
controller with closed-loop norm ``< gamma`` exists iff there are symmetric
``R, S`` with::

    [N_R 0; 0 I]' [A R + R A'   R C1'   B1 ] [N_R 0; 0 I]  < 0,   N_R = basis of ker [B2', D12']
                  [C1 R        -g I     D11]
                  [B1'          D11'   -g I]

    [N_S 0; 0 I]' [A' S + S A   S B1    C1'] [N_S 0; 0 I]  < 0,   N_S = basis of ker [C2, D21]
                  [B1' S       -g I     D11']
                  [C1           D11    -g I]

    [R I; I S] >= 0.

No rank assumption on ``D12``/``D21`` is needed (singular problems are
covered).  The infimum of ``g`` is computed by one SDP (minimize ``g``).

Clarabel's ``PSDTriangleCone(k)`` holds ``svec(M)``: the upper triangle of
``M`` stacked column by column, ``(M00, sqrt2 M01, M11, sqrt2 M02, ...)``;
constraints read ``A x + s = b`` with ``s`` in the cone, so an LMI
``F0 + sum_i x_i F_i >= 0`` enters as ``b = svec(F0)``, ``A[:, i] = -svec(F_i)``.

A controller is reconstructed from ``(R, S)`` by the projection-lemma route:
the closed-loop Lyapunov matrix ``Xcl`` is built from ``R, S`` and the
(then convex) closed-loop bounded-real LMI is solved for the controller
matrix ``Theta = [Ak Bk; Ck Dk]``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

SQRT2 = np.sqrt(2.0)


def _triu_index(k: int):
    """Row/column indices of the svec ordering (upper triangle, column by column) and the weights."""
    rows, cols = [], []
    for c in range(k):
        for r in range(c + 1):
            rows.append(r)
            cols.append(c)
    rows, cols = np.array(rows, dtype=int), np.array(cols, dtype=int)
    w = np.where(rows == cols, 1.0, SQRT2)
    return rows, cols, w


def svec(M: np.ndarray) -> np.ndarray:
    r, c, w = _triu_index(M.shape[0])
    return w * M[r, c]


def smat(v: np.ndarray, k: int) -> np.ndarray:
    r, c, w = _triu_index(k)
    M = np.zeros((k, k))
    M[r, c] = v / w
    M[c, r] = v / w
    return M


def null_basis(M: np.ndarray, tol: float | None = None) -> np.ndarray:
    """Orthonormal basis of the null space of ``M`` (columns), by the SVD."""
    u, s, vt = np.linalg.svd(M, full_matrices=True)
    if tol is None:
        tol = max(M.shape) * np.finfo(float).eps * (s[0] if s.size else 0.0)
    rank = int(np.sum(s > tol))
    return vt[rank:].T.copy()


class _LMIBuilder:
    """Accumulates affine symmetric-matrix constraints ``F(x) >= 0`` over named variables."""

    def __init__(self):
        self.nvar = 0
        self.blocks = []  # (k, b (m,), list of (col index array, values (m, ncols)))
        self.sym_vars = {}

    def add_sym(self, name: str, n: int) -> slice:
        m = n * (n + 1) // 2
        s = slice(self.nvar, self.nvar + m)
        self.sym_vars[name] = (s, n)
        self.nvar += m
        return s

    def add_scalar(self) -> int:
        i = self.nvar
        self.nvar += 1
        return i

    def add_free(self, m: int) -> slice:
        s = slice(self.nvar, self.nvar + m)
        self.nvar += m
        return s

    @staticmethod
    def sym_he_images(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """``svec(P' E Q + Q' E P)`` for every basis element ``E`` of symmetric n x n matrices.

        Basis element for ``(i, j), i <= j`` (variable ordering as ``_triu_index``):
        ``E = e_i e_j' + e_j e_i'`` for ``i < j`` and ``e_i e_i'`` for ``i = j``.
        Returns an array ``(m_out, m_var)``.
        """
        n, k = P.shape
        r, c, w = _triu_index(k)
        vi, vj, _ = _triu_index(n)
        # T[i, j, m] = P[i, r] Q[j, c] + Q[j, r] P[i, c] = svec-unscaled(p_i q_j' + q_j p_i')
        out = np.empty((r.size, vi.size))
        Pr, Pc, Qr, Qc = P[:, r], P[:, c], Q[:, r], Q[:, c]
        for i in range(n):
            sel = np.flatnonzero(vi == i)  # variables (i, j), j >= i
            js = vj[sel]
            Tij = Pr[i][None, :] * Qc[js] + Qr[js] * Pc[i][None, :]
            Tji = Pr[js] * Qc[i][None, :] + Qr[i][None, :] * Pc[js]
            val = Tij + Tji
            diag = js == i
            val[diag] = Tij[diag]
            out[:, sel] = (val * w[None, :]).T
        return out

    def add_lmi(self, k: int, F0: np.ndarray, terms):
        """Constraint ``F0 + sum terms >= 0``; each term is ``(cols, svec_images)`` with images ``(m, len(cols))``."""
        self.blocks.append((k, svec(0.5 * (F0 + F0.T)), terms))

    def solve(self, q: np.ndarray, settings=None):
        import clarabel

        rows_A, cols_A, vals_A, b_all, cones = [], [], [], [], []
        off = 0
        for k, b, terms in self.blocks:
            m = b.size
            for cols, img in terms:
                cols = np.atleast_1d(np.asarray(cols))
                img = np.asarray(img).reshape(m, cols.size)
                rr, cc = np.nonzero(img)
                rows_A.append(rr + off)
                cols_A.append(cols[cc])
                vals_A.append(-img[rr, cc])
            b_all.append(b)
            cones.append((clarabel.PSDTriangleConeT(k) if not hasattr(clarabel, "PSDTriangleCone") else clarabel.PSDTriangleCone(k)))
            off += m
        Amat = sp.csc_matrix(
            (np.concatenate(vals_A), (np.concatenate(rows_A), np.concatenate(cols_A))), shape=(off, self.nvar)
        )
        P = sp.csc_matrix((self.nvar, self.nvar))
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.max_iter = 400
        st.tol_gap_abs = 1e-10
        st.tol_gap_rel = 1e-10
        st.tol_feas = 1e-10
        if settings:
            for key, val in settings.items():
                setattr(st, key, val)
        solver = clarabel.DefaultSolver(P, np.asarray(q, float), Amat, np.concatenate(b_all), cones, st)
        sol = solver.solve()
        return sol

    def sym_value(self, x, name):
        s, n = self.sym_vars[name]
        v = np.asarray(x)[s]
        vi, vj, _ = _triu_index(n)
        M = np.zeros((n, n))
        M[vi, vj] = v
        M[vj, vi] = v
        return M


def _sym_images_direct(n: int, k: int, place) -> np.ndarray:
    """svec images of basis elements placed into a k x k matrix by ``place(E)``."""
    vi, vj, _ = _triu_index(n)
    out = np.empty((k * (k + 1) // 2, vi.size))
    for t, (i, j) in enumerate(zip(vi, vj)):
        E = np.zeros((n, n))
        E[i, j] = E[j, i] = 1.0
        out[:, t] = svec(place(E))
    return out


def _status_ok(sol) -> bool:
    return str(sol.status) in ("Solved", "AlmostSolved", "SolverStatus.Solved", "SolverStatus.AlmostSolved")


class LMIData:
    """Pre-computed projections of one (scaled) plant."""

    def __init__(self, A, B1, B2, C1, C2, D11, D12, D21):
        self.A, self.B1, self.B2, self.C1, self.C2 = A, B1, B2, C1, C2
        self.D11, self.D12, self.D21 = D11, D12, D21
        n, nw, nz = A.shape[0], B1.shape[1], C1.shape[0]
        self.n, self.nw, self.nz = n, nw, nz
        NR = null_basis(np.hstack([B2.T, D12.T]))  # (n+nz) x kR
        NS = null_basis(np.hstack([C2, D21]))  # (n+nw) x kS
        self.NR, self.NS = NR, NS
        self.R1, self.R2 = NR[:n], NR[n:]
        self.S1, self.S2 = NS[:n], NS[n:]


def build_xy_lmi(d: LMIData, *, fixed_gamma: float | None = None, margin: bool = False):
    """Build the Gahinet-Apkarian LMIs.  Returns (builder, q) where the objective is gamma (or -margin)."""
    n, nw, nz = d.n, d.nw, d.nz
    bld = _LMIBuilder()
    sR = bld.add_sym("R", n)
    sS = bld.add_sym("S", n)
    ig = None if fixed_gamma is not None else bld.add_scalar()
    it = bld.add_scalar() if margin else None
    g0 = 0.0 if fixed_gamma is None else fixed_gamma

    # LMI 1 (negated: -L1 >= 0), variable R
    kR = d.NR.shape[1]
    k1 = kR + nw
    P = np.zeros((n, k1))
    P[:, :kR] = d.R1
    Q = np.zeros((n, k1))
    Q[:, :kR] = d.A.T @ d.R1 + d.C1.T @ d.R2
    imgR = -bld.sym_he_images(P, Q)
    F0 = np.zeros((k1, k1))
    F0[:kR, kR:] = -(d.R1.T @ d.B1 + d.R2.T @ d.D11)
    F0[kR:, :kR] = F0[:kR, kR:].T
    Fg = np.zeros((k1, k1))
    Fg[:kR, :kR] = d.R2.T @ d.R2
    Fg[kR:, kR:] = np.eye(nw)
    terms = [(np.arange(sR.start, sR.stop), imgR)]
    F0 = F0 + g0 * Fg
    if ig is not None:
        terms.append((np.array([ig]), svec(Fg)[:, None]))
    if it is not None:
        terms.append((np.array([it]), -svec(np.eye(k1))[:, None]))
    bld.add_lmi(k1, F0, terms)

    # LMI 2 (negated), variable S
    kS = d.NS.shape[1]
    k2 = kS + nz
    P = np.zeros((n, k2))
    P[:, :kS] = d.S1
    Q = np.zeros((n, k2))
    Q[:, :kS] = d.A @ d.S1 + d.B1 @ d.S2
    imgS = -bld.sym_he_images(P, Q)
    F0 = np.zeros((k2, k2))
    F0[:kS, kS:] = -(d.S1.T @ d.C1.T + d.S2.T @ d.D11.T)
    F0[kS:, :kS] = F0[:kS, kS:].T
    Fg = np.zeros((k2, k2))
    Fg[:kS, :kS] = d.S2.T @ d.S2
    Fg[kS:, kS:] = np.eye(nz)
    terms = [(np.arange(sS.start, sS.stop), imgS)]
    F0 = F0 + g0 * Fg
    if ig is not None:
        terms.append((np.array([ig]), svec(Fg)[:, None]))
    if it is not None:
        terms.append((np.array([it]), -svec(np.eye(k2))[:, None]))
    bld.add_lmi(k2, F0, terms)

    # coupling [R I; I S] >= 0  (>= t I with a margin)
    k3 = 2 * n
    F0 = np.zeros((k3, k3))
    F0[:n, n:] = np.eye(n)
    F0[n:, :n] = np.eye(n)
    imgRc = _sym_images_direct(n, k3, lambda E: np.block([[E, np.zeros((n, n))], [np.zeros((n, n)), np.zeros((n, n))]]))
    imgSc = _sym_images_direct(n, k3, lambda E: np.block([[np.zeros((n, n)), np.zeros((n, n))], [np.zeros((n, n)), E]]))
    terms = [(np.arange(sR.start, sR.stop), imgRc), (np.arange(sS.start, sS.stop), imgSc)]
    if it is not None:
        terms.append((np.array([it]), -svec(np.eye(k3))[:, None]))
    bld.add_lmi(k3, F0, terms)

    q = np.zeros(bld.nvar)
    if ig is not None:
        q[ig] = 1.0
    if it is not None:
        q[it] = -1.0
        # keep R, S bounded when maximizing the margin: tiny trace penalty
        vi, vj, _ = _triu_index(n)
        diag = np.flatnonzero(vi == vj)
        q[sR.start + diag] = 1e-6
        q[sS.start + diag] = 1e-6
    return bld, q, ig, it


def solve_gamma(d: LMIData):
    """Minimize gamma.  Returns (gamma, R, S, solver_status, dual_objective)."""
    bld, q, ig, _ = build_xy_lmi(d)
    sol = bld.solve(q)
    if not _status_ok(sol):
        raise RuntimeError(f"Clarabel did not solve the full-order LMI: status {sol.status}")
    x = np.asarray(sol.x)
    dual = float(getattr(sol, "obj_val_dual", x[ig]))
    return float(x[ig]), bld.sym_value(x, "R"), bld.sym_value(x, "S"), str(sol.status), dual


def solve_at_gamma(d: LMIData, gamma: float, *, tmax: float = 1.0):
    """Feasibility at a fixed gamma, maximizing a common margin ``t`` (capped at ``tmax``)."""
    bld, q, _, it = build_xy_lmi(d, fixed_gamma=gamma, margin=True)
    sol = bld.solve(q)
    if not _status_ok(sol):
        return None
    x = np.asarray(sol.x)
    return bld.sym_value(x, "R"), bld.sym_value(x, "S"), float(x[it])


def closed_loop_lyapunov(R: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``Xcl = [S N; N' X22]`` with ``Xcl^{-1} = [R M; M' *]`` and ``N M' = I - S R``.

    From ``Xcl [R I; M' 0] = [I S; 0 N']``: ``Xcl = [S, N; N', -N' R M^-T]``.  The factors split
    ``I - S R = U diag(s) V'`` evenly, ``N = U s^(1/2)``, ``M = V s^(1/2)``: with ``M = I`` (as before)
    ``N = I - S R`` carries all of its spread, and the closed-loop Lyapunov matrix of a generic regular
    plant had eigenvalues from 1e-3 to 6e7, too ill-conditioned for the controller LMI (Clarabel
    NumericalError, no controller).
    """
    U, sv, Vt = np.linalg.svd(np.eye(R.shape[0]) - S @ R)
    root = np.sqrt(np.maximum(sv, np.finfo(float).tiny))
    N = U * root[None, :]
    Minv_T = Vt.T / root[None, :]  # M^-T = V diag(s)^(-1/2)
    X = np.block([[S, N], [N.T, -N.T @ R @ Minv_T]])
    return 0.5 * (X + X.T)


def controller_from_lyapunov(d: LMIData, Xcl: np.ndarray, gamma_cap: float):
    """Solve the closed-loop BRL with ``Xcl`` fixed for ``Theta`` (and gamma <= cap, with a margin).

    Returns ``(Ak, Bk, Ck, Dk, gamma_c)`` or ``None``.
    """
    A, B1, B2, C1, C2, D11, D12, D21 = d.A, d.B1, d.B2, d.C1, d.C2, d.D11, d.D12, d.D21
    n, nw, nz = d.n, d.nw, d.nz
    nu, ny = B2.shape[1], C2.shape[0]
    A0 = np.block([[A, np.zeros((n, n))], [np.zeros((n, 2 * n))]])
    B0 = np.block([[np.zeros((n, n)), B2], [np.eye(n), np.zeros((n, nu))]])
    C0 = np.block([[np.zeros((n, n)), np.eye(n)], [C2, np.zeros((ny, n))]])
    B10 = np.vstack([B1, np.zeros((n, nw))])
    C10 = np.hstack([C1, np.zeros((nz, n))])
    D120 = np.hstack([np.zeros((nz, n)), D12])
    D210 = np.vstack([np.zeros((n, nw)), D21])
    ncl = 2 * n
    k = ncl + nw + nz
    # Psi(gamma) + He(Pl' Theta Pr) < 0 with Pl = [B0' Xcl, 0, D120'], Pr = [C0, D210, 0]
    Psi = np.zeros((k, k))
    Psi[:ncl, :ncl] = A0.T @ Xcl + Xcl @ A0
    Psi[:ncl, ncl : ncl + nw] = Xcl @ B10
    Psi[:ncl, ncl + nw :] = C10.T
    Psi[ncl : ncl + nw, ncl + nw :] = D11.T
    Psi = np.triu(Psi) + np.triu(Psi, 1).T
    Fg = np.zeros((k, k))
    Fg[ncl:, ncl:] = np.eye(nw + nz)
    Pl = np.hstack([B0.T @ Xcl, np.zeros((n + nu, nw)), D120.T])  # (n+nu) x k
    Pr = np.hstack([C0, D210, np.zeros((n + ny, nz))])  # (n+ny) x k
    bld = _LMIBuilder()
    sth = bld.add_free((n + nu) * (n + ny))
    ig = bld.add_scalar()
    it = bld.add_scalar()
    r, c, w = _triu_index(k)
    # image of Theta_{ab}: He(Pl[a]' Pr[b]) -> svec
    a_idx, b_idx = np.meshgrid(np.arange(n + nu), np.arange(n + ny), indexing="ij")
    a_idx, b_idx = a_idx.ravel(), b_idx.ravel()
    img = (Pl[a_idx][:, r] * Pr[b_idx][:, c] + Pr[b_idx][:, r] * Pl[a_idx][:, c]) * w[None, :]
    # -(Psi + gamma Fg... ) : the BRL is [Psi - gamma Fg + He] <= -t I  ->  -Psi + gamma Fg - He - t I >= 0
    terms = [
        (np.arange(sth.start, sth.stop), -img.T),
        (np.array([ig]), svec(Fg)[:, None]),
        (np.array([it]), -svec(np.eye(k))[:, None]),
    ]
    bld.add_lmi(k, -Psi, terms)
    # gamma <= cap, t <= 1e-6 * cap ... as 1x1 PSD cones
    bld.add_lmi(1, np.array([[gamma_cap]]), [(np.array([ig]), -np.ones((1, 1)))])
    # bound on Theta entries: ||Theta||_F small-ish through t-tradeoff: maximize t - 1e-9 gamma
    q = np.zeros(bld.nvar)
    q[it] = -1.0
    q[ig] = 0.0
    # cap t so the problem stays bounded
    bld.add_lmi(1, np.array([[1e-3 * gamma_cap]]), [(np.array([it]), -np.ones((1, 1)))])
    sol = bld.solve(q)
    if not _status_ok(sol):
        return None
    x = np.asarray(sol.x)
    Th = x[sth].reshape(n + nu, n + ny)
    return Th[:n, :n], Th[:n, n:], Th[n:, :n], Th[n:, n:], float(x[ig]), float(x[it])
