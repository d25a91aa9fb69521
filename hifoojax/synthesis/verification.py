"""Independent verification of a controller: closed-loop stability and a certified H-infinity norm.

Used by :func:`hifoojax.hifoo` on every controller it returns and by
:func:`hifoojax.full_order_hinf` for its ``achieved`` value: NumPy/SciPy
eigenvalues of the balanced closed loop, the level-set norm at a tight
tolerance, raised to the largest gain a frequency sweep finds (continuous
time, positive feedback as in :func:`~hifoojax.closed_loop`).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from .._compiled import CompileTimeout, compile_deadline
from ..objectives.hinf import IMAG_ATOL, IMAG_RTOL, MAX_LEVEL_ITERATIONS, hinf_info
from ..objectives.hinf import _FLAT_GAP, _FLAT_LADDER, _INVERT_GAP  # (the host level set uses the same rules)
from ..errors import InvalidControllerError
from ..systems.closed_loop import check_compatible, closed_loop_numpy
from ..systems.controller import Controller
from ..systems.plant import Plant

#: Relative tolerance of the verification's level set.
VERIFY_RTOL = 1e-10


def verify(plant: Plant, controller: Controller, rtol: float = VERIFY_RTOL, *, deadline: float | None = None):
    """Independent check of a controller: ``(value, abscissa, omega, certified)``.

    Stability from the eigenvalues of SciPy's complex Schur form of the
    balanced closed-loop ``A``; the norm is the certified level-set value,
    raised if a frequency sweep finds a larger gain.  The sweep screens with
    triangular solves in that Schur basis (O(n^2) per frequency, on a log grid,
    at the poles and around the certified peak) and confirms every gain above
    the current value by a direct LU solve of ``(j w I - A) X = B``: with a
    large dynamic range (COMPleib FS: poles from -4e-5 to -1e11) the Schur-basis
    gain can be 2.5 % too high.  The returned value can therefore only err high,
    by no more than the direct evaluation's error.

    ``deadline`` (a ``time.perf_counter()`` value): when the compiled level set
    for this shape is not ready by then (a first call for a new size under a
    time limit), the host level set :func:`_host_level_set` (SciPy, nothing
    to compile) certifies the sweep's peak instead.

    ``plant`` is an :class:`hj.Plant` or anything :func:`hifoojax.hifoo` accepts (a bundled name,
    a file, ``(StateSpace, nmeas, ncon)``); ``controller`` an :class:`hj.Controller` that fits it.
    """
    from ..data import resolve_plant

    plant = resolve_plant(plant)
    if not isinstance(controller, Controller):
        raise InvalidControllerError(f"verify: expected an hj.Controller, got {type(controller).__name__}")
    check_compatible(plant, controller)
    try:
        with np.errstate(all="ignore"):  # a non-finite loop is reported below
            Acl, Bcl, Ccl, Dcl = closed_loop_numpy(plant, controller)
    except np.linalg.LinAlgError:  # I - Dk D22 exactly singular
        return np.inf, np.inf, np.nan, False
    if not all(np.all(np.isfinite(M)) for M in (Acl, Bcl, Ccl, Dcl)):
        return np.inf, np.inf, np.nan, False
    # complex Schur form once (SciPy), of the balanced matrix (accurate eigenvalues over a wide range)
    Abal, T = scipy.linalg.matrix_balance(Acl)
    Tschur, Z = scipy.linalg.schur(Abal.astype(complex), output="complex")
    poles = np.diag(Tschur)
    abscissa = float(np.max(poles.real))
    if abscissa >= 0:
        return np.inf, abscissa, np.nan, False
    try:
        with compile_deadline(deadline):
            info = hinf_info(Acl, Bcl, Ccl, Dcl, rtol=rtol)
        gamma, omega, level_certified = float(info.gamma), float(info.omega), bool(info.certified)
    except CompileTimeout:  # (its compilation goes on in a worker thread, for the next call)
        info = None
        gamma, omega, level_certified = 0.0, math.nan, False
    n = Acl.shape[0]
    mags = np.abs(poles)
    # the dense grid, and the frequencies of the complex poles (a real pole's feature is broad: the grid
    # sees it), without repeats (one evaluation costs O(n^2 m): seconds per hundred on 256-state plants)
    pair = poles.imag > 0
    ws = [np.geomspace(max(mags.min(), 1e-8) / 100, mags.max() * 100, 200), [0.0],
          np.unique(np.concatenate([poles.imag[pair], mags[pair]]).round(12))]
    if np.isfinite(omega) and omega > 0:
        ws.append(omega * (1 + np.linspace(-1e-3, 1e-3, 41)))
    Bz, Cz = Z.conj().T @ np.linalg.solve(T, Bcl), Ccl @ T @ Z
    eye = np.eye(n)
    best = gamma
    for w in np.concatenate(ws):
        if _exceeds(_schur_response(Tschur, Bz, Cz, Dcl, w, eye), best):
            direct = _direct_gain(Acl, Bcl, Ccl, Dcl, w)
            if direct > best:  # (the peak frequency goes with the value)
                best, omega = direct, float(w)
    at_infinity = float(np.linalg.norm(Dcl, 2))
    if at_infinity > best:
        best, omega = at_infinity, math.inf
    if info is None:  # the host level set, from the sweep's peak
        gamma, omega, level_certified = _host_level_set(Abal, np.linalg.solve(T, Bcl), Ccl @ T, Dcl, best, omega, rtol)
        best = gamma
    # an uncertified level test, or one the sweep has just disproved: search harder
    if (not level_certified or best > gamma * (1 + 1e-8)) and n <= _REFINE_MAX_STATES:
        refined, w_refined = _refined_sweep(Acl, Bcl, Ccl, Dcl, Tschur, Bz, Cz, poles)
        if refined > best:
            best, omega = refined, w_refined
    return best, abscissa, omega, level_certified and best <= gamma * (1 + 1e-8)


def _direct_gain(A, B, C, D, w: float) -> float:
    """``sigma_max(C (j w I - A)^-1 B + D)`` at a finite ``w`` by an LU solve (the gain that decides in verify)."""
    return float(np.linalg.norm(C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B) + D, 2))


def _host_level_set(A, B, C, D, gamma: float, omega: float, rtol: float):
    """``(gamma, omega, certified)``: the level-set iteration (Boyd-Balakrishnan, Bruinsma-Steinbuch) in
    NumPy and SciPy, from the lower bound ``gamma`` reached at ``omega`` (a stable ``A``).

    Each iteration tests the level ``gamma (1 + rtol)``: the imaginary eigenvalues of its Hamiltonian
    (within the same band of the axis as :mod:`hifoojax.objectives.hinf`) are the candidate crossings;
    the gains at them, at the midpoints between them and beyond the last one are evaluated directly (LU
    solves), and the best is refined by golden section between its neighbours.  A candidate above the
    level raises ``gamma`` and the test runs again; none above it certifies ``gamma`` to ``rtol``.

    It is the fallback of :func:`verify` when the compiled level set is not ready in time.  As there, a
    level close to ``sigma_max(D)`` (``gamma^2 - sigma_max(D)^2`` below ``_INVERT_GAP gamma^2``) makes
    the Hamiltonian ill-conditioned (its ``D^T D - level^2 I`` nearly singular: random systems started
    at ``sigma_max(D)`` lost a resonance 300 times higher), so the crossings then come from the inverted
    system ``T(alpha / s)``, whose feedthrough is ``T(0)``, unless ``sigma_max(T(0))`` is as close to the
    level.  When ``gamma`` is within ``_FLAT_GAP`` of both end gains (an all-pass, a notch), only the
    raised levels of ``_FLAT_LADDER`` are tested, and their proof does not certify to ``rtol``: the value
    comes back uncertified.  So does a level whose Hamiltonian cannot be formed or has non-finite
    eigenvalues, and ``gamma <= 0``.
    """
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    sigma_d = float(np.linalg.norm(D, 2)) if D.size else 0.0
    Ai = np.linalg.solve(A, np.eye(n))  # (A is stable: invertible)
    alpha = math.sqrt(np.max(np.sum(np.abs(A), axis=0)) / np.max(np.sum(np.abs(Ai), axis=0)))
    T0 = D - C @ Ai @ B
    sigma_0 = float(np.linalg.norm(T0, 2)) if T0.size else 0.0
    inverted = (alpha * Ai, Ai @ B, -alpha * C @ Ai, T0)  # T(alpha / s); its crossing w_hat is alpha / w_hat

    def gain(w: float) -> float:
        return _direct_gain(A, B, C, D, w) if np.isfinite(w) else sigma_d

    def crossings(level: float, invert: bool):
        """The crossing frequencies (rad/s, ascending) of ``level``; ``None`` if the test failed."""
        A_, B_, C_, D_ = inverted if invert else (A, B, C, D)
        try:
            R = D_.T @ D_ - level**2 * np.eye(m)
            S = D_ @ D_.T - level**2 * np.eye(p)
            RiDtC, RiBt, SiC = np.linalg.solve(R, D_.T @ C_), np.linalg.solve(R, B_.T), np.linalg.solve(S, C_)
        except np.linalg.LinAlgError:
            return None
        H = np.block([[A_ - B_ @ RiDtC, -level * B_ @ RiBt], [level * C_.T @ SiC, -A_.T + C_.T @ D_ @ RiBt]])
        lam = scipy.linalg.eigvals(H)
        if not np.all(np.isfinite(lam)):
            return None
        scale = np.max(np.sum(np.abs(H), axis=0))
        on = (np.abs(lam.real) <= IMAG_RTOL * np.abs(lam) + IMAG_ATOL * scale) & (lam.imag >= 0)
        ws = lam.imag[on]
        if invert:  # (a crossing at w_hat = 0 is one at infinity, where the gain is sigma_max(D) < level)
            ws = alpha / ws[ws > 0]
        return np.unique(ws)

    def higher_point(level: float, invert: bool):
        """``(gain, omega)`` above ``level`` found from its crossings, ``None`` if none, ``False`` if the test failed."""
        ws = crossings(level, invert)
        if ws is None:
            return False
        if ws.size == 0:
            return None
        edges = np.concatenate([[0.0], ws, [2.0 * ws[-1] + 1.0]])
        mids = [math.sqrt(a * b) if a > 0 else 0.5 * b for a, b in zip(edges[:-1], edges[1:])]
        cands = np.concatenate([edges[:-1], mids, edges[-1:]])
        gains = np.array([gain(w) for w in cands])
        j = int(np.argmax(gains))
        g_new, w_new = float(gains[j]), float(cands[j])
        k = int(np.searchsorted(edges, w_new))
        lo, hi = edges[max(k - 1, 0)], edges[min(int(np.searchsorted(edges, w_new, "right")), edges.size - 1)]
        if lo > 0 and hi > lo:  # golden section in log w between the neighbouring crossings
            g_ref, w_ref = _golden_peak(gain, math.log(lo), math.log(hi))
            if g_ref > g_new:
                g_new, w_new = g_ref, w_ref
        return (g_new, w_new) if g_new > level else None

    for _ in range(MAX_LEVEL_ITERATIONS):
        if not gamma > 0:
            return gamma, omega, False
        g2 = gamma * gamma
        gap_inf, gap_zero = g2 - sigma_d**2, g2 - sigma_0**2
        flat = max(gap_inf, gap_zero) < _FLAT_GAP * g2  # (the level touches both end gains)
        invert = gap_inf < _INVERT_GAP * g2 and gap_zero > gap_inf
        found = None
        for r in ([r for r in _FLAT_LADDER if r > rtol] if flat else [rtol]):
            found = higher_point(gamma * (1.0 + r), invert)
            if found is False:
                return gamma, omega, False
            if found is not None:
                break
        if found is None:
            return gamma, omega, not flat
        gamma, omega = found
    return gamma, omega, False




def _golden_peak(gain, a: float, b: float, iterations: int = 40):
    """``(gain, omega)``: the best of a golden-section search for a maximum of ``gain(e^t)`` on ``[a, b]``."""
    golden = (math.sqrt(5) - 1) / 2
    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = gain(math.exp(c)), gain(math.exp(d))
    for _ in range(iterations):
        if fc >= fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc = gain(math.exp(c))
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd = gain(math.exp(d))
    return (fc, math.exp(c)) if fc >= fd else (fd, math.exp(d))


#: verify's extra search for an uncertified norm runs up to this many states (its cost is ~2000 O(n^2) sweeps).
_REFINE_MAX_STATES = 200


def _refined_sweep(Acl, Bcl, Ccl, Dcl, Tschur, Bz, Cz, poles, points: int = 2000, peaks: int = 8):
    """``(gain, omega)``: the largest gain found by a dense log sweep and golden-section refinement of its highest local maxima.

    Only for a norm the level test could not certify, or certified while the
    sweep found a larger gain: the value may then be low (COMPleib HF2D10 with
    gains of 3e6: level test 161757.57 at 0.1635 rad/s "certified", sweep
    161783.53, 40-digit peak 161790.55 at 0.18896).  Screening in the Schur basis, every
    refined gain by a direct LU solve of ``(j w I - A) X = B``.
    """
    n = Acl.shape[0]
    eye = np.eye(n)
    mags = np.abs(poles)
    lo, hi = max(mags.min(), 1e-8) / 100, max(mags.max(), 1e-8) * 100
    ws = np.unique(np.concatenate([np.geomspace(lo, hi, points), np.abs(poles.imag[poles.imag > 0])]))
    sig = np.array([np.linalg.norm(_schur_response(Tschur, Bz, Cz, Dcl, w, eye), 2) for w in ws])

    def direct(w):
        return _direct_gain(Acl, Bcl, Ccl, Dcl, w)

    inner = np.flatnonzero((sig[1:-1] >= sig[:-2]) & (sig[1:-1] >= sig[2:])) + 1
    best, w_best = 0.0, math.nan
    for i in inner[np.argsort(sig[inner])[::-1][:peaks]]:
        for g, w in (_golden_peak(direct, math.log(ws[i - 1]), math.log(ws[i + 1])), (direct(ws[i]), ws[i])):
            if g > best:
                best, w_best = g, float(w)
    return best, w_best


def verified_abscissa(plant: Plant, controller: Controller) -> float:
    """Closed-loop spectral abscissa from SciPy's complex Schur form of the balanced ``A`` (inf if not finite)."""
    try:
        with np.errstate(all="ignore"):
            Acl = closed_loop_numpy(plant, controller)[0]
    except np.linalg.LinAlgError:  # I - Dk D22 exactly singular
        return np.inf
    if not np.all(np.isfinite(Acl)):
        return np.inf
    Tschur = scipy.linalg.schur(scipy.linalg.matrix_balance(Acl, permute=True)[0].astype(complex), output="complex")[0]
    return float(np.max(np.diag(Tschur).real))


def _schur_response(Tschur, Bz, Cz, D, w, eye) -> np.ndarray:
    """``Cz (j w I - Tschur)^-1 Bz + D`` for an upper triangular ``Tschur`` (one sweep frequency)."""
    return Cz @ scipy.linalg.solve_triangular(1j * w * eye - Tschur, Bz) + D


def _exceeds(G: np.ndarray, level: float) -> bool:
    """``sigma_max(G) > level``, with a full SVD only when a cheap upper bound does not settle it.

    The bounds ``||G||_F`` and ``sqrt(||G||_1 ||G||_inf)`` are both >= ``sigma_max``;
    at most sweep frequencies they are far below the peak (HF2D9_M484's 486 x 484
    closed loop: 25 of 437 frequencies need the SVD, which costs 2.5x forming ``G``).
    """
    bound = min(np.linalg.norm(G, "fro"), math.sqrt(np.linalg.norm(G, 1) * np.linalg.norm(G, np.inf)))
    if bound * (1 + 1e-12) <= level:  # margin for the rounding of the bound itself
        return False
    return float(np.linalg.norm(G, 2)) > level
