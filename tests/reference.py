"""Independent references for tests: SLICOT AB13DD (via slycot) and dense frequency sweeps.

Nothing here uses hifoojax's own norm code.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla


def ab13dd(A, B, C, D, equilibrate: bool = True, tol: float = 1e-12) -> tuple[float, float]:
    """SLICOT AB13DD L-infinity norm (= H-infinity for stable A) and peak frequency."""
    import slycot

    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    out = slycot.ab13dd("C", "I", "S" if equilibrate else "N", "D", n, m, p, A, np.eye(n), B, C, D, tol)
    return float(out[0]), float(out[1])


def sigma_max_at(A, B, C, D, omega: float) -> float:
    """``sigma_max(C (j w I - A)^-1 B + D)`` by a dense complex solve (``omega = inf`` gives ``D``)."""
    if np.isinf(omega):
        return float(np.linalg.norm(D, 2))
    n = A.shape[0]
    T = C @ np.linalg.solve(1j * omega * np.eye(n) - A, B) + D
    return float(np.linalg.norm(T, 2))


def sweep_lower_bound(A, B, C, D, npoints: int = 2000) -> tuple[float, float]:
    """A certain lower bound of the H-infinity norm: dense log sweep plus poles, refined by golden search.

    Every frequency's response is formed in the Schur basis; its full SVD is skipped
    where the upper bound ``min(||G||_F, sqrt(||G||_1 ||G||_inf))`` shows it cannot
    be among the five largest gains found (those seed the refinement), so the result
    is that of evaluating every frequency exactly.
    """
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    n = A.shape[0]
    T, Z = sla.schur(A.astype(complex), output="complex")
    Bt, Ct = Z.conj().T @ B, C @ Z

    def response(w):
        if np.isinf(w):
            return D.astype(complex)
        return Ct @ sla.solve_triangular(1j * w * np.eye(n) - T, Bt) + D

    def sig(w):
        return float(np.linalg.norm(response(w), 2))

    def upper(G):
        return min(np.linalg.norm(G, "fro"), np.sqrt(np.linalg.norm(G, 1) * np.linalg.norm(G, np.inf)))

    poles = np.diag(T)
    mags = np.abs(poles)
    lo, hi = max(mags.min(), 1e-8) / 100, max(mags.max(), 1e-6) * 100
    ws = np.concatenate([[0.0, np.inf], np.geomspace(lo, hi, npoints), np.abs(poles.imag), mags])
    responses_bound = np.array([upper(response(w)) for w in ws])
    vals = np.full(ws.shape, -np.inf)
    for i in np.argsort(-responses_bound, kind="stable"):
        top5 = np.sort(vals)[-5]
        if responses_bound[i] * (1 + 1e-12) <= top5:
            break  # this and every later frequency is below the five largest gains
        vals[i] = sig(ws[i])
    best_i = int(np.argmax(vals))
    best, wbest = vals[best_i], ws[best_i]
    # golden-section refinement in log w around the top few candidates (one new evaluation per step)
    g = (np.sqrt(5) - 1) / 2
    for i in np.argsort(vals)[-5:]:
        w = ws[i]
        if not np.isfinite(vals[i]) or not np.isfinite(w) or w <= 0:
            continue
        a, b = np.log(w) - 0.05, np.log(w) + 0.05
        c1, c2 = b - g * (b - a), a + g * (b - a)
        s1, s2 = sig(np.exp(c1)), sig(np.exp(c2))
        for _ in range(80):
            if s1 > s2:
                b, c2, s2 = c2, c1, s1
                c1 = b - g * (b - a)
                s1 = sig(np.exp(c1))
            else:
                a, c1, s1 = c1, c2, s2
                c2 = a + g * (b - a)
                s2 = sig(np.exp(c2))
        wr = np.exp(0.5 * (a + b))
        v = sig(wr)
        if v > best:
            best, wbest = v, wr
    return best, wbest


def reference_hinf(A, B, C, D) -> float:
    """The largest of AB13DD with and without equilibration and a refined sweep (all lower-bound-safe)."""
    vals = [ab13dd(A, B, C, D, True)[0], ab13dd(A, B, C, D, False)[0], sweep_lower_bound(A, B, C, D)[0]]
    return max(vals)


def mp_gain(A, B, C, D, omega: float, digits: int = 40) -> float:
    """``sigma_max(C (j w I - A)^-1 B + D)`` in ``digits``-digit arithmetic from the exact float64 data."""
    import mpmath

    with mpmath.workdps(digits):
        Am, Bm, Cm, Dm = (mpmath.matrix(np.asarray(M, dtype=float).tolist()) for M in (A, B, C, D))
        if np.isinf(omega):
            T = Dm
        else:
            n = A.shape[0]
            Z = mpmath.eye(n) * mpmath.mpc(0, omega) - Am
            X = _mp_solve(1j * omega * np.eye(n) - np.asarray(A, dtype=float), Z, Bm, digits)
            T = Cm * X + Dm
        return float(max(mpmath.svd_c(T, compute_uv=False)))


def _mp_solve(Z64, Z, Bm, digits: int):
    """``Z^-1 Bm`` to about ``digits`` digits: a float64 LU of ``Z64`` (``Z`` rounded) refined with
    residuals ``Bm - Z X`` computed in ``digits``-digit arithmetic; an mpmath LU when that stalls.

    Each refinement gains the digits that ``cond(Z) eps`` leaves, so a resonant
    60-state loop needs 3-5 of them, each ``O(n^2)`` multiprecision operations
    instead of the ``O(n^3)`` of a multiprecision LU (1.4 s at 60 states).
    """
    import mpmath

    n, m = Bm.rows, Bm.cols
    lu = sla.lu_factor(Z64)
    to_mp = lambda a: mpmath.matrix([[mpmath.mpc(complex(v)) for v in row] for row in a])  # noqa: E731
    X = to_mp(sla.lu_solve(lu, np.array(Bm.tolist(), dtype=complex)))
    for _ in range(40):
        R = Bm - Z * X
        d = sla.lu_solve(lu, np.array([[complex(R[i, j]) for j in range(m)] for i in range(n)]))
        if not np.all(np.isfinite(d)):
            break
        X += to_mp(d)
        if np.max(np.abs(d)) <= 10.0 ** (3 - digits) * float(mpmath.mnorm(X, 1) / n):
            return X
    X = mpmath.matrix(n, m)
    for j in range(m):  # (lu_solve takes one right-hand side)
        x = mpmath.lu_solve(Z, Bm.column(j))
        for i in range(n):
            X[i, j] = x[i]
    return X


def mp_peak(A, B, C, D, omegas, digits: int = 40, iterations: int = 40) -> tuple[float, float]:
    """``(gain, omega)``: the largest ``digits``-digit gain at ``omegas`` (0 and inf allowed), each finite
    positive one refined by golden-section search in ``log w`` over ``[w / 2, 2 w]``.

    For closed loops so ill-conditioned that every float64 method is off in the
    7th digit (a full-order HE1 loop with ``||A|| = 2.4e9``: AB13DD 9.7e-7 high,
    the level test 7e-8 low against this); it finds the local peak near
    each given frequency, so pass the frequencies the float64 methods report.
    """
    best, w_best = -np.inf, np.nan
    golden = (np.sqrt(5) - 1) / 2
    for w in omegas:
        g = mp_gain(A, B, C, D, w, digits)
        if g > best:
            best, w_best = g, w
        if not (np.isfinite(w) and w > 0):
            continue
        a, b = np.log(w / 2), np.log(2 * w)
        c, d = b - golden * (b - a), a + golden * (b - a)
        fc, fd = mp_gain(A, B, C, D, np.exp(c), digits), mp_gain(A, B, C, D, np.exp(d), digits)
        for _ in range(iterations):
            if fc >= fd:
                b, d, fd = d, c, fc
                c = b - golden * (b - a)
                fc = mp_gain(A, B, C, D, np.exp(c), digits)
            else:
                a, c, fc = c, d, fd
                d = a + golden * (b - a)
                fd = mp_gain(A, B, C, D, np.exp(d), digits)
        for logw, g in ((c, fc), (d, fd)):
            if g > best:
                best, w_best = g, float(np.exp(logw))
    return best, w_best


def random_stable_system(rng: np.random.Generator, n: int, m: int, p: int, *, with_d: bool, resonance: bool):
    """A seeded random stable system; ``resonance`` adds lightly damped modes (damping 1e-3 .. 1e-5)."""
    A = rng.standard_normal((n, n))
    A = A - (np.max(np.linalg.eigvals(A).real) + rng.uniform(0.05, 1.0)) * np.eye(n)
    if resonance and n >= 2:
        k = min(n // 2, 3)
        blocks = []
        for _ in range(k):
            w = 10 ** rng.uniform(-1, 2)
            zeta = 10 ** rng.uniform(-5, -3)
            blocks.append(np.array([[-zeta * w, w], [-w, -zeta * w]]))
        Ar = sla.block_diag(*blocks)
        A[: 2 * k, : 2 * k] = Ar
        A[: 2 * k, 2 * k :] = 0.0  # keep the resonant block decoupled from the rest (still stable)
        A[2 * k :, : 2 * k] = rng.standard_normal((n - 2 * k, 2 * k)) * 0.1
        S = rng.standard_normal((n, n)) * 0.1 + np.eye(n)
        A = S @ A @ np.linalg.inv(S)
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((p, n))
    D = rng.standard_normal((p, m)) if with_d else np.zeros((p, m))
    return A, B, C, D



_SET_THREADS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads")
_GET_THREADS = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads", "openblas_get_num_threads")


def _openblas_libraries() -> dict:
    """``{path: ctypes library}`` of every OpenBLAS loaded in this process (Linux; empty elsewhere)."""
    import ctypes

    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and ln.rstrip().endswith(".so")})
    except OSError:
        return {}
    return {path: ctypes.CDLL(path) for path in paths}


def _call_first(lib, symbols, *args):
    """Call the first of ``symbols`` that ``lib`` exports; ``None`` if it exports none."""
    for symbol in symbols:
        fn = getattr(lib, symbol, None)
        if fn is not None:
            return fn(*args)
    return None


def limit_blas_threads(n: int = 1) -> list[str]:
    """Set the thread count of every OpenBLAS loaded in this process (NumPy's, SciPy's); returns their paths.

    The references above make thousands of tiny LAPACK calls; on a loaded 2-core machine threaded
    OpenBLAS makes them up to 80x slower (measured: sweep_lower_bound of an 8-state system 29 s
    with the default threads, 0.35 s with one).  Linux only (reads /proc/self/maps); a no-op elsewhere.
    """
    import ctypes

    libs = _openblas_libraries()
    for lib in libs.values():
        _call_first(lib, _SET_THREADS, ctypes.c_int(n))
    return list(libs)


class single_threaded_blas:
    """Context manager: OpenBLAS on one thread inside, each library's previous thread count restored after."""

    def __enter__(self):
        self._saved = {p: _call_first(lib, _GET_THREADS) for p, lib in _openblas_libraries().items()}
        limit_blas_threads(1)
        return self

    def __exit__(self, *exc):
        import ctypes

        for path, lib in _openblas_libraries().items():
            if self._saved.get(path):
                _call_first(lib, _SET_THREADS, ctypes.c_int(int(self._saved[path])))
        return False


def ab08nd_zeros(A, B, C, D) -> tuple[int, np.ndarray]:
    """SLICOT AB08ND: normal rank of ``C (sI - A)^-1 B + D`` and the invariant zeros (finite eigenvalues of the reduced pencil)."""
    import slycot

    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    out = slycot.ab08nd(n, m, p, A, B, C, D)
    nu, rank, Af, Bf = out[0], out[1], out[8], out[9]
    zeros = sla.eigvals(Af[:nu, :nu], Bf[:nu, :nu]) if nu else np.zeros(0, dtype=complex)
    return int(rank), zeros


def flat_system(rng: np.random.Generator, m: int, sections: int):
    """A seeded "flat" stable system: an ``m x m`` inner (all-pass, every singular value 1 at every frequency)
    system plus a small resonance (1e-7 .. 1e-2 high, damping 1e-3 .. 0.3), in an ill-conditioned state basis.

    Optimized closed loops look like this (the response flattened towards ``sigma_max(D)``), and their
    Hamiltonians at a level just above 1 are ill-conditioned.  ``n = m sections + 2`` states.
    """
    blocks = []
    for _ in range(m):  # a cascade of first-order all-pass sections (s - a) / (s + a) = 1 - 2 a / (s + a)
        A, B, C, D = np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1))
        for _ in range(sections):
            a = 10 ** rng.uniform(-2, 2)
            A = np.block([[A, np.zeros((A.shape[0], 1))], [C, np.array([[-a]])]])
            B, C = np.vstack([B, D]), np.hstack([C, np.array([[-2 * a]])])
        blocks.append((A, B, C, D))
    A, B, C, D = (sla.block_diag(*[b[k] for b in blocks]) for k in range(4))
    U1, U2 = (np.linalg.qr(rng.standard_normal((m, m)))[0] for _ in range(2))
    B, C, D = B @ U2, U1 @ C, U1 @ D @ U2
    w0, zeta, eps = 10 ** rng.uniform(-2, 2), 10 ** rng.uniform(-3, -0.5), 10 ** rng.uniform(-7, -2)
    u, v = rng.standard_normal((m, 1)), rng.standard_normal((1, m))
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    A = sla.block_diag(A, np.array([[0.0, w0], [-w0, -2 * zeta * w0]]))
    B = np.vstack([B, np.sqrt(eps) * np.array([[0.0], [w0]]) @ v])
    C = np.hstack([C, np.sqrt(eps) * u @ np.array([[1.0, 0.0]])])
    n = A.shape[0]
    S = np.linalg.qr(rng.standard_normal((n, n)))[0] @ np.diag(10 ** rng.uniform(0, rng.uniform(0, 4), n))
    Si = np.linalg.inv(S)
    return S @ A @ Si, S @ B, C @ Si, D


#: A tracking design (python-control ``augw`` of G = 10/(s (0.5 s + 1)(0.05 s + 1)) with the weights
#: W1 = (s/2 + 1)/(s + 1e-3), W2 = 0.1 (s + 1)/(0.01 s + 1)): G's integrator is not reached by the
#: disturbance, so an imaginary-axis rank condition of the Riccati route fails (plain arrays, D22 = 0).
MOTOR_TRACKING = dict(
    A=[[-0.001, 0, 0, 0, 4], [0, -100, 0, 0, 0], [0, 0, -22, 4, 0], [0, 0, -10, 0, 0], [0, 0, 0, -10, 0]],
    B1=[[1.0], [0], [0], [0], [0]], B2=[[0.0], [10], [-1], [0], [0]],
    C1=[[0.9995, 0, 0, 0, 2], [0, -99, 0, 0, 0]], C2=[[0.0, 0, 0, 0, 4]],
    D11=[[0.5], [0]], D12=[[0.0], [10]], D21=[[1.0]],
)
