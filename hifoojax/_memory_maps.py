"""Keep the process below the kernel's limit on memory mappings.

Every program XLA:CPU compiles maps its machine code, constants and data as
separate small regions: here about 800 mappings for one H-infinity norm
program and about 3300 for one ``hifoo`` run.  They stay mapped as long as the
compiled program is cached.  Linux caps a process at ``vm.max_map_count``
mappings (65530 by default); past it ``mmap`` fails inside LLVM and the
process dies with SIGSEGV while compiling (seen here three times in the test
suite: in ``backend_compile_and_load`` and in the compilation cache writer).

:func:`clear_caches` drops every compiled program hifoojax and JAX hold;
:func:`relieve_pressure` does so automatically when the process has used more
than :data:`PRESSURE_FRACTION` of the limit.  ``hifoo``, ``minimize`` and the
concrete ``hinfnorm``/``hinf_info`` entry points call it (at most once per
second), so a long sweep recompiles now and then instead of crashing.
"""

from __future__ import annotations

import gc
import time

#: Clear the caches once this fraction of ``vm.max_map_count`` is in use.
PRESSURE_FRACTION = 0.5
_MIN_INTERVAL = 1.0  # seconds between two checks of /proc/self/maps
_last_check = -float("inf")
_clearers: list = []


def register_cache(clear) -> None:
    """Register a zero-argument function that empties one of hifoojax's caches of compiled programs."""
    _clearers.append(clear)


def max_map_count() -> int | None:
    """``vm.max_map_count`` (None where unknown, e.g. not Linux)."""
    try:
        with open("/proc/sys/vm/max_map_count") as fh:
            return int(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def map_count() -> int | None:
    """Number of memory mappings of this process (None where unknown)."""
    try:
        with open("/proc/self/maps", "rb") as fh:
            return sum(chunk.count(b"\n") for chunk in iter(lambda: fh.read(1 << 20), b""))
    except OSError:
        return None


def clear_caches() -> None:
    """Drop every compiled program held by hifoojax and by JAX (they recompile on next use).

    Useful in long-running processes that design controllers for many
    different plants; hifoojax also calls it by itself near the mapping limit.
    """
    import jax

    for clear in _clearers:
        clear()
    jax.clear_caches()
    gc.collect()


def relieve_pressure(force_check: bool = False) -> bool:
    """Clear the caches if more than ``PRESSURE_FRACTION`` of the mapping limit is used; True if cleared."""
    global _last_check
    now = time.monotonic()
    if not force_check and now - _last_check < _MIN_INTERVAL:
        return False
    _last_check = now
    limit, used = max_map_count(), map_count()
    if limit is None or used is None or used < PRESSURE_FRACTION * limit:
        return False
    clear_caches()
    return True
