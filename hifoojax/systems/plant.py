"""The generalized plant ``G`` of the H-infinity problem.

Continuous time::

    dx/dt = A  x + B1  w + B2  u
        z = C1 x + D11 w + D12 u
        y = C2 x + D21 w + D22 u

with ``n`` states, ``nw`` exogenous inputs ``w``, ``nu`` controls ``u``,
``nz`` regulated outputs ``z`` and ``ny`` measurements ``y``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np

from ..errors import InvalidPlantError
from ._validate import as_real_matrix, check_shape

_BLOCKS = ("A", "B1", "B2", "C1", "C2", "D11", "D12", "D21", "D22")


class PlantDims(NamedTuple):
    """Sizes of a generalized plant: states, exogenous inputs, controls, regulated outputs, measurements."""

    nx: int
    nw: int
    nu: int
    nz: int
    ny: int


@jax.tree_util.register_pytree_node_class
class Plant:
    """A validated generalized plant (a JAX pytree of its nine float64 blocks).

    Args:
        A: ``(n, n)`` state matrix.
        B1: ``(n, nw)`` exogenous input matrix.
        B2: ``(n, nu)`` control input matrix.
        C1: ``(nz, n)`` regulated output matrix.
        C2: ``(ny, n)`` measurement matrix.
        D11, D12, D21, D22: feedthrough blocks ``(nz, nw)``, ``(nz, nu)``,
            ``(ny, nw)``, ``(ny, nu)``; ``None`` means zeros.
        name: an optional label used in reprs and reports.

    Raises:
        InvalidPlantError: a block is not a real finite matrix or has the
            wrong shape; the error names the block and the expected shape.
    """

    def __init__(self, A, B1, B2, C1, C2, D11=None, D12=None, D21=None, D22=None, *, name: str | None = None):
        for nm, value in (("A", A), ("B1", B1), ("B2", B2), ("C1", C1), ("C2", C2)):
            if value is None:
                raise InvalidPlantError(f"{nm}: is required (only the D blocks may be omitted: they default to zero)")
        A = as_real_matrix(A, "A", InvalidPlantError)
        n = A.shape[0]
        check_shape(A, "A", (n, n), InvalidPlantError, "the state matrix must be square")
        if n == 0:
            raise InvalidPlantError("A: the plant has no states (A is 0x0)")
        B1 = as_real_matrix(B1, "B1", InvalidPlantError)
        B2 = as_real_matrix(B2, "B2", InvalidPlantError)
        C1 = as_real_matrix(C1, "C1", InvalidPlantError)
        C2 = as_real_matrix(C2, "C2", InvalidPlantError)
        for arr, nm, what in ((B1, "B1", "rows = states"), (B2, "B2", "rows = states")):
            if arr.shape[0] != n:
                raise InvalidPlantError(f"{nm}: has shape {arr.shape}, expected ({n}, k) ({what} of A)")
        for arr, nm in ((C1, "C1"), (C2, "C2")):
            if arr.shape[1] != n:
                raise InvalidPlantError(f"{nm}: has shape {arr.shape}, expected (k, {n}) (columns = states of A)")
        nw, nu, nz, ny = B1.shape[1], B2.shape[1], C1.shape[0], C2.shape[0]
        if nu == 0:
            raise InvalidPlantError("B2: the plant has no control input (B2 has 0 columns)")
        if ny == 0:
            raise InvalidPlantError("C2: the plant has no measured output (C2 has 0 rows)")
        if nw == 0:
            raise InvalidPlantError("B1: the plant has no exogenous input w (B1 has 0 columns)")
        if nz == 0:
            raise InvalidPlantError("C1: the plant has no regulated output z (C1 has 0 rows)")
        expected = {"D11": (nz, nw), "D12": (nz, nu), "D21": (ny, nw), "D22": (ny, nu)}
        blocks = {"D11": D11, "D12": D12, "D21": D21, "D22": D22}
        for nm, value in blocks.items():
            if value is None:
                blocks[nm] = np.zeros(expected[nm])
            else:
                blocks[nm] = as_real_matrix(value, nm, InvalidPlantError)
                check_shape(blocks[nm], nm, expected[nm], InvalidPlantError)
        self.A, self.B1, self.B2, self.C1, self.C2 = A, B1, B2, C1, C2
        self.D11, self.D12, self.D21, self.D22 = (blocks[k] for k in ("D11", "D12", "D21", "D22"))
        self.name = name

    # -- pytree protocol (unflatten skips validation: JAX passes tracers) --
    def tree_flatten(self):
        return tuple(getattr(self, k) for k in _BLOCKS), self.name

    @classmethod
    def tree_unflatten(cls, name, leaves):
        obj = object.__new__(cls)
        for k, v in zip(_BLOCKS, leaves):
            setattr(obj, k, v)
        obj.name = name
        return obj

    # -- sizes --
    @property
    def dims(self) -> PlantDims:
        """``PlantDims(nx, nw, nu, nz, ny)``."""
        return PlantDims(self.A.shape[0], self.B1.shape[1], self.B2.shape[1], self.C1.shape[0], self.C2.shape[0])

    nx = property(lambda self: self.A.shape[0], doc="number of states")
    nw = property(lambda self: self.B1.shape[1], doc="number of exogenous inputs w")
    nu = property(lambda self: self.B2.shape[1], doc="number of control inputs u")
    nz = property(lambda self: self.C1.shape[0], doc="number of regulated outputs z")
    ny = property(lambda self: self.C2.shape[0], doc="number of measurements y")

    @property
    def has_d22(self) -> bool:
        """True when ``D22`` is not identically zero (the loop has an algebraic part)."""
        return bool(np.any(np.asarray(self.D22) != 0))

    def arrays(self) -> dict[str, np.ndarray]:
        """The nine blocks as a dict of NumPy arrays."""
        return {k: np.asarray(getattr(self, k)) for k in _BLOCKS}

    def __repr__(self) -> str:
        d = self.dims
        label = f"{self.name!r}, " if self.name else ""
        return f"Plant({label}nx={d.nx}, nw={d.nw}, nu={d.nu}, nz={d.nz}, ny={d.ny})"

    def __eq__(self, other) -> bool:
        if not isinstance(other, Plant):
            return NotImplemented
        return all(np.array_equal(getattr(self, k), getattr(other, k)) for k in _BLOCKS)

    __hash__ = None  # mutable-array container

    # -- python-control interop --
    @classmethod
    def from_statespace(cls, sys, nmeas: int, ncon: int, *, name: str | None = None) -> "Plant":
        """Partition a python-control ``StateSpace`` (or any object with ``A, B, C, D``).

        Same convention as ``control.hinfsyn``: the last ``nmeas`` outputs are
        the measurements ``y`` and the last ``ncon`` inputs are the controls ``u``.
        Only continuous-time systems are accepted.
        """
        dt = getattr(sys, "dt", 0)
        if dt not in (0, None):
            raise InvalidPlantError(f"from_statespace: the system is discrete-time (dt={dt}); hifoojax is continuous-time only")
        missing = [k for k in "ABCD" if not hasattr(sys, k)]
        if missing:
            raise InvalidPlantError(
                f"from_statespace: expected a state-space system with attributes A, B, C, D; a "
                f"{type(sys).__name__} has no {', '.join(missing)} (convert it first, e.g. control.ss(sys))")
        # (not converted here: Plant's validation judges the blocks, complex or non-numeric data included)
        A, B, C, D = (np.asarray(getattr(sys, k)) for k in "ABCD")
        for k, M in zip("ABCD", (A, B, C, D)):
            if M.ndim != 2:
                raise InvalidPlantError(f"from_statespace: {k} has {M.ndim} dimensions, expected a matrix")
        nin, nout = B.shape[1], C.shape[0]
        for val, nm, tot, what in ((nmeas, "nmeas", nout, "outputs"), (ncon, "ncon", nin, "inputs")):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or not 0 < val < tot:
                raise InvalidPlantError(f"from_statespace: {nm}={val!r} must be an integer with 0 < {nm} < {tot} (the number of {what})")
        nw, nz = nin - ncon, nout - nmeas
        return cls(A, B[:, :nw], B[:, nw:], C[:nz], C[nz:], D[:nz, :nw], D[:nz, nw:], D[nz:, :nw], D[nz:, nw:], name=name)

    def to_statespace(self):
        """The plant as a python-control ``StateSpace`` with inputs ``[w; u]`` and outputs ``[z; y]``.

        Requires the optional dependency ``control``.
        """
        import control  # optional dependency

        a = self.arrays()
        B = np.hstack([a["B1"], a["B2"]])
        C = np.vstack([a["C1"], a["C2"]])
        D = np.block([[a["D11"], a["D12"]], [a["D21"], a["D22"]]])
        names_in = [f"w[{i}]" for i in range(self.nw)] + [f"u[{i}]" for i in range(self.nu)]
        names_out = [f"z[{i}]" for i in range(self.nz)] + [f"y[{i}]" for i in range(self.ny)]
        return control.ss(a["A"], B, C, D, inputs=names_in, outputs=names_out, name=self.name)
