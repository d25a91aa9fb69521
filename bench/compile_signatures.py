"""Compilations of a cold ``hifoo`` call, per program: tracing and compile seconds, and duplicates.

Every :class:`hifoojax._compiled.Program` compiles once per argument signature.  Two compilations of
one program whose signatures differ only in a leaf's ``weak_type`` or dtype are waste (e0d0e79 removed
three such on AC8 order 0); this script prints, for a cold call (no persistent cache), each
compilation's lowering and compile time and, for a program compiled more than once, the leaves in
which its signatures differ (another plant size there is expected; a weak_type there is a defect).

    HIFOOJAX_CACHE_DIR= python bench/compile_signatures.py AC8 0
"""

from __future__ import annotations

import argparse
import collections
import threading
import time

import hifoojax as hj
import hifoojax._compiled as compiled


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plant")
    ap.add_argument("order", type=int)
    ap.add_argument("--nrand", type=int, default=10)
    a = ap.parse_args()
    seen = collections.defaultdict(list)
    rows = []

    def name_of(program):
        fn = getattr(program._jitted, "__wrapped__", None)
        fn = getattr(fn, "func", fn)
        code = getattr(fn, "__code__", None)
        return f"{getattr(fn, '__qualname__', '?')} ({code.co_filename.rsplit('/', 1)[-1]}:{code.co_firstlineno})" \
            if code else repr(fn)

    def logged_compile(self, args):
        sig = compiled._signature(args)
        name = name_of(self)
        for old in seen[id(self)]:
            diff = [(i, x, y) for i, (x, y) in enumerate(zip(old[1], sig[1])) if x != y]
            print(f"compiled again: {name}: leaves (index, before, now) {diff[:4]}"
                  if old[0] == sig[0] else f"compiled again: {name}: another pytree structure", flush=True)
        seen[id(self)].append(sig)
        t0 = time.perf_counter()
        low = self._jitted.lower(*args)
        t1 = time.perf_counter()
        exe = low.compile(compiler_options=compiled.COMPILER_OPTIONS or None)
        rows.append((name, t1 - t0, time.perf_counter() - t1, threading.current_thread().name))
        return exe

    compiled.Program._compile = logged_compile
    t = time.perf_counter()
    r = hj.hifoo(a.plant, a.order, nrand=a.nrand, seed=0)
    wall = time.perf_counter() - t
    print(f"{a.plant} order {a.order}: value {r.value!r}, wall {wall:.1f} s, compile {r.timings['compile']:.1f} s, "
          f"run {r.timings['run']:.1f} s (this thread)")
    print(f"{len(rows)} compilations: tracing {sum(x[1] for x in rows):.1f} s, compiling {sum(x[2] for x in rows):.1f} s")
    for name, low, comp, thread in sorted(rows, key=lambda x: -(x[1] + x[2])):
        print(f"  {low:6.2f} {comp:6.2f}  {thread:26s} {name}")


if __name__ == "__main__":
    main()
