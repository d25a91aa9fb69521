"""Result codes of :func:`hifoojax.nonsmooth.minimize` (one per start)."""

from __future__ import annotations

import enum

#: Internal code of a lane that is still iterating (never returned).
RUNNING = -1


class Status(enum.IntEnum):
    """Why a start stopped.

    ======================  =====================================================
    ``CONVERGED``           certificate met: ``dnorm <= normtol``, from gradients
                            at points near the returned one (the BFGS bundle, or
                            samples within the largest sampling box around it)
    ``FVALQUIT``            a point with ``f < fvalquit`` was reached
    ``MAX_ITERATIONS``      BFGS used ``maxit`` iterations (and gradient sampling,
                            if run, did not meet the certificate)
    ``LINESEARCH_FAILED``   weak Wolfe search bracketed but could not satisfy the
                            Wolfe conditions (typical at a nonsmooth point)
    ``TIME_LIMIT``          ``time_limit`` expired; best point so far returned (a
                            start never evaluated, when the first program was not
                            compiled in time: ``x0`` with ``f`` NaN)
    ``NONFINITE_START``     ``f`` or its gradient at ``x0`` is not finite (no
                            certificate: ``dnorm``, ``evaldist`` NaN)
    ``NOT_DESCENT``         BFGS direction is not a descent direction (or NaN)
    ``UNBOUNDED``           line search never bracketed (f seems unbounded below),
                            or it reached ``f = -inf``
    ``INTERRUPTED``         stopped by Ctrl-C (see :class:`Interrupted`); best
                            point so far
    ``RACE_LOST``           stopped after ``race_after`` BFGS iterations, its value
                            more than ``race_within`` above the best start's
    ======================  =====================================================
    """

    CONVERGED = 0
    FVALQUIT = 1
    MAX_ITERATIONS = 2
    LINESEARCH_FAILED = 3
    TIME_LIMIT = 4
    NONFINITE_START = 5
    NOT_DESCENT = 6
    UNBOUNDED = 7
    INTERRUPTED = 8
    RACE_LOST = 9


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`~hifoojax.nonsmooth.minimize`, raised after the running chunk ended.

    ``result`` is the :class:`~hifoojax.nonsmooth.NonsmoothResult` of the points
    reached (the starts that were still running have status ``INTERRUPTED``;
    gradient sampling does not start), or None when Ctrl-C came before every
    start had been evaluated once.  Code that catches ``KeyboardInterrupt``
    catches this too.
    """

    def __init__(self, result=None):
        super().__init__()
        self.result = result
