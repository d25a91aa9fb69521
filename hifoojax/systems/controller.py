"""Fixed-order controllers and their flat parameter vectors.

Positive feedback, continuous time::

    dxk/dt = Ak xk + Bk y
         u = Ck xk + Dk y

The optimizer works on a flat vector ``x``: column-major (Fortran order)
``[vec(Ak); vec(Bk); vec(Ck); vec(Dk)]`` restricted to the free entries of a
:class:`Structure`.  Without structure ``x`` has ``(nk + nu) (nk + ny)`` entries.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InvalidControllerError
from ._validate import as_pattern_matrix, as_real_matrix, check_shape

_FIELDS = ("Ak", "Bk", "Ck", "Dk")


def _check_order(order) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise InvalidControllerError(f"order must be a non-negative integer, got {order!r}")
    if order < 0:
        raise InvalidControllerError(f"order must be a non-negative integer, got {order}")
    return int(order)


def _is_empty(value) -> bool:
    """``None``, ``[]`` or an array with no entries (the state blocks of a static gain)."""
    if value is None:
        return True
    try:
        return np.size(value) == 0
    except Exception:  # pragma: no cover - left to the full validation
        return False


def _any_traced(*values) -> bool:
    return any(isinstance(v, jax.core.Tracer) for v in values)


def _traced_blocks(Ak, Bk, Ck, Dk):
    """The blocks as float64 JAX arrays (some of them traced), with the shape checks of :class:`Controller`."""
    Dk = jnp.asarray(Dk, dtype=jnp.float64)
    if Dk.ndim != 2:
        raise InvalidControllerError(f"Dk: expected a 2-D matrix, got shape {Dk.shape}")
    nu, ny = Dk.shape
    Ak = jnp.zeros((0, 0)) if _is_empty(Ak) else jnp.asarray(Ak, dtype=jnp.float64)
    if Ak.ndim != 2 or Ak.shape[0] != Ak.shape[1]:
        raise InvalidControllerError(f"Ak: has shape {Ak.shape}, expected a square matrix")
    nk = Ak.shape[0]
    Bk = jnp.zeros((0, ny)) if nk == 0 and _is_empty(Bk) else jnp.asarray(Bk, dtype=jnp.float64)
    Ck = jnp.zeros((nu, 0)) if nk == 0 and _is_empty(Ck) else jnp.asarray(Ck, dtype=jnp.float64)
    for M, name, shape in ((Bk, "Bk", (nk, ny)), (Ck, "Ck", (nu, nk))):
        if M.shape != shape:
            raise InvalidControllerError(f"{name}: has shape {M.shape}, expected {shape}")
    return Ak, Bk, Ck, Dk


@jax.tree_util.register_pytree_node_class
class Controller:
    """A controller ``(Ak, Bk, Ck, Dk)`` of order ``nk`` (a JAX pytree).

    Shapes: ``Ak (nk, nk)``, ``Bk (nk, ny)``, ``Ck (nu, nk)``, ``Dk (nu, ny)``;
    order 0 (static output feedback ``u = Dk y``) has ``Ak`` 0x0, ``Bk`` 0xny
    and ``Ck`` nux0.  ``Controller.static(Dk)`` builds one from ``Dk`` alone.
    """

    def __init__(self, Ak, Bk, Ck, Dk):
        if _any_traced(Ak, Bk, Ck, Dk):  # under jit / grad / vmap: shapes checked, values not
            self.Ak, self.Bk, self.Ck, self.Dk = _traced_blocks(Ak, Bk, Ck, Dk)
            return
        Dk = as_real_matrix(Dk, "Dk", InvalidControllerError)
        nu, ny = Dk.shape
        if _is_empty(Ak):  # static gain: accept None, [] and 0x0
            Ak = np.zeros((0, 0))
        else:
            Ak = as_real_matrix(Ak, "Ak", InvalidControllerError)
            check_shape(Ak, "Ak", (Ak.shape[0],) * 2, InvalidControllerError, "Ak must be square")
        nk = Ak.shape[0]
        Bk = np.zeros((0, ny)) if nk == 0 and _is_empty(Bk) else as_real_matrix(Bk, "Bk", InvalidControllerError)
        Ck = np.zeros((nu, 0)) if nk == 0 and _is_empty(Ck) else as_real_matrix(Ck, "Ck", InvalidControllerError)
        check_shape(Bk, "Bk", (nk, ny), InvalidControllerError, "rows = order, columns = measurements (as Dk)")
        check_shape(Ck, "Ck", (nu, nk), InvalidControllerError, "rows = controls (as Dk), columns = order")
        self.Ak, self.Bk, self.Ck, self.Dk = Ak, Bk, Ck, Dk

    @classmethod
    def static(cls, Dk) -> "Controller":
        """A static output feedback ``u = Dk y`` (order 0); ``Dk`` may be traced (``jax.grad`` in ``Dk``)."""
        if not _any_traced(Dk):
            Dk = as_real_matrix(Dk, "Dk", InvalidControllerError)
        return cls(np.zeros((0, 0)), np.zeros((0, Dk.shape[1])), np.zeros((Dk.shape[0], 0)), Dk)

    @classmethod
    def zeros(cls, order: int, nu: int, ny: int) -> "Controller":
        """The zero controller of the given order and sizes."""
        order = _check_order(order)
        return cls(np.zeros((order, order)), np.zeros((order, ny)), np.zeros((nu, order)), np.zeros((nu, ny)))

    def tree_flatten(self):
        return (self.Ak, self.Bk, self.Ck, self.Dk), None

    def __eq__(self, other) -> bool:
        """Equal blocks, entry by entry (a controller read back from JSON equals the one written)."""
        if not isinstance(other, Controller):
            return NotImplemented
        return all(np.shape(getattr(self, k)) == np.shape(getattr(other, k))
                   and np.array_equal(getattr(self, k), getattr(other, k)) for k in ("Ak", "Bk", "Ck", "Dk"))

    __hash__ = None  # mutable-array container (as Plant)

    @classmethod
    def tree_unflatten(cls, _aux, leaves):
        obj = object.__new__(cls)
        obj.Ak, obj.Bk, obj.Ck, obj.Dk = leaves
        return obj

    @property
    def order(self) -> int:
        """Number of controller states ``nk``."""
        return int(self.Ak.shape[0])

    nu = property(lambda self: int(self.Dk.shape[0]), doc="number of controls (controller outputs)")
    ny = property(lambda self: int(self.Dk.shape[1]), doc="number of measurements (controller inputs)")

    def arrays(self) -> dict[str, np.ndarray]:
        """The four blocks as NumPy arrays."""
        return {k: np.asarray(getattr(self, k)) for k in _FIELDS}

    def to_statespace(self, name: str | None = None):
        """The controller as a python-control ``StateSpace`` from ``y`` to ``u`` (optional dependency).

        Its inputs are named ``y[j]`` and its outputs ``u[i]``, as the measurements and controls of
        :meth:`Plant.to_statespace`, so ``control.interconnect([P, K], inplist=[...w...],
        outlist=[...z...])`` closes the loop.  Mind the sign: hifoojax's feedback is POSITIVE, ``u = K y``
        with no minus sign (what ``interconnect`` does by name, and ``control.feedback(P22, K, sign=1)``);
        ``control.feedback``'s default (``sign=-1``) would close it with ``-K``.
        """
        import control

        a = self.arrays()
        return control.ss(a["Ak"], a["Bk"], a["Ck"], a["Dk"], inputs=[f"y[{j}]" for j in range(self.ny)],
                          outputs=[f"u[{i}]" for i in range(self.nu)], name=name)

    def padded(self, order: int) -> "Controller":
        """The same input-output map at a higher order (or truncated to a lower one).

        Padding follows HIFOO: zero rows of ``Bk``, zero columns of ``Ck`` and
        ``-1`` on the new diagonal of ``Ak``, so the added states are decoupled
        and stable and the closed-loop transfer function is unchanged.
        Truncation keeps the leading ``order`` states.
        """
        order = _check_order(order)
        a = self.arrays()
        nk = self.order
        if order <= nk:
            return Controller(a["Ak"][:order, :order], a["Bk"][:order], a["Ck"][:, :order], a["Dk"])
        Ak = -np.eye(order)
        Ak[:nk, :nk] = a["Ak"]
        Bk = np.zeros((order, self.ny))
        Bk[:nk] = a["Bk"]
        Ck = np.zeros((self.nu, order))
        Ck[:, :nk] = a["Ck"]
        return Controller(Ak, Bk, Ck, a["Dk"])

    def __repr__(self) -> str:
        return f"Controller(order={self.order}, nu={self.nu}, ny={self.ny})"

    def __str__(self) -> str:
        with np.printoptions(precision=6, suppress=False, linewidth=120):
            parts = [f"{k} =\n{np.asarray(getattr(self, k))}" for k in _FIELDS if np.size(getattr(self, k))]
        return f"Controller of order {self.order} (u = Ck xk + Dk y, dxk/dt = Ak xk + Bk y)\n" + "\n".join(parts)


class Structure:
    """Free and fixed entries of ``(Ak, Bk, Ck, Dk)`` (HIFOO 1.5's NaN convention).

    Each argument is a pattern matrix of the block's shape, or ``None`` for a
    fully free block: a NaN entry is free, any other number is fixed at that
    value.  For example ``Structure(Dk=[[nan, 0], [0, nan]])`` is a
    decentralized (diagonal) static gain.
    """

    def __init__(self, Ak=None, Bk=None, Ck=None, Dk=None):
        self.patterns = {}
        for name, pat in zip(_FIELDS, (Ak, Bk, Ck, Dk)):
            if pat is None:
                self.patterns[name] = None
                continue
            self.patterns[name] = as_pattern_matrix(pat, f"Structure.{name}", InvalidControllerError)

    def __repr__(self) -> str:
        def desc(p):
            return "free" if p is None else f"{int(np.isnan(p).sum())}/{p.size} free"

        return "Structure(" + ", ".join(f"{k}: {desc(p)}" for k, p in self.patterns.items()) + ")"


class Parameterization:
    """Map between a flat parameter vector and a :class:`Controller`.

    Args:
        order: controller order ``nk >= 0``.
        nu, ny: numbers of controls and measurements of the plant.
        structure: optional :class:`Structure` (free / fixed entries).

    Attributes:
        nvar: number of free parameters (length of the vector).
    """

    def __init__(self, order: int, nu: int, ny: int, structure: Structure | None = None):
        self.order = _check_order(order)
        for label, size in (("nu", nu), ("ny", ny)):
            if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
                raise InvalidControllerError(f"Parameterization: {label} must be a positive integer, got {size!r}")
        if structure is not None and not isinstance(structure, Structure):
            raise InvalidControllerError(
                f"structure must be an hj.Structure (NaN = free entry) or None, got {type(structure).__name__}"
            )
        self.nu, self.ny = int(nu), int(ny)
        nk = self.order
        self.shapes = {"Ak": (nk, nk), "Bk": (nk, ny), "Ck": (nu, nk), "Dk": (nu, ny)}
        self.structure = structure
        free, fixed = [], []
        for name, shape in self.shapes.items():
            pat = None if structure is None else structure.patterns[name]
            if pat is None:
                pat = np.full(shape, np.nan)
            elif pat.shape != shape:
                raise InvalidControllerError(
                    f"Structure.{name}: has shape {pat.shape}, expected {shape} for order {nk} with nu={nu}, ny={ny}"
                )
            flat = pat.reshape(-1, order="F")
            free.append(np.isnan(flat))
            fixed.append(np.where(np.isnan(flat), 0.0, flat))
        self._sizes = [int(np.prod(s)) for s in self.shapes.values()]
        self._free_mask = np.concatenate(free) if free else np.zeros(0, bool)
        self._fixed = np.concatenate(fixed) if fixed else np.zeros(0)
        self._free_idx = np.flatnonzero(self._free_mask)
        self.nvar = int(self._free_idx.size)
        if self.nvar == 0:
            raise InvalidControllerError("the structure leaves no free controller entry to optimize")

    def to_controller(self, x, fixed=None) -> Controller:
        """Controller from a flat vector ``x`` of shape ``(nvar,)`` (traceable by JAX; NumPy in, NumPy blocks out).

        ``fixed`` (optional, traceable) replaces the stored values of all
        entries, ``(nk*nk + nk*ny + nu*nk + nu*ny,)`` in the column-major order;
        only its fixed positions are used.
        """
        if jnp.shape(x) != (self.nvar,):
            raise InvalidControllerError(f"x: has shape {jnp.shape(x)}, expected ({self.nvar},) (the free entries)")
        if isinstance(x, np.ndarray) and (fixed is None or isinstance(fixed, np.ndarray)):
            # host-side (hifoo's results): NumPy, no eager JAX operations to compile for a new shape
            full = np.array(self._fixed if fixed is None else fixed, dtype=float)
            full[self._free_idx] = x
        else:
            base = jnp.asarray(self._fixed if fixed is None else fixed)
            full = base.at[self._free_idx].set(x)
        blocks, start = [], 0
        for size, shape in zip(self._sizes, self.shapes.values()):
            blocks.append(full[start : start + size].reshape(shape[::-1]).T)
            start += size
        return Controller.tree_unflatten(None, blocks)

    def to_vector(self, controller: Controller) -> np.ndarray:
        """Flat vector of the free entries; raises if a fixed entry is violated or a shape is wrong."""
        full = []
        for name, shape in self.shapes.items():
            M = np.asarray(getattr(controller, name), dtype=float)
            if M.shape != shape:
                raise InvalidControllerError(f"{name}: has shape {M.shape}, expected {shape}")
            full.append(M.reshape(-1, order="F"))
        full = np.concatenate(full) if full else np.zeros(0)
        fixed = ~self._free_mask
        if np.any(np.abs(full[fixed] - self._fixed[fixed]) > 1e-12 * (1 + np.abs(self._fixed[fixed]))):
            raise InvalidControllerError("the controller does not respect the fixed entries of the structure")
        return full[self._free_idx]

    def __repr__(self) -> str:
        return f"Parameterization(order={self.order}, nu={self.nu}, ny={self.ny}, nvar={self.nvar})"
