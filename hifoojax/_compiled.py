"""Jitted programs compiled once per argument signature, optionally in the background.

XLA:CPU compilation dominates a first ``hifoo`` run on a new plant (REA2: about
15 of 20 s).  :class:`Program` compiles explicitly (``lower().compile()``) so that
the time can be measured, and :meth:`Program.ensure_compiled` lets a worker thread
compile a program the caller will need later (stage 2 while stage 1 runs): XLA
releases the GIL while it compiles, so on a machine with two cores the compilation overlaps the work of the calling thread.

A call whose program is still being compiled elsewhere waits for it instead of
compiling a second copy.  :func:`blocked_seconds` is the time the *calling
thread* has spent compiling or waiting for compilation; callers read it as a
difference to report compile and run time separately.
"""

from __future__ import annotations

import concurrent.futures
import os
import threading
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

_local = threading.local()

#: XLA:CPU options for every :class:`Program`.  XLA's newer fusion emitters (MLIR) cost most of the
#: compile time of the optimizer's programs, whose fusions are small elementwise kernels between
#: LAPACK calls; the older LLVM emitters compile those 2-3 times faster at no measurable run-time
#: cost here (``bench/compile_options.py``).  ``HIFOOJAX_FUSION_EMITTERS=1`` restores XLA's default.
COMPILER_OPTIONS: dict = ({} if os.environ.get("HIFOOJAX_FUSION_EMITTERS", "") not in ("", "0")
                          else {"xla_cpu_use_fusion_emitters": False})


def blocked_seconds() -> float:
    """Seconds this thread has spent compiling programs or waiting for them (monotone)."""
    return getattr(_local, "seconds", 0.0)


def _add_blocked(dt: float) -> None:
    _local.seconds = blocked_seconds() + dt


class CompileTimeout(RuntimeError):
    """A program needed under :func:`compile_deadline` was not compiled by the deadline.

    Its compilation goes on in a worker thread (XLA cannot be interrupted), so
    a later call with the same signature finds it, and JAX's persistent cache
    keeps it for later processes.
    """


def _deadline():
    return getattr(_local, "deadline", None)


class compile_deadline:
    """Context manager: in this thread, a :class:`Program` call that would compile (or wait for a
    compilation) past ``deadline`` (a ``time.perf_counter()`` value; None: no limit) raises
    :class:`CompileTimeout` instead of blocking.  Nested uses restore the outer deadline."""

    def __init__(self, deadline: float | None):
        self.deadline = deadline

    def __enter__(self):
        self._outer = _deadline()
        _local.deadline = self.deadline
        return self

    def __exit__(self, *exc):
        _local.deadline = self._outer
        return False


def _signature(args) -> tuple:
    leaves, treedef = jax.tree_util.tree_flatten(args)
    return (treedef, tuple((tuple(np.shape(a)), str(getattr(a, "dtype", None) or np.asarray(a).dtype),
                            bool(getattr(a, "weak_type", False))) for a in leaves))


def _strong_floats(args):
    """``args`` with every weakly typed floating array made strongly typed (same values and dtype).

    A state built from a Python scalar (``jnp.asarray(jnp.inf)``) is weakly typed, and the same state
    after one program call is not: the two signatures differ in ``weak_type`` only, and each compiled its
    own copy of the program (AC8 order 0: BFGS run, gradient-sampling proposal and update twice each,
    about 20 s of tracing and compiling), and never matched a program compiled ahead from
    ``ShapeDtypeStruct`` leaves.  With float64 data a weak and a strong float64 promote alike, so the
    programs compute the same values either way.
    """
    def strong(a):
        if not (getattr(a, "weak_type", False) and jnp.issubdtype(a.dtype, jnp.inexact)):
            return a
        if isinstance(a, jax.ShapeDtypeStruct):  # (ensure_compiled's abstract arguments)
            return jax.ShapeDtypeStruct(a.shape, a.dtype)
        return jax.lax.convert_element_type(a, a.dtype)  # (weak_type False)

    return jax.tree_util.tree_map(strong, args)


class Program:
    """``jax.jit(fn)`` with one explicitly compiled executable per argument signature.

    The signature is the pytree structure plus (shape, dtype, weak_type) of every
    leaf; with ``max_signatures`` only that many executables are kept (least
    recently used dropped first, compiled again if needed); ``jax.ShapeDtypeStruct`` leaves (for :meth:`ensure_compiled`) and concrete
    arrays with the same avals give the same signature.
    """

    def __init__(self, fn: Callable, *, max_signatures: int | None = None, deadline_exempt: bool = False,
                 **jit_kwargs):
        self._jitted = jax.jit(fn, **jit_kwargs)
        self._lock = threading.Lock()
        self._executables: dict = {}  # signature -> executable or Future of one, oldest use first
        self._max_signatures = max_signatures
        self._deadline_exempt = deadline_exempt  # small programs compiled even past a compile_deadline

    def _compile(self, args):
        return self._jitted.lower(*args).compile(compiler_options=COMPILER_OPTIONS or None)

    def __call__(self, *args):
        args = _strong_floats(args)
        sig = _signature(args)
        t = time.perf_counter()
        try:
            exe = self._executable(sig, args)
        finally:
            _add_blocked(time.perf_counter() - t)
        return exe(*args)

    def ensure_compiled(self, *abstract_args) -> None:
        """Compile, in this thread, for the signature of ``abstract_args`` unless already done.

        Meant for a worker thread (see :func:`hifoojax.synthesis.hifoo.hifoo`):
        while it compiles, a call with that signature from another thread waits
        for the result instead of compiling a second copy.  A failure is not
        raised here: the call that needs the program compiles it again and sees it.
        """
        abstract_args = _strong_floats(abstract_args)
        try:
            self._executable(_signature(abstract_args), abstract_args)
        except Exception:
            pass

    def _executable(self, sig, args):
        """The executable for ``sig``: compiled here, or awaited if another thread is compiling it.

        A failed compilation is tried once more (it may have been another caller's), then raised:
        a deterministic failure (a tracing error) used to be retried forever here.
        """
        failures = 0
        while True:
            with self._lock:
                exe = self._executables.pop(sig, None)
                mine = exe is None
                if mine:
                    exe = concurrent.futures.Future()
                self._executables[sig] = exe  # (re)inserted last: the most recently used
                self._evict()
            if not isinstance(exe, concurrent.futures.Future):
                return exe
            deadline = None if self._deadline_exempt else _deadline()
            if deadline is not None:
                if mine:  # compile on a worker thread; this one waits only until the deadline
                    # Not a daemon: the interpreter waits for it at exit.  A daemon thread still
                    # inside XLA's compiler when the process ends aborts it ("FATAL: exception not
                    # rethrown", exit -6: COMPleib HF2D9_M256 under a 30 s limit, in the sweep).
                    threading.Thread(target=self._compile_quietly, args=(sig, args, exe), daemon=False,
                                     name="hifoojax-compile-deadline").start()
                try:
                    return exe.result(timeout=max(deadline - time.perf_counter(), 0.0))
                except concurrent.futures.TimeoutError:
                    raise CompileTimeout("a program was not compiled before the time limit") from None
                except Exception:  # that compilation failed: forget it and try again, once
                    failures = self._failed(sig, exe, failures)
                    continue
            if not mine:
                try:
                    return exe.result()
                except Exception:  # that compilation failed: forget it and compile here, once
                    failures = self._failed(sig, exe, failures)
                    continue
            return self._compile_into(sig, args, exe)

    def _failed(self, sig, fut, failures: int) -> int:
        """Forget the failed compilation ``fut``; re-raise its exception (being handled) if it is the
        second failure for ``sig``, else return the new failure count."""
        self._forget(sig, fut)
        if failures >= 1:
            raise
        return failures + 1

    def _compile_into(self, sig, args, fut):
        """Compile for ``sig``, keep the executable and resolve ``fut`` with it; a failure resolves
        ``fut`` with the exception, forgets ``sig`` and is raised."""
        try:
            compiled = self._compile(args)
        except BaseException as e:
            self._forget(sig, fut)
            fut.set_exception(e)
            raise
        with self._lock:
            if self._executables.get(sig) is fut:
                self._executables[sig] = compiled
        fut.set_result(compiled)
        return compiled

    def _compile_quietly(self, sig, args, fut) -> None:
        """:meth:`_compile_into` on a worker thread: a failure reaches the waiting caller through ``fut``."""
        try:
            self._compile_into(sig, args, fut)
        except BaseException:
            pass

    def _evict(self) -> None:
        """Drop the least recently used compiled executables beyond ``max_signatures`` (lock held)."""
        if self._max_signatures is None:
            return
        for sig in list(self._executables):
            if len(self._executables) <= self._max_signatures:
                break
            if not isinstance(self._executables[sig], concurrent.futures.Future):  # never one being compiled
                del self._executables[sig]

    def _forget(self, sig, fut) -> None:
        with self._lock:
            if self._executables.get(sig) is fut:
                del self._executables[sig]

    def clear(self) -> None:
        """Drop every compiled executable (they are compiled again on demand)."""
        with self._lock:
            self._executables.clear()

    def compiled_signatures(self) -> int:
        """Number of argument signatures compiled (or being compiled) so far."""
        return len(self._executables)
