"""hifoojax: fixed-order H-infinity controller design by nonsmooth optimization, in JAX.

Conventions: continuous time; positive feedback ``u = Ck xk + Dk y``;
controller parameters stacked column-major ``[vec Ak; vec Bk; vec Ck; vec Dk]``;
float64 throughout.
"""

from . import _config  # noqa: F401  (x64, CPU, compilation cache)
from ._memory_maps import clear_caches
from .data import compleib, compleib_names, enns, load_plant, plant_sizes
from .errors import (FullOrderError, HifooError, HifooWarning, IllPosedLoopError, InvalidControllerError, InvalidPlantError, InvalidSystemError,
                     NormNotCertifiedError)
from .objectives.hinf import HinfInfo, hinf_info, hinfnorm
from .objectives.spectral import spectral_abscissa
from .systems.closed_loop import closed_loop
from .systems.controller import Controller, Parameterization, Structure
from .systems.plant import Plant, PlantDims
from .synthesis.fullorder import FullOrderResult, full_order_hinf
from .synthesis.hifoo import DEFAULT_OPTIONS, HifooResult, HifooStatus, StartRecord, hifoo, hifoo_orders
from .synthesis.verification import verify

__version__ = "0.1.0"

__all__ = [
    "DEFAULT_OPTIONS",
    "FullOrderError",
    "FullOrderResult",
    "HifooResult",
    "HifooStatus",
    "StartRecord",
    "full_order_hinf",
    "hifoo",
    "hifoo_orders",
    "verify",
    "Controller",
    "HifooError",
    "HifooWarning",
    "HinfInfo",
    "IllPosedLoopError",
    "InvalidControllerError",
    "InvalidPlantError",
    "InvalidSystemError",
    "NormNotCertifiedError",
    "Parameterization",
    "Plant",
    "PlantDims",
    "Structure",
    "clear_caches",
    "closed_loop",
    "compleib",
    "compleib_names",
    "enns",
    "hinf_info",
    "hinfnorm",
    "load_plant",
    "plant_sizes",
    "spectral_abscissa",
]
