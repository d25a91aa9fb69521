"""The optimal full-order H-infinity norm of a generalized plant (the bound fixed-order designs are measured against).

``full_order_hinf(plant)`` returns the infimum ``gamma`` over all controllers of
order ``nx`` (equivalently of any order) of the closed-loop H-infinity norm,
together with a full-order controller where one can be formed and its
closed-loop norm on the original plant (by :func:`hifoojax.hinfnorm`).

Methods
-------
``"lmi"`` (on request)
    The Gahinet-Apkarian bounded-real-lemma LMIs in ``(R, S, gamma)`` with
    null-space projections of ``[B2' D12']`` and ``[C2 D21]``, solved by
    Clarabel (see :mod:`.fullorder_lmi`).  No rank condition on ``D12`` or
    ``D21``: singular problems are covered.  ``gamma`` is Clarabel's primal
    optimum and ``lower_bound`` its dual objective when Clarabel reports
    ``Solved``; at ``AlmostSolved`` (reduced accuracy, typical of singular
    problems whose optimum is not attained) the dual is not a certificate and
    the one-sided optima below are used instead.  A controller is then
    built from an interior point of the LMIs at ``gamma (1 + delta)``.
``"riccati"`` (the default)
    DGKF gamma-bisection with the two H-infinity Riccati equations and the
    coupling condition ``rho(X Y) < gamma^2`` (see :mod:`.fullorder_riccati`);
    with ``D11 != 0`` the Glover-Doyle form of the test (``R``-matrices, and
    ``gamma`` above the part of ``D11`` no controller changes) and its central
    controller (:class:`.fullorder_riccati.GeneralPlant`).
    Singular ``D12`` / ``D21`` are regularized by extra outputs ``eps u`` and
    extra inputs ``eps v`` on the measurements (and, only when the
    imaginary-axis conditions need it, ``eps x`` / ``eps`` state noise);
    ``eps`` is driven down a decade at a time until ``gamma(eps)`` settles,
    and the limit is reported.  Exact singular limit: when only one side is
    singular and that side's system is left (or right) invertible with no
    invariant zeros in the closed right half plane (BDT2, HF1, CM4), the
    optimum is the one-sided (full-information / full-control) optimum,
    returned as ``gamma`` with ``info["singular_limit"]`` (see
    :func:`.fullorder_riccati.exact_singular_limit`); it is an infimum that
    controllers only approach, so ``achieved`` can stay well above it.  Every regularized controller is a real
    controller of the original plant whose closed-loop norm is at most
    ``gamma(eps)``; ``achieved`` is that norm by ``verify``.

Scaling (both methods): a diagonal state similarity (balancing of ``A``) and
unit-norm scaling of the control and measurement channels.  Neither changes
the closed-loop norm (state similarity, and the controller absorbs the
``u``/``y`` scaling exactly); ``w`` and ``z`` are never scaled.  The
controller is mapped back to the original coordinates before it is checked.

Plants with ``D22 != 0`` are solved with ``D22 = 0`` and the controller is
mapped back by ``K = K0 (I + D22 K0)^{-1}`` (the optimum does not depend on ``D22``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from ..errors import FullOrderError, HifooError  # noqa: F401  (FullOrderError: also importable from here)
from ..systems.controller import Controller
from ..systems.plant import Plant
from .verification import verify

#: Largest plant the LMI route is meant for (its PSD cones grow as ``n^2``); ``"auto"`` is the Riccati route.
LMI_MAX_STATES = 60


@dataclass
class FullOrderResult:
    """Result of :func:`full_order_hinf`.

    Attributes:
        gamma: the optimal full-order closed-loop H-infinity norm (infimum).
        method: ``"lmi"`` or ``"riccati"``.
        controller: a full-order :class:`Controller` (or ``None`` if none could be formed).
        achieved: the norm of the closed loop of ``controller`` with the original plant, by ``verify`` (an upper bound on the optimum).
        lower_bound: what the certificate proves: LMI dual objective; for Riccati the
            largest gamma certified infeasible for the smallest ``eps`` (a lower bound of the regularized problem only).
        time: wall time in seconds.
        info: method details (solver status, eps history, scalings, ...).
    """

    gamma: float
    method: str
    controller: Controller | None
    achieved: float
    lower_bound: float
    time: float
    info: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        name = self.info.get("plant")
        label = f"{name!r}, " if name else ""
        ctrl = "None" if self.controller is None else f"order {self.controller.order}"
        return (
            f"FullOrderResult({label}gamma={self.gamma:.6g}, method={self.method!r}, "
            f"achieved={self.achieved:.6g}, lower_bound={self.lower_bound:.6g}, controller={ctrl}, time={self.time:.2f}s)"
        )


# ----------------------------------------------------------------------------------------------
# checks and scaling


def _pbh_deficient(A, M, *, side: str, tol: float = 1e-8) -> list[complex]:
    """Eigenvalues with Re >= -tol|l| where the PBH rank test fails (``[A - l I, M]`` or ``[A - l I; M]``)."""
    n = A.shape[0]
    bad = []
    scale = max(np.linalg.norm(A, 1), np.linalg.norm(M, 1), 1.0)
    for lam in np.linalg.eigvals(A):
        if lam.real < -1e-9 * max(abs(lam), 1.0):
            continue
        P = np.hstack([A - lam * np.eye(n), M]) if side == "right" else np.vstack([A - lam * np.eye(n), M])
        s = np.linalg.svd(P, compute_uv=False)
        if s[n - 1] <= tol * scale:
            bad.append(complex(lam))
    return bad


def check_stabilizable_detectable(plant: Plant, sc: "_Scaled | None" = None) -> None:
    """Raise :class:`FullOrderError` naming the cause if (A, B2) is not stabilizable or (C2, A) not detectable.

    The PBH tests run on the balanced, channel-normalized data (``sc``) so that badly scaled plants are judged fairly.
    """
    if sc is None:
        sc = _Scaled(plant)
    A, B2, C2 = sc.A, sc.B2, sc.C2
    bad = _pbh_deficient(A, B2, side="right")
    if bad:
        raise FullOrderError(
            f"(A, B2) is not stabilizable: mode(s) {', '.join(f'{l:.4g}' for l in bad[:4])} in the closed right half-plane "
            "are uncontrollable from u; no controller stabilizes the plant"
        )
    bad = _pbh_deficient(A, C2, side="left")
    if bad:
        raise FullOrderError(
            f"(C2, A) is not detectable: mode(s) {', '.join(f'{l:.4g}' for l in bad[:4])} in the closed right half-plane "
            "are unobservable from y; no controller stabilizes the plant"
        )


class _Scaled:
    """A state-balanced plant with unit-norm control and measurement channels (D22 dropped).

    Original from scaled: ``x = T xs``, ``u = Su us``, ``ys = Sy y``; a scaled
    controller ``Ks`` (from ys to us) is ``K = Su Ks Sy`` on the original plant
    (its state may be similarity transformed freely).
    """

    def __init__(self, plant: Plant, *, balance: bool = True):
        A, B1, B2 = plant.A, plant.B1, plant.B2
        C1, C2 = plant.C1, plant.C2
        D11, D12, D21 = plant.D11, plant.D12, plant.D21
        n = A.shape[0]
        if balance:
            _, (t, _) = sla.matrix_balance(A, permute=False, separate=True)
            t = np.asarray(t, float)
        else:
            t = np.ones(n)
        self.t = t
        Ti = 1.0 / t
        A = Ti[:, None] * A * t[None, :]
        B1, B2 = Ti[:, None] * B1, Ti[:, None] * B2
        C1, C2 = C1 * t[None, :], C2 * t[None, :]
        cu = np.linalg.norm(np.vstack([B2, D12]), axis=0)
        cu = np.where(cu > 0, cu, 1.0)
        su = 1.0 / cu  # u = Su us
        B2, D12 = B2 * su[None, :], D12 * su[None, :]
        ry = np.linalg.norm(np.hstack([C2, D21]), axis=1)
        ry = np.where(ry > 0, ry, 1.0)
        sy = 1.0 / ry  # ys = Sy y
        C2, D21 = sy[:, None] * C2, sy[:, None] * D21
        self.su, self.sy = su, sy
        self.A, self.B1, self.B2, self.C1, self.C2 = A, B1, B2, C1, C2
        self.D11, self.D12, self.D21 = D11, D12, D21

    def unscale(self, Ak, Bk, Ck, Dk, D22) -> Controller:
        """Map a controller of the scaled plant (D22 = 0) back to the original plant."""
        Bk = Bk * self.sy[None, :]
        Ck = self.su[:, None] * Ck
        Dk = self.su[:, None] * Dk * self.sy[None, :]
        if np.any(D22 != 0):
            # K0 designed for y0 = y - D22 u:  u = (I + K0 D22)^{-1} K0 y  -> state space
            nu = Dk.shape[0]
            E = np.linalg.inv(np.eye(nu) + Dk @ D22)  # (I + Dk D22)^{-1}
            Ck2 = E @ Ck
            Dk2 = E @ Dk
            Ak2 = Ak - Bk @ D22 @ Ck2
            Bk2 = Bk - Bk @ D22 @ Dk2
            Ak, Bk, Ck, Dk = Ak2, Bk2, Ck2, Dk2
        return Controller(Ak, Bk, Ck, Dk)


def _achieved(plant: Plant, K: Controller | None) -> float:
    """The closed-loop norm of ``K`` by :func:`~.verification.verify` (inf if unstable or not formed).

    verify raises the level-set value to the largest gain its frequency sweep
    finds: near the singular limits the loops are badly conditioned (HE1's
    full-order loop has ``||A|| = 2.4e9``), and there the level test alone
    came out 8e-8 below the 40-digit peak, verify 2e-8 below it.
    """
    if K is None:
        return float("inf")
    try:
        g = float(verify(plant, K)[0])
        return g if np.isfinite(g) else float("inf")
    except HifooError:
        return float("inf")


# ----------------------------------------------------------------------------------------------
# methods


def _lmi_controller(plant: Plant, sc: _Scaled, d, gamma: float, tol: float, info: dict):
    """A full-order controller from the LMIs at ``gamma (1 + delta)``, checked on the original plant:
    ``(controller or None, its closed-loop norm or inf)``."""
    from . import fullorder_lmi as L

    best_K, best_ach = None, float("inf")
    tried = []
    for delta in (1e-4, 1e-3, 1e-2):
        g_t = gamma * (1.0 + delta)
        res = L.solve_at_gamma(d, g_t)
        if res is None:
            tried.append((delta, "xy-lmi failed"))
            continue
        R_t, S_t, margin = res
        Xcl = L.closed_loop_lyapunov(R_t, S_t)
        th = L.controller_from_lyapunov(d, Xcl, g_t)
        if th is None:
            tried.append((delta, "theta-lmi failed"))
            continue
        Ak, Bk, Ck, Dk = th[:4]
        K = sc.unscale(Ak, Bk, Ck, Dk, plant.D22)
        ach = _achieved(plant, K)
        tried.append((delta, ach))
        if ach < best_ach:
            best_K, best_ach = K, ach
        if ach <= gamma * (1.0 + 2 * delta) + tol * gamma:
            break
    info["controller_attempts"] = tried
    return best_K, best_ach


def _solve_lmi(plant: Plant, sc: _Scaled, tol: float, info: dict):
    from . import fullorder_lmi as L

    d = L.LMIData(sc.A, sc.B1, sc.B2, sc.C1, sc.C2, sc.D11, sc.D12, sc.D21)
    gamma, R, S, status, dual = L.solve_gamma(d)
    info["solver_status"] = status
    lower = dual
    best_K, best_ach = _lmi_controller(plant, sc, d, gamma, tol, info)
    if "AlmostSolved" in status:
        # reduced accuracy: Clarabel's dual objective is then not a certificate (seen 5 % above the
        # norm of a real controller on an ill-conditioned singular plant); fall back to the one-sided
        # optima, which are Riccati-certified
        lower = 0.0
        info["lower_bound_note"] = f"LMI solver status {status}: its dual objective is not used as a bound"
        if not np.any(sc.D11):
            from . import fullorder_riccati as Rc

            hi = 1.01 * max(gamma, best_ach if np.isfinite(best_ach) else gamma)
            sides = Rc.one_sided_bounds(sc, hi, tol)
            info["one_sided_bounds"] = sides
            known = [b for b in sides.values() if b is not None]
            lower = max(known) if known else 0.0
            if known:
                info["lower_bound_note"] += "; lower bound: largest one-sided optimum (full information / full control)"
    else:
        info["lower_bound_note"] = "LMI dual objective (Clarabel status Solved)"
    return gamma, lower, best_K, best_ach


def _solve_riccati_d11(plant: Plant, sc: _Scaled, tol: float, info: dict):
    """``D11 != 0``: gamma from the Glover-Doyle test, the central controller at ``gamma (1 + delta)``."""
    from . import fullorder_riccati as Rc

    gamma, lower, make_controller = Rc.general_gamma(sc, tol=tol, info=info)
    best_K, best_ach, attempts = None, float("inf"), []
    for delta in (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1):
        ctrl, g_t = make_controller(delta)
        if ctrl is None:
            attempts.append((delta, "infeasible"))
            continue
        K = sc.unscale(*ctrl, plant.D22)
        ach = _achieved(plant, K)
        attempts.append((delta, ach))
        if ach < best_ach:
            best_K, best_ach = K, ach
        if ach <= g_t * (1 + 1e-6):
            info["controller_gamma"] = g_t
            break
    info["controller_attempts"] = attempts
    return gamma, lower, best_K, best_ach


def _solve_riccati(plant: Plant, sc: _Scaled, tol: float, info: dict):
    from . import fullorder_riccati as Rc

    if np.any(sc.D11):
        return _solve_riccati_d11(plant, sc, tol, info)

    gamma, lower, make_controller = Rc.regularized_limit(sc, tol=tol, info=info)
    # near the optimum the central controller is ill-conditioned (I - X Y / g^2 nearly singular):
    # back off gamma until hinfnorm on the ORIGINAL plant confirms the design level
    # When no controller of the smallest eps has a certified closed-loop norm (observer gains of
    # 1/eps^2 make the loop too ill-conditioned for any norm computation: AC10), the next larger eps
    # is tried: a verified, slightly worse controller instead of none.
    best_K, best_ach, attempts = None, float("inf"), []
    for level, eps in enumerate(getattr(make_controller, "levels", [None])):
        for delta in (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1):
            ctrl, g_t = make_controller(delta, level)
            if ctrl is None:
                attempts.append((eps, delta, "infeasible"))
                continue
            K = sc.unscale(*ctrl, plant.D22)
            ach = _achieved(plant, K)
            attempts.append((eps, delta, ach))
            if ach < best_ach:
                best_K, best_ach = K, ach
                info["controller_eps"] = eps
            if ach <= g_t * (1 + 1e-6):
                info["controller_gamma"] = g_t
                break
        if np.isfinite(best_ach):
            break
    info["controller_attempts"] = attempts
    return gamma, lower, best_K, best_ach


def full_order_hinf(plant: Plant, *, tol: float = 1e-6, method: str = "auto") -> FullOrderResult:
    """The optimal full-order H-infinity norm of ``plant`` and a near-optimal full-order controller.

    Args:
        plant: an :class:`hj.Plant`, a bundled plant name ("HE1", "ENNS", ...), a ``.npz``/``.mat``
            path, or ``(StateSpace, nmeas, ncon)`` (as :func:`hifoojax.hifoo`).
        tol: relative accuracy of ``gamma`` (the Riccati bisection tolerance; the LMI is solved to ~1e-8).
        method: ``"auto"`` (= ``"riccati"``), ``"lmi"`` or ``"riccati"``.

    Returns:
        :class:`FullOrderResult`.

    Raises:
        FullOrderError: (A, B2) not stabilizable or (C2, A) not detectable (the message says which),
            or the solver failed.
    """
    from ..data import resolve_plant

    plant = resolve_plant(plant)
    if method not in ("auto", "lmi", "riccati"):
        raise ValueError(f"full_order_hinf: method must be 'auto', 'lmi' or 'riccati', got {method!r}")
    t0 = time.perf_counter()
    sc = _Scaled(plant)
    check_stabilizable_detectable(plant, sc)
    if method == "auto":
        method = "riccati"
    info: dict = {"plant": plant.name, "balanced": True}
    solve = _solve_lmi if method == "lmi" else _solve_riccati
    try:
        gamma, lower, K, ach = solve(plant, sc, tol, info)
    except (RuntimeError, np.linalg.LinAlgError) as exc:
        # Balancing looks at A only and can starve the disturbance channel: on COMPleib TF1 it scales
        # B1 from 0.05 to 1.5e-12 (an integrator chain), and every Hamiltonian is then on the axis.
        # The unbalanced plant is tried before giving up.
        info = {"plant": plant.name, "balanced": False, "balanced_failure": str(exc)}
        try:
            gamma, lower, K, ach = solve(plant, _Scaled(plant, balance=False), tol, info)
        except (RuntimeError, np.linalg.LinAlgError) as exc2:
            raise FullOrderError(f"full_order_hinf ({method}) failed on {plant!r}: {exc}; "
                                 f"without state balancing: {exc2}") from exc2
    if not np.isfinite(gamma):
        raise FullOrderError(f"full_order_hinf ({method}): no finite optimum was found for {plant!r}")
    if np.isfinite(ach) and ach < gamma:
        # a real controller's certified norm bounds the optimum from above (COMPleib AC1: the
        # regularized bisection ends at 3.8e-10, its controller achieves 1.0e-11)
        info["gamma_above_achieved"] = float(gamma)
        gamma = ach
    if lower > gamma:  # never report a lower bound above an upper one
        info["lower_bound_above_gamma"] = float(lower)
        lower = gamma
    return FullOrderResult(
        gamma=float(gamma),
        method=method,
        controller=K,
        achieved=float(ach),
        lower_bound=float(lower),
        time=time.perf_counter() - t0,
        info=info,
    )


__all__ = ["FullOrderError", "FullOrderResult", "full_order_hinf", "LMI_MAX_STATES"]
