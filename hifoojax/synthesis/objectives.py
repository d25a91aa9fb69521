"""Closed-loop objectives of the HIFOO stages as functions of the flat parameter vector.

The objectives take the controller's entries, ``K = par.to_controller(x)``.
:func:`variable_scale` gives plant-scaled coordinates (one positive number per
free parameter) in which a unit step in every coordinate is comparable in its
effect on the closed loop; ``hifoo`` passes it to the optimizer as a start's
``scale`` (``minimize(..., scale=...)``).  BFGS is not scale invariant at its
start (``H0 = I``), and COMPleib plants such as AC10 mix entries of size 1e-3
and 1e7, which is why HIFOO needs a hand-made start there.
"""

from __future__ import annotations

import collections
import hashlib

import jax
import jax.numpy as jnp
import numpy as np

from .. import _lapack, _memory_maps
from ..objectives.hinf import hinf_info
from ..objectives.spectral import spectral_abscissa
from ..systems.closed_loop import ILL_POSED_COND, closed_loop_unchecked, loop_matrix
from ..systems.controller import Parameterization
from ..systems.plant import Plant


def variable_scale(plant: Plant, par: Parameterization) -> np.ndarray:
    """Per-parameter scale ``(nvar,)``: a unit change moves the closed-loop ``A`` by about the plant's own rate.

    With ``r`` the spectral radius of ``A`` (at least 1e-3 of its largest
    entry scale), ``b_i = ||B2[:, i]||`` and ``c_j = ||C2[j, :]||``:
    ``Dk[i, j] ~ r / (b_i c_j)``, ``Ak ~ r``, ``Bk[:, j] ~ sqrt(r) / c_j``,
    ``Ck[i, :] ~ sqrt(r) / b_i`` (so that ``B2 Ck Bk C2`` is of size ``r^2``).
    """
    A = np.asarray(plant.A)
    r = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 1.0
    r = max(r, 1e-3, 1e-6 * float(np.max(np.abs(A))))
    b = np.maximum(np.linalg.norm(np.asarray(plant.B2), axis=0), 1e-12)
    c = np.maximum(np.linalg.norm(np.asarray(plant.C2), axis=1), 1e-12)
    nk, nu, ny = par.order, par.nu, par.ny
    blocks = [
        np.full((nk, nk), r),
        np.tile(np.sqrt(r) / c[None, :], (nk, 1)),
        np.tile(np.sqrt(r) / b[:, None], (1, nk)),
        r / np.outer(b, c),
    ]
    full = np.concatenate([M.reshape(-1, order="F") for M in blocks]) if blocks else np.zeros(0)
    return full[par._free_idx]


def _closed_loop_or_flag(plant: Plant, par: Parameterization, x):
    K = par.to_controller(x)
    if not np.any(np.asarray(plant.D22)):  # D22 = 0: the loop is always well posed (F = I)
        return closed_loop_unchecked(plant, K), jnp.asarray(False)
    F = loop_matrix(plant, K)
    s = _lapack.singular_values(jax.lax.stop_gradient(F))
    ill = ~(s[0] <= ILL_POSED_COND * s[-1])  # cond(F) > ILL_POSED_COND, or NaN
    return closed_loop_unchecked(plant, K), ill


def _signature(plant: Plant, par: Parameterization) -> bytes:
    """Content hash of everything an objective closes over (so equal problems share compiled code)."""
    h = hashlib.sha256()
    for M in plant.arrays().values():
        h.update(np.ascontiguousarray(M).tobytes() + str(M.shape).encode())
    h.update(repr((par.order, par.nu, par.ny)).encode())
    h.update(par._free_idx.tobytes() + par._fixed.tobytes())
    return h.digest()


#: Objectives kept alive (least recently used dropped first).  Each one keys the
#: optimizer's compiled programs, which hold tens of MB for large plants.
MAX_CACHED_OBJECTIVES = 16
_OBJECTIVES: "collections.OrderedDict[tuple, object]" = collections.OrderedDict()


_memory_maps.register_cache(_OBJECTIVES.clear)


def _cached(kind: str, builder, plant, par):
    key = (kind, _signature(plant, par))
    if key in _OBJECTIVES:
        _OBJECTIVES.move_to_end(key)
    else:
        _OBJECTIVES[key] = builder(plant, par)
        while len(_OBJECTIVES) > MAX_CACHED_OBJECTIVES:
            _OBJECTIVES.popitem(last=False)
    return _OBJECTIVES[key]


def make_abscissa_objective(plant: Plant, par: Parameterization):
    """Stage 1: ``x -> max Re eig(Acl)`` (``+inf`` for an ill-posed loop).

    The same function object is returned for equal inputs, so that the
    optimizer's compiled programs are reused across calls.
    """
    return _cached("abscissa", _abscissa_objective, plant, par)


def make_hinf_objective(plant: Plant, par: Parameterization):
    """Stage 2: ``x -> ||Fl(G, K)||_inf`` (``+inf`` if unstable or ill-posed); cached like the abscissa."""
    return _cached("hinf", _hinf_objective, plant, par)


def _abscissa_objective(plant: Plant, par: Parameterization):
    def abscissa(x):
        (Acl, _, _, _), ill = _closed_loop_or_flag(plant, par, x)
        return jnp.where(ill, jnp.inf, spectral_abscissa(Acl))

    return abscissa


def _hinf_objective(plant: Plant, par: Parameterization):
    def hinf(x):
        (Acl, Bcl, Ccl, Dcl), ill = _closed_loop_or_flag(plant, par, x)
        return jnp.where(ill, jnp.inf, hinf_info(Acl, Bcl, Ccl, Dcl).gamma)

    return hinf
