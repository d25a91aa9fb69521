"""Exceptions raised at the public boundary of hifoojax."""


class HifooError(Exception):
    """Base class of every hifoojax error."""


class InvalidPlantError(HifooError, ValueError):
    """A generalized plant with wrong shapes, non-finite or complex data."""


class InvalidControllerError(HifooError, ValueError):
    """A controller, structure or initial guess that does not fit the plant."""


class IllPosedLoopError(HifooError, ValueError):
    """The algebraic loop ``u = Dk (D22 u + ...)`` cannot be solved: ``I - Dk D22`` is singular."""


class InvalidSystemError(HifooError, ValueError):
    """A state-space system ``(A, B, C, D)`` with inconsistent shapes, complex or non-finite data."""


class NormNotCertifiedError(HifooError, ArithmeticError):
    """The H-infinity level-set iteration did not certify its value to the tolerance."""


class FullOrderError(HifooError, ValueError):
    """The full-order H-infinity problem has no solution (not stabilizable / detectable) or could not be solved."""


class HifooWarning(UserWarning):
    """A result is returned but something about it is weaker than usual (for example a value that could not be certified)."""
