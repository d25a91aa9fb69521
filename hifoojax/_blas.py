"""Keep OpenBLAS single-threaded inside this process (Linux; a no-op elsewhere).

jaxlib's CPU LAPACK kernels (eig, Schur, SVD) call SciPy's OpenBLAS,
and vmapped kernels run their batch on XLA's thread pool.  A threaded
OpenBLAS inside them oversubscribes the cores (jax-ml/jax#39292): here it
wedged vmapped eigenvalue kernels at 0% CPU, and made small LAPACK calls many
times slower on a loaded 2-core machine.  ``OPENBLAS_NUM_THREADS=1`` only
works if it is set before OpenBLAS loads; :func:`limit_openblas_threads` also
resets the libraries that are already loaded (for example by an earlier
``import scipy``).
"""

from __future__ import annotations

import ctypes

_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_",
            "openblas_set_num_threads")


def loaded_openblas_paths() -> list[str]:
    """Paths of the OpenBLAS shared libraries mapped into this process (empty if unknown)."""
    try:
        with open("/proc/self/maps") as fh:
            return sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and ln.rstrip().endswith(".so")})
    except OSError:
        return []


def limit_openblas_threads(n: int = 1) -> list[str]:
    """Set every loaded OpenBLAS to ``n`` threads; returns the paths of the libraries changed."""
    changed = []
    for path in loaded_openblas_paths():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter(ctypes.c_int(n))
                changed.append(path)
                break
    return changed
