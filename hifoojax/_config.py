"""Process-wide JAX configuration applied on ``import hifoojax``.

* float64 everywhere (``jax_enable_x64``): H-infinity certificates and
  eigenvalue gradients are meaningless in float32.
* CPU unless the user already chose a platform (``JAX_PLATFORMS``).
* JAX's persistent compilation cache in a user cache directory, so a second
  process does not recompile the optimizer.
* ``OPENBLAS_NUM_THREADS=1`` unless set (effective if hifoojax is imported
  before NumPy/SciPy load OpenBLAS): see the comment below.
* ``--xla_cpu_multi_thread_eigen=false`` is added to ``XLA_FLAGS`` (unless the
  user set that flag): XLA:CPU's multi-threaded Eigen pool can wedge on vmapped
  programs (seen here: a vmapped batch of ten 60-state H-infinity norms hung at
  0% CPU inside the test suite, passing alone in 14 s; the same wedge and the
  same cure are reported in PyAutoLabs/PyAutoFit#1528).  The matrices here are
  small, so the single-threaded pool costs little.  It must be set before JAX
  creates its CPU backend, i.e. import hifoojax before running JAX code.  Override the directory with
  ``HIFOOJAX_CACHE_DIR``; set it to an empty string to disable the cache.
"""

from __future__ import annotations

import os
import pathlib

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# jaxlib's CPU LAPACK kernels call SciPy's OpenBLAS, and batched (vmapped) kernels run on XLA's thread
# pool: threaded OpenBLAS inside them oversubscribes the cores (jax-ml/jax#39292) and was seen here to
# wedge vmapped eigenvalue kernels at 0% CPU and to make small LAPACK calls many times slower.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()

import jax  # noqa: E402

from ._blas import limit_openblas_threads  # noqa: E402

if os.environ.get("OPENBLAS_NUM_THREADS") == "1":  # ours, or the user's: also for libraries loaded earlier
    limit_openblas_threads(1)

jax.config.update("jax_enable_x64", True)


def _cache_dir() -> str | None:
    env = os.environ.get("HIFOOJAX_CACHE_DIR")
    if env is not None:
        return env or None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(pathlib.Path.home(), ".cache")
    return os.path.join(base, "hifoojax", "jax-cache")


def _enable_compilation_cache() -> None:
    path = _cache_dir()
    if path is None:
        return
    try:
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", path)
        # Cache programs that took at least 1 s to compile (the optimizer's loops), not
        # every small kernel: fewer writes, and three crashes on this machine happened
        # inside JAX's cache read/write path when every program was cached.
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    except (OSError, AttributeError):  # read-only home or an older JAX
        pass


_enable_compilation_cache()
