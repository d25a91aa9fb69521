"""Shared input checks for the public data classes."""

from __future__ import annotations

import numpy as np


def as_real_matrix(value, name: str, error: type[Exception]) -> np.ndarray:
    """Return ``value`` as a finite real float64 2-D array or raise ``error`` naming ``name``."""
    try:
        arr = np.asarray(value)
    except Exception as exc:  # pragma: no cover - exotic array-likes
        raise error(f"{name}: cannot be converted to an array ({exc})") from None
    if arr.dtype == object:
        raise error(f"{name}: expected a numeric matrix, got an object array")
    if np.iscomplexobj(arr):
        if np.any(np.imag(arr) != 0):
            raise error(f"{name}: has complex entries; hifoojax works with real systems only")
        arr = np.real(arr)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim == 1:
        raise error(f"{name}: expected a 2-D matrix, got a 1-D array of shape {arr.shape}")
    if arr.ndim != 2:
        raise error(f"{name}: expected a 2-D matrix, got an array of shape {arr.shape}")
    try:
        arr = arr.astype(np.float64)
    except (TypeError, ValueError):
        raise error(f"{name}: expected a real numeric matrix, got dtype {arr.dtype}") from None
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise error(f"{name}: entry {tuple(int(i) for i in bad)} is {arr[tuple(bad)]}; all entries must be finite")
    return arr


def check_shape(arr: np.ndarray, name: str, expected: tuple[int, int], error: type[Exception], why: str = "") -> None:
    """Raise ``error`` unless ``arr.shape == expected``."""
    if arr.shape != tuple(expected):
        extra = f" ({why})" if why else ""
        raise error(f"{name}: has shape {arr.shape}, expected {tuple(expected)}{extra}")
