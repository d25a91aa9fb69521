"""Groups of lanes driven concurrently, one host thread per group.

With ``lane_batch=1`` the starts of a batch run one after the other inside one
compiled program, on one core.  XLA releases the GIL while a program runs and
every LAPACK kernel here factors one matrix on the calling thread (see
``hifoojax._lapack``), so two programs called from two threads run on two
cores at once.  :class:`LaneGroups` splits the batch's lanes into ``workers``
groups of equal size (interleaved: lane ``i`` goes to group ``i % workers``,
so that kinds of start drawn in turn, and the NaN padding at the end of a
batch, spread over the groups), runs a function on each group's sub-states
in its own thread and merges the results back in lane order.

Each lane's computation does not depend on the other lanes of its program,
so the iterates do not depend on the grouping.  Measured on this 2-core
machine (``bench/lane_groups.py``): stage 2 of AC8 order 0 (8 starts) 3.01 s
in one thread against 1.57 s in two; BDT2 (8 starts, 60 iterations) 31.3 s
against 13.7 s.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._compiled import _add_blocked, blocked_seconds, compile_deadline


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity, else ``os.cpu_count()``)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):
        return max(os.cpu_count() or 1, 1)


@functools.lru_cache(maxsize=None)
def _split_and_merge(lanes: int, workers: int):
    """Jitted split and merge for one grouping: one dispatch each, not one eager gather per leaf
    (a solver state has about 30 leaves, and an eager gather costs about 1 ms)."""
    index = np.arange(lanes).reshape(lanes // workers, workers).T  # group g: g, g + W, g + 2W, ...
    inverse = np.argsort(index.reshape(-1))
    split = jax.jit(lambda tree: [jax.tree_util.tree_map(lambda a: a[ix], tree) for ix in index])
    merge = jax.jit(lambda trees: jax.tree_util.tree_map(lambda *a: jnp.concatenate(a)[inverse], *trees))
    return index, inverse, split, merge


class LaneGroups:
    """``B`` lanes split into ``workers`` interleaved groups of ``size = B / workers`` lanes.

    ``B`` must be a multiple of ``workers`` (pad the batch first, see
    :func:`padded_batch`).  ``index (workers, size)``: the lanes of each group.
    """

    def __init__(self, lanes: int, workers: int):
        if workers < 1 or lanes % workers:
            raise ValueError(f"{lanes} lanes do not split into {workers} equal groups")
        self.lanes, self.workers, self.size = lanes, workers, lanes // workers
        self.index, self._inverse, self._split, self._merge = _split_and_merge(lanes, workers)

    def split(self, tree) -> list:
        """The sub-pytrees (leading lane axis) of every group."""
        return self._split(tree)

    def merge(self, trees: Sequence):
        """Inverse of :meth:`split`: the groups' sub-pytrees back in lane order."""
        return self._merge(list(trees))

    def merge_host(self, arrays: Sequence) -> np.ndarray:
        """:meth:`merge` of one array per group, on the host (NumPy)."""
        return np.concatenate([np.asarray(a) for a in arrays])[self._inverse]

    def run(self, fn: Callable, items: Sequence, deadline: float | None, stop: threading.Event | None = None) -> list:
        """``[fn(item, stop) for item in items]``, each call in its own thread; results in order.

        Every thread runs under :func:`~hifoojax._compiled.compile_deadline` of
        ``deadline``, and the calling thread is charged the longest compile
        time of the threads (:func:`~hifoojax._compiled.blocked_seconds`: they
        compile or wait at the same time).  ``stop`` (an Event shared by the
        calls; a fresh one by default) is set on Ctrl-C in the calling thread,
        which then waits for the threads (they check it between chunks) and
        raises :class:`GroupsInterrupted` with their results; an exception in
        one thread sets it too and is raised here.
        """
        stop = threading.Event() if stop is None else stop
        results: list = [None] * len(items)
        errors: list = [None] * len(items)
        blocked = [0.0] * len(items)

        finished = [threading.Event() for _ in items]

        def work(i):
            c0 = blocked_seconds()
            try:
                with compile_deadline(deadline):
                    results[i] = fn(items[i], stop)
            except BaseException as e:  # raised in the calling thread below
                errors[i] = e
                stop.set()
            finally:
                blocked[i] = blocked_seconds() - c0
                finished[i].set()

        threads = [threading.Thread(target=work, args=(i,), name=f"hifoojax-lanes-{i}") for i in range(len(items))]
        for t in threads:
            t.start()
        interrupted = None
        # Poll flags that the threads set last, not Thread.join: a KeyboardInterrupt that lands inside
        # join can leave is_alive() False for a thread still running (seen here: a group's result was
        # still None when the results were merged).
        while not all(f.is_set() for f in finished):
            try:
                time.sleep(0.02)
            except KeyboardInterrupt as e:  # let the threads end their chunk, then raise
                interrupted = e
                stop.set()
        for t in threads:
            t.join()
        _add_blocked(max(blocked, default=0.0))
        failed = [e for e in errors if e is not None]
        if interrupted is not None:
            if not failed:  # every thread ended its chunk and returned
                raise GroupsInterrupted(results) from None
            raise interrupted
        for e in failed:
            raise e
        return results


class GroupsInterrupted(KeyboardInterrupt):
    """Ctrl-C during :meth:`LaneGroups.run`, raised once every thread has returned: ``results`` in order."""

    def __init__(self, results: list):
        super().__init__()
        self.results = results


def padded_batch(lanes: int, workers: int) -> int:
    """The smallest multiple of ``workers`` that is at least ``lanes``."""
    return -(-lanes // workers) * workers


def group_count(workers: int | None, lanes: int, serial: bool) -> int:
    """Groups to drive ``lanes`` starts with: 1 unless the lanes run one after the other (``serial``);
    ``workers`` (None: :func:`usable_cores`), at most ``lanes``."""
    if not serial or lanes <= 1:
        return 1
    w = usable_cores() if workers is None else int(workers)
    return max(min(w, lanes), 1)
