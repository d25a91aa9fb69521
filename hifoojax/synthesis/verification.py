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

from ..objectives.hinf import hinf_info
from ..systems.closed_loop import closed_loop_numpy
from ..systems.controller import Controller
from ..systems.plant import Plant

#: Relative tolerance of the verification's level set.
VERIFY_RTOL = 1e-10


def verify(plant: Plant, controller: Controller, rtol: float = VERIFY_RTOL):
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
    """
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
    info = hinf_info(Acl, Bcl, Ccl, Dcl, rtol=rtol)
    gamma, omega = float(info.gamma), float(info.omega)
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
            direct = float(np.linalg.norm(Ccl @ np.linalg.solve(1j * w * eye - Acl, Bcl) + Dcl, 2))
            if direct > best:  # (the peak frequency goes with the value)
                best, omega = direct, float(w)
    at_infinity = float(np.linalg.norm(Dcl, 2))
    if at_infinity > best:
        best, omega = at_infinity, math.inf
    # an uncertified level test, or one the sweep has just disproved: search harder
    if (not bool(info.certified) or best > gamma * (1 + 1e-8)) and n <= _REFINE_MAX_STATES:
        refined, w_refined = _refined_sweep(Acl, Bcl, Ccl, Dcl, Tschur, Bz, Cz, poles)
        if refined > best:
            best, omega = refined, w_refined
    return best, abscissa, omega, bool(info.certified) and best <= gamma * (1 + 1e-8)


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

    def direct(logw):
        w = math.exp(logw)
        return float(np.linalg.norm(Ccl @ np.linalg.solve(1j * w * eye - Acl, Bcl) + Dcl, 2))

    inner = np.flatnonzero((sig[1:-1] >= sig[:-2]) & (sig[1:-1] >= sig[2:])) + 1
    best, w_best = 0.0, math.nan
    golden = (math.sqrt(5) - 1) / 2
    for i in inner[np.argsort(sig[inner])[::-1][:peaks]]:
        a, b = math.log(ws[i - 1]), math.log(ws[i + 1])
        c, d = b - golden * (b - a), a + golden * (b - a)
        fc, fd = direct(c), direct(d)
        for _ in range(40):
            if fc >= fd:
                b, d, fd = d, c, fc
                c = b - golden * (b - a)
                fc = direct(c)
            else:
                a, c, fc = c, d, fd
                d = a + golden * (b - a)
                fd = direct(d)
        for logw, g in ((c, fc), (d, fd), (math.log(ws[i]), direct(math.log(ws[i])))):
            if g > best:
                best, w_best = g, math.exp(logw)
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
