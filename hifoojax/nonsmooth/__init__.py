"""Generic nonsmooth optimizer (the role of HANSO 2.0), batched over starts in JAX.

``minimize(fun, x0)`` runs BFGS with a weak Wolfe line search, then gradient
sampling, from a batch of starts and returns a :class:`NonsmoothResult` with a
stationarity certificate.  ``min_norm_in_hull`` is the min-norm convex
combination QP used for the certificate.
"""

from .. import _config  # noqa: F401  (x64 even if imported before hifoojax)
from .minimize import NonsmoothResult, minimize
from .qp import MinNormResult, min_norm_in_hull
from .status import Interrupted, Status

__all__ = ["Interrupted", "MinNormResult", "NonsmoothResult", "Status", "min_norm_in_hull", "minimize"]
