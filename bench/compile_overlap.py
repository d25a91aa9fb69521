"""First-run (cold compilation cache) wall time of ``hj.hifoo`` with and without background compilation.

Each run is a fresh Python process with an empty compilation cache, so it pays
every compilation, as a user does on a new plant.  With
``background_compile=True`` (the default) stage 2 and the final verification
are compiled on a second thread while stage 1 runs.

    python bench/compile_overlap.py                 # REA2, UWV, AC8, order 0, nrand 3
    python bench/compile_overlap.py HE1 --nrand 5

Prints, per plant and setting: total wall time, the time the main thread spent
compiling or waiting for compiled programs, stage times, and the value (which
must not depend on the setting).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

_CHILD = r"""
import json, sys, time
import hifoojax as hj
name, order, nrand, bg = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4] == "1"
t = time.perf_counter()
r = hj.hifoo(name, order, nrand=nrand, options={"background_compile": bg})
wall = time.perf_counter() - t
print(json.dumps({"value": r.value, "status": r.status.value, "wall": wall, "timings": r.timings}))
"""


def run(name: str, order: int, nrand: int, background: bool) -> dict:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, HIFOOJAX_CACHE_DIR=cache, JAX_PLATFORMS="cpu")
        out = subprocess.run([sys.executable, "-c", _CHILD, name, str(order), str(nrand), "1" if background else "0"],
                             env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("plants", nargs="*", default=["REA2", "UWV", "AC8"])
    ap.add_argument("--order", type=int, default=0)
    ap.add_argument("--nrand", type=int, default=3)
    a = ap.parse_args(argv)
    print(f"{'plant':8s} {'background':>10s} {'wall s':>7s} {'compile s':>9s} {'stage1':>7s} {'stage2':>7s} "
          f"{'polish':>7s} {'verify':>7s}  value")
    for name in a.plants:
        rows = {}
        for bg in (False, True):
            r = run(name, a.order, a.nrand, bg)
            rows[bg] = r
            t = r["timings"]
            print(f"{name:8s} {str(bg):>10s} {r['wall']:7.1f} {t['compile']:9.1f} {t.get('stage1', 0):7.1f} "
                  f"{t.get('stage2', 0):7.1f} {t.get('polish', 0):7.1f} {t.get('verify', 0):7.1f}  {r['value']:.6g}",
                  flush=True)
        if rows[False]["value"] != rows[True]["value"]:
            print(f"  ** {name}: the value depends on background_compile: {rows[False]['value']!r} vs {rows[True]['value']!r}")
        print(f"  {name}: background compilation saves {rows[False]['wall'] - rows[True]['wall']:.1f} s "
              f"({100 * (1 - rows[True]['wall'] / rows[False]['wall']):.0f} %)", flush=True)


if __name__ == "__main__":
    main()
