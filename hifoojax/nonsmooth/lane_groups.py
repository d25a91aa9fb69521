"""Lanes driven one at a time by a pool of host threads.

With ``lane_batch=1`` the starts of a batch are independent: XLA releases
the GIL while a program runs and every LAPACK kernel here factors one matrix
on the calling thread (see ``hifoojax._lapack``), so two programs called from
two threads run on two cores at once.  :class:`LaneGroups` makes every lane
its own group of one: a pool of ``workers`` threads takes the lanes in order,
each thread running one lane's function to its end before taking the next,
and the results are merged back in lane order.

Why one lane per program call:

* one compiled program serves every batch size.  Before, a program was
  compiled for each group size (a batch of ``B`` starts in ``workers`` groups):
  stage 2 (10 starts), its gradient sampling (the starts near the best) and
  the polish (one or two lanes) each compiled their own copy, and so did
  every call with another ``nrand``;
* the threads share the work as it comes (AC8 order 0 split into two fixed
  groups of 4518 and 2736 evaluations before).

Each lane's computation does not depend on the other lanes, so the iterates
do not depend on the number of threads.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Callable, Sequence

import jax
import numpy as np

from .._compiled import _add_blocked, blocked_seconds, compile_deadline


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity, else ``os.cpu_count()``)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except (AttributeError, OSError):
        return max(os.cpu_count() or 1, 1)


class LaneGroups:
    """``lanes`` lanes, each its own group (lane ``i`` is group ``i``), run by a pool of ``workers`` threads.

    Splitting and merging happen on the host (NumPy slices and concatenations
    of the solver states' leaves): no program is compiled for them.
    """

    def __init__(self, lanes: int, workers: int):
        if workers < 1 or lanes < 1:
            raise ValueError(f"cannot drive {lanes} lanes with {workers} threads")
        self.lanes, self.workers = int(lanes), min(int(workers), int(lanes))

    def split(self, tree) -> list:
        """The one-lane sub-pytrees (leading axis of length 1) of every lane, in lane order."""
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        host = [np.asarray(a) for a in leaves]
        return [jax.tree_util.tree_unflatten(treedef, [h[i:i + 1] for h in host]) for i in range(self.lanes)]

    def merge(self, trees: Sequence):
        """Inverse of :meth:`split`: the lanes' sub-pytrees concatenated in lane order (NumPy leaves)."""
        return jax.tree_util.tree_map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *trees)

    def merge_host(self, arrays: Sequence) -> np.ndarray:
        """:meth:`merge` of one array per lane."""
        return np.concatenate([np.asarray(a) for a in arrays])

    def run(self, fn: Callable, items: Sequence, deadline: float | None, stop: threading.Event | None = None,
            skipped: Callable | None = None) -> list:
        """``[fn(item, stop) for item in items]`` on the pool's threads, in order of items; results in order.

        Every thread runs under :func:`~hifoojax._compiled.compile_deadline` of
        ``deadline``, and the calling thread is charged the longest compile
        time of the threads (:func:`~hifoojax._compiled.blocked_seconds`: they
        compile or wait at the same time).  ``stop`` (an Event shared by the
        calls; a fresh one by default) is set on Ctrl-C in the calling thread,
        which then waits for the threads (they check it between chunks) and
        raises :class:`GroupsInterrupted` with the results; an exception in one
        thread sets it too and is raised here.  Items not begun once ``stop`` is
        set get ``skipped(item)`` (None without it) instead of ``fn``.
        """
        stop = threading.Event() if stop is None else stop
        results: list = [None] * len(items)
        errors: list = []
        blocked = [0.0] * self.workers
        finished = [threading.Event() for _ in range(self.workers)]
        lock = threading.Lock()
        taken = [0]

        def work(w):
            c0 = blocked_seconds()
            try:
                with compile_deadline(deadline):
                    while True:
                        with lock:
                            i = taken[0]
                            taken[0] += 1
                        if i >= len(items):
                            break
                        if stop.is_set():
                            results[i] = None if skipped is None else skipped(items[i])
                            continue
                        results[i] = fn(items[i], stop)
            except BaseException as e:  # raised in the calling thread below
                with lock:
                    errors.append(e)
                stop.set()
            finally:
                blocked[w] = blocked_seconds() - c0
                finished[w].set()

        threads = [threading.Thread(target=work, args=(w,), name=f"hifoojax-lanes-{w}") for w in range(self.workers)]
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
        if interrupted is not None:
            if not errors:  # every thread ended its chunk and returned
                raise GroupsInterrupted(results) from None
            raise interrupted
        for e in errors:
            raise e
        return results


class GroupsInterrupted(KeyboardInterrupt):
    """Ctrl-C during :meth:`LaneGroups.run`, raised once every thread has returned: ``results`` in order."""

    def __init__(self, results: list):
        super().__init__()
        self.results = results


def group_count(workers: int | None, lanes: int, serial: bool) -> int:
    """Threads to drive ``lanes`` starts with: 1 unless the lanes run one after the other (``serial``);
    ``workers`` (None: :func:`usable_cores`), at most ``lanes``."""
    if not serial or lanes <= 1:
        return 1
    w = usable_cores() if workers is None else int(workers)
    return max(min(w, lanes), 1)
