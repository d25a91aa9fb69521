"""Shared input checks for the public data classes."""

from __future__ import annotations

import numpy as np


#: dtype kinds accepted as numbers: bool, signed and unsigned integers, floats, complex (imaginary part zero).
_NUMERIC_KINDS = "biufc"


def _as_array(value, name: str, error: type[Exception]) -> np.ndarray:
    """``np.asarray(value)`` with a numeric dtype, or raise ``error`` naming ``name``."""
    try:
        arr = np.asarray(value)
    except Exception as exc:  # pragma: no cover - exotic array-likes (ragged lists, tracers)
        raise error(f"{name}: cannot be converted to an array ({type(exc).__name__}: {exc})") from None
    if arr.dtype == object:
        raise error(f"{name}: expected a numeric matrix, got an object array (ragged rows or non-numbers?)")
    if arr.dtype.kind not in _NUMERIC_KINDS:
        raise error(f"{name}: expected a real numeric matrix, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        if np.any(np.imag(arr) != 0):
            raise error(f"{name}: has complex entries; hifoojax works with real systems only")
        arr = np.real(arr)
    return arr


def _as_2d(arr: np.ndarray, name: str, error: type[Exception]) -> np.ndarray:
    """A scalar becomes 1x1; anything but a 2-D array raises ``error``."""
    if arr.ndim == 0:
        return arr.reshape(1, 1)
    if arr.ndim == 1:
        raise error(f"{name}: expected a 2-D matrix, got a 1-D array of shape {arr.shape}")
    if arr.ndim != 2:
        raise error(f"{name}: expected a 2-D matrix, got an array of shape {arr.shape}")
    return arr


def as_real_matrix(value, name: str, error: type[Exception]) -> np.ndarray:
    """Return a float64 copy of ``value`` as a finite real 2-D array, or raise ``error`` naming ``name``.

    The copy means later changes to the caller's array cannot invalidate the checks.
    """
    arr = _as_2d(_as_array(value, name, error), name, error)
    arr = np.array(arr, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise error(f"{name}: entry {tuple(int(i) for i in bad)} is {arr[tuple(bad)]}; all entries must be finite")
    return arr


def as_pattern_matrix(value, name: str, error: type[Exception]) -> np.ndarray:
    """A float64 2-D pattern in which NaN marks a free entry; Inf and non-real data raise ``error``."""
    arr = np.array(_as_2d(_as_array(value, name, error), name, error), dtype=np.float64)
    if np.any(np.isinf(arr)):
        bad = np.argwhere(np.isinf(arr))[0]
        raise error(f"{name}: entry {tuple(int(i) for i in bad)} is {arr[tuple(bad)]}; "
                    "fixed entries must be finite (NaN marks a free entry)")
    return arr


def check_finite(arr, name: str, error: type[Exception]) -> None:
    """Raise ``error`` if a concrete array has a NaN or Inf entry (naming the first one)."""
    arr = np.asarray(arr)
    if arr.size and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise error(f"{name}: entry {tuple(int(i) for i in bad)} is {arr[tuple(bad)]}; all entries must be finite")


def check_shape(arr: np.ndarray, name: str, expected: tuple[int, int], error: type[Exception], why: str = "") -> None:
    """Raise ``error`` unless ``arr.shape == expected``."""
    if arr.shape != tuple(expected):
        extra = f" ({why})" if why else ""
        raise error(f"{name}: has shape {arr.shape}, expected {tuple(expected)}{extra}")
