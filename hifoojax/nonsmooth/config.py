"""Static (hashable) solver configuration shared by the BFGS and GS state machines."""

from __future__ import annotations

from typing import NamedTuple


class Config(NamedTuple):
    """Resolved options; hashable so that jitted programs are cached per config.

    See :func:`hifoojax.nonsmooth.minimize` for the meaning and defaults.
    ``lbfgs`` is True when the limited-memory update is used (``n > 100``).
    """

    normtol: float
    evaldist: float
    maxit: int
    ngrad: int
    gs_radii: tuple
    gs_maxit: int
    gradient_sampling: bool
    gs_start: str
    fvalquit: float
    history: bool
    lbfgs: bool
    lbfgs_memory: int
    qp_method: str
    gs_ladder: int
