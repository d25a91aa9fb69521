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
    ``D21``: singular problems are covered; ``D11 != 0`` is refused (its
    values were wrong on every such plant checked).  ``gamma`` is Clarabel's
    primal optimum.  Clarabel's dual objective is not a certificate on
    ill-conditioned problems, even at status ``Solved`` (COMPleib AC12: dual
    0.3197, a real controller 0.00249), so ``lower_bound`` is the largest
    one-sided optimum below (Riccati-certified; the dual is kept in
    ``info["lmi_dual_objective"]``).  A controller is then built from an
    interior point of the LMIs at ``gamma (1 + delta)`` (the closed-loop
    Lyapunov matrix from ``R, S`` with ``I - S R`` split evenly by its SVD);
    when none can be formed, ``gamma`` is unconfirmed and a warning says so.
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
    ``gamma(eps)``; ``achieved`` is that norm by ``verify``.  The controller is the
    central one at ``gamma(eps) (1 + delta)``, ``delta = 1e-4`` first (so
    ``achieved`` is about ``1e-4`` above ``gamma`` whatever ``tol``), raised until
    its verified norm confirms the level; the larger eps are tried while the
    best verified norm is more than ``1e-3`` above ``gamma``.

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

#: Largest plant ``method="lmi"`` accepts (its PSD cones grow as ``n^2``, Clarabel's work as about ``n^6``:
#: measured here on random 2x2-channel plants, 0.4 s at 8 states, 39 s at 32, 84 s at 40 and 184 s at 48 per
#: call); ``"auto"`` is the Riccati route, which has no such limit.
LMI_MAX_STATES = 60


@dataclass
class FullOrderResult:
    """Result of :func:`full_order_hinf`.

    Attributes:
        gamma: the optimal full-order closed-loop H-infinity norm (infimum) when ``gamma_is_optimum``;
            otherwise only the smallest upper bound found (the optimum lies in ``[lower_bound, gamma]``).
        method: ``"lmi"`` or ``"riccati"``.
        controller: a full-order :class:`Controller` (or ``None`` if none could be formed).
        achieved: the norm of the closed loop of ``controller`` with the original plant, by ``verify`` (an upper bound on the optimum).
        lower_bound: what is proven: for a regular plant the largest gamma the Riccati bisection certifies
            infeasible; for a singular one (and for the LMI route) the largest one-sided optimum (full
            information / full control), or ``0`` when neither applies.
        time: wall time in seconds.
        info: method details (solver status, eps history, scalings, ...).
        gamma_is_optimum: False when the regularized optimum ``gamma(eps)`` had not settled as eps fell
            and no exact singular limit applies; a warning says so.  Each ``gamma(eps)`` is the optimum
            of the plant with extra channels of size eps, an upper bound of the optimum; on a plant that
            violates a rank condition on the imaginary axis (an integrator the disturbance does not
            reach, as in a tracking design with an integrating plant) it can stay far above it at every
            eps tried, falling in proportion to eps.  Do not use ``gamma`` as a bound for fixed-order
            designs then: only ``lower_bound`` is one.
    """

    gamma: float
    method: str
    controller: Controller | None
    achieved: float
    lower_bound: float
    time: float
    info: dict = field(default_factory=dict)
    gamma_is_optimum: bool = True

    def __repr__(self) -> str:
        name = self.info.get("plant")
        label = f"{name!r}, " if name else ""
        ctrl = "None" if self.controller is None else f"order {self.controller.order}"
        upper = "" if self.gamma_is_optimum else " (an upper bound: gamma(eps) had not settled)"
        return (
            f"FullOrderResult({label}gamma={self.gamma:.6g}{upper}, method={self.method!r}, "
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
    return _achieved_and_certified(plant, K)[0]


def _achieved_and_certified(plant: Plant, K: Controller | None) -> tuple[float, bool]:
    """``(norm, certified)``: :func:`_achieved` and whether verify's level test certified it."""
    if K is None:
        return float("inf"), False
    try:
        g, _, _, certified = verify(plant, K)
        g = float(g)
        return (g, bool(certified)) if np.isfinite(g) else (float("inf"), False)
    except HifooError:
        return float("inf"), False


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
        ach, certified = _achieved_and_certified(plant, K)
        tried.append((delta, ach))
        if ach < best_ach:
            best_K, best_ach = K, ach
            info["achieved_certified"] = certified
        if ach <= gamma * (1.0 + 2 * delta) + tol * gamma:
            break
    info["controller_attempts"] = tried
    return best_K, best_ach


def _solve_lmi(plant: Plant, sc: _Scaled, tol: float, info: dict):
    from . import fullorder_lmi as L

    d = L.LMIData(sc.A, sc.B1, sc.B2, sc.C1, sc.C2, sc.D11, sc.D12, sc.D21)
    gamma, R, S, status, dual = L.solve_gamma(d)
    info["solver_status"] = status
    info["lmi_dual_objective"] = dual
    best_K, best_ach = _lmi_controller(plant, sc, d, gamma, tol, info)
    # Clarabel's dual objective is not used as a bound: on ill-conditioned problems it is not a
    # certificate, even at status Solved (COMPleib AC12: "Solved" with dual 0.3197 while a verified
    # controller reaches 0.00249; at AlmostSolved it was seen 5 % above a real controller's norm).
    # The lower bound is the largest one-sided optimum (full information / full control), which the
    # Riccati equations certify.
    from . import fullorder_riccati as Rc

    hi = 1.01 * max(gamma, best_ach if np.isfinite(best_ach) else gamma)
    sides = Rc.one_sided_bounds(sc, hi, tol)
    info["one_sided_bounds"] = sides
    known = [b for b in sides.values() if b is not None]
    lower = max(known) if known else 0.0
    info["lower_bound_note"] = ("largest one-sided optimum (full information / full control)" if known
                                else "no certificate (neither one-sided bound applies)")
    if not np.isfinite(best_ach):
        info["gamma_note"] = (f"the LMI optimum (Clarabel status {status}), not confirmed by a controller: "
                              "none could be formed from the LMI solution")
    return gamma, lower, best_K, best_ach


#: The back-off steps ``delta`` of a central controller's level ``gamma(eps) (1 + delta)``: near the optimum the
#: central controller is ill-conditioned (``I - X Y / gamma^2`` nearly singular), so the level is raised until
#: the controller's verified norm on the original plant confirms it.
_BACK_OFF = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1)
#: The search over eps levels ends at a controller whose verified norm is within this of ``gamma`` (relative).
_CLOSE_ENOUGH = 1e-3


def _best_controller(plant: Plant, sc: _Scaled, make_controller, gamma: float, info: dict):
    """``(controller, its verified norm)``: the best central controller over the eps levels of ``make_controller``.

    Level 0 (the smallest eps) first, each at the back-off steps ``_BACK_OFF`` until one confirms its level.
    The next larger eps (a larger ``gamma(eps)``, better conditioned observer gains) is tried while the best
    verified norm is more than ``_CLOSE_ENOUGH`` above ``gamma`` and the level's ``gamma(eps)`` is below it:
    COMPleib NN3's smallest eps gave 8.6566 (gamma 7.9004, at delta = 0.1), eps 1e-7 a verified 7.9159; at
    AC10 no controller of the smallest eps has a certifiable norm (observer gains of 1/eps^2).
    """
    levels = getattr(make_controller, "levels", [None])
    gammas = getattr(make_controller, "gammas", [gamma] * len(levels))
    best_K, best_ach, attempts = None, float("inf"), []
    for level, (eps, gamma_l) in enumerate(zip(levels, gammas)):
        if level > 0 and (best_ach <= gamma * (1 + _CLOSE_ENOUGH) or gamma_l >= best_ach):
            break
        for delta in _BACK_OFF:
            ctrl, g_t = make_controller(delta, level)
            if ctrl is None:
                attempts.append((eps, delta, "infeasible"))
                continue
            K = sc.unscale(*ctrl, plant.D22)
            ach, certified = _achieved_and_certified(plant, K)
            attempts.append((eps, delta, ach))
            if ach < best_ach:
                best_K, best_ach = K, ach
                info["achieved_certified"] = certified
                info["controller_eps"] = eps
                info["controller_gamma"] = g_t
            if ach <= g_t * (1 + 1e-6):
                break
    info["controller_attempts"] = attempts
    return best_K, best_ach


def _solve_riccati_d11(plant: Plant, sc: _Scaled, tol: float, info: dict):
    """``D11 != 0``: gamma from the Glover-Doyle test, the central controllers at ``gamma(eps) (1 + delta)``."""
    from . import fullorder_riccati as Rc

    gamma, lower, make_controller = Rc.general_gamma(sc, tol=tol, info=info)
    best_K, best_ach = _best_controller(plant, sc, make_controller, gamma, info)
    return gamma, lower, best_K, best_ach


def _solve_riccati(plant: Plant, sc: _Scaled, tol: float, info: dict):
    from . import fullorder_riccati as Rc

    if np.any(sc.D11):
        return _solve_riccati_d11(plant, sc, tol, info)
    gamma, lower, make_controller = Rc.regularized_limit(sc, tol=tol, info=info)
    best_K, best_ach = _best_controller(plant, sc, make_controller, gamma, info)
    return gamma, lower, best_K, best_ach


def full_order_hinf(plant: Plant, *, tol: float = 1e-6, method: str = "auto") -> FullOrderResult:
    """The optimal full-order H-infinity norm of ``plant`` and a near-optimal full-order controller.

    Args:
        plant: an :class:`hj.Plant`, a bundled plant name ("HE1", "ENNS", ...), a ``.npz``/``.mat``
            path, or ``(StateSpace, nmeas, ncon)`` (as :func:`hifoojax.hifoo`).
        tol: relative accuracy of ``gamma`` (the Riccati bisection tolerance, ``0 < tol < 1``; the LMI is solved
            to Clarabel's tolerances, ~1e-8 where it is well conditioned).
        method: ``"auto"`` (= ``"riccati"``), ``"lmi"`` or ``"riccati"``.

    Returns:
        :class:`FullOrderResult`.

    Raises:
        FullOrderError: (A, B2) not stabilizable or (C2, A) not detectable (the message says which),
            or the solver failed.
        ValueError: a bad ``method`` or ``tol``, or ``method="lmi"`` with ``D11 != 0`` or more than
            :data:`LMI_MAX_STATES` states.

    Warns:
        HifooWarning: when no controller could be formed, when the controller's norm was not certified
            by the level test, when ``gamma(eps)`` had not settled at the smallest eps, or when an LMI
            optimum is not confirmed by a controller.
    """
    from ..data import resolve_plant

    plant = resolve_plant(plant)
    if method not in ("auto", "lmi", "riccati"):
        raise ValueError(f"full_order_hinf: method must be 'auto', 'lmi' or 'riccati', got {method!r}")
    if isinstance(tol, (bool, np.bool_)) or not isinstance(tol, (int, float, np.integer, np.floating)) \
            or not 0.0 < float(tol) < 1.0:
        raise ValueError(f"full_order_hinf: tol must be a number with 0 < tol < 1, got {tol!r}")
    if method == "lmi" and plant.nx > LMI_MAX_STATES:
        raise ValueError(f"full_order_hinf: method='lmi' is for plants of at most LMI_MAX_STATES = {LMI_MAX_STATES} "
                         f"states (Clarabel's work grows as about n^6: minutes at 48 states), this one has "
                         f"{plant.nx}; use method='riccati' (the default)")
    if method == "lmi" and np.any(plant.D11):
        # (its values were wrong on every D11 != 0 plant checked: AC4 0.566, HE6 3.19 against SB10AD's
        # 0.55729, 2.38754, with no controller; README)
        raise ValueError("full_order_hinf: method='lmi' does not handle D11 != 0 reliably; "
                         "use method='riccati' (the default), whose Glover-Doyle test covers it")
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
    _warn_if_unconfirmed(plant, K, info, gamma, lower)
    return FullOrderResult(
        gamma=float(gamma),
        method=method,
        controller=K,
        achieved=float(ach),
        lower_bound=float(lower),
        time=time.perf_counter() - t0,
        info=info,
        gamma_is_optimum=not _gamma_unsettled(info),
    )


def _gamma_unsettled(info: dict) -> bool:
    """True when the regularized ``gamma(eps)`` had not settled at the smallest eps and no exact singular limit
    replaced it: ``gamma`` is then an upper bound of the optimum, not the optimum (each ``gamma(eps)`` is the
    optimum of a plant with extra disturbance and error channels, so it bounds the optimum from above)."""
    reg = info.get("regularization")
    regularized = reg is not None and any(h.get("eps", 0.0) > 0 for h in reg.get("history", []))
    return bool(regularized and reg.get("settled") is False and "singular_limit" not in info)


def _warn_if_unconfirmed(plant: Plant, K: Controller | None, info: dict, gamma: float, lower: float) -> None:
    """A :class:`~hifoojax.errors.HifooWarning` for each part of the result that is not confirmed (as hifoo warns
    about an uncertified value): no controller, a controller whose norm the level test did not certify,
    ``gamma(eps)`` not settled, an LMI optimum no controller confirms."""
    import warnings

    from ..errors import HifooWarning

    name = plant.name or "the plant"
    notes = []
    if K is None:
        notes.append("no full-order controller could be formed (achieved = inf)")
    elif not info.get("achieved_certified", True):
        notes.append("the controller's closed-loop norm was not certified by the level test (achieved is the "
                     "largest gain found, which may be low)")
    if _gamma_unsettled(info):
        solved = [h for h in info["regularization"]["history"] if h.get("gamma") is not None and np.isfinite(h["gamma"])]
        last = f"gamma({solved[-1]['eps']:g}) = {solved[-1]['gamma']:.6g}; " if solved else ""
        notes.append(f"gamma(eps) had not settled at the smallest eps solved ({last}"
                     f"info['regularization']['history']): the optimum is not determined, "
                     f"only that it lies in [lower_bound, gamma] = [{lower:.6g}, {gamma:.6g}] (gamma is the "
                     f"smallest upper bound found; result.gamma_is_optimum is False)")
    if "gamma_note" in info:
        notes.append("gamma is " + info["gamma_note"])
    if notes:
        warnings.warn(f"full_order_hinf({name}): " + "; ".join(notes), HifooWarning, stacklevel=3)


__all__ = ["FullOrderError", "FullOrderResult", "full_order_hinf", "LMI_MAX_STATES"]
