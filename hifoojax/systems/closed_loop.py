"""The lower LFT ``Fl(G, K)``: the closed loop of a plant and a controller.

Positive feedback ``u = Ck xk + Dk y``.  With ``D22 != 0`` the algebraic loop
is eliminated with one solve against ``F = I - Dk D22`` (``nu x nu``)::

    L = [B2; Bk D22],  R = [Dk C2, Ck]
    Acl = [[A, 0], [Bk C2, Ak]] + L F^-1 R
    Bcl = [B1; Bk D21]          + L F^-1 Dk D21
    Ccl = [C1, 0]               + D12 F^-1 R
    Dcl = D11                   + D12 F^-1 Dk D21

The closed-loop state is ``[x; xk]`` (``n + nk`` states), input ``w``, output ``z``.
Everything is plain JAX, so derivatives come from autodiff.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import _lapack

from ..errors import IllPosedLoopError, InvalidControllerError, InvalidPlantError
from ._validate import check_finite
from .controller import Controller
from .plant import Plant

#: ``cond(I - Dk D22)`` above this makes the loop ill-posed.
ILL_POSED_COND = 1e12


def loop_matrix(plant: Plant, controller: Controller):
    """``F = I - Dk D22``, the ``(nu, nu)`` matrix whose inverse closes the algebraic loop."""
    return jnp.eye(plant.nu) - controller.Dk @ plant.D22


def closed_loop_unchecked(plant: Plant, controller: Controller):
    """``(Acl, Bcl, Ccl, Dcl)`` without any check (for use inside traced objectives)."""
    Ak, Bk, Ck, Dk = controller.Ak, controller.Bk, controller.Ck, controller.Dk
    n, nk = plant.nx, Ak.shape[0]
    F = loop_matrix(plant, controller)
    L = jnp.concatenate([plant.B2, Bk @ plant.D22], axis=0)
    R = jnp.concatenate([Dk @ plant.C2, Ck], axis=1)
    FinvR = _lapack.solve(F, R)
    FinvDkD21 = _lapack.solve(F, Dk @ plant.D21)
    A0 = jnp.block([[plant.A, jnp.zeros((n, nk))], [Bk @ plant.C2, Ak]])
    Acl = A0 + L @ FinvR
    Bcl = jnp.concatenate([plant.B1, Bk @ plant.D21], axis=0) + L @ FinvDkD21
    Ccl = jnp.concatenate([plant.C1, jnp.zeros((plant.nz, nk))], axis=1) + plant.D12 @ FinvR
    Dcl = plant.D11 + plant.D12 @ FinvDkD21
    return Acl, Bcl, Ccl, Dcl


def closed_loop_numpy(plant: Plant, controller: Controller):
    """The same ``(Acl, Bcl, Ccl, Dcl)`` in NumPy (no tracing or compilation; for host-side checks).

    A separate implementation of the formulas above: ``verify`` uses it, so the
    final check does not share the optimizer's code path, and a first call on a
    large plant does not wait for JAX to compile a dozen eager operations
    (6 s for COMPleib HF2D5_M289).
    """
    A, B1, B2, C1, C2, D11, D12, D21, D22 = (np.asarray(M, dtype=float) for M in (
        plant.A, plant.B1, plant.B2, plant.C1, plant.C2, plant.D11, plant.D12, plant.D21, plant.D22))
    Ak, Bk, Ck, Dk = (np.asarray(M, dtype=float) for M in (controller.Ak, controller.Bk, controller.Ck, controller.Dk))
    n, nk, nz = A.shape[0], Ak.shape[0], C1.shape[0]
    F = np.eye(B2.shape[1]) - Dk @ D22
    L = np.vstack([B2, Bk @ D22])
    FinvR = np.linalg.solve(F, np.hstack([Dk @ C2, Ck]))
    FinvDkD21 = np.linalg.solve(F, Dk @ D21)
    Acl = np.block([[A, np.zeros((n, nk))], [Bk @ C2, Ak]]) + L @ FinvR
    Bcl = np.vstack([B1, Bk @ D21]) + L @ FinvDkD21
    Ccl = np.hstack([C1, np.zeros((nz, nk))]) + D12 @ FinvR
    Dcl = D11 + D12 @ FinvDkD21
    return Acl, Bcl, Ccl, Dcl


def check_types(plant, controller) -> None:
    """Raise a clear error unless ``plant`` is an :class:`hj.Plant` and ``controller`` an :class:`hj.Controller`."""
    if not isinstance(plant, Plant):
        raise InvalidPlantError(f"plant must be an hj.Plant, got {type(plant).__name__} (see hj.Plant, hj.compleib)")
    if not isinstance(controller, Controller):
        raise InvalidControllerError(
            f"controller must be an hj.Controller, got {type(controller).__name__} (hj.Controller.static(Dk) for a gain)"
        )


def check_compatible(plant: Plant, controller: Controller) -> None:
    """Raise :class:`InvalidControllerError` if the controller's sizes do not fit the plant (or each other)."""
    nu, ny = np.shape(controller.Dk)
    if (nu, ny) != (plant.nu, plant.ny):
        raise InvalidControllerError(
            f"Dk: has shape {(nu, ny)}, expected {(plant.nu, plant.ny)} (controls x measurements of the plant)"
        )
    nk = np.shape(controller.Ak)[0] if np.ndim(controller.Ak) == 2 else -1
    expected = {"Ak": (nk, nk), "Bk": (nk, ny), "Ck": (nu, nk)}
    for name, shape in expected.items():
        if nk < 0 or np.shape(getattr(controller, name)) != shape:
            raise InvalidControllerError(
                f"{name}: has shape {np.shape(getattr(controller, name))}, expected {shape} for a controller of "
                f"order {max(nk, 0)} with nu={nu}, ny={ny}"
            )


def check_controller_finite(controller: Controller) -> None:
    """Raise :class:`InvalidControllerError` naming the first NaN/Inf entry of a concrete controller."""
    for name in ("Ak", "Bk", "Ck", "Dk"):
        check_finite(getattr(controller, name), name, InvalidControllerError)


def check_well_posed(plant: Plant, controller: Controller) -> None:
    """Raise :class:`IllPosedLoopError` if ``I - Dk D22`` is singular or nearly so (concrete values only)."""
    F = np.asarray(loop_matrix(plant, controller))
    cond = np.linalg.cond(F) if F.size else 1.0
    if not np.isfinite(cond) or cond > ILL_POSED_COND:
        raise IllPosedLoopError(
            f"the loop is ill-posed: I - Dk D22 has condition number {cond:.3g} (> {ILL_POSED_COND:.0e})"
        )


def closed_loop(plant: Plant, controller: Controller):
    """Closed loop ``Fl(G, K)`` as ``(Acl, Bcl, Ccl, Dcl)``, traceable by JAX.

    Shapes: ``Acl (n+nk, n+nk)``, ``Bcl (n+nk, nw)``, ``Ccl (nz, n+nk)``, ``Dcl (nz, nw)``.
    With concrete (non-traced) inputs the types, the sizes, the finiteness of
    the controller and the well-posedness of the loop are checked first
    (:class:`InvalidPlantError`, :class:`InvalidControllerError`,
    :class:`IllPosedLoopError` if ``I - Dk D22`` is singular).  Under
    ``jit``/``grad``/``vmap`` no check is made.
    """
    traced = any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves((plant, controller)))
    if not traced:
        check_types(plant, controller)
        check_compatible(plant, controller)
        check_controller_finite(controller)
        check_well_posed(plant, controller)
    return closed_loop_unchecked(plant, controller)
