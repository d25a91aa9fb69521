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

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from .. import _lapack
from ..objectives.hinf import hinf_info
from ..objectives.spectral import spectral_abscissa
from ..systems.closed_loop import ILL_POSED_COND, closed_loop_unchecked, loop_matrix
from ..systems.controller import Parameterization
from ..systems.plant import Plant


#: Frequencies (strictly inside the band of the plant's pole magnitudes) at which ``variable_scale`` reads the
#: measurement transfer ``G22``, and the quantile over them that it takes as "the" gain.
SCALE_GRID_POINTS = 200
SCALE_QUANTILE = 0.9


def measurement_gains(plant: Plant):
    """``(rate, gain, input_gains, output_gains)`` of ``G22(s) = C2 (sI - A)^-1 B2 + D22``.

    ``rate`` (rad/s) is the geometric mean of the nonzero pole magnitudes of
    ``A``.  On :data:`SCALE_GRID_POINTS` log-spaced frequencies strictly inside
    ``[min, max]`` of those magnitudes, ``gain`` is the :data:`SCALE_QUANTILE`
    quantile of ``||G22(jw)||_2``, ``input_gains`` ``(nu,)`` that of the column
    norms (one per control input), ``output_gains`` ``(ny,)`` that of the row
    norms (one per measurement).  A quantile, not the maximum: a lightly damped
    pole near a grid point (COMPleib CM4: damping 1e-5) or an integrator would
    otherwise dictate the scale.  One Schur form of ``A``, then one triangular
    solve per frequency.
    """
    A, B2, C2, D22 = (np.asarray(M, dtype=float) for M in (plant.A, plant.B2, plant.C2, plant.D22))
    n = A.shape[0]
    mags = np.abs(np.linalg.eigvals(A)) if n else np.zeros(0)
    mags = mags[mags > 1e-9 * mags.max()] if mags.size and mags.max() > 0 else np.ones(1)
    rate = float(np.exp(np.mean(np.log(mags))))
    lo, hi = float(mags.min()), float(mags.max())
    if hi < 1.01 * lo:
        lo, hi = lo / 10.0, hi * 10.0
    omegas = np.exp(np.linspace(np.log(lo), np.log(hi), SCALE_GRID_POINTS + 2)[1:-1])
    if n:
        # balanced first (gebal: a permutation and powers of two, exact), so that a badly scaled
        # realization gives the same gains as a well scaled one
        Ab, T = scipy.linalg.matrix_balance(A)
        U, W = scipy.linalg.schur(Ab.astype(complex), output="complex")
        Bw, Cw = W.conj().T @ np.linalg.solve(T, B2), (C2 @ T) @ W
        G = np.stack([Cw @ scipy.linalg.solve_triangular(1j * w * np.eye(n) - U, Bw) + D22 for w in omegas])
    else:
        G = np.broadcast_to(D22.astype(complex), (omegas.size,) + D22.shape)
    q = SCALE_QUANTILE
    gain = float(np.quantile(np.linalg.norm(G, 2, axis=(1, 2)), q)) if G.size else 0.0
    input_gains = np.quantile(np.linalg.norm(G, axis=1), q, axis=0) if G.size else np.zeros(B2.shape[1])
    output_gains = np.quantile(np.linalg.norm(G, axis=2), q, axis=0) if G.size else np.zeros(C2.shape[0])
    return rate, gain, input_gains, output_gains


def variable_scale(plant: Plant, par: Parameterization) -> np.ndarray:
    """Per-parameter scale ``(nvar,)``: controller entries of the size that closes the loop at the plant's gains.

    With ``r, g, b, c = measurement_gains(plant)`` (rate, gain, input and
    output gains of the measurement transfer ``G22``): ``Dk[i, j] ~ g / (b_i c_j)``
    (``1 / |G22[j, i]|`` when ``G22`` has rank one), ``Ak ~ r``,
    ``Bk[:, j] ~ sqrt(r g) / c_j`` and ``Ck[i, :] ~ sqrt(r g) / b_i``, so that the
    controller's dynamic part ``Ck Bk / r`` is of the size of ``Dk``.  A gain
    below 1e-8 of ``g`` (a channel ``G22`` does not see) counts as 1e-8 ``g``;
    ``G22 = 0`` gives unit scales.

    COMPleib AC10 shows why gains and not the norms of ``B2`` and ``C2``: its
    second measurement's row of ``C2`` has norm 2.6e4 from a fast state, and the
    norm-based scale (used before) made its gains 400 times too small; order 1
    reached 13.1 from the default starts, 10.1416 with these (4 of 5 scaled starts).
    """
    rate, g, b, c = measurement_gains(plant)
    if not (np.isfinite(g) and g > 0):
        g, b, c = 1.0, np.ones_like(b), np.ones_like(c)
    b, c = np.maximum(b, 1e-8 * g), np.maximum(c, 1e-8 * g)
    return _scale_vector(par, rate, np.sqrt(rate * g), g, b, c)


def _scale_vector(par: Parameterization, rate, dynamic, static, b, c) -> np.ndarray:
    """``Ak ~ rate``, ``Bk[:, j] ~ dynamic / c_j``, ``Ck[i, :] ~ dynamic / b_i``, ``Dk[i, j] ~ static / (b_i c_j)``,
    stacked column-major over the free entries of ``par``."""
    nk = par.order
    blocks = [
        np.full((nk, nk), rate),
        np.tile(dynamic / c[None, :], (nk, 1)),
        np.tile(dynamic / b[:, None], (1, nk)),
        static / np.outer(b, c),
    ]
    full = np.concatenate([M.reshape(-1, order="F") for M in blocks])
    return full[par._free_idx]


def norm_scale(plant: Plant, par: Parameterization) -> np.ndarray:
    """The other plant-scaled coordinates ``(nvar,)``, from the plant's matrices instead of its transfer.

    With ``r`` the spectral radius of ``A`` (at least 1e-3 of its largest
    entry scale), ``b_i = ||B2[:, i]||`` and ``c_j = ||C2[j, :]||``:
    ``Dk[i, j] ~ r / (b_i c_j)``, ``Ak ~ r``, ``Bk[:, j] ~ sqrt(r) / c_j``,
    ``Ck[i, :] ~ sqrt(r) / b_i``.  Depends on the state coordinates, and still
    the better guess on some plants: AC8's optimal gains are within a factor 3
    of it in every channel, while ``variable_scale`` reads AC8's gains from the
    low frequencies of a near-integrating channel (2562 at 0.01 rad/s) and
    makes that channel's gain 1000 times too small.  ``hifoo`` draws half of
    its scaled starts in each.
    """
    A = np.asarray(plant.A)
    r = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 1.0
    r = max(r, 1e-3, 1e-6 * float(np.max(np.abs(A))) if A.size else 0.0)
    b = np.maximum(np.linalg.norm(np.asarray(plant.B2), axis=0), 1e-12)
    c = np.maximum(np.linalg.norm(np.asarray(plant.C2), axis=1), 1e-12)
    return _scale_vector(par, r, np.sqrt(r), r, b, c)


class PlantData(NamedTuple):
    """The plant's matrices as a pytree of device arrays (what a traced objective receives as data).

    Passed to the objectives as an argument, not closed over, so that plants of
    equal shapes share one compiled program (and one entry of JAX's persistent
    compilation cache).
    """

    A: jax.Array
    B1: jax.Array
    B2: jax.Array
    C1: jax.Array
    C2: jax.Array
    D11: jax.Array
    D12: jax.Array
    D21: jax.Array
    D22: jax.Array

    @property
    def nx(self) -> int:
        return self.A.shape[0]

    @property
    def nu(self) -> int:
        return self.B2.shape[1]

    @property
    def nz(self) -> int:
        return self.C1.shape[0]

    @classmethod
    def of(cls, plant: Plant) -> "PlantData":
        return cls(*(jnp.asarray(np.asarray(getattr(plant, f), dtype=np.float64)) for f in cls._fields))


class Objective:
    """A stage objective ``fun(x, *args)`` of the free controller entries ``x (nvar,)``, with its data ``args``.

    ``fun`` depends only on the structure of the problem (controller order,
    channel counts, free entries, whether ``D22 != 0``) and is one function
    object per structure; ``args = (PlantData, fixed)`` holds the plant's
    matrices and the values of all controller entries (fixed ones included).
    Pass both to :func:`hifoojax.nonsmooth.minimize` (``minimize(obj.fun, x0,
    args=obj.args)``) so that plants of equal shapes reuse compiled programs.
    Calling the object, ``obj(x)``, evaluates ``fun(x, *args)``.
    """

    __slots__ = ("fun", "args")

    def __init__(self, fun, args: tuple):
        self.fun, self.args = fun, args

    def __call__(self, x):
        return self.fun(x, *self.args)


def _closed_loop_or_flag(data: PlantData, par: Parameterization, x, fixed, d22_nonzero: bool):
    K = par.to_controller(x, fixed)
    if not d22_nonzero:  # D22 = 0: the loop is always well posed (F = I)
        return closed_loop_unchecked(data, K), jnp.asarray(False)
    F = loop_matrix(data, K)
    s = _lapack.singular_values(jax.lax.stop_gradient(F))
    ill = ~(s[0] <= ILL_POSED_COND * s[-1])  # cond(F) > ILL_POSED_COND, or NaN
    return closed_loop_unchecked(data, K), ill


#: One objective function per (kind, structure); the plant data are arguments.
_FUNCTIONS: dict = {}


def _structure_key(plant: Plant, par: Parameterization) -> tuple:
    return (par.order, par.nu, par.ny, par._free_idx.tobytes(), bool(np.any(np.asarray(plant.D22))))


def _objective(kind: str, builder, plant: Plant, par: Parameterization, *extra) -> Objective:
    key = (kind,) + _structure_key(plant, par)
    fun = _FUNCTIONS.get(key)
    if fun is None:
        fun = _FUNCTIONS[key] = builder(par, key[-1])
    return Objective(fun, (PlantData.of(plant), jnp.asarray(par._fixed, dtype=jnp.float64), *extra))


def make_abscissa_objective(plant: Plant, par: Parameterization) -> Objective:
    """Stage 1: ``x -> max Re eig(Acl)`` (``+inf`` for an ill-posed loop), as an :class:`Objective`.

    Equal structures give the same ``fun`` object, so the optimizer's compiled
    programs are reused across calls and across plants of equal shapes.
    """
    return _objective("abscissa", _abscissa_function, plant, par)


def make_hinf_objective(plant: Plant, par: Parameterization, margin: float = 0.0) -> Objective:
    """Stage 2: ``x -> ||Fl(G, K)||_inf`` (``+inf`` if ill-posed or ``max Re eig(Acl) >= -margin``), as an
    :class:`Objective`.

    ``margin`` (1/s, >= 0) is an argument of ``fun``, not part of it: plants and margins share programs.
    """
    return _objective("hinf", _hinf_function, plant, par, jnp.asarray(margin, dtype=jnp.float64))


def _abscissa_function(par: Parameterization, d22_nonzero: bool):
    def abscissa(x, data, fixed):
        (Acl, _, _, _), ill = _closed_loop_or_flag(data, par, x, fixed, d22_nonzero)
        return jnp.where(ill, jnp.inf, spectral_abscissa(Acl))

    return abscissa


def _hinf_function(par: Parameterization, d22_nonzero: bool):
    def hinf(x, data, fixed, margin, bound=None):
        """``bound``: see ``hinf_info`` (the optimizer's ``lower_bounds`` option)."""
        (Acl, Bcl, Ccl, Dcl), ill = _closed_loop_or_flag(data, par, x, fixed, d22_nonzero)
        return jnp.where(ill, jnp.inf, hinf_info(Acl, Bcl, Ccl, Dcl, bound=bound, margin=margin).gamma)

    return hinf
